"""FISTA on the RE-IRL dual with its L1 term handled exactly (soft thresholding): the iteration that
``fit_reirl(optimizer="proximal")`` runs to its residual tolerance, and :func:`fit_reirl_proximal`, the same
iteration as a standalone fit. :func:`_check_fit_args` is the check of the counts every fit starts with.

Example:
    >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    >>> fit_reirl_proximal(torch.tensor([0.75, 0.25], dtype=torch.float64), F, epsilon=0.0).shape
    torch.Size([2])
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from reirl_torch import validation
from reirl_torch.objectives.distributed import sharded_negative_dual
from reirl_torch.objectives.functional import count_scale, negative_dual, optimality_residual

__all__ = ["fit_reirl_proximal"]


def _check_fit_args(expert_counts: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None, epsilon) -> None:
    """Shapes, finiteness and epsilon >= 0, before any work (the objective re-checks per call)."""
    validation.check_tensor(expert_counts, "expert_counts")
    validation.check_tensor(sample_counts, "sample_counts")
    if expert_counts.ndim != 1:
        raise ValueError(f"expert_counts must be a [k] vector (mean expert counts f_hat), got shape {tuple(expert_counts.shape)}.")
    if log_weights is not None:
        validation.check_tensor(log_weights, "log_weights")
    validation.check_epsilon(epsilon, "epsilon", k=expert_counts.shape[0])
    negative_dual(torch.zeros(expert_counts.shape[0], dtype=torch.float64), expert_counts, sample_counts, log_weights, epsilon)


def _fista(fe, F, lw, eps, l2, theta0, iterations, residual_tol, objective_tol: float = 0.0, *,
           distributed: bool = False, residual_fn: Callable[[torch.Tensor], float] | None = None) -> tuple[torch.Tensor, int]:
    """FISTA with backtracking and adaptive restart on ``-theta . f_hat + ln Z(theta) + l2/2 |theta|^2``
    plus ``sum_i eps_i |theta_i|`` (exact prox). Stops when the Eq. (7) residual of ``theta`` is
    ``<= residual_tol`` (relative to :func:`count_scale`; checked every 10 iterations), when the objective
    changes by less than ``objective_tol`` (relative; 0 disables it) or after ``iterations``.
    ``distributed``: ``F``/``lw`` are this rank's shard (the loss is ``sharded_negative_dual``, the gradient
    averaged over ranks, ``residual_fn`` the global residual). Returns ``(theta, iterations taken)``."""
    scale = count_scale(fe, F)
    dual = sharded_negative_dual if distributed else negative_dual
    if residual_fn is None:
        def residual_fn(th: torch.Tensor) -> float:
            return optimality_residual(th, fe, F, lw, eps, l2=l2) / scale

    def smooth(th: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        th = th.detach().requires_grad_(True)
        val = dual(th, fe, F, lw, 0.0)
        if l2:
            val = val + 0.5 * l2 * (th * th).sum()
        (g,) = torch.autograd.grad(val, th)
        if distributed:
            torch.distributed.all_reduce(g)
            g = g / torch.distributed.get_world_size()
        return val.detach(), g

    def prox(v: torch.Tensor, step: float) -> torch.Tensor:
        return torch.sign(v) * (v.abs() - step * eps).clamp(min=0.0)

    spread = ((F - F.mean(0)) ** 2).sum(1).max().clamp(min=1e-300)
    if distributed:
        torch.distributed.all_reduce(spread, op=torch.distributed.ReduceOp.MAX)
    step = 1.0 / (float(spread) + float(l2))
    step *= 64.0  # optimistic start; backtracking below shrinks it when needed
    theta = theta0.clone()
    y, t_k = theta.clone(), 1.0
    prev_obj = math.inf
    it = 0
    for it in range(1, iterations + 1):
        if residual_tol is not None and it % 10 == 1 and it > 1 and residual_fn(theta) <= residual_tol:
            return theta, it - 1
        fy, gy = smooth(y)
        while True:
            cand = prox(y - step * gy, step)
            fc, _ = smooth(cand)
            d = cand - y
            if fc <= fy + gy @ d + (d @ d) / (2 * step) + 1e-12 * (1 + abs(float(fy))):
                break
            step *= 0.5
            if step < 1e-300:
                return theta, it
        obj = float(fc + (eps * cand.abs()).sum())
        if obj > prev_obj:  # adaptive restart (O'Donoghue & Candes): momentum overshot, restart from theta
            y, t_k = theta.clone(), 1.0
            continue
        t_next = (1 + math.sqrt(1 + 4 * t_k * t_k)) / 2
        y = cand + ((t_k - 1) / t_next) * (cand - theta)
        theta, t_k = cand, t_next
        step *= 1.2  # let the step grow back after a backtrack
        if objective_tol and abs(prev_obj - obj) < objective_tol * (1 + abs(obj)):
            break
        prev_obj = obj
    return theta, it


def fit_reirl_proximal(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.05,
    iterations: int = 300,
    tol: float = 1e-7,
    l2: float = 0.0,
    residual_tol: float | None = None,
) -> torch.Tensor:
    """Maximize the RE-IRL dual g(theta) with its L1 term exactly: FISTA with backtracking.

    Use it when ``epsilon > 0`` matters (many features, e.g. the 290 of ball-in-a-cup): L-BFGS
    (:func:`fit_reirl`) treats ``sum_i eps_i |theta_i|`` as smooth and does not give exact zeros.

    The smooth part ``-theta . f_hat + ln Z(theta)`` is ``negative_dual(..., epsilon=0)`` (its autograd
    gradient is minus the sample-based subgradient of Eq. (8)); the ``sum_i eps_i |theta_i|`` term of the
    dual is handled exactly by soft thresholding (the proximal step), which is what the subgradient
    ascent of section 4.2 converges to. The step size starts at 1 / (largest per-sample squared feature
    deviation) and backtracks, so any feature scale is stable (features should still be standardized
    so that one eps fits all). ``l2 > 0`` adds ``l2/2 |theta|^2`` to the smooth part (as in
    :func:`fit_reirl`). It stops when the objective changes by less than ``tol`` (relative), or, with
    ``residual_tol``, when the relative Eq. (7) residual is below it; ``fit_reirl(optimizer="proximal")``
    runs the same iteration to the residual tolerance and reports its diagnostics (prefer it).

    Returns:
        ``[k]`` theta.

    Example:
        >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
        >>> theta = fit_reirl_proximal(torch.tensor([0.75, 0.25], dtype=torch.float64), F, epsilon=0.0)
        >>> torch.softmax(F @ theta, 0).round(decimals=3)
        tensor([0.7500, 0.2500], dtype=torch.float64)
    """
    _check_fit_args(expert_counts, sample_counts, log_weights, epsilon)
    iterations = validation.check_iterations(iterations, "iterations")
    validation.check_real(tol, "tol", low=0.0)
    validation.check_l2(l2)
    fhat = expert_counts.to(torch.float64)
    F = sample_counts.to(torch.float64)
    lw = None if log_weights is None else log_weights.to(torch.float64)
    eps = torch.as_tensor(epsilon, dtype=torch.float64)
    theta, _ = _fista(fhat, F, lw, eps, float(l2), torch.zeros(F.shape[1], dtype=torch.float64), iterations,
                      residual_tol, objective_tol=tol)
    return theta
