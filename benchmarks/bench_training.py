"""Benchmarks of the training stack, multi-seed, through the Lightning adapter.

1. Adaptive sampling vs uniform sampling: RE-IRL reward ratio (learned / expert reward per step) at
   equal total numbers of sampled trajectories, on the 50x50 gridworld where uniform samples rarely
   reach the goal. Adaptive: N0 uniform trajectories, then rounds of N0 from the policy with the action conditionals of
   P(tau | theta) of the current reward (reirl_torch.adaptive), all kept and weighted as a mixture.
2. Neural features: an MLP on (x, y) learned jointly with theta vs the class-indicator features.

Every figure is mean +- std over seeds 0..S-1 (S = 5, quick: 2).
"""

from __future__ import annotations

import statistics
import time

import torch

from reirl_torch.evaluation import evaluate_learned_reward
from reirl_torch.lightning import REIRLDataModule, REIRLModule, fit_reward, env_model
from reirl_torch.policies import UniformPolicy
from reirl_torch.protocol import evaluate, expert_policy

GRID = {"size": 50, "reward_seed": 0}
MLP = {
    "class_path": "reirl_torch.features.MLPFeatures",
    "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 8, "hidden": [64, 64]},
}


def _ratio(module: REIRLModule, trials: int) -> float:
    m = module.model
    learned = evaluate_learned_reward(m, module.feature_map, module.theta.detach(), num_trials=trials)["reward_per_step"]
    expert = evaluate(m, expert_policy(m), num_trials=trials)["reward_per_step"]
    return learned / expert


def _ms(xs: list[float]) -> str:
    return f"{statistics.mean(xs):.3f} +- {statistics.stdev(xs) if len(xs) > 1 else 0.0:.3f}"


def run(quick: bool = False) -> list[dict]:
    seeds = range(2 if quick else 5)
    trials = 200 if quick else 1000
    n0 = 10
    records = []
    rounds_list = [2] if quick else [2, 5]
    for rounds in rounds_list:
        total = n0 * rounds
        uni, ada = [], []
        t0 = time.perf_counter()
        for seed in seeds:
            dm = REIRLDataModule(env="gridworld", env_kwargs=GRID, num_samples=total, num_envs=total, seed=seed)
            uni.append(_ratio(fit_reward(REIRLModule(env="gridworld", env_kwargs=GRID, l2=1.0), dm, max_epochs=10, seed=seed), trials))
            dm = REIRLDataModule(env="gridworld", env_kwargs=GRID, num_samples=n0, num_envs=n0, seed=seed,
                                 resample_every=3, resample_size=n0)
            # rounds - 1 re-sampling rounds happen at epochs 3, 6, ...; then fit on everything
            mod = fit_reward(REIRLModule(env="gridworld", env_kwargs=GRID, l2=1.0), dm, max_epochs=3 * (rounds - 1), seed=seed)
            dm.resample_every = 0
            mod = fit_reward(mod, dm, max_epochs=3 * (rounds - 1) + 5, seed=seed)
            assert sum(len(t) for t in dm.sampled) == total, [len(t) for t in dm.sampled]
            ada.append(_ratio(mod, trials))
        records.append({
            "name": f"gridworld 50x50, {total} sampled trajectories: uniform pi=U, learned/expert reward",
            "value": statistics.mean(uni), "std": statistics.pstdev(uni), "seeds": list(seeds), "unit": "ratio",
            "anchor": _ms(uni), "target": None, "passed": None,
        })
        records.append({
            "name": f"gridworld 50x50, {total} sampled trajectories: adaptive ({n0} uniform + {rounds - 1} x {n0} P-matching sampler)",
            "value": statistics.mean(ada), "std": statistics.pstdev(ada), "seeds": list(seeds), "unit": "ratio",
            "anchor": f"{_ms(ada)}; adaptive should match uniform with fewer samples ({time.perf_counter() - t0:.0f} s)",
            "target": None, "passed": None,
        })
    # neural features vs class indicators, 100 uniform samples
    cls, mlp = [], []
    for seed in seeds:
        dm = REIRLDataModule(env="gridworld", env_kwargs=GRID, num_samples=100, num_envs=100, seed=seed)
        cls.append(_ratio(fit_reward(REIRLModule(env="gridworld", env_kwargs=GRID, l2=1.0), dm, max_epochs=10, seed=seed), trials))
        mod = REIRLModule(env="gridworld", env_kwargs=GRID, features=MLP, optimizer="adam", lr=0.01, l2=1.0, weight_decay=1e-4)
        mlp.append(_ratio(fit_reward(mod, dm, max_epochs=60 if quick else 300, seed=seed), trials))
    records.append({"name": "gridworld, 100 samples: class-indicator features, learned/expert reward", "value": statistics.mean(cls),
                    "std": statistics.pstdev(cls), "unit": "ratio", "anchor": _ms(cls), "target": None, "passed": None})
    records.append({"name": "gridworld, 100 samples: MLP(x, y) features learned jointly, learned/expert reward", "value": statistics.mean(mlp),
                    "std": statistics.pstdev(mlp), "unit": "ratio", "anchor": _ms(mlp), "target": None, "passed": None})
    return records
