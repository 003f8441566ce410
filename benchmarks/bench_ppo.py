"""Benchmark: PPO policy recovery from a learned reward on the racetrack.

Target: with the learned reward ``theta . f``, the greedy TorchRL-PPO policy reaches >= 80 % of the
exact planner's TRUE reward per step under the SAME theta (paper protocol: 10^3 trials of 50 steps),
within a budget that trains in <= 10 min on 2 cores. Two rewards:

* ``true theta``: ``theta = model.true_theta`` used as the "learned" reward;
* ``fitted theta``: RE-IRL (``fit_reirl``, section 4.2) on 10 expert demonstrations of 40 steps and
  100 uniform samples (the paper's racetrack protocol), per seed.

Every seed uses the same generic hyperparameters (:data:`PPO_CONFIG`); results are mean +- std over
seeds. Timings are wall-clock and process-CPU seconds of the PPO training alone; on a machine shared
with other jobs the wall time is noisy (the CPU time is the steadier figure).

Run: ``PYTHONPATH=. python benchmarks/bench_ppo.py`` (or via ``benchmarks/run.py``).
"""

from __future__ import annotations

import statistics
import sys
import time

import torch

PPO_CONFIG: dict = {
    "total_frames": 2_000_000,
    "num_envs": 500,
    "horizon": 50,
    "lr": 1e-3,
    "num_epochs": 4,
    "minibatch_size": 4096,
    "lmbda": 0.95,
    "clip_epsilon": 0.2,
    "entropy_coeff": 0.01,
    "critic_coeff": 0.5,
    "input": "both",
    "hidden": (64, 64),
    "num_threads": 1,
}
"""Generic PPO hyperparameters (same for every seed and both rewards). Network input "both": the
standardized (x, y, vx, vy) observation (generalizes: learns "drive up, then right" fast) concatenated
with a learned 32-d embedding of the state index (lets the policy fix the exact crash boundaries;
observation-only reached 0.62-0.86 of the planner at 2M frames in a first probe on seeds 0/1)."""

QUICK_CONFIG: dict = {**PPO_CONFIG, "total_frames": 300_000}
SEEDS = (0, 1, 2)
FIX_SEEDS = tuple(range(10))
FIX_FRAMES: int | None = None
"""PPO frames of the warm-started runs (None: PPO_CONFIG's 2M; ``--fix-frames=N`` overrides)."""
"""The stand-still fix is measured on 10 seeds: target >= 0.8 of the planner on >= 9 of them."""
BC_WARM_START: dict = {"bc_epochs": 200}
"""Fix declared before the 10-seed run: behaviour-clone the PPO actor from the SAME 10 demonstrations the
reward was fitted on (200 epochs of maximum likelihood), then the generic PPO_CONFIG. Reason: the
stand-still optimum of PPO is a local one reached from a uniform start under a cautious reward
(off-track penalty 5.9x the finish reward on seed 2); a start that already drives to the finish
makes the finish's reward visible from the first batch."""
TARGET_RATIO = 0.8
TARGET_WALL_S = 600.0


def fit_demos(model, seed: int, num_demos: int = 10):
    """The ``num_demos`` expert demonstrations (40 steps) of run seed ``seed``."""
    from reirl_torch import protocol
    from reirl_torch.reproduce.tabular import run_seeds

    sd = run_seeds(seed, 0)
    h = protocol.PAPER_PROTOCOL[model.name]["demo_horizon"]
    return protocol.expert_demonstrations(model, num_demos, h, seed=sd["demos"])


def fitted_theta(model, seed: int, num_demos: int = 10, num_samples: int = 100) -> torch.Tensor:
    """RE-IRL theta from ``num_demos`` expert demos (40 steps) + ``num_samples`` uniform samples."""
    from reirl_torch import protocol
    from reirl_torch.reproduce.tabular import _counts, fit_reirl_theta, run_seeds

    sd = run_seeds(seed, 0)
    h = protocol.PAPER_PROTOCOL[model.name]["demo_horizon"]
    demos = fit_demos(model, seed, num_demos)
    samples = protocol.uniform_samples(model, num_samples, h, seed=sd["samples"])
    theta = fit_reirl_theta(_counts(model, demos).mean(0), _counts(model, samples), samples.log_importance_weights())
    return theta.to(torch.get_default_dtype())


def _mean_std(xs: list[float]) -> tuple[float, float]:
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def run_case(label: str, theta_fn, config: dict, seeds, verbose: bool = False,
             warm_start: bool = False) -> tuple[list[dict], list[dict]]:
    """PPO on the racetrack under ``theta_fn(model, seed)`` for each seed: ``(records, per_seed_rows)``."""
    from reirl_torch import envs
    from reirl_torch.features import LinearReward, TabularFeatures
    from reirl_torch.ppo import recover_policy

    model = envs.make("racetrack", batch_size=[1]).model
    rows = []
    for seed in seeds:
        theta = theta_fn(model, seed)
        reward = LinearReward(TabularFeatures(model.feature_table), theta)
        extra = {"warm_start": fit_demos(model, seed), **BC_WARM_START} if warm_start else {}
        res = recover_policy("racetrack", reward, seed=seed, **config, **extra)
        row = {"seed": seed, "theta": [round(float(t), 4) for t in theta], **res.summary()}
        rows.append(row)
        if verbose:
            print(f"[bench_ppo] {label} {row}", file=sys.stderr, flush=True)
    ratio, ratio_sd = _mean_std([r["ratio"] for r in rows])
    n_ok = sum(r["ratio"] >= TARGET_RATIO for r in rows)
    ppo, ppo_sd = _mean_std([r["ppo_true_reward_per_step"] for r in rows])
    plan, plan_sd = _mean_std([r["planner_true_reward_per_step"] for r in rows])
    wall, wall_sd = _mean_std([r["wall_time_s"] for r in rows])
    cpu, cpu_sd = _mean_std([r["cpu_time_s"] for r in rows])
    n, frames = len(rows), config["total_frames"]
    tag = f"racetrack, {label}, PPO {frames / 1e6:g}M frames, {n} seeds"
    records = [
        {
            "name": f"{tag}: PPO / planner true reward per step (mean; std {ratio_sd:.3f}; "
            f"per seed {[round(r['ratio'], 3) for r in rows]})",
            "value": ratio,
            "unit": "ratio",
            "anchor": "PPO policy on the learned reward >= 80% of the planner's true reward per step",
            "target": TARGET_RATIO,
            "passed": ratio >= TARGET_RATIO,
        },
        {
            "name": f"{tag}: PPO greedy policy true reward per step (std {ppo_sd:.4f})",
            "value": ppo,
            "unit": "reward/step",
            "anchor": "paper protocol, 10^3 trials of 50 steps",
            "target": None,
            "passed": None,
        },
        {
            "name": f"{tag}: exact planner (same theta) true reward per step (std {plan_sd:.4f})",
            "value": plan,
            "unit": "reward/step",
            "anchor": "value iteration with the true model under the learned theta",
            "target": None,
            "passed": None,
        },
        {
            "name": f"{tag}: PPO training wall time per run (std {wall_sd:.1f}; CPU {cpu:.1f} +- {cpu_sd:.1f} s; "
            f"shared machine: noisy)",
            "value": wall,
            "unit": "s",
            "anchor": "budget <= 10 min on 2 cores",
            "target": TARGET_WALL_S,
            "passed": wall <= TARGET_WALL_S,
        },
    ]
    records.append({
        "name": f"{tag}: seeds with PPO / planner >= {TARGET_RATIO} (of {n})",
        "value": n_ok,
        "unit": "seeds",
        "anchor": ">= 0.8 of the planner on >= 9 of 10 seeds",
        "target": 9 if n >= 10 else None,
        "passed": (n_ok >= 9) if n >= 10 else None,
    })
    return records, rows


def run(quick: bool = False, verbose: bool = False, cases: str = "true,fitted,fitted_bc") -> list[dict]:
    """Cases: ``true`` (true theta), ``fitted`` (RE-IRL theta, uniform start), ``fitted_bc`` (RE-IRL theta,
    BC warm start from the demonstrations, 10 seeds), ``fitted10`` (RE-IRL theta, uniform start, 10 seeds)."""
    config = QUICK_CONFIG if quick else PPO_CONFIG
    seeds = SEEDS[:1] if quick else SEEDS
    fix_seeds = FIX_SEEDS[:1] if quick else FIX_SEEDS
    wanted = set(cases.split(","))
    records: list[dict] = []
    if "true" in wanted:
        records += run_case("true theta", lambda m, s: m.true_theta.clone(), config, seeds, verbose)[0]
    if not quick and "fitted" in wanted:
        records += run_case("RE-IRL theta (10 demos + 100 uniform)", fitted_theta, config, seeds, verbose)[0]
    if not quick and "fitted10" in wanted:
        records += run_case("RE-IRL theta (10 demos + 100 uniform)", fitted_theta, config, fix_seeds, verbose)[0]
    if "fitted_bc" in wanted:
        fix_config = {**config, **({"total_frames": FIX_FRAMES} if FIX_FRAMES else {})}
        records += run_case("RE-IRL theta, BC warm start from the 10 demos", fitted_theta, fix_config, fix_seeds,
                            verbose, warm_start=True)[0]
    return records


if __name__ == "__main__":
    t0 = time.perf_counter()
    cases = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--cases=")), "true,fitted,fitted_bc")
    seeds_arg = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--seeds=")), None)
    fix_frames = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--fix-frames=")), None)
    if fix_frames:
        FIX_FRAMES = int(fix_frames)
    if seeds_arg:  # e.g. --seeds=2 to probe one seed
        FIX_SEEDS = SEEDS = tuple(int(x) for x in seeds_arg.split(","))
    for r in run(quick="--quick" in sys.argv, verbose=True, cases=cases):
        flag = "" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        print(f"{r['value']:10.4f} {r['unit']:12s} {flag:4s} {r['name']}  [{r['anchor']}]")
    print(f"total {time.perf_counter() - t0:.0f} s")
