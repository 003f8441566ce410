"""The racetrack of section 5.1 (Boularias, Kober, Peters 2011) as an exact :class:`TabularModel`.

Track (``#`` on-track, ``S`` start line, ``F`` finish line; x grows to the right, y grows upwards; an
L-shaped track of width 4: a vertical leg ``x in [0, 4), y in [0, 26)`` and a horizontal leg
``x in [4, 29), y in [22, 26)``, so 4 * 26 + 4 * 25 = 204 cells)::

    y=25 ####################F
         ####################F
         ####################F
    y=22 ####################F
         ####
         .... (rows y = 1 .. 21 of the vertical leg, 4 cells each)
    y=0  SSSS
         x=0                 x=28

States: ``cell * 25 + (vx + 2) * 5 + (vy + 2)``, 204 cells x 25 velocities = 5100 states, velocity
per axis in {-2, ..., 2} (|v| = 1 "low" = 1 cell/step, |v| = 2 "high" = 2 cells/step).

Actions: 0 do nothing, 1 ``vx += 1``, 2 ``vx -= 1``, 3 ``vy += 1``, 4 ``vy -= 1``.

Dynamics of one step:

1. Velocity: an acceleration/deceleration on an axis succeeds with probability 0.9 when that axis's
   current |v| is 0 or 1 and 0.2 when it is 2; on failure the velocity is unchanged. An action that
   would push |v| above 2 leaves the velocity unchanged (deterministically).
2. Move by the (new) velocity along a conservative rasterized path: with ``n = max(|vx|, |vy|)`` the
   path visits, for ``i = 1 .. n``, the point ``p + v * i / n``; when a coordinate of that point is
   fractional, *both* neighbouring cells are checked (so cutting a corner diagonally counts as
   leaving the track; a pure diagonal unit move (1, 1) has no fractional point and only checks its
   end cell). Walking ``i = 1 .. n`` in order: if a checked cell is off the track the car
   crashes: it stays where it was, its velocity becomes zero, reward -1 (feature "off-track"). Else if
   a checked cell is on the finish line (the column ``x = 28``) the car finished: reward +5 (feature
   "finish") and the car restarts on a uniformly random start-line cell with zero velocity (so the
   successor distribution spans the 4 start cells: K = 2 velocity outcomes x 4 start cells = 8).
   Otherwise the car lands on ``p + v``, reward 0.

Features (3): finish reached, off-track, constant 1; ``feature_table`` rows are the events
{normal, finish, offtrack}; ``true_theta = [5, -1, 0]``; gamma = 0.99; start uniform on the start line
with zero velocity. Observation: ``(x, y, vx, vy)`` as floats.

Example:
    >>> m = make_racetrack_model()
    >>> m.num_states, m.num_actions
    (5100, 5)
"""

from __future__ import annotations

import math
from typing import Any

import torch

from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.tabular import TabularEnv

__all__ = ["make_racetrack_model", "RacetrackEnv", "TRACK_ASCII", "track_cells"]

WIDTH = 4
LEG_HEIGHT = 26  # vertical leg y in [0, 26)
FINISH_X = 28  # horizontal leg x in [4, 29)
NUM_V = 5
VMAX = 2
ACTIONS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
ACTION_NAMES = ("none", "+x", "-x", "+y", "-y")
EVENT_NORMAL, EVENT_FINISH, EVENT_OFFTRACK = 0, 1, 2
P_SUCCESS_LOW = 0.9
P_SUCCESS_HIGH = 0.2


def track_cells() -> list[tuple[int, int]]:
    """The 204 on-track cells ``(x, y)`` in state order (row-major by y, then x)."""
    cells = []
    for y in range(LEG_HEIGHT):
        for x in range(FINISH_X + 1):
            vertical = x < WIDTH
            horizontal = LEG_HEIGHT - WIDTH <= y < LEG_HEIGHT
            if vertical or horizontal:
                cells.append((x, y))
    return cells


def _ascii() -> str:
    on = set(track_cells())
    lines = []
    for y in reversed(range(LEG_HEIGHT)):
        row = ""
        for x in range(FINISH_X + 1):
            if (x, y) not in on:
                row += "."
            elif y == 0:
                row += "S"
            elif x == FINISH_X:
                row += "F"
            else:
                row += "#"
        lines.append(row)
    return "\n".join(lines)


TRACK_ASCII = _ascii()
"""ASCII picture of the track (``#`` track, ``S`` start, ``F`` finish, ``.`` off-track), top row y=25."""


def _path_cells(x: int, y: int, vx: int, vy: int) -> list[list[tuple[int, int]]]:
    n = max(abs(vx), abs(vy))
    out = []
    for i in range(1, n + 1):
        px, py = x + vx * i / n, y + vy * i / n
        xs = sorted({math.floor(px), math.ceil(px)})
        ys = sorted({math.floor(py), math.ceil(py)})
        out.append([(cx, cy) for cx in xs for cy in ys])
    return out


def make_racetrack_model(gamma: float = 0.99) -> TabularModel:
    """Build the exact racetrack model of section 5.1 (see the module docstring for the rules).

    Args:
        gamma: discount factor (paper: 0.99).

    Returns:
        TabularModel with S = 5100, A = 5, K = 8, 3 features.

    Example:
        >>> m = make_racetrack_model()
        >>> m.true_theta.tolist()
        [5.0, -1.0, 0.0]
    """
    cells = track_cells()
    assert len(cells) == 204, len(cells)
    cell_id = {c: i for i, c in enumerate(cells)}
    start = [cell_id[c] for c in cells if c[1] == 0]
    n_start = len(start)

    def sid(c: int, vx: int, vy: int) -> int:
        return c * NUM_V * NUM_V + (vx + VMAX) * NUM_V + (vy + VMAX)

    S = len(cells) * NUM_V * NUM_V
    A = len(ACTIONS)
    K = 2 * n_start
    next_state = torch.zeros(S, A, K, dtype=torch.int64)
    prob = torch.zeros(S, A, K, dtype=torch.float64)
    feature_index = torch.zeros(S, A, K, dtype=torch.int64)
    obs = torch.zeros(S, 4)

    def move(c: int, vx: int, vy: int) -> list[tuple[int, int, float]]:
        """[(next_state, event, prob)] of moving with velocity (vx, vy) from cell c."""
        x, y = cells[c]
        for cand in _path_cells(x, y, vx, vy):
            if any(cc not in cell_id for cc in cand):
                return [(sid(c, 0, 0), EVENT_OFFTRACK, 1.0)]
            if any(cc[0] == FINISH_X for cc in cand):
                return [(sid(s0, 0, 0), EVENT_FINISH, 1.0 / n_start) for s0 in start]
        return [(sid(cell_id[(x + vx, y + vy)], vx, vy), EVENT_NORMAL, 1.0)]

    for c, (x, y) in enumerate(cells):
        for vx in range(-VMAX, VMAX + 1):
            for vy in range(-VMAX, VMAX + 1):
                s = sid(c, vx, vy)
                obs[s] = torch.tensor([x, y, vx, vy], dtype=torch.float32)
                for a, (ax, ay) in enumerate(ACTIONS):
                    if ax == 0 and ay == 0:
                        vel = [((vx, vy), 1.0)]
                    else:
                        cur = vx if ax != 0 else vy
                        new = cur + (ax if ax != 0 else ay)
                        if abs(new) > VMAX:
                            vel = [((vx, vy), 1.0)]
                        else:
                            p = P_SUCCESS_LOW if abs(cur) <= 1 else P_SUCCESS_HIGH
                            nv = (new, vy) if ax != 0 else (vx, new)
                            vel = [(nv, p), ((vx, vy), 1.0 - p)]
                    merged: dict[tuple[int, int], float] = {}
                    for (nvx, nvy), pv in vel:
                        for ns, ev, pm in move(c, nvx, nvy):
                            merged[(ns, ev)] = merged.get((ns, ev), 0.0) + pv * pm
                    for k, ((ns, ev), p) in enumerate(merged.items()):
                        next_state[s, a, k] = ns
                        feature_index[s, a, k] = ev
                        prob[s, a, k] = p
                    # padding: probability 0, copies of outcome 0
                    n = len(merged)
                    next_state[s, a, n:] = next_state[s, a, 0]
                    feature_index[s, a, n:] = feature_index[s, a, 0]
    initial = torch.zeros(S, dtype=torch.float64)
    for s0 in start:
        initial[sid(s0, 0, 0)] = 1.0 / n_start
    feature_table = torch.tensor(
        [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]
    )  # rows: normal, finish, offtrack
    model = TabularModel(
        next_state=next_state,
        prob=prob.to(torch.float32),
        feature_index=feature_index,
        feature_table=feature_table,
        true_theta=torch.tensor([5.0, -1.0, 0.0]),
        initial=initial.to(torch.float32),
        gamma=gamma,
        observation_table=obs,
        feature_names=["finish", "offtrack", "constant"],
        goal_states=None,
        goal_feature=0,
        offtrack_feature=1,
        name="racetrack",
    )
    model.check()
    return model


_MODEL_CACHE: dict[float, TabularModel] = {}


def _cached_model(gamma: float) -> TabularModel:
    if gamma not in _MODEL_CACHE:
        _MODEL_CACHE[gamma] = make_racetrack_model(gamma)
    return _MODEL_CACHE[gamma]


class RacetrackEnv(TabularEnv):
    """Batched racetrack env (section 5.1); ``.model`` is the exact :class:`TabularModel`.

    Args:
        batch_size: number of parallel cars.
        max_steps: optional truncation.
        seed: env RNG seed.
        gamma: discount stored in the model.

    Example:
        >>> env = RacetrackEnv(batch_size=[4], seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([4, 3, 1])
    """

    def __init__(
        self, batch_size: Any = (4096,), *, max_steps: int | None = None, seed: int | None = 0,
        gamma: float = 0.99, device: Any = "cpu",
    ) -> None:
        super().__init__(_cached_model(gamma), batch_size, max_steps=max_steps, seed=seed, device=device)
