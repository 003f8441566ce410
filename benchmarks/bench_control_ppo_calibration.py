"""Calibration of the CartPole PPO stage on the *true* reward, seeds 100-104 only.

Why: the ``ppo_true`` control row of ``reirl reproduce control`` (PPO with
``RECOVERY_PRESETS["cartpole"]`` on CartPole's own reward, 100k frames) ended at 0.44 and 0.47 of the
expert on evaluation seeds 2 and 3: the PPO stage itself does not hold the expert's 500 steps within the
budget, so no reward handed to it can reach the issue's 0.9 reliably. Every CartPole row (RE-IRL, GAIL,
the control) shares that PPO, so its settings are chosen here, on the true reward and on seeds that the
benchmark never uses, by a rule fixed before this script first ran (2026-12-18):

Candidates (declared with their reasons):

* ``preset``: ``RECOVERY_PRESETS["cartpole"]`` as it was (gamma 0.99, lambda 0.95, lr 3e-4 annealed,
  2048 frames per batch, 10 epochs of 256-sample minibatches).
* ``gamma_0999``: the same with gamma 0.999. CartPole truncates at 500 steps; with gamma 0.99 a
  termination 300 steps ahead costs 0.99^300 = 5% of the value, so a policy that drifts off the track at
  step 200-400 is nearly optimal for PPO's objective, and the seeds that fail end at 0.44-0.47 (~220-235
  steps). gamma 0.999 (0.999^500 = 61%) makes the whole episode count.
* ``zoo``: rl-baselines3-zoo's tuned PPO for CartPole-v1 (8 envs x 32 steps = 256 frames per batch,
  minibatch 256, 20 epochs, gamma 0.98, lambda 0.8, lr 1e-3 annealed, no entropy bonus).

Outcome (seeds 100-104): ``preset`` 0.989, ``gamma_0999`` 0.996, ``zoo`` 1.000 (1.0 on every seed and at
every evaluation from 25k frames on, but one); the rule chose ``zoo``, which is now
``RECOVERY_PRESETS["cartpole"]``. The calibration seeds separate the candidates only weakly (the preset
failed on evaluation seeds 2-4, not on these); the evaluation seeds 0-4 are in the README.

Rule: the candidate with the highest mean final normalized return over seeds 100-104 is adopted for
every CartPole row, and only if its mean beats ``preset``'s; ties go to ``preset``, then to the
candidate listed first. Every record is kept in ``benchmarks/control/ppo_calibration.json``.

Run: ``PYTHONPATH=. python benchmarks/bench_control_ppo_calibration.py [--jobs 2]``.
"""

from __future__ import annotations

import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

CANDIDATES: dict[str, dict] = {  # full settings (overrides of whatever the preset is now), so a rerun is the same
    "preset": {"num_envs": 16, "frames_per_batch": 2048, "minibatch_size": 256, "num_epochs": 10, "gamma": 0.99,
               "lmbda": 0.95, "lr": 3e-4, "entropy_coeff": 0.0},
    "gamma_0999": {"gamma": 0.999},
    "zoo": {"num_envs": 8, "frames_per_batch": 256, "minibatch_size": 256, "num_epochs": 20, "gamma": 0.98,
            "lmbda": 0.8, "lr": 1e-3, "entropy_coeff": 0.0},
}
SEEDS = (100, 101, 102, 103, 104)
OUT = Path(__file__).resolve().parent / "control" / "ppo_calibration.json"


def _one(args: tuple[str, int]) -> dict:
    import torch

    torch.set_num_threads(1)
    from reirl_torch.reproduce.control import run_one

    name, seed = args
    rec = run_one("cartpole", "ppo_true", seed, settings={"ppo_overrides": CANDIDATES[name]})
    return {"candidate": name, "seed": seed, "final": rec["final"],
            "curve": [round(c["normalized"], 3) for c in rec["curve"]], "wall_time_s": rec["wall_time_s"]}


def choose(records: list[dict]) -> tuple[str, dict[str, float]]:
    """The declared rule: highest mean final; must beat ``preset``; ties to ``preset``, then to order."""
    means = {n: statistics.fmean(r["final"] for r in records if r["candidate"] == n) for n in CANDIDATES}
    best = "preset"
    for n in CANDIDATES:
        if means[n] > means[best]:
            best = n
    return best, means


def main(argv: list[str]) -> dict:
    jobs = int(argv[argv.index("--jobs") + 1]) if "--jobs" in argv else 2
    todo = [(n, s) for n in CANDIDATES for s in SEEDS]
    with ProcessPoolExecutor(jobs) as ex:
        records = list(ex.map(_one, todo))
    best, means = choose(records)
    out = {"task": "cartpole", "method": "ppo_true", "seeds": list(SEEDS), "candidates": CANDIDATES,
           "rule": "highest mean final normalized return; must beat 'preset'; ties to 'preset', then to order",
           "means": means, "stds": {n: statistics.stdev(r["final"] for r in records if r["candidate"] == n)
                                    for n in CANDIDATES}, "chosen": best, "records": records}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1))
    for n in CANDIDATES:
        print(f"{n:12s} mean {means[n]:.3f} per seed {[round(r['final'], 2) for r in records if r['candidate'] == n]}")
    print("chosen:", best)
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
