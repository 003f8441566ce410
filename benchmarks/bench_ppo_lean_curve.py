"""Learning-curve check of the lean PPO paths: PPO on Hopper's true reward, against the earlier curve.

The earlier curve is ``benchmarks/ppo_mujoco/1m_hopper/results.json``: ``bench_ppo_mujoco.py``'s ``normalized``
variant (running observation statistics, return-normalized reward, MSE value loss; 2048 frames per
iteration, 10 epochs, minibatch 128), 3 seeds, 1M frames, evaluated every 100k frames, run on TorchRL's
``Collector`` + ``ClipPPOLoss``. This script runs the same ``run_one`` (same settings, seeds, evaluation) on
today's default paths (:class:`~reirl_torch.ppo.rollout.LeanRollout` + :class:`~reirl_torch.ppo.update.LeanPPOUpdate`)
for :data:`BUDGET` frames, and compares the evaluation returns at every frame count both curves have.

Same algorithm, not the same run: the first batch is the same value for value, the updates agree to float
rounding, and the runs then part as any two float orders do; the check is that our returns stay within
the earlier seeds' spread at the same frame counts.

Run (one process per seed; they share the results file)::

    PYTHONPATH=. python benchmarks/bench_ppo_lean_curve.py --seed 0
    PYTHONPATH=. python benchmarks/bench_ppo_lean_curve.py --compare
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

BUDGET = 100_000
"""Frames per seed, declared before the runs. The full 1M-frame check (3 seeds) needs about 3 x 25 min of both
cores on a quiet machine; on the day it ran, the two cores were shared by six jobs (load average ~15), where a
PPO process got ~10% of a core, so 1M frames would have taken hours. 100k frames is the earlier curve's first
evaluation point (100352 frames), reachable for 3 seeds, at most 2 processes at once, in the time left."""
EARLIER = ROOT / "benchmarks" / "ppo_mujoco" / "1m_hopper" / "results.json"
OUT = ROOT / "benchmarks" / "ppo_mujoco" / "lean_hopper_curve.json"
TORCHRL_OUT = ROOT / "benchmarks" / "ppo_mujoco" / "lean_hopper_curve_torchrl_path.json"
"""``--torchrl``: the same budget, seeds and settings on ``train_ppo(lean=False)`` (TorchRL's ``Collector`` +
``ClipPPOLoss``) at today's code. Declared after the lean seeds' 100k returns were read (their mean, 404, sat
just under the earlier seeds' minimum, 424) and before any of these runs: the earlier curve was made by older
code, so this control tells what the lean paths change from what the code changed since."""
ENV, VARIANT, SEEDS = "hopper", "normalized", (0, 1, 2)


def run_seed(seed: int, lean: bool = True) -> dict:
    """One seed's record (``bench_ppo_mujoco.run_one``: the earlier records' settings and evaluation)."""
    import torch

    from bench_ppo_mujoco import run_one

    torch.set_num_threads(1)
    rec = run_one(ENV, VARIANT, seed, BUDGET, overrides=None if lean else {"lean": False})
    rec["paths"] = ("lean (LeanRollout + LeanPPOUpdate, train_ppo's default)" if lean
                    else "TorchRL (Collector + ClipPPOLoss, train_ppo(lean=False))")
    return rec


def _write(rec: dict, out: Path = OUT) -> None:
    from reirl_torch.reproduce import harness

    key_of = lambda r: r["seed"]  # noqa: E731
    write = harness.shared_writer(out, key_of=key_of, summarize=lambda recs: {}, budget=BUDGET, env=ENV,
                                  variant=VARIANT, earlier=str(EARLIER.relative_to(ROOT)))
    write([rec])


def compare(records: list[dict], earlier: list[dict]) -> dict:
    """Returns at every frame count both curves have: ours per seed, the earlier seeds' mean, min, max."""
    points = {}
    for frames in sorted({c["frames"] for r in records for c in r["curve"]}):
        ours = [c["return"] for r in records for c in r["curve"] if c["frames"] == frames]
        before = [c["return"] for r in earlier for c in r["curve"] if c["frames"] == frames]
        if not before:
            continue
        lo, hi = min(before), max(before)
        points[str(frames)] = {
            "ours": ours, "ours_mean": statistics.fmean(ours), "earlier": before,
            "earlier_mean": statistics.fmean(before), "earlier_min": lo, "earlier_max": hi,
            "ours_std": statistics.stdev(ours) if len(ours) > 1 else 0.0,
            "earlier_std": statistics.stdev(before) if len(before) > 1 else 0.0,
            "ours_mean_within_earlier_range": lo <= statistics.fmean(ours) <= hi,
        }
    return points


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=None, help="run this seed (one of 0, 1, 2) and add its record")
    p.add_argument("--compare", action="store_true", help="compare the records so far with the earlier curve")
    p.add_argument("--torchrl", action="store_true", help="run / compare the TorchRL-path control (TORCHRL_OUT)")
    a = p.parse_args(argv)
    out = TORCHRL_OUT if a.torchrl else OUT
    if a.seed is not None:
        if a.seed not in SEEDS:
            p.error(f"--seed must be one of {SEEDS}, got {a.seed}")
        rec = run_seed(a.seed, lean=not a.torchrl)
        _write(rec, out)
        print(f"[lean-curve] seed {a.seed}: {[(c['frames'], round(c['return'], 1)) for c in rec['curve']]} "
              f"({rec['wall_time_s']} s)", flush=True)
    if a.compare:
        data = json.loads(out.read_text())
        earlier = [r for r in json.loads(EARLIER.read_text())["records"] if r["variant"] == VARIANT]
        data["comparison"] = compare(data["records"], earlier)
        out.write_text(json.dumps(data, indent=1))
        print(json.dumps(data["comparison"], indent=1))


if __name__ == "__main__":
    main()
