"""Sensitivity of RE-IRL to the regularization of an unbounded dual (see README, "Where the dual is unbounded").

For the racetrack and the 50x50 gridworld, 10 expert demonstrations and N uniform samples (pi = U), fit
theta with ``fit_reirl`` for several ``l2`` (and Hoeffding-style ``epsilon``) values and report the learned
/ expert reward per step (plan with the true model, 1000 trials) as mean +- std over seeds 0..5.
"""

from __future__ import annotations

import statistics

from reirl_torch.envs import make_gridworld_model, make_racetrack_model
from reirl_torch.features.factory import build_feature_map
from reirl_torch.fit import fit_reirl
from reirl_torch.protocol import evaluate, evaluate_reward, expert_demonstrations, expert_policy, uniform_samples

SETTINGS = [("l2", 1e-4), ("l2", 0.1), ("l2", 1.0), ("l2", 10.0), ("l2", 100.0), ("epsilon", 0.5)]


def run(quick: bool = False) -> list[dict]:
    seeds = range(2 if quick else 6)
    trials = 200 if quick else 1000
    records = []
    for name, model in (("racetrack", make_racetrack_model()), ("gridworld", make_gridworld_model())):
        fm = build_feature_map("model", model)
        expert = evaluate(model, expert_policy(model), num_trials=trials)["reward_per_step"]
        for n in (10,) if quick else (10, 100):
            data = []
            for seed in seeds:
                demos = expert_demonstrations(model, seed=seed)
                samples = uniform_samples(model, n, seed=seed + 100)
                data.append((demos.feature_counts(fm, model.gamma).mean(0), samples.feature_counts(fm, model.gamma)))
            for kind, value in SETTINGS:
                ratios = []
                for fe, fs in data:
                    kw = {"l2": value} if kind == "l2" else {"epsilon": value, "l2": 1e-6}
                    theta = fit_reirl(fe, fs, **kw).theta
                    ratios.append(evaluate_reward(model, theta, num_trials=trials)["reward_per_step"] / expert)
                mean, std = statistics.mean(ratios), statistics.stdev(ratios) if len(ratios) > 1 else 0.0
                records.append({
                    "name": f"{name}, N={n}, {kind}={value:g}: learned/expert reward per step",
                    "value": mean, "std": std, "unit": "ratio", "seeds": list(seeds),
                    "anchor": f"{mean:.3f} +- {std:.3f} over {len(ratios)} seeds", "target": None, "passed": None,
                })
    return records
