"""The gridworld MLP recipe (recipes/gridworld_mlp.yaml) fitted jointly (Adam, as shipped) and bilevel
(``REIRLModule(optimizer="bilevel")``: exact theta*(phi) every step, Adam on phi by the envelope theorem):
exact expected return of the greedy policy of the learned reward over the expert's, on 5 seeds.

Declared before the run: the recipe's data, features, l2 (1.0), lr (0.01) and weight decay unchanged;
only the optimizer (and the epoch cap given) differs; seeds 0-4 (``seed_everything`` and the data module's
seed). ``--config`` runs another recipe of the same form (e.g. the earlier raw (x, y) input), and
``--num-samples`` overrides its number of sampled trajectories.

    python benchmarks/bench_bilevel_mlp.py [--seeds 5] [--epochs 100] [--optimizers adam bilevel]
        [--config RECIPE.yaml] [--num-samples N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from pathlib import Path

import yaml

DEFAULT_CONFIG = str(Path(__file__).resolve().parents[1] / "recipes" / "gridworld_mlp.yaml")


def run(optimizer: str, seed: int, epochs: int, config: str = DEFAULT_CONFIG, num_samples: int | None = None,
        l2_on: str | None = None, reward_seed: int | None = None) -> dict:
    import lightning.pytorch as L

    from reirl_torch.evaluation import greedy_policy_of_reward
    from reirl_torch.lightning import REIRLDataModule, REIRLModule
    from reirl_torch.protocol import expected_return, expert_policy

    cfg = yaml.safe_load(Path(config).read_text())
    if num_samples is not None:
        cfg["data"]["num_samples"] = int(num_samples)
    if reward_seed is not None:  # another gridworld (task), same recipe
        cfg["data"]["env_kwargs"] = {**cfg["data"]["env_kwargs"], "reward_seed": int(reward_seed)}
    model_kw = {**cfg["model"], "optimizer": optimizer}
    if optimizer != "bilevel":  # the reward prior is the bilevel fit's
        model_kw.pop("l2_on", None)
    elif l2_on is not None:
        model_kw["l2_on"] = l2_on
    L.seed_everything(seed, verbose=False)
    dm = REIRLDataModule(**{**cfg["data"], "seed": seed})
    module = REIRLModule(env=cfg["data"]["env"], env_kwargs=cfg["data"]["env_kwargs"], **model_kw)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer = L.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                            enable_model_summary=False, accelerator="cpu", deterministic=True)
        trainer.fit(module, datamodule=dm)
    model = module.model
    greedy = greedy_policy_of_reward(model, module.feature_map, module.theta.detach())
    share = float(expected_return(model, greedy) / expected_return(model, expert_policy(model)))
    d = module.fit_diagnostics
    return {"config": Path(config).name, "num_samples": cfg["data"]["num_samples"], "optimizer": optimizer,
            "l2_on": module.hparams.l2_on, "reward_seed": cfg["data"]["env_kwargs"].get("reward_seed"), "seed": seed,
            "share_of_expert": share, "epochs": int(trainer.current_epoch),
            "theta_norm": float(module.theta.detach().norm()), "status": None if d is None else d.status,
            "residual": None if d is None else d.optimality_residual, "tilted_ess": None if d is None else d.tilted_ess,
            "outer_residual": module.outer_residual, "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, default=5, help="run seeds 0..SEEDS-1 (or --seed-list)")
    p.add_argument("--seed-list", type=int, nargs="+", default=None, help="these run seeds instead of 0..SEEDS-1")
    p.add_argument("--l2-on", choices=["theta", "reward"], default=None, help="override the recipe's model.l2_on (bilevel)")
    p.add_argument("--reward-seed", type=int, default=None, help="another gridworld: override env_kwargs.reward_seed")
    p.add_argument("--epochs", type=int, default=300)
    p.add_argument("--optimizers", nargs="+", default=["adam", "bilevel"])
    p.add_argument("--config", default=DEFAULT_CONFIG, help="recipe (default recipes/gridworld_mlp.yaml)")
    p.add_argument("--num-samples", type=int, default=None, help="override the recipe's data.num_samples")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    recs = []
    for opt in a.optimizers:
        for s in (a.seed_list if a.seed_list is not None else range(a.seeds)):
            r = run(opt, s, a.epochs, a.config, a.num_samples, a.l2_on, a.reward_seed)
            print(json.dumps(r), flush=True)
            recs.append(r)
        v = [r["share_of_expert"] for r in recs if r["optimizer"] == opt]
        print(f"{opt}: share of the expert's exact return {statistics.fmean(v):.3f} +- "
              f"{statistics.stdev(v) if len(v) > 1 else 0.0:.3f} over {len(v)} seeds", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps(recs, indent=1))


if __name__ == "__main__":
    main()
