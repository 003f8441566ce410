"""How far is a learned reward from another one, whatever the shaping and the scale: the EPIC distance.

Gleave, Dennis, Legg, Russell, Leike, *Quantifying Differences in Reward Functions* (ICLR 2021). For rewards
``R(s, a, s')``, a coverage distribution ``D`` over transitions, state and action distributions ``D_S``,
``D_A`` and the discount ``gamma``:

* the canonical reward (their Eq. 2; independent ``S, S' ~ D_S`` and ``A ~ D_A``)
  ``C(R)(s, a, s') = R(s, a, s') + E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')]``;
  a potential shaping ``gamma Phi(s') - Phi(s)`` of ``R`` leaves it unchanged, up to a constant;
* ``EPIC(R_A, R_B) = sqrt((1 - rho) / 2)``, with ``rho`` the Pearson correlation of ``C(R_A)`` and
  ``C(R_B)`` over ``D`` (their Eq. 3): 0 for rewards equal up to shaping and a positive scale, 1 for
  opposite ones. No RL is involved.

Two estimators:

* :func:`epic_distance`: Monte Carlo, for rewards that are callables ``R(s, a, s_next) -> [n]`` on batches
  (tensors or tensordicts with a leading batch dim), :func:`state_reward` for a state-only ``r(s)`` and
  :func:`module_reward` for a reward module (:class:`~reirl_torch.features.LinearReward`, anything with
  ``reward(step_td)``). The expectations are means over one declared batch of ``M`` samples ``(A_j,
  S'_j)`` shared by every reward and every point, so shaping cancels exactly, not only in expectation.
* :func:`epic_distance_tabular`: exact, on a finite MDP (:class:`TabularReward` on the states and
  actions of a :class:`~reirl_torch.envs.model.TabularModel`; :func:`tabular_coverage` declares ``D``,
  ``D_S``, ``D_A``). A tabular reward is given on the transitions the dynamics produce and extended to
  every other triple ``(s, a, s'')`` by a declared rule (:func:`linear_tabular_reward`), since the
  canonicalization reads ``R`` on independent ``S'``.

A reward constant on the coverage after canonicalization (the true reward of a task that pays +1 on every
step and never ends) has no correlation with anything: the distance is NaN there, not a number.

Example:
    >>> import torch
    >>> s, a, s2 = torch.randn(64, 2), torch.randn(64, 1), torch.randn(64, 2)
    >>> R = lambda s, a, s2: s2[:, 0] + a[:, 0]
    >>> shaped = lambda s, a, s2: 3.0 * R(s, a, s2) + 0.9 * s2.sum(-1) ** 2 - s.sum(-1) ** 2
    >>> round(epic_distance(R, shaped, (s, a, s2), torch.randn(128, 2), torch.randn(128, 1), gamma=0.9), 6)
    0.0
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Union

import torch
from tensordict import TensorDict, TensorDictBase

from reirl_torch import keys
from reirl_torch.errors import UserError

__all__ = [
    "Batch", "TransitionReward", "state_reward", "module_reward", "canonicalize", "pearson", "epic_from_canonical",
    "epic_distance", "TabularReward", "TabularCoverage", "tabular_coverage", "linear_tabular_reward",
    "canonicalize_tabular", "epic_distance_tabular", "LinearTabularRewards", "outcome_tabular_reward",
]

Batch = Union[torch.Tensor, TensorDictBase]
"""A batch of states or actions: a tensor ``[n, ...]`` or a tensordict with batch size ``[n]``."""
TransitionReward = Callable[[Batch, Batch, Batch], torch.Tensor]
"""``R(s, a, s_next) -> [n]`` on three batches of the same length ``n``."""


def _len(x: Batch, name: str) -> int:
    if isinstance(x, TensorDictBase):
        if len(x.batch_size) < 1:
            raise UserError(f"{name}: a tensordict with batch size [n] is needed, got batch size {tuple(x.batch_size)}.")
        return int(x.batch_size[0])
    if not isinstance(x, torch.Tensor):
        raise UserError(f"{name}: expected a tensor [n, ...] or a tensordict [n], got {type(x).__name__}.")
    if x.ndim < 1:
        raise UserError(f"{name}: expected a batch [n, ...], got a scalar tensor; add a batch dim.")
    return int(x.shape[0])


def _check_batches(coverage: tuple[Batch, Batch, Batch], states: Batch, actions: Batch) -> tuple[int, int]:
    if not isinstance(coverage, (tuple, list)) or len(coverage) != 3:
        raise UserError("coverage must be a triple (s, a, s_next) of batches of one length n; got "
                        f"{type(coverage).__name__} of length {len(coverage) if hasattr(coverage, '__len__') else '?'}.")
    n = [_len(x, f"coverage[{i}] ({name})") for i, (x, name) in enumerate(zip(coverage, ("s", "a", "s_next")))]
    if n[0] == 0:
        raise UserError("coverage is empty (0 transitions): give the transitions D covers, e.g. the demonstrations' "
                        "and the samples' steps.")
    if len(set(n)) != 1:
        raise UserError(f"coverage (s, a, s_next) have lengths {n}; they must be the same n transitions.")
    m_s, m_a = _len(states, "states"), _len(actions, "actions")
    if m_s == 0 or m_a == 0:
        raise UserError(f"states ({m_s}) and actions ({m_a}) must be non-empty samples of D_S and D_A.")
    if m_s != m_a:
        raise UserError(f"states has {m_s} samples and actions {m_a}: the expectation over (A, S') pairs sample j "
                        "of each, so give the same number.")
    return n[0], m_s


def _evaluate(reward: TransitionReward, s: Batch, a: Batch, s2: Batch, name: str) -> torch.Tensor:
    n = _len(s, "s")
    r = reward(s, a, s2)
    if not isinstance(r, torch.Tensor):
        raise UserError(f"reward {name} returned {type(r).__name__}; it must return a tensor [n].")
    if r.shape == (n, 1):
        r = r[:, 0]
    if tuple(r.shape) != (n,):
        raise UserError(f"reward {name} returned shape {tuple(r.shape)} for {n} transitions; it must return [n] "
                        "(one reward per transition).")
    r = r.detach().to(torch.float64)
    if not torch.isfinite(r).all():
        bad = int((~torch.isfinite(r)).sum())
        raise UserError(f"reward {name} is not finite on {bad} of {n} transitions (e.g. {r[~torch.isfinite(r)][0].item()}); "
                        "fix the reward (an unbounded fit, a NaN theta) before comparing it.")
    return r


def _take(x: Batch, idx: torch.Tensor) -> Batch:
    return x[idx]


def state_reward(r: Callable[[Batch], torch.Tensor], on: str = "next") -> TransitionReward:
    """A state-only reward ``r(s)`` as a transition reward: paid on the next state (``on="next"``,
    ``R(s, a, s') = r(s')``, as the tabular envs pay) or on the current one (``on="state"``).

    Example:
        >>> import torch
        >>> R = state_reward(lambda x: x[:, 0])
        >>> R(torch.zeros(2, 1), torch.zeros(2, 1), torch.ones(2, 1)).tolist()
        [1.0, 1.0]
    """
    if on not in ("next", "state"):
        raise UserError(f"state_reward(on={on!r}): on must be 'next' (r(s')) or 'state' (r(s)).")
    if on == "next":
        return lambda s, a, s2: r(s2)
    return lambda s, a, s2: r(s)


def module_reward(module: Any, action_key: Any = keys.ACTION) -> TransitionReward:
    """A reward module (``module.reward(step_td) -> [n]``, e.g. :class:`~reirl_torch.features.LinearReward`) as
    a transition reward: states are tensordicts ``[n]`` of the keys the module reads at a time step (e.g.
    ``{keys.OBSERVATION: ...}``); the step tensordict is ``s`` with ``action_key`` = ``a`` and ``"next"`` = ``s'``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reirl_torch.features import LinearFeatures, LinearReward
        >>> lr = LinearReward(LinearFeatures([("next", keys.OBSERVATION)], [2]), torch.tensor([1.0, 0.0]))
        >>> st = TensorDict({keys.OBSERVATION: torch.ones(3, 2)}, [3])
        >>> module_reward(lr)(st, torch.zeros(3, 1), st).tolist()
        [1.0, 1.0, 1.0]
    """
    if not callable(getattr(module, "reward", None)):
        raise UserError(f"module_reward: {type(module).__name__} has no reward(step_td) method; give a "
                        "reirl_torch.features.LinearReward or a module with one.")

    def R(s: Batch, a: Batch, s2: Batch) -> torch.Tensor:
        if not isinstance(s, TensorDictBase) or not isinstance(s2, TensorDictBase):
            raise UserError("module_reward: states must be tensordicts [n] holding the keys the reward reads "
                            f"(got {type(s).__name__}, {type(s2).__name__}).")
        td = s.clone(False)
        if isinstance(a, TensorDictBase):
            td.update(a)
        else:
            td.set(action_key, a)
        td.set(keys.NEXT, s2.clone(False))
        with torch.no_grad():
            return module.reward(td)

    return R


def _expected_from(reward: TransitionReward, x: Batch, a_j: Batch, s_j: Batch, name: str, chunk: int) -> torch.Tensor:
    """``[n]`` ``(1 / M) sum_j R(x_i, A_j, S'_j)``, evaluated on chunks of at most ``chunk`` pairs."""
    n, m = _len(x, "x"), _len(a_j, "actions")
    out = torch.empty(n, dtype=torch.float64)
    rows = max(1, chunk // m)
    for lo in range(0, n, rows):
        hi = min(n, lo + rows)
        i = torch.arange(lo, hi).repeat_interleave(m)
        j = torch.arange(m).repeat(hi - lo)
        r = _evaluate(reward, _take(x, i), _take(a_j, j), _take(s_j, j), name)
        out[lo:hi] = r.view(hi - lo, m).mean(1)
    return out


def canonicalize(
    reward: TransitionReward,
    coverage: tuple[Batch, Batch, Batch],
    states: Batch,
    actions: Batch,
    gamma: float,
    *,
    name: str = "R",
    chunk: int = 1 << 16,
) -> torch.Tensor:
    """``[n]`` canonical reward ``C(R)`` on the coverage transitions, by Monte Carlo (Gleave et al., Eq. 2).

    ``states`` ``[M]`` are samples of ``D_S`` and ``actions`` ``[M]`` of ``D_A``; the pairs ``(A_j, S'_j)`` are
    sample j of ``actions`` and sample ``j + 1`` (cyclically) of ``states``, so ``S'`` is independent of ``S``
    for i.i.d. samples. Every expectation is a mean over these M pairs (``n * M`` reward evaluations).

    Args:
        reward: ``R(s, a, s_next) -> [n]``.
        coverage: the transitions ``(s, a, s_next)`` of D.
        states, actions: samples of D_S and D_A (same length M).
        gamma: the discount of the shaping to remove, in ``[0, 1]``.
        name: the reward's name in error messages.
        chunk: at most this many reward evaluations per call.

    Example:
        >>> import torch
        >>> c = canonicalize(lambda s, a, s2: s2[:, 0], (torch.ones(2, 1), torch.ones(2, 1), torch.ones(2, 1)),
        ...                  torch.zeros(4, 1), torch.zeros(4, 1), 0.5)
        >>> c.tolist()   # r(s') - E r(S') = 1 - 0
        [1.0, 1.0]
    """
    if not (isinstance(gamma, (int, float)) and 0.0 <= float(gamma) <= 1.0):
        raise UserError(f"gamma must be a number in [0, 1], got {gamma!r}.")
    _, m = _check_batches(coverage, states, actions)
    s, a, s2 = coverage
    nxt = _take(states, torch.roll(torch.arange(m), -1))
    r = _evaluate(reward, s, a, s2, name)
    from_next = _expected_from(reward, s2, actions, nxt, name, chunk)
    from_here = _expected_from(reward, s, actions, nxt, name, chunk)
    mean_r = _evaluate(reward, states, actions, nxt, name).mean()
    return r + gamma * from_next - from_here - gamma * mean_r


def pearson(x: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None = None) -> float:
    """Weighted Pearson correlation of ``x`` and ``y`` (``weights``: a distribution, default uniform); NaN when
    either is constant on the support of the weights.

    Example:
        >>> import torch
        >>> pearson(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([2.0, 4.0, 7.0])) > 0.99
        True
    """
    x, y = x.to(torch.float64).reshape(-1), y.to(torch.float64).reshape(-1)
    if x.shape != y.shape or x.numel() == 0:
        raise UserError(f"pearson: x and y must be non-empty and of one length, got {tuple(x.shape)} and {tuple(y.shape)}.")
    w = torch.full_like(x, 1.0 / x.numel()) if weights is None else weights.to(torch.float64).reshape(-1)
    if w.shape != x.shape or (w < 0).any() or not w.sum() > 0:
        raise UserError(f"pearson: weights must be {tuple(x.shape)} non-negative with a positive sum, got shape "
                        f"{tuple(w.shape)}.")
    w = w / w.sum()
    dx, dy = x - (w * x).sum(), y - (w * y).sum()
    vx, vy = (w * dx * dx).sum(), (w * dy * dy).sum()
    scale = max(float((w * x * x).sum()), float((w * y * y).sum()), 1e-300)
    if float(vx) <= 1e-20 * scale or float(vy) <= 1e-20 * scale:
        return float("nan")
    return float(((w * dx * dy).sum() / torch.sqrt(vx * vy)).clamp(-1.0, 1.0))


def epic_from_canonical(ca: torch.Tensor, cb: torch.Tensor, weights: torch.Tensor | None = None) -> float:
    """``sqrt((1 - rho) / 2)`` of two canonical rewards on the same coverage (NaN when one is constant)."""
    rho = pearson(ca, cb, weights)
    return float("nan") if math.isnan(rho) else math.sqrt(max(0.0, (1.0 - rho) / 2.0))


def epic_distance(
    reward_a: TransitionReward,
    reward_b: TransitionReward,
    coverage: tuple[Batch, Batch, Batch],
    states: Batch,
    actions: Batch,
    gamma: float,
    *,
    weights: torch.Tensor | None = None,
    chunk: int = 1 << 16,
) -> float:
    """EPIC distance of two transition rewards, by Monte Carlo (:func:`canonicalize`, then Pearson over the
    coverage, weighted by ``weights`` when given; see the module docstring).

    Example:
        >>> import torch
        >>> s = torch.randn(32, 1)
        >>> R = lambda s, a, s2: s2[:, 0]
        >>> round(epic_distance(R, lambda s, a, s2: -R(s, a, s2), (s, s, s.flip(0)), s, s, 0.9), 6)
        1.0
    """
    ca = canonicalize(reward_a, coverage, states, actions, gamma, name="reward_a", chunk=chunk)
    cb = canonicalize(reward_b, coverage, states, actions, gamma, name="reward_b", chunk=chunk)
    return epic_from_canonical(ca, cb, weights)


# ------------------------------------------------------------------------------------------------ exact, tabular
@dataclass(frozen=True)
class TabularReward:
    """A reward on a finite MDP: ``value`` on the ``support`` triples ``(s, a, s'')`` (the transitions the
    dynamics produce), ``off_state[s] + off_next[s'']`` on every other triple.

    Attributes:
        s, a, s_next: ``[U]`` long, the support triples (unique).
        value: ``[U]`` float64 reward on them.
        off_state: ``[S]`` float64; off_next: ``[S]`` float64 (the extension off the support).
        num_actions: ``A``.

    Example:
        >>> import torch
        >>> R = TabularReward.dense(torch.arange(8.0).view(2, 2, 2))
        >>> R(torch.tensor([1]), torch.tensor([0]), torch.tensor([1])).tolist()
        [5.0]
    """

    s: torch.Tensor
    a: torch.Tensor
    s_next: torch.Tensor
    value: torch.Tensor
    off_state: torch.Tensor
    off_next: torch.Tensor
    num_actions: int

    @property
    def num_states(self) -> int:
        return int(self.off_state.shape[0])

    def _keys(self, s: torch.Tensor, a: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        S, A = self.num_states, self.num_actions
        return (s.long() * A + a.long()) * S + s2.long()

    def __call__(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """``[n]`` reward of the triples (index tensors)."""
        out = self.off_state[s.long()] + self.off_next[s_next.long()]
        if self.value.numel():
            sup = self._keys(self.s, self.a, self.s_next)
            order = torch.argsort(sup)
            sup, val = sup[order], self.value[order]
            q = self._keys(s, a, s_next)
            pos = torch.searchsorted(sup, q).clamp(max=sup.numel() - 1)
            hit = sup[pos] == q
            out = torch.where(hit, val[pos], out)
        return out

    @staticmethod
    def dense(table: torch.Tensor) -> "TabularReward":
        """Every triple of an ``[S, A, S]`` table (small models: brute-force checks)."""
        if table.ndim != 3 or table.shape[0] != table.shape[2]:
            raise UserError(f"TabularReward.dense: table must be [S, A, S], got {tuple(table.shape)}.")
        S, A, _ = table.shape
        s, a, s2 = torch.meshgrid(torch.arange(S), torch.arange(A), torch.arange(S), indexing="ij")
        z = torch.zeros(S, dtype=torch.float64)
        return TabularReward(s.reshape(-1), a.reshape(-1), s2.reshape(-1), table.reshape(-1).to(torch.float64), z, z, A)

    @staticmethod
    def state(r: torch.Tensor, num_actions: int, on: str = "next") -> "TabularReward":
        """A state reward ``[S]``: ``R(s, a, s') = r(s')`` (``on="next"``) or ``r(s)`` (``on="state"``)."""
        if on not in ("next", "state"):
            raise UserError(f"TabularReward.state(on={on!r}): on must be 'next' or 'state'.")
        r = r.to(torch.float64).reshape(-1)
        z, e = torch.zeros_like(r), torch.empty(0, dtype=torch.long)
        return TabularReward(e, e, e, torch.empty(0, dtype=torch.float64), z if on == "next" else r,
                             r if on == "next" else z, int(num_actions))


def _check_finite(t: torch.Tensor, name: str) -> None:
    if not torch.isfinite(t).all():
        raise UserError(f"{name} has non-finite entries ({int((~torch.isfinite(t)).sum())} of {t.numel()}); "
                        "fix the reward (an unbounded fit, a NaN theta) before comparing it.")


def _support(model: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unique support triples of a model's outcomes: ``(s, a, s'', P(s''|s, a), inverse [S*A*K])``."""
    S, A, K = model.next_state.shape
    s = torch.arange(S).view(S, 1, 1).expand(S, A, K).reshape(-1)
    a = torch.arange(A).view(1, A, 1).expand(S, A, K).reshape(-1)
    n = model.next_state.reshape(-1).long()
    key = (s * A + a) * S + n
    uniq, inv = torch.unique(key, return_inverse=True)
    p = torch.zeros(uniq.numel(), dtype=torch.float64).index_add_(0, inv, model.prob.reshape(-1).to(torch.float64))
    return uniq // S // A, (uniq // S) % A, uniq % S, p, inv


class LinearTabularRewards:
    """The rewards ``theta . f`` of a :class:`~reirl_torch.envs.model.TabularModel`'s outcome features, as
    :class:`TabularReward` s: the support is found once, each ``theta`` then costs a few gathers.

    On the support (the model's outcomes; duplicate outcomes of one ``(s, a, s'')`` averaged by probability) the
    reward is ``theta . feature_table[feature_index]``. Off the support (a triple the dynamics never produce) the
    rule, declared here: when every outcome's feature row is its next state (a reward on states, the gridworld),
    ``theta . f(s'')``; otherwise (the racetrack's events) the reward of the model's most frequent outcome row
    (the ordinary move: no finish, no crash).

    Args:
        model: the MDP.
        feature_table: ``[F, k]`` rows indexed like ``model.feature_table`` (default: the model's own).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> LinearTabularRewards(m)(m.true_theta).off_next.shape
        torch.Size([16])
    """

    def __init__(self, model: Any, feature_table: torch.Tensor | None = None) -> None:
        self.table = (model.feature_table if feature_table is None else feature_table).to(torch.float64)
        if self.table.ndim != 2 or self.table.shape[0] != model.feature_table.shape[0]:
            raise UserError(f"feature_table must be [F, k] with F = {model.feature_table.shape[0]} rows (indexed like the "
                            f"model's), got {tuple(self.table.shape)}.")
        s, a, n, p, self._inv = _support(model)
        self._keep = p > 0
        self._s, self._a, self._n, self._p = s[self._keep], a[self._keep], n[self._keep], p
        self._rows = model.feature_index.reshape(-1).long()
        self._w = model.prob.reshape(-1).to(torch.float64)
        S = model.num_states
        self._state_rows = self.table.shape[0] == S and torch.equal(model.feature_index, model.next_state)
        self._ordinary = int(torch.bincount(self._rows[self._w > 0]).argmax())
        self.num_states, self.num_actions = S, model.num_actions

    def __call__(self, theta: torch.Tensor) -> TabularReward:
        theta = torch.as_tensor(theta, dtype=torch.float64).reshape(-1)
        if theta.shape != (self.table.shape[1],):
            raise UserError(f"linear_tabular_reward: theta has shape {tuple(theta.shape)}, the feature table "
                            f"{tuple(self.table.shape)} needs ({self.table.shape[1]},).")
        _check_finite(theta, "theta")
        row_r = self.table @ theta
        num = torch.zeros_like(self._p).index_add_(0, self._inv, self._w * row_r[self._rows])
        value = (num / self._p.clamp_min(1e-300))[self._keep]
        S = self.num_states
        off_next = row_r if self._state_rows else torch.full((S,), float(row_r[self._ordinary]), dtype=torch.float64)
        return TabularReward(self._s, self._a, self._n, value, torch.zeros(S, dtype=torch.float64), off_next,
                             self.num_actions)


def linear_tabular_reward(model: Any, theta: torch.Tensor, feature_table: torch.Tensor | None = None) -> TabularReward:
    """The reward ``theta . f`` of a tabular model's outcome features (:class:`LinearTabularRewards`, one theta).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> R = linear_tabular_reward(m, m.true_theta)
        >>> R.off_next.shape
        torch.Size([16])
    """
    return LinearTabularRewards(model, feature_table)(theta)


def outcome_tabular_reward(model: Any, table: torch.Tensor) -> TabularReward:
    """Any reward given on a tabular model's outcomes, ``[S, A, K]`` (e.g.
    :func:`reirl_torch.rewards.outcome_reward_table` of a learned feature map), as a :class:`TabularReward`.

    The off-support rule of :class:`LinearTabularRewards`, read off the table: on a model whose outcome rows are
    its next states, a triple entering s'' gets the mean reward of the model's transitions into s'' (the reward of
    s'' for a state reward; the overall mean for a state nothing enters); otherwise the mean reward of the
    outcomes of the model's most frequent row (the ordinary move). For ``theta . f`` over the model's rows both
    give :class:`LinearTabularRewards`' reward.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> R = outcome_tabular_reward(m, m.outcome_reward())
        >>> bool(torch.allclose(R.off_next, linear_tabular_reward(m, m.true_theta).off_next))
        True
    """
    S, A, K = model.next_state.shape
    table = torch.as_tensor(table, dtype=torch.float64)
    if tuple(table.shape) != (S, A, K):
        raise UserError(f"outcome_tabular_reward: the table must be [S, A, K] = {(S, A, K)}, got {tuple(table.shape)}.")
    _check_finite(table, "the outcome reward table")
    s, a, n, p, inv = _support(model)
    w = model.prob.reshape(-1).to(torch.float64)
    flat = table.reshape(-1)
    value = torch.zeros_like(p).index_add_(0, inv, w * flat) / p.clamp_min(1e-300)
    rows, nxt = model.feature_index.reshape(-1).long(), model.next_state.reshape(-1).long()
    live = w > 0
    if torch.equal(model.feature_index, model.next_state):
        tot = torch.zeros(S, dtype=torch.float64).index_add_(0, nxt[live], w[live] * flat[live])
        mass = torch.zeros(S, dtype=torch.float64).index_add_(0, nxt[live], w[live])
        mean = float((w[live] * flat[live]).sum() / w[live].sum())
        off_next = torch.where(mass > 0, tot / mass.clamp_min(1e-300), torch.full((S,), mean, dtype=torch.float64))
    else:
        ordinary = int(torch.bincount(rows[live]).argmax())
        sel = live & (rows == ordinary)
        off_next = torch.full((S,), float((w[sel] * flat[sel]).sum() / w[sel].sum()), dtype=torch.float64)
    keep = p > 0
    return TabularReward(s[keep], a[keep], n[keep], value[keep], torch.zeros(S, dtype=torch.float64), off_next, A)


@dataclass(frozen=True)
class TabularCoverage:
    """The distributions of an exact EPIC distance on a finite MDP.

    Attributes:
        s, a, s_next: ``[M]`` long transitions of the coverage D; weight: ``[M]`` their probabilities.
        state_dist: ``[S]`` D_S; action_dist: ``[A]`` D_A; gamma: the discount of the shaping removed.
    """

    s: torch.Tensor
    a: torch.Tensor
    s_next: torch.Tensor
    weight: torch.Tensor
    state_dist: torch.Tensor
    action_dist: torch.Tensor
    gamma: float


def _distribution(p: torch.Tensor | None, n: int, name: str) -> torch.Tensor:
    if p is None:
        return torch.full((n,), 1.0 / n, dtype=torch.float64)
    p = torch.as_tensor(p, dtype=torch.float64).reshape(-1)
    if p.shape != (n,) or (p < 0).any() or not torch.isfinite(p).all() or not p.sum() > 0:
        raise UserError(f"{name} must be {n} non-negative finite weights with a positive sum, got shape {tuple(p.shape)}.")
    return p / p.sum()


def tabular_coverage(model: Any, sa_dist: torch.Tensor | None = None, state_dist: torch.Tensor | None = None,
                     action_dist: torch.Tensor | None = None, gamma: float | None = None) -> TabularCoverage:
    """D = ``sa_dist(s, a) P(s'' | s, a)`` over the model's transitions (default: uniform over (s, a), the
    model's dynamics for s''); D_S, D_A default to uniform; gamma to the model's.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> cov = tabular_coverage(make_gridworld_model(size=3))
        >>> round(float(cov.weight.sum()), 6), cov.gamma
        (1.0, 0.99)
    """
    S, A = model.num_states, model.num_actions
    mu = _distribution(None if sa_dist is None else torch.as_tensor(sa_dist).reshape(-1), S * A, "sa_dist").view(S, A)
    s, a, n, p, _ = _support(model)
    w = mu[s, a] * p
    keep = w > 0
    if not keep.any():
        raise UserError("tabular_coverage: the coverage is empty (sa_dist puts no mass on any transition).")
    return TabularCoverage(s[keep], a[keep], n[keep], w[keep] / w[keep].sum(), _distribution(state_dist, S, "state_dist"),
                           _distribution(action_dist, A, "action_dist"), float(model.gamma if gamma is None else gamma))


def canonicalize_tabular(reward: TabularReward, coverage: TabularCoverage) -> torch.Tensor:
    """``[M]`` canonical reward on the coverage's transitions, exactly: with
    ``m(x) = E_{A ~ D_A, S' ~ D_S} R(x, A, S')`` (summed over the support, the rest in closed form),
    ``C(R)(s, a, s') = R(s, a, s') + gamma m(s') - m(s) - gamma E_{D_S} m``.

    Example:
        >>> import torch
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=3)
        >>> cov = tabular_coverage(m)
        >>> c = canonicalize_tabular(linear_tabular_reward(m, m.true_theta), cov)
        >>> c.shape == cov.weight.shape
        True
    """
    S, A = reward.num_states, reward.num_actions
    if coverage.state_dist.shape != (S,) or coverage.action_dist.shape != (A,):
        raise UserError(f"the reward is on {S} states and {A} actions, the coverage's D_S / D_A on "
                        f"{tuple(coverage.state_dist.shape)} / {tuple(coverage.action_dist.shape)}; build both from one model.")
    _check_finite(reward.value, "the reward's support values")
    _check_finite(reward.off_state + reward.off_next.sum(), "the reward's off-support extension")
    d_s, d_a, g = coverage.state_dist, coverage.action_dist, coverage.gamma
    m = reward.off_state + (d_s * reward.off_next).sum()
    if reward.value.numel():
        extra = reward.value - reward.off_state[reward.s] - reward.off_next[reward.s_next]
        m = m.index_add(0, reward.s, d_a[reward.a] * d_s[reward.s_next] * extra)
    r = reward(coverage.s, coverage.a, coverage.s_next)
    return r + g * m[coverage.s_next] - m[coverage.s] - g * (d_s * m).sum()


def epic_distance_tabular(reward_a: TabularReward, reward_b: TabularReward, coverage: TabularCoverage) -> float:
    """Exact EPIC distance of two tabular rewards over a :func:`tabular_coverage` (NaN when one is constant
    up to shaping on D).

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> cov = tabular_coverage(m)
        >>> R = linear_tabular_reward(m, m.true_theta)
        >>> round(epic_distance_tabular(R, linear_tabular_reward(m, -m.true_theta), cov), 6)
        1.0
    """
    ca = canonicalize_tabular(reward_a, coverage)
    cb = canonicalize_tabular(reward_b, coverage)
    return epic_from_canonical(ca, cb, coverage.weight)
