"""Exact tabular MDP model shared by envs, planners, baselines and the paper's protocol.

A transition ``(s, a)`` has at most ``K`` outcomes (padded with probability 0). Outcome ``k`` leads to
``next_state[s, a, k]`` with probability ``prob[s, a, k]`` and is described by a row of a feature table:
``features(s, a, k) = feature_table[feature_index[s, a, k]]``. This covers rewards on transitions (the
racetrack's "finish reached" / "off-track" events) and rewards on states (the gridworld: the index is the
next state) without materialising an ``[S, A, K, k]`` tensor.

Example:
    >>> import torch
    >>> m = TabularModel(
    ...     next_state=torch.tensor([[[0], [1]], [[1], [0]]]),
    ...     prob=torch.ones(2, 2, 1),
    ...     feature_index=torch.tensor([[[0], [1]], [[1], [0]]]),
    ...     feature_table=torch.eye(2),
    ...     true_theta=torch.tensor([0.0, 1.0]),
    ...     initial=torch.tensor([1.0, 0.0]),
    ...     gamma=0.9,
    ... )
    >>> m.expected_reward().shape
    torch.Size([2, 2])
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import torch


@dataclass
class TabularModel:
    """Sparse exact model of a finite MDP.

    Attributes:
        next_state: ``[S, A, K]`` long, successor of each outcome.
        prob: ``[S, A, K]`` float, outcome probabilities; each ``prob[s, a]`` sums to 1.
        feature_index: ``[S, A, K]`` long, row of ``feature_table`` describing each outcome.
        feature_table: ``[F, k]`` float, reward features of each row.
        true_theta: ``[k]`` the true reward weights: true reward = ``feature_table @ true_theta``.
        initial: ``[S]`` initial state distribution d_0.
        gamma: discount factor.
        observation_table: ``[S, d]`` structured float observation of each state.
        feature_names: names of the ``k`` features.
        goal_states: bool ``[S]``; marks states counted as "goal/finish reached" by ``evaluate``
            (may be None when the env reports goal events through ``goal_feature``).
        goal_feature: index of a feature that is 1 on goal-reaching transitions (racetrack finish) or None.
        offtrack_feature: index of the off-track feature, or None.
    """

    next_state: torch.Tensor
    prob: torch.Tensor
    feature_index: torch.Tensor
    feature_table: torch.Tensor
    true_theta: torch.Tensor
    initial: torch.Tensor
    gamma: float
    observation_table: torch.Tensor | None = None
    feature_names: list[str] = field(default_factory=list)
    goal_states: torch.Tensor | None = None
    goal_feature: int | None = None
    offtrack_feature: int | None = None
    name: str = ""
    """Registry name of the env the model belongs to ("racetrack", "gridworld"); selects protocol defaults."""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        S, A, K = self.next_state.shape
        for name in ("prob", "feature_index"):
            t = getattr(self, name)
            if t.shape != (S, A, K):
                raise ValueError(f"TabularModel.{name} must have shape {(S, A, K)} like next_state, got {tuple(t.shape)}")
        if self.initial.shape != (S,):
            raise ValueError(f"TabularModel.initial must have shape ({S},), got {tuple(self.initial.shape)}")
        if self.feature_table.ndim != 2:
            raise ValueError(f"TabularModel.feature_table must be [F, k], got {tuple(self.feature_table.shape)}")
        if self.true_theta.shape != (self.feature_table.shape[1],):
            raise ValueError(
                f"TabularModel.true_theta must have shape ({self.feature_table.shape[1]},), got {tuple(self.true_theta.shape)}"
            )

    def transition_matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """Sparse CSR ``[S * A, S]`` matrix P[(s, a), s'] (duplicate outcomes summed, zero outcomes dropped).

        Cached per dtype; the model is treated as immutable after construction.
        """
        key = ("P", dtype)
        if key not in self._cache:
            S, A, K = self.next_state.shape
            rows = torch.arange(S * A).repeat_interleave(K)
            cols = self.next_state.reshape(-1)
            vals = self.prob.reshape(-1).to(dtype)
            keep = vals > 0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "sparse CSR is beta" / invariant-check notes
                coo = torch.sparse_coo_tensor(
                    torch.stack([rows[keep], cols[keep]]), vals[keep], (S * A, S), check_invariants=True
                ).coalesce()
                self._cache[key] = coo.to_sparse_csr()
        return self._cache[key]

    def check(self, atol: float = 1e-6) -> None:
        """Raise ValueError unless every ``prob[s, a]`` is a distribution over valid next states."""
        S = self.num_states
        tot = self.prob.sum(-1)
        bad = (tot - 1).abs() > atol
        if bad.any():
            s, a = bad.nonzero()[0].tolist()
            raise ValueError(f"TabularModel.prob[{s}, {a}] sums to {tot[s, a].item()}, expected 1")
        if (self.prob < 0).any():
            raise ValueError("TabularModel.prob has negative entries")
        if self.next_state.min() < 0 or self.next_state.max() >= S:
            raise ValueError(f"TabularModel.next_state must lie in [0, {S}), got range "
                             f"[{self.next_state.min().item()}, {self.next_state.max().item()}]")
        if self.feature_index.min() < 0 or self.feature_index.max() >= self.feature_table.shape[0]:
            raise ValueError("TabularModel.feature_index must index rows of feature_table")

    @property
    def num_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def num_features(self) -> int:
        return self.feature_table.shape[1]

    def outcome_features(self) -> torch.Tensor:
        """``[S, A, K, k]`` features of every outcome (materialised; use for small k only)."""
        return self.feature_table[self.feature_index]

    def expected_features(self) -> torch.Tensor:
        """``[S, A, k]``: E_{s'}[f(s, a, s')] under the model."""
        k = self.num_features
        out = torch.zeros(self.num_states, self.num_actions, k, dtype=self.feature_table.dtype)
        for j in range(self.next_state.shape[2]):
            out += self.prob[..., j, None].to(out.dtype) * self.feature_table[self.feature_index[..., j]]
        return out

    def outcome_reward(self, theta: torch.Tensor | None = None) -> torch.Tensor:
        """``[S, A, K]`` reward theta . f of each outcome (the true reward when ``theta`` is None)."""
        theta = self.true_theta if theta is None else theta
        row_reward = self.feature_table.to(theta.dtype) @ theta
        return row_reward[self.feature_index]

    def expected_reward(self, theta: torch.Tensor | None = None) -> torch.Tensor:
        """``[S, A]`` expected reward sum_k prob * (theta . f) (true reward when ``theta`` is None)."""
        r = self.outcome_reward(theta)
        return (self.prob.to(r.dtype) * r).sum(-1)
