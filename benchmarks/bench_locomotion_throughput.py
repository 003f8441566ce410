"""Benchmark: env steps/s of our collection path on Hopper-v5 against a bare gymnasium vector env.

* **bare**: ``gymnasium.make_vec("Hopper-v5", num_envs=B, vectorization_mode="sync")``, actions from
  ``action_space.sample()`` (numpy, no torch at all).
* **ours**: ``envs.make("hopper", batch_size=[B])`` (:class:`reirl_torch.envs.locomotion.HopperEnv`) under
  TorchRL's ``Collector`` with a uniform random policy (``torchrl.envs.utils.RandomPolicy``), the collector
  that :func:`reirl_torch.ppo.train_ppo` and :func:`reirl_torch.collection.collect_episodes` use.
* **gym:Hopper-v5**: ``envs.make("gym:Hopper-v5", batch_size=[B])`` (TorchRL ``GymEnv`` copies in a
  ``SerialEnv``) under the same collector, for reference.

Goal: ours >= 80% of bare. Single thread, one process (2 shared cores: numbers move with the load).

Run: ``PYTHONPATH=. python benchmarks/bench_locomotion_throughput.py [--batch 32] [--steps 40000]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

TARGET = 0.8


def bare_steps_per_s(B: int, steps: int, seed: int = 0) -> float:
    """Env steps/s of ``gymnasium.vector.SyncVectorEnv`` (autoreset) with random actions."""
    import gymnasium as gym

    env = gym.make_vec("Hopper-v5", num_envs=B, vectorization_mode="sync")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(64)]
    n = max(1, steps // B)
    t0 = time.perf_counter()
    for i in range(n):
        env.step(actions[i % 64])
    dt = time.perf_counter() - t0
    env.close()
    return n * B / dt


def collector_steps_per_s(name: str, B: int, steps: int, seed: int = 0, frames_per_batch: int = 2048) -> float:
    """Env steps/s of TorchRL's ``Collector`` over ``envs.make(name, batch_size=[B])`` with a random policy."""
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    from reirl_torch import envs

    env = envs.make(name, batch_size=[B]) if name.startswith("gym:") else envs.make(name, batch_size=[B], seed=seed)
    fpb = max(B, frames_per_batch // B * B)
    n_batches = max(1, steps // fpb)
    col = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=fpb, total_frames=(n_batches + 1) * fpb)
    col.set_seed(seed)
    it = iter(col)
    next(it)  # warm-up batch (first reset, spec checks)
    t0 = time.perf_counter()
    frames = 0
    for batch in it:
        frames += batch.numel()
    dt = time.perf_counter() - t0
    col.shutdown()
    return frames / dt


def run(quick: bool = False, verbose: bool = False, batch: int = 32, steps: int = 40_000, repeats: int = 3) -> list[dict]:
    torch.set_num_threads(1)
    if quick:
        steps, repeats = 8192, 1
    bare, ours, serial = [], [], []
    for r in range(repeats):  # interleaved, so that load changes hit all three alike
        bare.append(bare_steps_per_s(batch, steps, seed=r))
        ours.append(collector_steps_per_s("hopper", batch, steps, seed=r))
        serial.append(collector_steps_per_s("gym:Hopper-v5", batch, steps // 4, seed=r))
        if verbose:
            print(f"[throughput] repeat {r}: bare {bare[-1]:.0f}  ours {ours[-1]:.0f}  gym:Hopper-v5 SerialEnv "
                  f"{serial[-1]:.0f} steps/s", flush=True)
    b, o, s = (float(np.median(x)) for x in (bare, ours, serial))
    anchor = "collection path >= 80% of a bare gymnasium vector env of the same task and batch"
    return [
        {"name": f"Hopper-v5 bare gymnasium SyncVectorEnv, B={batch} (median of {repeats})", "value": b,
         "unit": "env steps/s", "anchor": anchor, "target": None, "passed": None},
        {"name": f"Hopper-v5 ours: envs.make('hopper') + TorchRL Collector, random policy, B={batch}", "value": o,
         "unit": "env steps/s", "anchor": anchor, "target": None, "passed": None},
        {"name": f"Hopper-v5 envs.make('gym:Hopper-v5') (GymEnv in SerialEnv) + Collector, B={batch}", "value": s,
         "unit": "env steps/s", "anchor": anchor, "target": None, "passed": None},
        {"name": f"ours / bare (per repeat: {[round(x / y, 3) for x, y in zip(ours, bare)]})", "value": o / b,
         "unit": "ratio", "anchor": anchor, "target": TARGET, "passed": o / b >= TARGET},
    ]


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=40_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None, help="also write the rows to this file")
    a = p.parse_args()
    rows = run(quick=a.quick, verbose=True, batch=a.batch, steps=a.steps, repeats=a.repeats)
    for r in rows:
        flag = "" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        print(f"{r['value']:12.3f} {r['unit']:12s} {flag:4s} {r['name']}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
