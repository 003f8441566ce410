"""Benchmark: env steps/s of PPO's collection path on Hopper-v5 at 16 envs against a bare gymnasium vector env.

* **bare**: ``gymnasium.make_vec("Hopper-v5", num_envs=16, vectorization_mode="sync")`` stepped with actions
  drawn beforehand by ``action_space.sample()`` (numpy only, no policy, no torch).
* **lean**: :class:`reirl_torch.ppo.rollout.LeanRollout` (what :func:`reirl_torch.ppo.train_ppo` collects with on
  the built-in MuJoCo envs) over ``envs.make("hopper", batch_size=[16])`` under a fresh PPO actor
  (``build_actor_critic``: its MLP and TanhNormal draw run at every step, so ours carries a policy the bare
  loop does not).
* **collector**: TorchRL's ``Collector`` over the same env and actor (the path before the lean rollout).

Each measurement is a fresh env; one warm-up batch of 2048 steps is discarded, then ``--steps`` are timed.
The three alternate within every repeat (a shared machine's load hits them alike); reported: min and median
over repeats, and the ratios lean / bare of the medians and of the minima. One thread, one process.

Run: ``PYTHONPATH=. python benchmarks/bench_rollout_speed.py --repeats 5 --json benchmarks/rollout_speed.json``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

GOAL = 0.9
"""The lean rollout at least 0.9 of a bare ``make_vec``'s steps/s."""
NUM_ENVS = 16
BATCH = 2048


def bare(steps: int, seed: int) -> float:
    import gymnasium as gym

    env = gym.make_vec("Hopper-v5", num_envs=NUM_ENVS, vectorization_mode="sync")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(64)]
    for i in range(BATCH // NUM_ENVS):  # warm-up, as the others get
        env.step(actions[i % 64])
    n = steps // NUM_ENVS
    t0 = time.perf_counter()
    for i in range(n):
        env.step(actions[i % 64])
    dt = time.perf_counter() - t0
    env.close()
    return n * NUM_ENVS / dt


def ours(steps: int, seed: int, lean: bool) -> float:
    from torchrl.collectors import Collector
    from torchrl.envs import TransformedEnv

    from reirl_torch import envs
    from reirl_torch.ppo.networks import build_actor_critic
    from reirl_torch.ppo.rollout import lean_rollout_for
    from reirl_torch.ppo.transform import LearnedRewardTransform

    torch.manual_seed(seed)
    env = envs.make("hopper", batch_size=[NUM_ENVS], seed=seed)
    tenv = TransformedEnv(env, LearnedRewardTransform(None, reward_key=env.reward_key))
    actor, _ = build_actor_critic(env)
    total = BATCH + max(BATCH, steps // BATCH * BATCH)
    if lean:
        col = lean_rollout_for(tenv, actor, frames_per_batch=BATCH, total_frames=total, seed=seed)
    else:
        col = Collector(tenv, actor, frames_per_batch=BATCH, total_frames=total, auto_register_policy_transforms=False)
        col.set_seed(seed)
    it = iter(col)
    next(it)
    t0 = time.perf_counter()
    frames = sum(b.numel() for b in it)
    dt = time.perf_counter() - t0
    col.shutdown()
    return frames / dt


def run(repeats: int, steps: int, verbose: bool = True) -> dict:
    torch.set_num_threads(1)
    res: dict[str, list[float]] = {"bare": [], "lean": [], "collector": []}
    for r in range(repeats):
        res["bare"].append(bare(steps, r))
        res["lean"].append(ours(steps, r, True))
        res["collector"].append(ours(steps, r, False))
        if verbose:
            print(f"[rollout] repeat {r}: " + "  ".join(f"{k} {v[-1]:.0f}" for k, v in res.items()) + " steps/s",
                  flush=True)
    summ = {k: {"min": min(v), "median": statistics.median(v), "all": v} for k, v in res.items()}
    ratio_med = summ["lean"]["median"] / summ["bare"]["median"]
    return {
        "what": "Hopper-v5 env steps/s at 16 envs, interleaved repeats, one thread, on a machine shared with other jobs",
        "steps": steps, "num_envs": NUM_ENVS, **summ,
        "lean_over_bare": {"ratio_of_medians": ratio_med, "ratio_of_minima": summ["lean"]["min"] / summ["bare"]["min"],
                           "per_repeat": [x / y for x, y in zip(res["lean"], res["bare"])]},
        "collector_over_bare": {"ratio_of_medians": summ["collector"]["median"] / summ["bare"]["median"],
                                "ratio_of_minima": summ["collector"]["min"] / summ["bare"]["min"]},
        "goal": GOAL, "passed": ratio_med >= GOAL, "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=8192)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    out = run(a.repeats, a.steps)
    for k in ("bare", "lean", "collector"):
        print(f"{k:10s} min {out[k]['min']:.0f}  median {out[k]['median']:.0f} steps/s")
    lob = out["lean_over_bare"]
    print(f"lean / bare: median {lob['ratio_of_medians']:.2f}, min {lob['ratio_of_minima']:.2f} (goal >= {GOAL})")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
