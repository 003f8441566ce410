"""Exact planning on a sparse :class:`~reirl_torch.envs.model.TabularModel`.

All routines work on the model's ``[S, A, K]`` outcome tables through a cached sparse CSR matrix
``P[(s, a), s']`` (``model.transition_matrix()``), so one Bellman backup is a single sparse mat-vec
(equivalent to gathering ``v[next_state]`` and summing with ``prob`` over ``k``). Value iteration and
policy evaluation run in float64.

Example:
    >>> from reirl_torch.envs import make_gridworld_model
    >>> m = make_gridworld_model(size=5)
    >>> res = value_iteration(m)
    >>> res.q.shape, res.policy.shape
    (torch.Size([25, 4]), torch.Size([25]))
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from reirl_torch.envs.model import TabularModel

__all__ = [
    "PlanResult",
    "SoftPlanResult",
    "backup",
    "value_iteration",
    "policy_evaluation",
    "soft_value_iteration",
    "state_visitation",
]


@dataclass
class PlanResult:
    """Result of :func:`value_iteration`.

    Attributes:
        q: ``[S, A]`` optimal action values.
        v: ``[S]`` optimal state values.
        policy: ``[S]`` long, greedy action (first maximizer).
        iterations: number of Bellman backups performed.
    """

    q: Tensor
    v: Tensor
    policy: Tensor
    iterations: int


@dataclass
class SoftPlanResult:
    """Result of :func:`soft_value_iteration`.

    Attributes:
        q: discounted: ``[S, A]``; finite horizon: ``[H, S, A]`` (``q[t]`` at time t).
        v: discounted: ``[S]``; finite horizon: ``[H + 1, S]`` with ``v[H] = 0``.
        log_policy: ``q - v`` (per time step for the finite horizon), rows normalised in log space.
    """

    q: Tensor
    v: Tensor
    log_policy: Tensor


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """Run a tight loop of small sparse mat-vecs on one intra-op thread.

    A mat-vec with ~40k non-zeros is far too small to gain from threads, and on a loaded machine the
    thread hand-off alone can cost milliseconds per call; the previous setting is restored on exit.
    """
    n = torch.get_num_threads()
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _P(model: TabularModel, dtype: torch.dtype) -> Tensor:
    return model.transition_matrix(dtype)


def _csr(indices: Tensor, values: Tensor, size: tuple[int, int]) -> Tensor:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
        coo = torch.sparse_coo_tensor(indices, values, size, check_invariants=True).coalesce()
        return coo.to_sparse_csr()


def _coo_parts(model: TabularModel, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    key = ("P_coo", dtype)
    if key not in model._cache:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            coo = _P(model, dtype).to_sparse_coo().coalesce()
        model._cache[key] = (coo.indices(), coo.values())
    return model._cache[key]


def _P_action_major(model: TabularModel, dtype: torch.dtype) -> Tensor:
    """Cached ``[A * S, S]`` CSR with rows ordered ``a * S + s``.

    ``(P_am @ v).view(A, S).amax(0)`` reduces over a leading dim of contiguous rows, which is several
    times faster on CPU than ``amax(-1)`` over the tiny trailing action dim of an ``[S, A]`` layout.
    """
    key = ("P_am", dtype)
    if key not in model._cache:
        S, A = model.num_states, model.num_actions
        idx, val = _coo_parts(model, dtype)
        row = (idx[0] % A) * S + idx[0] // A
        model._cache[key] = _csr(torch.stack([row, idx[1]]), val, (A * S, S))
    return model._cache[key]


def _PT(model: TabularModel, dtype: torch.dtype) -> Tensor:
    """Cached transpose ``[S, S * A]`` of the transition matrix (forward passes)."""
    key = ("PT", dtype)
    if key not in model._cache:
        idx, val = _coo_parts(model, dtype)
        model._cache[key] = _csr(idx.flip(0), val, (model.num_states, model.num_states * model.num_actions))
    return model._cache[key]


def backup(model: TabularModel, v: Tensor) -> Tensor:
    """``[S, A]`` expected next value ``sum_k prob[s, a, k] * v[next_state[s, a, k]]``.

    Args:
        model: the MDP.
        v: ``[S]`` values (or ``[B, S]``: then the result is ``[B, S, A]``).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=3)
        >>> backup(m, torch.ones(9)).allclose(torch.ones(9, 4))
        True
    """
    S, A = model.num_states, model.num_actions
    if v.shape[-1] != S:
        raise ValueError(f"backup: v must have last dim S={S}, got shape {tuple(v.shape)}")
    dtype = v.dtype if v.dtype in (torch.float32, torch.float64) else torch.float64
    P = _P(model, dtype)
    if v.ndim == 1:
        return (P @ v.to(dtype)).view(S, A)
    flat = v.reshape(-1, S).to(dtype)
    out = (P @ flat.T).T  # [B, S * A]
    return out.reshape(*v.shape[:-1], S, A)


def _reward_sa(model: TabularModel, reward: Tensor | None) -> Tensor:
    """Expected reward ``[S, A]`` (float64) from None / ``[S, A]`` / ``[S, A, K]``."""
    S, A, K = model.next_state.shape
    if reward is None:
        return model.expected_reward(model.true_theta.to(torch.float64)).to(torch.float64)
    if reward.shape == (S, A):
        return reward.to(torch.float64)
    if reward.shape == (S, A, K):
        return (model.prob.to(torch.float64) * reward.to(torch.float64)).sum(-1)
    raise ValueError(
        f"reward must be None (true reward), [S, A]={(S, A)} or [S, A, K]={(S, A, K)}, got {tuple(reward.shape)}"
    )


def value_iteration(
    model: TabularModel,
    reward: Tensor | None = None,
    *,
    gamma: float | None = None,
    tol: float = 1e-8,
    max_iter: int = 100_000,
) -> PlanResult:
    """Optimal Q/V by value iteration: ``Q = R + gamma * backup(V)``, ``V = max_a Q``.

    Stops when ``max_s |V_{n+1} - V_n| < tol`` (float64 throughout).

    Args:
        model: the MDP.
        reward: None (true reward), ``[S, A]`` expected reward or ``[S, A, K]`` outcome reward.
        gamma: discount (default ``model.gamma``); must be < 1.
        tol: sup-norm tolerance on successive values.
        max_iter: raise RuntimeError when not converged after that many backups.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> res = value_iteration(make_gridworld_model(size=4))
        >>> int(res.policy[0]) in (0, 1)   # from the lower-left corner go north or east
        True
    """
    gamma = model.gamma if gamma is None else float(gamma)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"value_iteration: gamma must be in [0, 1), got {gamma}; use soft_value_iteration(horizon=H)")
    S, A = model.num_states, model.num_actions
    R = _reward_sa(model, reward).T.reshape(-1)  # action-major [A * S]
    P = _P_action_major(model, torch.float64)
    v = torch.zeros(S, dtype=torch.float64)
    q = R.clone()
    diff = float("inf")
    it = 0
    with _one_thread():
        for it in range(1, max_iter + 1):
            # q = R + gamma * P v   (sparse mat-vec == sum_k prob * v[next_state])
            q = torch.add(R, P @ v, alpha=gamma)
            v_new = q.view(A, S).amax(0)
            diff = (v_new - v).abs().max().item()
            v = v_new
            if diff < tol:
                break
    if diff >= tol:
        raise RuntimeError(f"value_iteration did not reach tol={tol} in max_iter={max_iter} (last diff {diff:.3g})")
    q = q.view(A, S).T.contiguous()
    return PlanResult(q=q, v=v, policy=q.argmax(-1), iterations=it)


def _policy_probs(model: TabularModel, policy: Tensor) -> Tensor:
    S, A = model.num_states, model.num_actions
    if policy.shape == (S,) and not policy.is_floating_point():
        return torch.nn.functional.one_hot(policy.long(), A).to(torch.float64)
    if policy.shape == (S, A):
        return policy.to(torch.float64)
    raise ValueError(f"policy must be [S]={S} long actions or [S, A]={(S, A)} probabilities, got {tuple(policy.shape)}")


def policy_evaluation(
    model: TabularModel,
    policy: Tensor,
    reward: Tensor | None = None,
    *,
    gamma: float | None = None,
    tol: float = 1e-10,
    max_iter: int = 100_000,
) -> Tensor:
    """``[S]`` value ``V^pi`` of a policy by iterating ``V = R_pi + gamma * P_pi V`` (float64).

    Args:
        model: the MDP.
        policy: ``[S]`` long actions or ``[S, A]`` action probabilities.
        reward: as in :func:`value_iteration`.
        gamma: discount (default ``model.gamma``), < 1.
        tol: sup-norm tolerance on successive iterates.
        max_iter: iteration cap (RuntimeError beyond).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> v = policy_evaluation(m, value_iteration(m).policy)
        >>> v.shape
        torch.Size([16])
    """
    gamma = model.gamma if gamma is None else float(gamma)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"policy_evaluation: gamma must be in [0, 1), got {gamma}")
    S, A = model.num_states, model.num_actions
    pi = _policy_probs(model, policy)
    R = (_reward_sa(model, reward) * pi).sum(-1)
    # P_pi[s, s'] = sum_a pi(a|s) P[(s, a), s'] as a sparse [S, S] matrix
    idx, val = _coo_parts(model, torch.float64)
    w = val * pi.reshape(-1)[idx[0]]
    P_pi = _csr(torch.stack([idx[0] // A, idx[1]]), w, (S, S))
    v = R.clone()
    with _one_thread():
        for _ in range(max_iter):
            v_new = torch.add(R, P_pi @ v, alpha=gamma)
            diff = (v_new - v).abs().max().item()
            v = v_new
            if diff < tol:
                return v
    raise RuntimeError(f"policy_evaluation did not reach tol={tol} in max_iter={max_iter} (last diff {diff:.3g})")


def soft_value_iteration(
    model: TabularModel,
    reward: Tensor,
    *,
    horizon: int | None = None,
    gamma: float | None = None,
    tol: float = 1e-8,
    max_iter: int = 100_000,
) -> SoftPlanResult:
    """Soft (maximum-entropy) Bellman recursion ``Q = R + gamma * backup(V)``, ``V = logsumexp_a Q``.

    ``horizon=None``: discounted fixed point (needs ``gamma < 1``), stationary policy ``[S, A]``.
    ``horizon=H``: backward recursion over ``t = H-1 .. 0`` from ``V_H = 0`` giving a time-indexed
    policy ``log_policy[t] = Q_t - V_t``. The discount *does* apply in the finite-horizon case too
    (default ``gamma = model.gamma``); pass ``gamma=1.0`` for the undiscounted recursion.

    Args:
        model: the MDP.
        reward: ``[S, A]`` expected or ``[S, A, K]`` outcome reward (``None`` = true reward).
        horizon: None or H >= 1.
        gamma: discount (default ``model.gamma``).
        tol, max_iter: stopping rule of the discounted fixed point (sup-norm on V).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=3)
        >>> r = soft_value_iteration(m, m.expected_reward(), horizon=5)
        >>> r.q.shape, r.v.shape
        (torch.Size([5, 9, 4]), torch.Size([6, 9]))
    """
    gamma = model.gamma if gamma is None else float(gamma)
    S, A = model.num_states, model.num_actions
    R = _reward_sa(model, reward)
    P = _P(model, torch.float64)
    if horizon is None:
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"soft_value_iteration: gamma must be < 1 without a horizon, got {gamma}")
        v = torch.zeros(S, dtype=torch.float64)
        Pam = _P_action_major(model, torch.float64)
        Ram = R.T.reshape(-1)
        with _one_thread():
            for _ in range(max_iter):
                q = torch.add(Ram, Pam @ v, alpha=gamma).view(A, S)
                v_new = torch.logsumexp(q, 0)
                diff = (v_new - v).abs().max().item()
                v = v_new
                if diff < tol:
                    q = q.T.contiguous()
                    return SoftPlanResult(q=q, v=v, log_policy=q - v[:, None])
        raise RuntimeError(f"soft_value_iteration did not reach tol={tol} in max_iter={max_iter} (last {diff:.3g})")
    if horizon < 1:
        raise ValueError(f"soft_value_iteration: horizon must be >= 1 or None, got {horizon}")
    qs = torch.empty(horizon, S, A, dtype=torch.float64)
    vs = torch.zeros(horizon + 1, S, dtype=torch.float64)
    Rf = R.reshape(-1)
    with _one_thread():
        for t in range(horizon - 1, -1, -1):
            qs[t] = torch.add(Rf, P @ vs[t + 1], alpha=gamma).view(S, A)
            vs[t] = torch.logsumexp(qs[t], -1)
    return SoftPlanResult(q=qs, v=vs, log_policy=qs - vs[:horizon, :, None])


def state_visitation(
    model: TabularModel, log_policy: Tensor, horizon: int, initial: Tensor | None = None
) -> Tensor:
    """``[H, S]`` state occupancy ``D_t(s)`` for ``t = 0 .. H-1`` by a forward pass.

    ``D_0 = initial`` (default ``model.initial``), ``D_{t+1}(s') = sum_{s,a} D_t(s) pi_t(a|s) P(s'|s, a)``.
    Each row sums to 1.

    Args:
        model: the MDP.
        log_policy: ``[S, A]`` stationary or ``[H', S, A]`` time-indexed (``H' >= H``; ``H' = H`` from
            :func:`soft_value_iteration`) log-probabilities.
        horizon: number of time steps H.
        initial: ``[S]`` start distribution.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=3)
        >>> D = state_visitation(m, torch.full((9, 4), -1.3862943611198906), 4)
        >>> D.sum(-1).allclose(torch.ones(4, dtype=D.dtype))
        True
    """
    S, A = model.num_states, model.num_actions
    if log_policy.shape[-2:] != (S, A) or log_policy.ndim not in (2, 3):
        raise ValueError(f"log_policy must be [S, A]={(S, A)} or [H, S, A], got {tuple(log_policy.shape)}")
    if log_policy.ndim == 3 and log_policy.shape[0] < horizon:
        raise ValueError(f"time-indexed log_policy has {log_policy.shape[0]} steps < horizon={horizon}")
    dtype = log_policy.dtype if log_policy.is_floating_point() else torch.float64
    PT = _PT(model, dtype)  # [S, S * A]
    d = (model.initial if initial is None else initial).to(dtype)
    if d.shape != (S,):
        raise ValueError(f"initial must be [S]={S}, got {tuple(d.shape)}")
    out = torch.empty(horizon, S, dtype=dtype)
    pi = log_policy.exp()
    with _one_thread():
        for t in range(horizon):
            out[t] = d
            if t + 1 < horizon:
                pt = pi[t] if pi.ndim == 3 else pi
                d = PT @ (d[:, None] * pt).reshape(-1)
    return out
