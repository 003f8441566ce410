"""Regenerate ``reirl_torch/data/ball_in_cup_demos.pt``: synthesized "recorded" ball-in-a-cup catches.

The paper recorded 17 human movements: 10 expert demonstrations and 7 that, perturbed, start the test
search. We synthesize movements that vary in timing and shape, and the held-out movements share no base
catch with the demonstrations:

1. **Base catches.** CEM (population 100, 10 elites, 50 iterations, initial std 3 m/s^2 per parameter,
   from the zero movement) on the shaped catch objective ``reirl_torch.envs.ball_in_cup.shaped_objective``,
   one run per seed ``0 .. --max-seeds - 1``; a run counts only if its movement is a *clean* catch (in the
   cup for the last 0.2 s, no ball-cup contact before the ball first enters).
2. **Split by base.** Clean base ``i`` (in seed order) is a *held-out base* when ``i % 3 == 2`` and a
   *demonstration base* otherwise (one base in three is held out; no base serves both sets).
3. **Varied movements.** Movement ``j`` of a set takes base ``j mod (number of bases of the set)``, rotates
   it about the vertical axis by an angle uniform in [0, 2 pi), re-times it by a factor uniform in
   [:data:`WARP_RANGE`] (:meth:`MovementPrimitive.time_warp`), adds N(0, :data:`SHAPE_NOISE`^2 I) to its
   42 parameters, and repairs it with a local CEM on the shaped objective (:data:`REPAIR`). It is kept if
   the repaired movement is a clean catch; otherwise a new draw is made (at most 8 per movement).
4. 10 demonstration movements (``expert_index``) and 21 held-out movements (``heldout_index``); the 10
   demonstrations are also written as a ``Trajectories`` file (``ball_in_cup_demo_trajectories.pt``).

Run: ``PYTHONPATH=. python recipes/ball_in_cup/make_demos.py [--max-seeds 12] [--out PATH]``
(base CEM ~14 s per seed on a quiet 2-core machine, repairs ~2 min). ``--reuse-bases FILE`` takes the base
catches stored in an earlier output (key ``base_params``) instead of re-running step 1 (same result: the
CEM runs are deterministic).
"""

from __future__ import annotations

import argparse
import math
import time
import zlib
from pathlib import Path

import torch

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import trajectory_outcome
from reirl_torch.reproduce.ball_in_cup import DEMOS_PATH, TRAJECTORIES_PATH, BallInCupTask, cem_search, save_demo_trajectories

NUM_DEMOS = 10
NUM_HELDOUT = 21
WARP_RANGE = (0.85, 1.15)
SHAPE_NOISE = 0.3
REPAIR = {"population": 40, "elites": 8, "iterations": 15, "std": 0.5, "std_floor": 0.05}


def _gen(*parts: object) -> torch.Generator:
    return torch.Generator().manual_seed(zlib.crc32(repr(parts).encode()))


def base_catches(task: BallInCupTask, max_seeds: int, t0: float) -> tuple[list[torch.Tensor], list[int]]:
    """Step 1: clean CEM catches from the zero movement, one CEM run per seed."""
    P = task.mp.num_params
    bases, seeds = [], []
    for s in range(max_seeds):
        z, _ = cem_search(lambda z: task.evaluate(z)["shaped"], torch.zeros(1, P, dtype=torch.float64), 3.0,
                          population=100, elites=10, iterations=50, std_floor=0.0,
                          generator=torch.Generator().manual_seed(s))
        ok = bool(task.evaluate(z)["clean"][0])
        print(f"CEM seed {s}: clean catch {ok} ({time.time() - t0:.0f}s)", flush=True)
        if ok:
            bases.append(z[0])
            seeds.append(s)
    return bases, seeds


def varied_movements(task: BallInCupTask, bases: list[torch.Tensor], count: int, name: str, t0: float) -> dict:
    """Step 3: ``count`` clean catches varied in direction, timing and shape from ``bases``."""
    P = task.mp.num_params
    out: dict[str, list] = {"params": [], "base": [], "angle": [], "warp": []}
    for j in range(count):
        b = j % len(bases)
        for attempt in range(8):
            g = _gen(name, j, attempt)
            angle = float(torch.rand((), generator=g, dtype=torch.float64)) * 2 * math.pi
            warp = WARP_RANGE[0] + float(torch.rand((), generator=g, dtype=torch.float64)) * (WARP_RANGE[1] - WARP_RANGE[0])
            z0 = task.mp.time_warp(task.mp.rotate(bases[b][None], angle), warp)
            z0 = z0 + SHAPE_NOISE * torch.randn(1, P, generator=g, dtype=torch.float64)
            z, _ = cem_search(lambda z: task.evaluate(z)["shaped"], z0, REPAIR["std"],
                              population=REPAIR["population"], elites=REPAIR["elites"],
                              iterations=REPAIR["iterations"], std_floor=REPAIR["std_floor"], generator=g)
            if bool(task.evaluate(z)["clean"][0]):
                break
        else:
            raise RuntimeError(f"{name} movement {j}: no clean repair of base {b} in 8 draws")
        out["params"].append(z[0])
        out["base"].append(b)
        out["angle"].append(angle)
        out["warp"].append(warp)
        print(f"{name} {j}: base {b} angle {angle:.2f} warp {warp:.3f} attempt {attempt} ({time.time() - t0:.0f}s)",
              flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-seeds", type=int, default=12, help="CEM seeds tried for base catches (0 .. max-seeds-1)")
    ap.add_argument("--reuse-bases", type=Path, default=None,
                    help="take the base catches (key base_params) of an earlier output instead of step 1")
    ap.add_argument("--out", type=Path, default=DEMOS_PATH)
    args = ap.parse_args(argv)

    t0 = time.time()
    task = BallInCupTask()
    if args.reuse_bases is not None:
        old = torch.load(args.reuse_bases, weights_only=True)
        bases, seeds = list(old["base_params"].to(torch.float64)), old["base_cem_seed"].tolist()
    else:
        bases, seeds = base_catches(task, args.max_seeds, t0)
    held_b = [i for i in range(len(bases)) if i % 3 == 2]
    demo_b = [i for i in range(len(bases)) if i % 3 != 2]
    if not held_b or len(demo_b) < 2:
        raise RuntimeError(f"only {len(bases)} clean base catches; need >= 3 (raise --max-seeds)")
    demos = varied_movements(task, [bases[i] for i in demo_b], NUM_DEMOS, "demo", t0)
    held = varied_movements(task, [bases[i] for i in held_b], NUM_HELDOUT, "heldout", t0)
    params = torch.stack(demos["params"] + held["params"])
    td = task.rollout(params)
    o = trajectory_outcome(td)
    if not bool(o["clean"].all()):
        raise RuntimeError("every synthesized movement must be a clean catch")
    base_index = torch.tensor([demo_b[b] for b in demos["base"]] + [held_b[b] for b in held["base"]])
    data = {
        "params": params,
        "expert_index": torch.arange(NUM_DEMOS),
        "heldout_index": torch.arange(NUM_DEMOS, NUM_DEMOS + NUM_HELDOUT),
        "base": base_index,
        "angle": torch.tensor(demos["angle"] + held["angle"], dtype=torch.float64),
        "warp": torch.tensor(demos["warp"] + held["warp"], dtype=torch.float64),
        "base_params": torch.stack(bases),
        "base_cem_seed": torch.tensor(seeds),
        "entry_step": o["entry_step"].clone(),
        "num_bases": torch.tensor(task.mp.num_bases),
        "duration": torch.tensor(task.mp.duration),
        "observation": td[keys.OBSERVATION].clone(),
        "next_observation": td[keys.NEXT, keys.OBSERVATION].clone(),
        "action": td[keys.ACTION].clone(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, args.out)
    if args.out == DEMOS_PATH:  # the demonstrations as a Trajectories file as well (REIRLDataModule demos_path)
        print(f"wrote {save_demo_trajectories(TRAJECTORIES_PATH, data)}")
    print(f"wrote {args.out}: {len(params)} clean catches from {len(bases)} bases (demo bases {demo_b}, held-out "
          f"bases {held_b}); entry steps {o['entry_step'].tolist()} in {time.time() - t0:.0f}s")


if __name__ == "__main__":
    main()
