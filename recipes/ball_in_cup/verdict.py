"""Ball-in-a-cup made discriminating: RE-IRL against its no-fit controls with common random numbers.

Runs :func:`reirl_torch.reproduce.ball_in_cup_verdict.reproduce_ball_in_cup_verdict` with the declared
settings :data:`~reirl_torch.reproduce.ball_in_cup_verdict.VERDICT_RUN` (or ``--quick``), or, with
``--calibrate``, the calibration of the stronger search: the share of starts at which the search on the true
objective reaches its held-out catch's own score after each stage of
:data:`~reirl_torch.reproduce.ball_in_cup_crn.STRONG_SEARCH` (development seeds only, >= 100).

Run: ``OMP_NUM_THREADS=1 python recipes/ball_in_cup/verdict.py --out runs/bic_verdict`` (about 200,000
rollouts: 10-50 min on 2 cores, depending on what else runs), ``--quick`` (seconds), or
``python recipes/ball_in_cup/verdict.py --calibrate --seeds 100,101``.
"""

from __future__ import annotations

import argparse

import torch

from reirl_torch.reproduce import ball_in_cup as bic
from reirl_torch.reproduce.ball_in_cup_crn import crn_search, crn_search_rollouts, perturbed_starts
from reirl_torch.reproduce.ball_in_cup_verdict import reproduce_ball_in_cup_verdict


def calibrate(seeds: list[int], regimes: list[str]) -> list[dict]:
    """The true objective's search check after each stage of the stronger search, per (seed, regime)."""
    if min(seeds) < 100:
        raise SystemExit(f"--calibrate uses development seeds (>= 100) only; got {seeds}.")
    demos = bic.load_demos()
    z_held = demos["params"][demos["heldout_index"]].to(torch.float64)
    task = bic.BallInCupTask()
    catch = task.evaluate(z_held)["shaped"]
    rows = []
    for rs in seeds:
        for regime in regimes:
            starts = perturbed_starts(task, z_held, rs, regime, bic.REGIMES[regime])
            curve = []
            crn_search(lambda z: task.evaluate(z)["shaped"], starts, bic.REGIMES[regime], rs, regime,
                       on_stage=lambda k, z, s: curve.append((crn_search_rollouts(stages=k),
                                                              round(float((s >= catch).double().mean()), 3))))
            rows.append({"seed": rs, "regime": regime, "reach_after_rollouts": curve})
            print(rows[-1], flush=True)
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/ball_in_cup_verdict")
    p.add_argument("--quick", action="store_true", help="the smoke test (QUICK_RUN)")
    p.add_argument("--seeds", default=None, help="--calibrate: comma-separated development seeds (default 100,101)")
    p.add_argument("--calibrate", action="store_true", help="the stronger search's calibration curve")
    p.add_argument("--regimes", default="slight,hard", help="--calibrate: regimes")
    a = p.parse_args(argv)
    if a.calibrate:
        calibrate([int(s) for s in (a.seeds or "100,101").split(",")], a.regimes.split(","))
        return
    if a.seeds is not None:
        raise SystemExit("--seeds is for --calibrate; the reported run's seeds are declared in VERDICT_RUN.")
    reproduce_ball_in_cup_verdict(out=a.out, quick=a.quick)


if __name__ == "__main__":
    main()
