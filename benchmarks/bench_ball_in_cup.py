"""Benchmark: batched ball-in-a-cup rollouts with feature computation vs. raw ``mujoco.rollout``.

Both paths simulate the same B realistic 2 s movements (demonstration parameters + noise, 1000 physics
steps each) on a persistent 2-thread pool:

* raw: ``mujoco.rollout.Rollout.rollout`` on precomputed 2 ms controls, state + sensordata out;
* ours: :meth:`reirl_torch.reproduce.ball_in_cup.BallInCupTask.evaluate`: movement parameters ->
  accelerations -> rollout -> ``[B, T]`` tensordict -> 290 time-localized feature counts + outcomes +
  shaped objective.

Repeats alternate the two paths and keep the best of each (the machine's 2 cores are shared, so single
timings are noisy; the ratio is the target).

Run: ``PYTHONPATH=. python benchmarks/bench_ball_in_cup.py``.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from reirl_torch.envs.ball_in_cup import FRAME_SKIP
from reirl_torch.reproduce.ball_in_cup import BallInCupTask, load_demos

ANCHOR_RAW = "raw mujoco.rollout, 2 threads, persistent pool: ~385 two-second trajectories/s (design doc)"
ANCHOR_RATIO = "batched rollouts incl. 290 features >= 80% of raw mujoco.rollout throughput"


def run(quick: bool = False) -> list[dict]:
    """Return benchmark records (format in docs/CONVENTIONS.md)."""
    batch, repeats = (64, 2) if quick else (256, 6)
    task = BallInCupTask()
    demos = load_demos()
    g = torch.Generator().manual_seed(0)
    z0 = demos["params"][demos["expert_index"]]
    z = z0[torch.randint(0, z0.shape[0], (batch,), generator=g)] + torch.randn(
        batch, z0.shape[1], generator=g, dtype=torch.float64
    )
    sim = task.sim
    acts = task.mp.accelerations(z).to(torch.float32).clamp(-40, 40).double().numpy()
    ctrl = np.ascontiguousarray(np.repeat(acts, FRAME_SKIP, axis=1))
    s0 = np.ascontiguousarray(sim.initial_state(batch))
    nstep = ctrl.shape[1]
    state = np.empty((batch, nstep, sim.nstate))
    sens = np.empty((batch, nstep, sim.model.nsensordata))
    models = [sim.model] * batch

    def raw() -> None:
        sim._pool.rollout(models, sim._datas, s0, ctrl, nstep=nstep, state=state, sensordata=sens, skip_checks=True)

    def ours() -> None:
        task.evaluate(z)

    raw()
    ours()  # warm up
    t_raw, t_ours = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        raw()
        t_raw.append(time.perf_counter() - t)
        t = time.perf_counter()
        ours()
        t_ours.append(time.perf_counter() - t)
    raw_tps = batch / min(t_raw)
    ours_tps = batch / min(t_ours)
    ratio = ours_tps / raw_tps
    return [
        {
            "name": "ball_in_cup.raw_rollout_throughput",
            "value": round(raw_tps, 1),
            "unit": "trajectories/s",
            "anchor": ANCHOR_RAW,
            "target": None,
            "passed": None,
        },
        {
            "name": "ball_in_cup.batched_with_features_throughput",
            "value": round(ours_tps, 1),
            "unit": "trajectories/s",
            "anchor": ANCHOR_RATIO,
            "target": None,
            "passed": None,
        },
        {
            "name": "ball_in_cup.throughput_ratio",
            "value": round(ratio, 3),
            "unit": "ours / raw",
            "anchor": ANCHOR_RATIO,
            "target": 0.8,
            "passed": bool(ratio >= 0.8),
        },
    ]


if __name__ == "__main__":
    for rec in run():
        print(rec)
