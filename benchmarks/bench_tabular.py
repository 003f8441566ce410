"""Benchmark: batched tabular stepping and value iteration.

* ``TabularEnv.step`` throughput on the racetrack at B = 1, 64, 4096: the loop a rollout runs
  (``td = env.step(td)["next"]`` with a fresh action tensor each step; action generation excluded),
  with the action-spec check on. Target: >= 10M steps/s at B = 4096 on 2 cores. The same
  loop over the unchecked internal step, interleaved, gives the check's overhead (informative).
* The same MDP as a plain gymnasium-API single env stepped in a Python loop
  (:class:`reirl_torch.envs.GymTabularEnv`). Target: the batched env >= 100x faster.
* ``env.rollout`` with a :class:`UniformPolicy` at B = 4096 (informative, no target).
* Value iteration on the racetrack to tol 1e-8. Target: <= 0.5 s.

Run: ``python benchmarks/run.py --only tabular`` or ``python benchmarks/bench_tabular.py``.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from reirl_torch import keys
from reirl_torch.envs import GymTabularEnv, TabularEnv, make_racetrack_model
from reirl_torch.planning import value_iteration
from reirl_torch.policies import UniformPolicy


def _env_steps_per_s(model, B: int, steps: int, repeats: int = 3, unchecked: bool = False) -> float:
    env = TabularEnv(model, batch_size=[B], seed=0)
    if unchecked:  # the trusted internal path, without the action-spec check (for the overhead figure)
        env._step = env._step_unchecked
    g = torch.Generator().manual_seed(0)
    pool = [torch.randint(model.num_actions, (B,), generator=g) for _ in range(16)]
    best = float("inf")
    for _ in range(repeats):
        td = env.reset()
        t0 = time.perf_counter()
        for i in range(steps):
            td.set(keys.ACTION, pool[i & 15])
            td = env.step(td).get("next")
        best = min(best, time.perf_counter() - t0)
    return B * steps / best


def _gym_steps_per_s(model, steps: int, repeats: int = 3) -> float:
    env = GymTabularEnv(model)
    acts = np.random.default_rng(0).integers(0, model.num_actions, steps).tolist()
    best = float("inf")
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        best = min(best, time.perf_counter() - t0)
    return steps / best


def _rollout_steps_per_s(model, B: int, T: int) -> float:
    env = TabularEnv(model, batch_size=[B], seed=0)
    pi = UniformPolicy(model.num_actions, seed=0)
    env.rollout(5, pi, break_when_any_done=False)
    t0 = time.perf_counter()
    env.rollout(T, pi, break_when_any_done=False)
    return B * T / (time.perf_counter() - t0)


def run(quick: bool = False) -> list[dict]:
    model = make_racetrack_model()
    threads = torch.get_num_threads()
    records = []
    rates = {}
    gym = unchecked = 0.0
    rounds = 2 if quick else 4
    # interleave the batched env and the gymnasium loop round by round (best of the rounds) so
    # that load from other processes on the shared cores affects both sides of the ratio alike
    for _ in range(rounds):
        for B, steps in ((1, 2000), (64, 2000), (4096, 2000)):
            steps = steps // 4 if quick else steps
            rates[B] = max(rates.get(B, 0.0), _env_steps_per_s(model, B, steps, repeats=1))
        unchecked = max(unchecked, _env_steps_per_s(model, 4096, 500 if quick else 2000, repeats=1, unchecked=True))
        gym = max(gym, _gym_steps_per_s(model, 20_000 if quick else 100_000, repeats=1))
    for B in (1, 64, 4096):
        target = 10e6 if B == 4096 else None
        records.append(
            {
                "name": f"TabularEnv.step racetrack B={B} ({threads} threads)",
                "value": rates[B],
                "unit": "steps/s",
                "anchor": ">= 10M steps/s at B=4096 on 2 cores" if B == 4096 else "informative",
                "target": target,
                "passed": (rates[B] >= target) if target else None,
            }
        )
    records.append(
        {
            "name": "action-spec check overhead at B=4096 (1 - checked / unchecked steps/s)",
            "value": 1.0 - rates[4096] / unchecked,
            "unit": "fraction",
            "anchor": "informative (validation on, the 10M target above still holds)",
            "target": None,
            "passed": None,
        }
    )
    records.append(
        {
            "name": "gymnasium-API single-env Python loop, racetrack",
            "value": gym,
            "unit": "steps/s",
            "anchor": "baseline of the >= 100x comparison",
            "target": None,
            "passed": None,
        }
    )
    ratio = rates[4096] / gym
    records.append(
        {
            "name": "speed-up TabularEnv B=4096 over the gymnasium loop",
            "value": ratio,
            "unit": "x",
            "anchor": ">= 100x the plain gymnasium single-env loop",
            "target": 100.0,
            "passed": ratio >= 100.0,
        }
    )
    records.append(
        {
            "name": "env.rollout(T=100) racetrack B=4096 with UniformPolicy",
            "value": _rollout_steps_per_s(model, 4096, 25 if quick else 100),
            "unit": "steps/s",
            "anchor": "informative (rollout + policy overhead)",
            "target": None,
            "passed": None,
        }
    )
    value_iteration(model)  # build and cache the sparse transition matrix
    best = float("inf")
    for _ in range(1 if quick else 5):
        t0 = time.perf_counter()
        res = value_iteration(model, tol=1e-8)
        best = min(best, time.perf_counter() - t0)
    records.append(
        {
            "name": f"value_iteration racetrack to tol 1e-8 ({res.iterations} backups)",
            "value": best,
            "unit": "s",
            "anchor": "<= 0.5 s",
            "target": 0.5,
            "passed": best <= 0.5,
        }
    )
    return records


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:<62} {r['value']:>14.4g} {r['unit']:<8} target={r['target']} passed={r['passed']}")
