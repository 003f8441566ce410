"""Model-free Maximum Margin Planning for continuous movements (the paper's MMP baseline, section 5).

MMP (Ratliff et al., 2006) minimizes the structured hinge

    c(theta) = lambda/2 |theta|^2 + max_tau [theta . f^tau + l(tau)] - theta . f_hat,

whose subgradient is ``lambda theta + f^{tau*} - f_hat`` with ``tau*`` the loss-augmented optimal
trajectory. Model-free, the inner planning problem has no solver; the paper finds each step's policy by
reinforcement learning ("At each step of the subgradient descent in MMP, a near-optimal policy is found by
using the reinforcement learning algorithm SARSA, which requires a large number of additional sampled
trajectories"). Two planners are provided:

* :func:`mmp_policy_search` (the paper's model-free MMP, used by Figure 4): a cutting-plane MMP. Each
  round solves the hinge exactly over every trajectory found so far (:func:`mmp_hinge_solve`, a
  convex QP solved in its dual with a duality-gap certificate: the stable replacement of fixed
  ``lr / sqrt(t)`` steps, which let |theta| reach 1e7), then runs a policy search (cross-entropy search
  over movement parameters, started from the exploration distribution) on the loss-augmented reward
  ``theta . f + l`` with ``rollouts_per_step`` NEW rollouts (the paper's SARSA trials per subgradient
  step). It stops when that search finds no trajectory whose loss-augmented score exceeds the best one
  already in the pool by more than ``tol`` times the hinge (the hinge has converged: no violated
  constraint is left for the planner to find), and says whether it did. Every rollout is counted.
* :func:`mmp_subgradient`: the planner is the loss-augmented best of a FIXED set of sampled trajectories
  (no rollouts of its own); kept as the cheap variant and for tests.

The loss is the mean absolute distance between a trajectory's (standardized) features and the expert's,
``l(tau) = mean_i |f_i^tau - f_hat_i|``.

Example:
    >>> import torch
    >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]], dtype=torch.float64)
    >>> theta = mmp_subgradient(torch.tensor([1.0, 0.0]), F, iterations=50)
    >>> int((F @ theta).argmax())
    0
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

__all__ = ["mmp_subgradient", "mmp_hinge_solve", "mmp_policy_search", "MMPResult", "HingeSolution"]


def mmp_subgradient(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    *,
    iterations: int = 200,
    lr: float = 1.0,
    regularization: float = 0.1,
    loss_scale: float = 1.0,
) -> torch.Tensor:
    """Subgradient descent on the MMP hinge with a sampled planner; returns the averaged theta.

    Args:
        expert_counts: ``[k]`` expert feature counts ``f_hat``.
        sample_counts: ``[N, k]`` feature counts of the planner's candidate trajectories.
        iterations: subgradient steps (step size ``lr / sqrt(t)``).
        lr: base step size.
        regularization: lambda.
        loss_scale: multiplier of the loss l(tau) in the loss-augmented planner.

    Returns:
        ``[k]`` theta (average of the iterates).
    """
    if sample_counts.ndim != 2 or expert_counts.shape != sample_counts.shape[1:]:
        raise ValueError(
            f"sample_counts must be [N, k] and expert_counts [k]; got {tuple(sample_counts.shape)} and "
            f"{tuple(expert_counts.shape)}."
        )
    F = sample_counts.to(torch.float64)
    fhat = expert_counts.to(torch.float64)
    loss = loss_scale * (F - fhat).abs().mean(1)  # [N]
    theta = torch.zeros_like(fhat)
    avg = torch.zeros_like(fhat)
    for t in range(1, iterations + 1):
        star = int((F @ theta + loss).argmax())
        grad = regularization * theta + F[star] - fhat
        theta = theta - (lr / t**0.5) * grad
        avg += (theta - avg) / t
    return avg


@dataclass
class HingeSolution:
    """Exact minimizer of the MMP hinge over a finite set of trajectories (:func:`mmp_hinge_solve`).

    Attributes:
        theta: ``[k]`` minimizer ``(f_hat - sum_j alpha_j f_j) / lambda``.
        objective: the hinge ``c(theta)`` at ``theta``.
        gap: duality gap ``c(theta) - D(alpha)`` (>= 0; an upper bound on ``c(theta) - min c``).
        converged: ``gap <= tol * max(1, |objective|)``.
        iterations: pairwise Frank-Wolfe iterations used.
        alpha: ``[M]`` dual weights on the candidates.
    """

    theta: torch.Tensor
    objective: float
    gap: float
    converged: bool
    iterations: int
    alpha: torch.Tensor | None = None


def _pairwise_frank_wolfe(F: torch.Tensor, fhat: torch.Tensor, l: torch.Tensor, lam: float, alpha: torch.Tensor,
                          tol: float, max_iter: int) -> tuple[torch.Tensor, int]:
    """Pairwise Frank-Wolfe with exact line search on the hinge's dual over the rows ``F``; returns
    ``(alpha, iterations)`` once the duality gap is ``<= tol * max(1, |objective|)`` or after ``max_iter``.

    The scores ``s = F theta + l`` are updated incrementally: a step moves mass from row ``a`` to row ``j``,
    so ``s -= (gamma / lambda) (F f_j - F f_a)``, with the columns ``F f_j`` of the rows that enter the
    support computed once and cached (the support is small next to the rows). The scores are recomputed
    exactly every :data:`_RESYNC` iterations and before the stopping test is trusted.
    """
    theta = (fhat - alpha @ F) / lam
    s = F @ theta + l
    cols: dict[int, torch.Tensor] = {}

    def col(i: int) -> torch.Tensor:
        c = cols.get(i)
        if c is None:
            c = cols[i] = F @ F[i]
        return c

    it = 0
    exact = True
    for it in range(1, int(max_iter) + 1):
        if it % _RESYNC == 0 and not exact:
            theta = (fhat - alpha @ F) / lam
            s, exact = F @ theta + l, True
        j = int(s.argmax())
        s_act = torch.where(alpha > 0, s, torch.full_like(s, math.inf))
        a = int(s_act.argmin())
        gap = float(s[j] - alpha @ s)
        obj = 0.5 * lam * float(theta @ theta) + float(s[j]) - float(theta @ fhat)
        if gap <= tol * max(1.0, abs(obj)) or j == a:
            if exact:
                break
            theta = (fhat - alpha @ F) / lam  # confirm on exact scores before stopping
            s, exact = F @ theta + l, True
            continue
        d = F[j] - F[a]
        dd = float(d @ d)
        gamma = float(alpha[a]) if dd == 0.0 else min(float(alpha[a]), lam * float(s[j] - s[a]) / dd)
        alpha[j] += gamma
        alpha[a] -= gamma
        if alpha[a] < 1e-15:
            alpha[a] = 0.0
        theta = theta - (gamma / lam) * d
        s = s - (gamma / lam) * (col(j) - col(a))
        exact = False
    return alpha, it


_RESYNC = 500
"""Frank-Wolfe iterations between exact recomputations of the incrementally updated scores."""


WORKING_SET = 256
"""Pools larger than this are solved on a working set (:func:`mmp_hinge_solve`): the dual's support plus the
rows with the highest loss-augmented scores, grown by the most violated rows until the gap over the
WHOLE pool is certified. Exact, and O(working set) per iteration instead of O(pool)."""


def mmp_hinge_solve(
    expert_counts: torch.Tensor,
    counts: torch.Tensor,
    loss: torch.Tensor,
    *,
    regularization: float = 0.1,
    tol: float = 1e-6,
    max_iter: int = 100_000,
    alpha_init: torch.Tensor | None = None,
    working_set: int = WORKING_SET,
) -> HingeSolution:
    """Minimize ``c(theta) = lambda/2 |theta|^2 + max_j [theta . f_j + l_j] - theta . f_hat`` exactly.

    The dual of this QP is ``max_{alpha in simplex} sum_j alpha_j l_j - |f_hat - F^T alpha|^2 / (2 lambda)``
    with ``theta(alpha) = (f_hat - F^T alpha) / lambda``; it is solved by pairwise Frank-Wolfe with exact
    line search (linear convergence on the simplex). The Frank-Wolfe gap
    ``max_j s_j - alpha . s`` (``s_j = theta . f_j + l_j``) equals the duality gap ``c(theta) - D(alpha)``,
    so ``converged`` is a certificate, not a step budget.

    A pool of more than ``working_set`` rows is solved on a working set (the dual's support and the
    ``working_set`` rows of highest score): Frank-Wolfe on those rows to ``tol``, then the gap over the
    whole pool; while it exceeds ``tol``, the ``working_set`` most violated rows join and the solve goes
    on. The certificate is always the whole pool's gap.

    Args:
        expert_counts: ``[k]`` f_hat.
        counts: ``[M, k]`` feature counts of the candidate trajectories.
        loss: ``[M]`` loss l_j of each candidate.
        regularization: lambda > 0.
        tol: relative duality-gap tolerance.
        max_iter: safety cap on the Frank-Wolfe iterations (all working sets together).
        alpha_init: ``[M]`` warm start on the simplex (e.g. the previous solve's weights padded with zeros
            for new candidates); default: the best vertex at theta = f_hat / lambda.
        working_set: rows per working-set increment (see above).

    Returns:
        :class:`HingeSolution` (with ``alpha``, the dual weights, for the next warm start).

    Example:
        >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
        >>> sol = mmp_hinge_solve(torch.tensor([1.0, 0.0], dtype=torch.float64), F, torch.tensor([0.0, 1.0], dtype=torch.float64))
        >>> sol.converged, int((F @ sol.theta).argmax())
        (True, 0)
    """
    F = counts.to(torch.float64)
    fhat = expert_counts.to(torch.float64)
    l = loss.to(torch.float64)
    if F.ndim != 2 or F.shape[1:] != fhat.shape or l.shape != F.shape[:1] or F.shape[0] == 0:
        raise ValueError(f"counts must be [M >= 1, k] with expert_counts [k] and loss [M]; got {tuple(F.shape)}, "
                         f"{tuple(fhat.shape)} and {tuple(l.shape)}.")
    lam = float(regularization)
    if not (lam > 0 and math.isfinite(lam)):
        raise ValueError(f"regularization (lambda) must be a positive finite number, got {regularization!r}.")
    if int(working_set) < 1:
        raise ValueError(f"working_set must be >= 1, got {working_set!r}.")
    M = F.shape[0]
    if alpha_init is not None and alpha_init.shape == (M,) and float(alpha_init.sum()) > 0:
        alpha = alpha_init.to(torch.float64).clamp(min=0.0)
        alpha = alpha / alpha.sum()
    else:
        alpha = torch.zeros(M, dtype=torch.float64)
        alpha[int(((F @ (fhat / lam)) + l).argmax())] = 1.0  # start at the best vertex
    used = 0

    def certificate() -> tuple[torch.Tensor, torch.Tensor, float, float]:
        theta = (fhat - alpha @ F) / lam
        s = F @ theta + l
        obj = 0.5 * lam * float(theta @ theta) + float(s.max()) - float(theta @ fhat)
        return theta, s, obj, max(float(s.max() - alpha @ s), 0.0)

    if M <= int(working_set):
        alpha, used = _pairwise_frank_wolfe(F, fhat, l, lam, alpha, tol, max_iter)
        theta, s, obj, gap = certificate()
        return HingeSolution(theta, obj, gap, gap <= tol * max(1.0, abs(obj)), used, alpha)
    theta, s, obj, gap = certificate()
    member = alpha > 0
    member[s.topk(min(int(working_set), M)).indices] = True
    while True:
        idx = member.nonzero().squeeze(1)
        sub, it = _pairwise_frank_wolfe(F[idx], fhat, l[idx], lam, alpha[idx].clone(), tol, max_iter - used)
        used += it
        alpha = torch.zeros_like(alpha)
        alpha[idx] = sub
        theta, s, obj, gap = certificate()
        if gap <= tol * max(1.0, abs(obj)) or used >= max_iter:
            break
        outside = torch.where(member, torch.full_like(s, -math.inf), s)
        grow = outside.topk(min(int(working_set), int((~member).sum()))).indices
        grow = grow[outside[grow] > float(alpha @ s)]  # rows that violate the current solution
        if grow.numel() == 0:
            break
        member[grow] = True
    return HingeSolution(theta, obj, gap, gap <= tol * max(1.0, abs(obj)), used, alpha)


@dataclass
class MMPResult:
    """Outcome of :func:`mmp_policy_search`.

    Attributes:
        theta: ``[k]`` the learned reward weights (the exact hinge minimizer over the final pool).
        rollouts: every rollout the policy searches consumed (``rounds * rollouts_per_step``, rounded down to
            whole search iterations).
        hinge: the hinge ``c(theta)`` over the pool after each round's exact solve.
        violation: per round, how much the round's best new loss-augmented score exceeded the pool's best
            (relative to ``max(1, hinge)``).
        gap: per round, the duality gap of the round's hinge solve over the pool (same units).
        converged: the last round's ``max(0, violation) + gap <= tol``: its theta is within ``tol`` (times
            ``max(1, hinge)``) of the hinge's minimum over the pool and every trajectory its search found.
        rounds: rounds run.
    """

    theta: torch.Tensor
    rollouts: int
    hinge: list[float] = field(default_factory=list)
    violation: list[float] = field(default_factory=list)
    gap: list[float] = field(default_factory=list)
    converged: bool = False
    rounds: int = 0


def mmp_policy_search(
    expert_counts: torch.Tensor,
    counts_of: Callable[[torch.Tensor], torch.Tensor],
    sample_exploration: Callable[[int, torch.Generator], torch.Tensor],
    *,
    rollouts_per_step: int,
    steps: int = 10,
    search_iterations: int = 3,
    elites: int | float = 0.1,
    std_floor: float = 0.1,
    regularization: float = 0.1,
    loss_scale: float = 1.0,
    tol: float = 0.01,
    solve_tol: float = 1e-4,
    solve_max_iter: int = 5000,
    initial_counts: torch.Tensor | None = None,
    expert_in_pool: bool = True,
    generator: torch.Generator | None = None,
) -> MMPResult:
    """Model-free MMP by cutting planes: exact hinge solves over the trajectories found, a policy search per round.

    Round ``r`` (at most ``steps``): (1) ``theta_r`` = the exact hinge minimizer over the pool of every
    trajectory seen so far (:func:`mmp_hinge_solve`; the pool starts with ``initial_counts`` and, with
    ``expert_in_pool``, ``f_hat``; an empty pool gives theta = 0); (2) a cross-entropy policy search maximizes the
    loss-augmented reward ``theta_r . f(tau) + loss_scale * l(tau)`` with ``rollouts_per_step`` new
    rollouts (first iteration from the exploration distribution, later ones from the diagonal Gaussian of
    the previous iteration's elites, std floored at ``std_floor``); (3) the hinge has converged (stop)
    when ``max(0, v) + gap <= tol * max(1, hinge)``, with ``v`` the amount by which the search's best
    score exceeds the pool's best and ``gap`` the solve's duality gap; else the new rollouts join the pool.
    Converged is a certificate relative to the planner: the pool's hinge is a lower bound of the hinge over
    all trajectories (``min c_pool <= min c_all``) and ``c_all(theta_r) = c_pool(theta_r) + max(0, v)``
    over the pool and the round's rollouts, so ``c_all(theta_r) - min c_all <= gap + max(0, v)``.

    Args:
        expert_counts: ``[k]`` expert feature counts ``f_hat`` (in the same units ``counts_of`` returns).
        counts_of: ``[M, P]`` movement parameters -> ``[M, k]`` feature counts (simulates M rollouts).
        sample_exploration: ``(M, generator) -> [M, P]`` draws from the exploration distribution.
        rollouts_per_step: rollouts the policy search may use per round (Figure 4's x-axis).
        steps: maximal number of rounds (a cap; ``converged`` says whether it was reached first).
        search_iterations: cross-entropy iterations per round.
        elites: elite count (int) or fraction of the iteration's candidates (float in (0, 1)).
        std_floor: lower bound of the search std per parameter.
        regularization: lambda.
        loss_scale: weight of l(tau).
        tol: bound on ``max(0, violation) + gap`` (relative to ``max(1, hinge)``) at which the hinge counts
            as converged.
        solve_tol: relative duality-gap target of each exact hinge solve (warm-started from the last).
        solve_max_iter: iteration cap of each solve; a solve stopped by it enters the test above with its
            own (larger) gap.
        initial_counts: ``[M0, k]`` counts of trajectories already simulated (e.g. a standardizing batch).
        expert_in_pool: put ``f_hat`` itself (loss 0) in the pool. MMP's maximum runs over every feasible
            solution, and the expert's counts are one: ``f_hat``, the mean of the demonstrations' counts, is
            the expected counts of the policy that replays a uniformly drawn demonstration. With it the
            hinge is ``>= 0`` (``theta = 0`` is never beaten by a pool that lacks the expert: without it, a
            pool far from ``f_hat`` lets the hinge fall to ``-dist^2 / (2 lambda)`` and ``|theta|`` grow
            to ``dist / lambda``).
        generator: torch RNG (exploration draws and search noise).

    Returns:
        :class:`MMPResult`.

    Example:
        >>> import torch
        >>> fhat = torch.tensor([1.0, 0.0])
        >>> counts = lambda z: torch.stack([-(z - 1).pow(2).sum(1), -(z + 1).pow(2).sum(1)], 1)
        >>> explore = lambda m, g: torch.randn(m, 1, generator=g, dtype=torch.float64)
        >>> res = mmp_policy_search(fhat, counts, explore, rollouts_per_step=30, steps=5)
        >>> res.rollouts <= 150, res.theta.shape
        (True, torch.Size([2]))
    """
    if expert_counts.ndim != 1:
        raise ValueError(f"expert_counts must be [k], got shape {tuple(expert_counts.shape)}.")
    per_iter = int(rollouts_per_step) // int(search_iterations)
    if steps < 1 or search_iterations < 1 or per_iter < 2:
        raise ValueError(
            f"need steps >= 1, search_iterations >= 1 and rollouts_per_step // search_iterations >= 2; got "
            f"steps={steps}, search_iterations={search_iterations}, rollouts_per_step={rollouts_per_step}."
        )
    n_el = int(elites) if isinstance(elites, int) else max(2, int(math.ceil(float(elites) * per_iter)))
    n_el = min(max(n_el, 2), per_iter)
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    fhat = expert_counts.to(torch.float64)

    def loss_of(F: torch.Tensor) -> torch.Tensor:
        return loss_scale * (F - fhat).abs().mean(1)

    pool = None if initial_counts is None else initial_counts.to(torch.float64)
    if expert_in_pool:
        pool = fhat[None] if pool is None else torch.cat([pool, fhat[None]])
    alpha = None
    theta = torch.zeros_like(fhat)
    gap_rel = 0.0
    used = 0
    res = MMPResult(theta=theta, rollouts=0)
    for r in range(1, int(steps) + 1):
        if pool is not None:
            warm = None if alpha is None else torch.cat([alpha, alpha.new_zeros(pool.shape[0] - alpha.shape[0])])
            sol = mmp_hinge_solve(fhat, pool, loss_of(pool), regularization=regularization, tol=solve_tol,
                                  max_iter=solve_max_iter, alpha_init=warm)
            theta, alpha = sol.theta, sol.alpha
            gap_rel = sol.gap / max(1.0, abs(sol.objective))
            res.hinge.append(sol.objective)
            res.gap.append(gap_rel)
            pool_best = float((pool @ theta + loss_of(pool)).max())
        cand = sample_exploration(per_iter, g).to(torch.float64)
        new = []
        best_new = -math.inf
        for it in range(int(search_iterations)):
            if it > 0:
                cand = mu + sd * torch.randn(per_iter, mu.shape[0], generator=g, dtype=torch.float64)
            F = counts_of(cand).to(torch.float64)
            used += cand.shape[0]
            new.append(F)
            score = F @ theta + loss_of(F)
            best_new = max(best_new, float(score.max()))
            el = cand[score.argsort(descending=True)[:n_el]]
            mu, sd = el.mean(0), el.std(0).clamp(min=std_floor)
        res.rounds = r
        if pool is not None:
            v = (best_new - pool_best) / max(1.0, abs(res.hinge[-1]))
            res.violation.append(v)
            if max(v, 0.0) + gap_rel <= tol:  # c_all(theta_r) - min c_all <= gap + max(0, violation)
                res.converged = True
                break
        pool = torch.cat([pool] + new) if pool is not None else torch.cat(new)
    else:
        warm = None if alpha is None else torch.cat([alpha, alpha.new_zeros(pool.shape[0] - alpha.shape[0])])
        sol = mmp_hinge_solve(fhat, pool, loss_of(pool), regularization=regularization, tol=solve_tol,
                              max_iter=solve_max_iter, alpha_init=warm)
        theta = sol.theta
        res.hinge.append(sol.objective)
    res.theta, res.rollouts = theta, used
    return res
