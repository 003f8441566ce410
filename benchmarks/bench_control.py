"""Benchmark: RE-IRL + PPO vs GAIL and BC on CartPole-v1 and Pendulum-v1, 5 seeds.

Writes ``benchmarks/control/results.json`` and ``benchmarks/control/control.png`` (normalized true return,
0 = random, 1 = expert, against env steps). The protocol is in :mod:`reirl_torch.reproduce.control`.

Run: ``PYTHONPATH=. python benchmarks/bench_control.py [--seeds=5] [--tasks=cartpole,pendulum]``
(the same as ``reirl reproduce control --out benchmarks/control``).
"""

from __future__ import annotations

import sys
import time

TARGET = 0.9


def run(quick: bool = False, verbose: bool = False, seeds: int = 5, tasks: str = "cartpole,pendulum") -> list[dict]:
    from reirl_torch.reproduce.control import reproduce_control, summarize

    records = reproduce_control(tasks.split(","), seeds=2 if quick else seeds,
                                out="runs/control_quick" if quick else "benchmarks/control",
                                frames=4096 if quick else None, verbose=verbose)
    out = []
    for s in summarize(records, TARGET):
        out.append({
            "name": f"{s['task']} {s['method']}: final normalized return over {s['seeds']} seeds (std "
                    f"{s['final_std']:.3f}; per seed {s['final_per_seed']}; median env steps to {TARGET}: "
                    f"{s[f'median_steps_to_{TARGET}']}, seeds reaching it {s[f'seeds_reaching_{TARGET}']})",
            "value": s["final_mean"],
            "unit": "normalized return",
            "anchor": "RE-IRL + PPO >= 0.9 on CartPole and Pendulum from 10 demonstrations",
            "target": TARGET if s["method"].startswith("reirl") else None,
            "passed": (s["final_mean"] is not None and s["final_mean"] >= TARGET) if s["method"].startswith("reirl") else None,
        })
    return out


if __name__ == "__main__":
    t0 = time.perf_counter()
    seeds = int(next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--seeds=")), 5))
    tasks = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--tasks=")), "cartpole,pendulum")
    for r in run(quick="--quick" in sys.argv, verbose=True, seeds=seeds, tasks=tasks):
        flag = "" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        print(f"{r['value']:10.4f} {r['unit']:18s} {flag:4s} {r['name']}")
    print(f"total {time.perf_counter() - t0:.0f} s")
