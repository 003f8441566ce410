"""The gridworld of section 5.2 (Boularias, Kober, Peters 2011) as an exact :class:`TabularModel`.

An ``N x N`` grid (paper: 50 x 50), state ``s = y * N + x`` with x to the right and y upwards. Four
compass actions (0 north/up, 1 east/right, 2 south/down, 3 west/left). The chosen move happens with
probability 0.7; otherwise (0.3) the agent moves to one of its 4 compass neighbours uniformly (0.075
each; this includes the intended one, so the intended neighbour is reached w.p. 0.775). A move off
the grid leaves the agent where it is.

Reward is for the state *entered*: +1 for the goal in the upper-right corner ``(N-1, N-1)``, every other
cell -1 w.p. 1/3 and 0 w.p. 2/3, drawn from ``reward_seed``. The goal is not absorbing (staying in
the corner by pushing into the wall keeps collecting +1). ``feature_index = next state`` and
``feature_table`` is ``[S, k]``.

Features: the paper does not state its gridworld features. Default ``features="classes"``: one
indicator per reward class (goal, -1 cell, 0 cell), ``true_theta = [1, -1, 0]``. ``features="onehot"``:
one indicator per cell (N^2 features, table = eye, ``true_theta`` = the cell rewards).

Uniform initial state, gamma 0.99. Observation ``(x, y) / (N - 1)``.

Example:
    >>> m = make_gridworld_model(size=5)
    >>> m.num_states, m.num_actions, m.num_features
    (25, 4, 3)
"""

from __future__ import annotations

from typing import Any

import torch

from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.tabular import TabularEnv

__all__ = ["make_gridworld_model", "GridworldEnv", "P_SUCCESS", "MOVES"]

P_SUCCESS = 0.7
MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0))  # N, E, S, W as (dx, dy)


def make_gridworld_model(
    size: int = 50, reward_seed: int = 0, features: str = "classes", gamma: float = 0.99,
    observation: str = "xy",
) -> TabularModel:
    """Build the section-5.2 gridworld.

    Args:
        size: grid side N (paper: 50).
        reward_seed: seed of the random -1/0 cell rewards.
        features: ``"classes"`` (goal / -1 / 0 indicators, default) or ``"onehot"`` (one per cell).
        gamma: discount (paper: 0.99).
        observation: what ``observation`` holds for a cell (the input of learned feature maps such as
            ``MLPFeatures``): ``"xy"`` (default: the cell's (x, y) scaled to [0, 1]) or ``"cell_classes"``
            (the cell's per-cell state features: goal / -1 / 0 indicators, the rows of the ``"classes"``
            feature table, whatever ``features`` is).

    Example:
        >>> make_gridworld_model(size=4, features="onehot").feature_table.shape
        torch.Size([16, 16])
    """
    if size < 2:
        raise ValueError(f"make_gridworld_model: size must be >= 2, got {size}")
    if observation not in ("xy", "cell_classes"):
        raise ValueError(f"make_gridworld_model: observation must be 'xy' or 'cell_classes', got {observation!r}")
    if features not in ("classes", "onehot"):
        raise ValueError(f"make_gridworld_model: features must be 'classes' or 'onehot', got {features!r}")
    N = size
    S = N * N
    xs = torch.arange(S) % N
    ys = torch.arange(S) // N
    dest = []
    for dx, dy in MOVES:
        nx = (xs + dx).clamp(0, N - 1)
        ny = (ys + dy).clamp(0, N - 1)
        dest.append(ny * N + nx)
    dest = torch.stack(dest, -1)  # [S, 4] neighbour reached by each compass move
    K = 5
    next_state = torch.empty(S, 4, K, dtype=torch.int64)
    prob = torch.empty(S, 4, K)
    next_state[:, :, 0] = dest
    prob[:, :, 0] = P_SUCCESS
    next_state[:, :, 1:] = dest[:, None, :].expand(S, 4, 4)
    prob[:, :, 1:] = (1 - P_SUCCESS) / 4
    goal = S - 1  # (N-1, N-1)
    g = torch.Generator().manual_seed(int(reward_seed))
    cell_reward = -(torch.rand(S, generator=g) < 1 / 3).float()
    cell_reward[goal] = 1.0
    cls = torch.where(cell_reward < 0, 1, 2)
    cls[goal] = 0
    class_table = torch.nn.functional.one_hot(cls, 3).float()
    if features == "classes":
        feature_table = class_table
        true_theta = torch.tensor([1.0, -1.0, 0.0])
        names = ["goal", "minus_one_cell", "zero_cell"]
    else:
        feature_table = torch.eye(S)
        true_theta = cell_reward.clone()
        names = [f"cell_{i}" for i in range(S)]
    goal_states = torch.zeros(S, dtype=torch.bool)
    goal_states[goal] = True
    model = TabularModel(
        next_state=next_state,
        prob=prob,
        feature_index=next_state.clone(),
        feature_table=feature_table,
        true_theta=true_theta,
        initial=torch.full((S,), 1.0 / S),
        gamma=gamma,
        observation_table=torch.stack([xs, ys], -1).float() / (N - 1) if observation == "xy" else class_table.clone(),
        feature_names=names,
        goal_states=goal_states,
        goal_feature=0 if features == "classes" else None,
        offtrack_feature=None,
        name="gridworld",
    )
    model.check()
    return model


class GridworldEnv(TabularEnv):
    """Batched gridworld env (section 5.2); ``.model`` is the exact :class:`TabularModel`.

    Example:
        >>> env = GridworldEnv(size=5, batch_size=[3], seed=0)
        >>> env.rollout(2)["next", "state"].shape
        torch.Size([3, 2])
    """

    def __init__(
        self, batch_size: Any = (4096,), *, size: int = 50, reward_seed: int = 0, features: str = "classes",
        gamma: float = 0.99, max_steps: int | None = None, seed: int | None = 0, device: Any = "cpu",
        observation: str = "xy",
    ) -> None:
        model = make_gridworld_model(size=size, reward_seed=reward_seed, features=features, gamma=gamma,
                                     observation=observation)
        super().__init__(model, batch_size, max_steps=max_steps, seed=seed, device=device)
