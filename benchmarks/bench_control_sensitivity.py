"""Sensitivity of the paper's RE-IRL row on Pendulum to l2 and to N, seeds 0-9.

Why: on seeds 5-9 the ``reirl`` row of ``reirl reproduce control`` ends at 0.81 +- 0.31 on Pendulum
(0.90 +- 0.23 over seeds 0-9). Its fits rest on one or two of the 100 uniform samples (tilted ESS
1.0-2.8), so theta, which at the optimum is ``(f_hat - E_P f) / l2``, follows the single sample that
P(tau | theta) concentrates on. The ``reirl_hoeffding_confidence`` row's thresholds kept theta tiny
(|theta| < 0.04, ESS 34-63) and scored 1.02-1.05 on 9 of 10 seeds, which suggests that the low-tilt
regime, where E_P f is an average over many samples, gives a steadier reward. Two ways to get there
without thresholds, declared on 2026-12-18 before any of these runs, reported as a sensitivity table
whatever they show (the benchmark's ``reirl`` row keeps l2 = 1 and N = 100; nothing is chosen from
this table):

* ``l2_10``, ``l2_100``: the same row with ``l2`` 10 and 100 (a stronger Gaussian prior on theta;
  PPO standardizes the reward, so only theta's direction matters to it);
* ``n400``: the same row with N = 400 uniform samples (80k sample steps instead of 20k, counted in
  its env steps; the paper's figures put N on their x axis).

Every other setting is the ``reirl`` row's (features, gamma 0.99, PPO, 300k frames, evaluation).
Records land in ``benchmarks/control/sensitivity.json``; the l2 = 1, N = 100 column is the harness's
own records (``benchmarks/control/results.json`` and ``seeds_5_9/``).

Run: ``PYTHONPATH=. python benchmarks/bench_control_sensitivity.py [--jobs 2]``.
"""

from __future__ import annotations

import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

VARIANTS: dict[str, dict] = {"l2_10": {"l2": 10.0}, "l2_100": {"l2": 100.0}, "n400": {"num_samples": 400}}
SEEDS = tuple(range(10))
TASK = "pendulum"
OUT = Path(__file__).resolve().parent / "control" / "sensitivity.json"


def _one(args: tuple[str, int]) -> dict:
    import torch

    torch.set_num_threads(1)
    from reirl_torch.reproduce.control import run_one

    name, seed = args
    rec = run_one(TASK, "reirl", seed, settings=VARIANTS[name])
    return {"variant": name, "settings": VARIANTS[name], **rec}


def main(argv: list[str]) -> list[dict]:
    from reirl_torch.reproduce.control import steps_to, steps_to_stay

    jobs = int(argv[argv.index("--jobs") + 1]) if "--jobs" in argv else 2
    todo = [(n, s) for n in VARIANTS for s in SEEDS]
    with ProcessPoolExecutor(jobs) as ex:
        records = list(ex.map(_one, todo))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"task": TASK, "variants": VARIANTS, "seeds": list(SEEDS), "records": records},
                              indent=1, default=str))
    for n in VARIANTS:
        rs = [r for r in records if r["variant"] == n]
        f = [r["final"] for r in rs]
        first = [s for s in (steps_to(r["curve"], 0.9) for r in rs) if s is not None]
        stay = [s for s in (steps_to_stay(r["curve"], 0.9) for r in rs) if s is not None]
        print(f"{n:8s} final {statistics.fmean(f):.3f} +- {statistics.stdev(f):.3f} per seed {[round(x, 2) for x in f]} "
              f"ESS {[round(r['fit']['ess_tilted'], 1) for r in rs]} first>=0.9 median "
              f"{statistics.median(first) if first else None} ({len(first)}/10), stays {len(stay)}/10")
    return records


if __name__ == "__main__":
    main(sys.argv[1:])
