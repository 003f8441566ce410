"""The racetrack of section 5.1 (Boularias, Kober, Peters 2011) as an exact :class:`TabularModel`.

The paper's Figure 1 (the track) is not in the text; both layouts here have its 204 cells (x 25
velocities = 5100 states). ``#`` on-track, ``S`` start line, ``F`` finish line, ``.`` off-track; x grows to
the right, y upwards.

``"racetrack"`` (default): an L of a 10-wide vertical leg ``x in [0, 10), y in [0, 12)`` (120 cells) and a
7-high horizontal leg ``x in [10, 22), y in [5, 12)`` (84 cells); start line ``y = 0`` (10 cells), finish
line ``x = 21`` (7 cells). The expert finishes in about 11 steps (4 times per 50-step trial) and about 14 %
of uniform 40-step trajectories from the start line reach the finish, so the paper's uniform samples
carry information about the finish feature (docs/tabular_envs.md)::

    #####################F   y = 11
    #####################F
    #####################F
    #####################F
    #####################F
    #####################F
    #####################F   y = 5
    ##########............
    ##########............
    ##########............
    ##########............
    SSSSSSSSSS............   y = 0

``"racetrack_long"``: the original L of width 4, legs ``x in [0, 4), y in [0, 26)`` and
``x in [4, 29), y in [22, 26)``, start ``y = 0`` (4 cells), finish ``x = 28`` (4 cells). The expert needs
about 26.5 steps; almost no uniform 40-step trajectory reaches the finish (a stress case: the finish
weight of RE-IRL is then set by the prior alone).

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
   a checked cell is on the finish line (``F``) the car finished: reward +5 (feature
   "finish") and the car restarts on a uniformly random start-line cell with zero velocity (so the
   successor distribution spans the start cells: K = 2 velocity outcomes x the start cells).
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

__all__ = [
    "make_racetrack_model", "RacetrackEnv", "RacetrackLongEnv", "TRACKS", "TRACK_ASCII", "track_cells", "track_ascii",
    "uniform_finish_share",
]

NUM_V = 5
VMAX = 2
ACTIONS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
ACTION_NAMES = ("none", "+x", "-x", "+y", "-y")
EVENT_NORMAL, EVENT_FINISH, EVENT_OFFTRACK = 0, 1, 2
P_SUCCESS_LOW = 0.9
P_SUCCESS_HIGH = 0.2


def _long_layout() -> str:
    """The original L-shaped track (now ``racetrack_long``): width 4, legs x in [0, 4) x y in [0, 26)
    and x in [4, 29) x y in [22, 26); start = row y = 0, finish = column x = 28."""
    rows = []
    for y in reversed(range(26)):
        row = ""
        for x in range(29):
            if not (x < 4 or 22 <= y < 26):
                row += "."
            elif y == 0:
                row += "S"
            elif x == 28:
                row += "F"
            else:
                row += "#"
        rows.append(row)
    return "\n".join(rows)


def _short_layout() -> str:
    """The default track (``racetrack``): an L of width 10 and 7 with a start line of 10 cells (row
    y = 0, x in [0, 10)) and a finish line of 7 cells (column x = 21, y in [5, 12)): a vertical leg
    x in [0, 10) x y in [0, 12) (120 cells) and a horizontal leg x in [10, 22) x y in [5, 12) (84 cells)."""
    rows = []
    for y in reversed(range(12)):
        row = ""
        for x in range(22):
            if not (x < 10 or y >= 5):
                row += "."
            elif y == 0:
                row += "S"
            elif x == 21:
                row += "F"
            else:
                row += "#"
        rows.append(row)
    return "\n".join(rows)


TRACKS: dict[str, str] = {
    "racetrack": _short_layout(),
    "racetrack_long": _long_layout(),
}
"""Track layouts by name (``#`` on-track, ``S`` start line, ``F`` finish line, ``.`` off-track; the
first line is the top row). Both have exactly 204 on-track cells."""


def _parse(track: str) -> tuple[list[tuple[int, int]], set[tuple[int, int]], set[tuple[int, int]]]:
    if track not in TRACKS:
        raise ValueError(f"unknown racetrack layout {track!r}; known: {sorted(TRACKS)}")
    lines = TRACKS[track].split("\n")
    H = len(lines)
    on, start, finish = set(), set(), set()
    for row_i, line in enumerate(lines):
        y = H - 1 - row_i
        for x, ch in enumerate(line):
            if ch in "#SF":
                on.add((x, y))
            if ch == "S":
                start.add((x, y))
            if ch == "F":
                finish.add((x, y))
    cells = sorted(on, key=lambda c: (c[1], c[0]))
    return cells, start, finish


def track_cells(track: str = "racetrack") -> list[tuple[int, int]]:
    """The 204 on-track cells ``(x, y)`` of ``track`` in state order (row-major by y, then x)."""
    return _parse(track)[0]


def track_ascii(track: str = "racetrack") -> str:
    """ASCII picture of ``track`` (``#`` track, ``S`` start, ``F`` finish, ``.`` off-track), top row first."""
    return TRACKS[track]


TRACK_ASCII = TRACKS["racetrack"]
"""ASCII picture of the default track (``#`` track, ``S`` start, ``F`` finish, ``.`` off-track), top row first."""


def _path_cells(x: int, y: int, vx: int, vy: int) -> list[list[tuple[int, int]]]:
    n = max(abs(vx), abs(vy))
    out = []
    for i in range(1, n + 1):
        px, py = x + vx * i / n, y + vy * i / n
        xs = sorted({math.floor(px), math.ceil(px)})
        ys = sorted({math.floor(py), math.ceil(py)})
        out.append([(cx, cy) for cx in xs for cy in ys])
    return out


def make_racetrack_model(gamma: float = 0.99, track: str = "racetrack") -> TabularModel:
    """Build the exact racetrack model of section 5.1 (see the module docstring for the rules).

    Args:
        gamma: discount factor (paper: 0.99).
        track: layout name in :data:`TRACKS` (``"racetrack"``, the default, or ``"racetrack_long"``);
            it is also the model's ``name`` (which selects the protocol defaults).

    Returns:
        TabularModel with S = 5100, A = 5, K = 2 x (start cells), 3 features.

    Example:
        >>> m = make_racetrack_model()
        >>> m.true_theta.tolist()
        [5.0, -1.0, 0.0]
    """
    cells, start_cells, finish_cells = _parse(track)
    if len(cells) != 204:
        raise ValueError(f"racetrack layout {track!r} has {len(cells)} on-track cells; section 5.1 needs 204")
    cell_id = {c: i for i, c in enumerate(cells)}
    start = [cell_id[c] for c in cells if c in start_cells]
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
            if any(cc in finish_cells for cc in cand):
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
        name=track,
    )
    model.check()
    return model


_MODEL_CACHE: dict[tuple[float, str], TabularModel] = {}


def _cached_model(gamma: float, track: str = "racetrack") -> TabularModel:
    if (gamma, track) not in _MODEL_CACHE:
        _MODEL_CACHE[(gamma, track)] = make_racetrack_model(gamma, track)
    return _MODEL_CACHE[(gamma, track)]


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
        gamma: float = 0.99, device: Any = "cpu", track: str = "racetrack",
    ) -> None:
        super().__init__(_cached_model(gamma, track), batch_size, max_steps=max_steps, seed=seed, device=device)


class RacetrackLongEnv(RacetrackEnv):
    """The original L-shaped 204-cell track (``"racetrack_long"``, a stress case: uniform samples almost
    never reach its finish); same rules and arguments as :class:`RacetrackEnv`."""

    def __init__(
        self, batch_size: Any = (4096,), *, max_steps: int | None = None, seed: int | None = 0,
        gamma: float = 0.99, device: Any = "cpu",
    ) -> None:
        super().__init__(batch_size, max_steps=max_steps, seed=seed, gamma=gamma, device=device, track="racetrack_long")


def uniform_finish_share(track: str = "racetrack", num: int = 1000, horizon: int = 40, seed: int = 0) -> float:
    """Share of ``num`` uniform-policy trajectories of ``horizon`` steps from the start line that reach
    the finish at least once (the property the default track is designed for, docs/tabular_envs.md).

    Example:
        >>> 0.05 < uniform_finish_share(num=200, seed=1) < 0.4
        True
    """
    from reirl_torch.policies import UniformPolicy

    model = _cached_model(0.99, track)
    policy = UniformPolicy(model.num_actions)
    policy.set_seed(seed + 1)  # as reirl_torch.protocol.rollout_trajectories seeds it (env: seed, policy: seed + 1)
    with torch.no_grad():
        td = TabularEnv(model, batch_size=[num], seed=seed).rollout(horizon, policy, break_when_any_done=False, auto_reset=True)
    finish = (model.feature_table[:, 0] > 0)[td.get(("next", "feature_index"))]
    return float(finish.any(-1).double().mean())
