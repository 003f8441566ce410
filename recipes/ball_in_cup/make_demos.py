"""Regenerate ``reirl_torch/data/ball_in_cup_demos.pt``: 17 synthesized "recorded" ball-in-a-cup catches.

1. CEM (population 100, 10 elites, 50 iterations, initial std 3 m/s^2 per parameter, from the zero
   movement) on the shaped catch objective ``reirl_torch.envs.ball_in_cup.shaped_objective``, one run per
   seed ``0 .. --bases - 1``; a run counts only if its final movement is a *clean* catch (in the cup for
   the last 0.2 s, no ball-cup contact before the ball first enters).
2. Movement ``i`` (0..16) = base catch ``i % bases`` rotated about the vertical axis by ``2 pi i / 17``
   (nudged by 2 pi / 68 until the rotated movement is a clean catch again).
3. A fixed permutation picks 10 expert demonstrations and 7 held-out movements.

Run: ``PYTHONPATH=. python recipes/ball_in_cup/make_demos.py [--bases 5] [--out PATH]`` (~2-3 min on 2 cores).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import trajectory_outcome
from reirl_torch.reproduce.ball_in_cup import DEMOS_PATH, BallInCupTask, cem_search


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bases", type=int, default=5, help="number of clean CEM catches to rotate")
    ap.add_argument("--out", type=Path, default=DEMOS_PATH)
    ap.add_argument("--max-seeds", type=int, default=20)
    args = ap.parse_args(argv)

    t0 = time.time()
    task = BallInCupTask()
    P = task.mp.num_params
    bases: list[torch.Tensor] = []
    base_seeds: list[int] = []
    for s in range(args.max_seeds):
        if len(bases) == args.bases:
            break
        g = torch.Generator().manual_seed(s)
        z, _ = cem_search(
            lambda z: task.evaluate(z)["shaped"],
            torch.zeros(1, P, dtype=torch.float64),
            3.0,
            population=100,
            elites=10,
            iterations=50,
            std_floor=0.0,
            generator=g,
        )
        ev = task.evaluate(z)
        ok = bool(ev["clean"][0])
        print(f"CEM seed {s}: clean catch {ok}, shaped {float(ev['shaped'][0]):.3f} ({time.time() - t0:.0f}s)", flush=True)
        if ok:
            bases.append(z[0])
            base_seeds.append(s)
    if len(bases) < args.bases:
        raise RuntimeError(f"only {len(bases)} clean catches in {args.max_seeds} CEM seeds")

    params, angles, base_of = [], [], []
    for i in range(17):
        b = i % len(bases)
        for k in range(8):
            ang = 2 * math.pi * i / 17 + k * 2 * math.pi / 68
            z = task.mp.rotate(bases[b][None], ang)
            if bool(task.evaluate(z)["clean"][0]):
                break
        else:
            raise RuntimeError(f"movement {i}: no clean rotation of base {b}")
        params.append(z[0])
        angles.append(ang)
        base_of.append(b)
    params_t = torch.stack(params)
    td = task.rollout(params_t)
    o = trajectory_outcome(td)
    assert bool(o["clean"].all()), "every synthesized movement must be a clean catch"
    perm = torch.randperm(17, generator=torch.Generator().manual_seed(17))
    data = {
        "params": params_t,
        "expert_index": perm[:10].clone(),
        "heldout_index": perm[10:].clone(),
        "angle": torch.tensor(angles, dtype=torch.float64),
        "base": torch.tensor(base_of),
        "base_cem_seed": torch.tensor(base_seeds),
        "entry_step": o["entry_step"].clone(),
        "num_bases": torch.tensor(task.mp.num_bases),
        "duration": torch.tensor(task.mp.duration),
        "observation": td[keys.OBSERVATION].clone(),
        "next_observation": td[keys.NEXT, keys.OBSERVATION].clone(),
        "action": td[keys.ACTION].clone(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, args.out)
    print(f"wrote {args.out}: 17 clean catches (entry steps {o['entry_step'].tolist()}) in {time.time() - t0:.0f}s")


if __name__ == "__main__":
    main()
