"""Model-free Maximum Margin Planning for continuous movements (the paper's MMP baseline, section 5).

MMP (Ratliff et al., 2006) minimizes the structured hinge

    c(theta) = lambda/2 |theta|^2 + max_tau [theta . f^tau + l(tau)] - theta . f_hat,

whose subgradient is ``lambda theta + f^{tau*} - f_hat`` with ``tau*`` the loss-augmented optimal
trajectory. Model-free, the inner planning problem has no solver; the paper finds each step's policy by
reinforcement learning ("At each step of the subgradient descent in MMP, a near-optimal policy is found by
using the reinforcement learning algorithm SARSA, which requires a large number of additional sampled
trajectories"). Two planners are provided:

* :func:`mmp_policy_search` (the paper's model-free MMP, used by Figure 4): at every subgradient step a
  policy search (cross-entropy search over movement parameters, started from the exploration
  distribution) runs on the loss-augmented reward ``theta . f + l`` and consumes ``rollouts_per_step``
  NEW rollouts; ``tau*`` is its best trajectory. Every rollout is counted.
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

__all__ = ["mmp_subgradient", "mmp_policy_search", "MMPResult"]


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
class MMPResult:
    """Outcome of :func:`mmp_policy_search`.

    Attributes:
        theta: ``[k]`` averaged iterate (the learned reward weights).
        rollouts: every rollout the inner policy searches consumed (``steps * rollouts_per_step``).
        hinge: the loss-augmented margin ``max [theta.f + l] - theta.f_hat`` found at each step.
    """

    theta: torch.Tensor
    rollouts: int
    hinge: list[float] = field(default_factory=list)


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
    lr: float = 1.0,
    regularization: float = 0.1,
    loss_scale: float = 1.0,
    generator: torch.Generator | None = None,
) -> MMPResult:
    """Model-free MMP: subgradient descent whose planner is a policy search with its own rollouts.

    At subgradient step ``t`` (step size ``lr / sqrt(t)``) the planner maximizes the loss-augmented reward
    ``theta_t . f(tau) + loss_scale * l(tau)`` by a cross-entropy search over movement parameters: its
    first iteration draws candidates from the exploration distribution (``sample_exploration``), each later
    iteration from the diagonal Gaussian fitted to the previous iteration's elites (std floored at
    ``std_floor``). The ``rollouts_per_step`` budget is split evenly over ``search_iterations``; ``tau*``
    is the best candidate seen, and ``theta <- theta - lr/sqrt(t) (lambda theta + f(tau*) - f_hat)``.

    Args:
        expert_counts: ``[k]`` expert feature counts ``f_hat`` (in the same units ``counts_of`` returns).
        counts_of: ``[M, P]`` movement parameters -> ``[M, k]`` feature counts (simulates M rollouts).
        sample_exploration: ``(M, generator) -> [M, P]`` draws from the exploration distribution.
        rollouts_per_step: rollouts the policy search may use per subgradient step (Figure 4's x-axis).
        steps: subgradient steps.
        search_iterations: cross-entropy iterations per step.
        elites: elite count (int) or fraction of the iteration's candidates (float in (0, 1)).
        std_floor: lower bound of the search std per parameter.
        lr: base step size.
        regularization: lambda.
        loss_scale: weight of l(tau).
        generator: torch RNG (exploration draws and search noise).

    Returns:
        :class:`MMPResult` (averaged theta, rollouts used, hinge per step).

    Example:
        >>> import torch
        >>> fhat = torch.tensor([1.0, 0.0])
        >>> counts = lambda z: torch.stack([-(z - 1).pow(2).sum(1), -(z + 1).pow(2).sum(1)], 1)
        >>> explore = lambda m, g: torch.randn(m, 1, generator=g, dtype=torch.float64)
        >>> res = mmp_policy_search(fhat, counts, explore, rollouts_per_step=30, steps=5)
        >>> res.rollouts, res.theta.shape
        (150, torch.Size([2]))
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
    theta = torch.zeros_like(fhat)
    avg = torch.zeros_like(fhat)
    used = 0
    hinge: list[float] = []
    for t in range(1, int(steps) + 1):
        best_s, best_f = -math.inf, None
        cand = sample_exploration(per_iter, g).to(torch.float64)
        for it in range(int(search_iterations)):
            if it > 0:
                cand = mu + sd * torch.randn(per_iter, mu.shape[0], generator=g, dtype=torch.float64)
            F = counts_of(cand).to(torch.float64)
            used += cand.shape[0]
            score = F @ theta + loss_scale * (F - fhat).abs().mean(1)
            top = int(score.argmax())
            if float(score[top]) > best_s:
                best_s, best_f = float(score[top]), F[top]
            el = cand[score.argsort(descending=True)[:n_el]]
            mu, sd = el.mean(0), el.std(0).clamp(min=std_floor)
        hinge.append(best_s - float(theta @ fhat))
        grad = regularization * theta + best_f - fhat
        theta = theta - (lr / t**0.5) * grad
        avg += (theta - avg) / t
    return MMPResult(theta=avg, rollouts=used, hinge=hinge)
