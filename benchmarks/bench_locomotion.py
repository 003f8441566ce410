"""The locomotion protocol as a benchmark: ``reirl reproduce locomotion`` (:mod:`reirl_torch.reproduce.locomotion`).

Writes ``runs/locomotion/`` (``--quick``: ``runs/locomotion_quick/``): ``results.json``, ``table.md`` and
``locomotion.png``, and prints each (env, method)'s IQM of the normalized final return. ``--throughput`` runs
``bench_locomotion_throughput.py`` instead. The records of the harness that ran here before the protocol (BC warm
start, 250k env steps) are archived in ``benchmarks/records/locomotion/``.

Run: ``PYTHONPATH=. python benchmarks/bench_locomotion.py [--quick] [--seeds=3]``
"""

from __future__ import annotations

import sys
import time

TARGET = 0.8


def run(quick: bool = False, verbose: bool = False, seeds: int | None = None) -> list[dict]:
    from reirl_torch.reproduce.locomotion import reproduce_locomotion, summarize

    records = reproduce_locomotion(seeds=seeds, quick=quick, verbose=verbose,
                                   out="runs/locomotion_quick" if quick else "runs/locomotion")
    out = []
    for s in summarize(records):
        variant = s["kind"] == "variant"
        out.append({
            "name": f"{s['env']} {s['method']}: IQM of the final normalized return over {s['runs'] - s['failed']} runs "
                    f"(95 % interval [{s.get('low', float('nan')):.3f}, {s.get('high', float('nan')):.3f}])",
            "value": s.get("iqm", float("nan")),
            "unit": "normalized return",
            "anchor": "RE-IRL + PPO from a fresh actor >= 0.8 at <= 1M env steps, above every no-fit control",
            "target": TARGET if variant else None,
            "passed": (s.get("iqm") is not None and s["iqm"] >= TARGET) if variant else None,
        })
    return out


if __name__ == "__main__":
    if "--throughput" in sys.argv:
        import runpy
        from pathlib import Path

        sys.argv = [a for a in sys.argv if a != "--throughput"]
        runpy.run_path(str(Path(__file__).with_name("bench_locomotion_throughput.py")), run_name="__main__")
        raise SystemExit(0)
    t0 = time.perf_counter()
    seeds = next((int(a.split("=", 1)[1]) for a in sys.argv if a.startswith("--seeds=")), None)
    for r in run(quick="--quick" in sys.argv, verbose=True, seeds=seeds):
        flag = "" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        print(f"{r['value']:10.4f} {r['unit']:18s} {flag:4s} {r['name']}")
    print(f"total {time.perf_counter() - t0:.0f} s")
