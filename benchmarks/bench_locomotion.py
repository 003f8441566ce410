"""Benchmark: RE-IRL + PPO vs GAIL and BC on MuJoCo Hopper-v5, 5 seeds, the same env-step budget.

Writes ``benchmarks/locomotion/results.json`` and ``benchmarks/locomotion/locomotion.png`` (normalized true
return, 0 = random, 1 = expert, against env steps); the summary and the figure also read
``benchmarks/locomotion/imitation_results.json`` (imitation 1.0.1's GAIL / AIRL, same record schema) when it
exists. The protocol is in :mod:`reirl_torch.reproduce.locomotion`. ``--throughput`` runs
``bench_locomotion_throughput.py`` instead; ``--ess-calibration`` fits RE-IRL on calibration seed 100 with U
uniform and with U = the BC actor and writes ``benchmarks/locomotion/ess_calibration_seed100.json``.

Run: ``PYTHONPATH=. python benchmarks/bench_locomotion.py [--seeds=5] [--budget=250000]``
(the same as ``reirl reproduce locomotion --out benchmarks/locomotion``).
"""

from __future__ import annotations

import sys
import time

TARGET = 0.8


def run(quick: bool = False, verbose: bool = False, seeds: int = 5, budget: int | None = None) -> list[dict]:
    from reirl_torch.reproduce.control import summarize
    from reirl_torch.reproduce.locomotion import QUICK, reproduce_locomotion

    records = reproduce_locomotion(seeds=1 if quick else seeds, out="runs/locomotion_quick" if quick else "benchmarks/locomotion",
                                   budget=budget, settings=QUICK if quick else None, verbose=verbose)
    out = []
    for s in summarize(records, TARGET):
        out.append({
            "name": f"{s['task']} {s['method']}: final normalized return over {s['seeds']} seeds (std "
                    f"{s['final_std']:.3f}; per seed {s['final_per_seed']}; {s['env_steps']} env steps)",
            "value": s["final_mean"],
            "unit": "normalized return",
            "anchor": "RE-IRL + PPO >= 0.8 on Hopper and >= GAIL at the same env-step budget",
            "target": TARGET if s["method"] == "reirl" else None,
            "passed": (s["final_mean"] is not None and s["final_mean"] >= TARGET) if s["method"] == "reirl" else None,
        })
    return out


if __name__ == "__main__":
    if "--ess-calibration" in sys.argv:  # calibration seed 100: the fit's weights with U uniform vs U = BC
        import json

        from reirl_torch.reproduce.locomotion import ess_calibration

        res = ess_calibration()
        print(json.dumps(res, indent=1))
        with open("benchmarks/locomotion/ess_calibration_seed100.json", "w") as f:
            json.dump(res, f, indent=1)
        raise SystemExit(0)
    if "--throughput" in sys.argv:
        import runpy
        from pathlib import Path

        sys.argv = [a for a in sys.argv if a != "--throughput"]
        runpy.run_path(str(Path(__file__).with_name("bench_locomotion_throughput.py")), run_name="__main__")
        raise SystemExit(0)
    t0 = time.perf_counter()
    seeds = int(next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--seeds=")), 5))
    budget = next((int(a.split("=", 1)[1]) for a in sys.argv if a.startswith("--budget=")), None)
    for r in run(quick="--quick" in sys.argv, verbose=True, seeds=seeds, budget=budget):
        flag = "" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        print(f"{r['value']:10.4f} {r['unit']:18s} {flag:4s} {r['name']}")
    print(f"total {time.perf_counter() - t0:.0f} s")
