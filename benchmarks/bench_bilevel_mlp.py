"""The gridworld MLP recipe (recipes/gridworld_mlp.yaml) fitted jointly (Adam) and bilevel
(``REIRLModule(optimizer="bilevel")``: exact theta*(phi) every step, Adam on phi by the envelope theorem):
exact expected return of the greedy policy of the learned reward over the expert's, on several seeds.

Declared before the run: the recipe's data, features, l2 (1.0), l2_on (``reward``: the prior on the reward
over the data's distinct inputs), lr (0.01) and weight decay unchanged; only the optimizer (and the epoch cap
given) differs; the run seed sets ``seed_everything`` and the data module's seed (demonstrations, samples,
MLP initialization), while the gridworld (``env_kwargs.reward_seed``) stays the recipe's unless
``--reward-seed`` names another one. ``--l2-on theta`` gives the earlier prior ``l2/2 |theta|^2``.
``--config`` runs another recipe of the same form (e.g. the earlier raw (x, y) input), and ``--num-samples``
overrides its number of sampled trajectories. Each record has the share, the fit's status, Eq. (7) residual,
tilted ESS, |theta|, the RMS reward over the inputs, the outer residual (l2_on reward), the epochs run and
the wall time of the fit.

    python benchmarks/bench_bilevel_mlp.py [--seeds 5 | --seed-list 10 11 12] [--epochs 100]
        [--optimizers adam bilevel] [--l2-on theta|reward] [--reward-seed R] [--config RECIPE.yaml]
        [--num-samples N] [--out records.json]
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
    wall_s = round(time.perf_counter() - t0, 1)  # the fit (with its data collection), not the evaluation
    model = module.model
    greedy = greedy_policy_of_reward(model, module.feature_map, module.theta.detach())
    share = float(expected_return(model, greedy) / expected_return(model, expert_policy(model)))
    d = module.fit_diagnostics
    return {"config": Path(config).name, "num_samples": cfg["data"]["num_samples"], "optimizer": optimizer,
            "l2_on": module.hparams.l2_on, "reward_seed": cfg["data"]["env_kwargs"].get("reward_seed"), "seed": seed,
            "share_of_expert": share, "epochs": int(trainer.current_epoch),
            "theta_norm": float(module.theta.detach().norm()), "status": None if d is None else d.status,
            "residual": None if d is None else d.optimality_residual, "tilted_ess": None if d is None else d.tilted_ess,
            "outer_residual": module.outer_residual, "reward_rms": reward_rms(module, dm),
            "wall_s": wall_s}


def reward_rms(module, dm) -> float:
    """Root mean squared learned reward over the distinct inputs of the data (the scale the reward prior bounds)."""
    import torch

    from reirl_torch import keys
    from reirl_torch.data import Trajectories
    from reirl_torch.features.mlp import RewardPrior

    batch = dm.batch()
    prior = RewardPrior.from_trajectories(module.feature_map, Trajectories(batch[keys.EXPERT], validate=False),
                                          Trajectories(batch[keys.SAMPLED], validate=False), module.loss.gamma)
    with torch.no_grad():
        return float(prior.mean_squared_reward(module.feature_map, module.theta.detach()).sqrt())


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
