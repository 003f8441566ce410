"""Plain-torch RE-IRL fit of theta from precomputed feature counts (no Lightning needed).

This is what the reproductions call many times; the Lightning module (``reirl_torch.lightning``)
minimizes the same ``negative_dual`` and adds learnable feature maps, logging and checkpoints.

Example:
    >>> import torch
    >>> from reirl_torch.fit import fit_reirl
    >>> g = torch.Generator().manual_seed(0)
    >>> samples = torch.rand(200, 3, generator=g)
    >>> res = fit_reirl(samples[:10].mean(0) + 0.05, samples, epsilon=0.01)
    >>> res.theta.shape, bool(res.negative_dual <= 0.0)
    (torch.Size([3]), True)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch

from reirl_torch import validation
from reirl_torch.objectives.distributed import average_gradients, sharded_negative_dual
from reirl_torch.objectives.functional import negative_dual, optimality_residual, theta_zero_is_optimal

__all__ = ["FitResult", "fit_reirl", "fit_reirl_proximal", "optimality_residual", "Eq8Subgradient", "ProximalGradient",
           "OPTIMIZERS"]

OPTIMIZERS = ("lbfgs", "subgradient", "proximal")
ZERO_THETA_WARNING = (
    "RE-IRL fit: theta = 0 is the optimum: every feature gap |f_hat_i - E_P f_i| at theta = 0 is within its "
    "threshold epsilon_i, so the learned reward is constant and no policy can be recovered from it. Lower "
    "epsilon (a smaller hoeffding_delta), give more demonstrations (epsilon falls as 1/sqrt(n)), or use "
    "features whose expert counts differ more from the samples'."
)
"""The warning of :func:`fit_reirl` and ``REIRLModule`` when :func:`theta_zero_is_optimal` holds."""
"""``fit_reirl`` optimizers: ``"lbfgs"`` (converged maximizer of the dual) and ``"subgradient"`` (the
paper's Eq. (8) ascent from theta = 0 with a fixed step size and a fixed number of steps)."""


class Eq8Subgradient(torch.optim.Optimizer):
    """Plain (sub)gradient descent on ``-g(theta)`` with the paper's kink convention, section 4.2 / Eq. (8).

    ``theta <- theta - lr * d(-g)/dtheta``, i.e. ascent on g along Eq. (8). Autograd differentiates
    ``epsilon_i |theta_i|`` with ``sign(0) = 0``; the paper uses ``alpha_i = +1`` at ``theta_i = 0``, so
    for parameters of a group with ``epsilon`` the optimizer adds ``epsilon_i`` to the gradient where
    ``theta_i == 0`` (the loss must contain the ``epsilon_i |theta_i|`` term, as ``negative_dual`` and
    ``REIRLLoss`` do). One :meth:`step` runs ``steps_per_call`` updates, re-evaluating ``closure``
    before each (so a Lightning epoch of one batch can run many fixed steps, like L-BFGS's max_iter).

    Args:
        params: parameters or param groups (a group may carry its own ``epsilon``).
        lr: fixed step size.
        epsilon: ``[k]`` (or scalar) thresholds of constraint (3) for the default group (None: no kink
            correction, e.g. for feature-map weights).
        steps_per_call: updates per :meth:`step` call (needs a closure when > 1).

    Example:
        >>> theta = torch.zeros(2, requires_grad=True)
        >>> fe, F = torch.tensor([1.0, 0.0]), torch.eye(2)
        >>> from reirl_torch.objectives.functional import negative_dual
        >>> opt = Eq8Subgradient([theta], lr=0.1, epsilon=torch.tensor([0.1, 0.1]))
        >>> def closure():
        ...     opt.zero_grad()
        ...     loss = negative_dual(theta, fe, F, epsilon=torch.tensor([0.1, 0.1]))
        ...     loss.backward()
        ...     return loss
        >>> _ = opt.step(closure)
        >>> theta.detach()   # 0.1 * ([0.5, -0.5] - alpha * 0.1) with alpha = +1 at 0
        tensor([ 0.0400, -0.0600])
    """

    def __init__(self, params, lr: float, epsilon: torch.Tensor | float | None = None, steps_per_call: int = 1) -> None:
        if not lr > 0:
            raise ValueError(f"Eq8Subgradient: lr must be > 0, got {lr}")
        if steps_per_call < 1:
            raise ValueError(f"Eq8Subgradient: steps_per_call must be >= 1, got {steps_per_call}")
        super().__init__(params, {"lr": float(lr), "epsilon": epsilon, "steps_per_call": int(steps_per_call)})

    @torch.no_grad()
    def step(self, closure=None):  # type: ignore[override]
        n = max(g["steps_per_call"] for g in self.param_groups)
        if n > 1 and closure is None:
            raise ValueError("Eq8Subgradient: steps_per_call > 1 needs a closure that recomputes the loss")
        first = None
        for _ in range(n):
            loss = None
            if closure is not None:
                with torch.enable_grad():
                    loss = closure()
            if first is None:
                first = loss
            for group in self.param_groups:
                eps = group["epsilon"]
                for p in group["params"]:
                    if p.grad is None:
                        continue
                    g = p.grad
                    if eps is not None:
                        e = torch.as_tensor(eps, dtype=p.dtype, device=p.device)
                        g = g + e * (p == 0).to(p.dtype)  # alpha_i = +1 at theta_i = 0 (Eq. 7)
                    p.add_(g, alpha=-group["lr"])
        return first


class ProximalGradient(torch.optim.Optimizer):
    """Proximal gradient descent on ``-g(theta)`` (+ ``l2/2 |theta|^2``) with its L1 term exact (section 3, Eq. 6).

    The closure must return the full loss, ``sum_i eps_i |theta_i|`` included (as ``REIRLLoss`` and
    ``negative_dual`` do): the smooth part is that loss minus the L1 term, and its gradient the autograd
    gradient minus ``eps * sign(theta)``. Each update is ``theta <- soft_threshold(theta - lr * grad, lr * eps)``
    with a backtracking line search on the smooth part (the step halves until the quadratic upper bound
    holds, then grows by 1.5 for the next update), so theta_i is exactly 0 wherever ``|gap_i| <= eps_i``.
    One :meth:`step` runs up to ``steps_per_call`` updates (a Lightning epoch of one batch, like L-BFGS's
    ``max_iter``) and stops early when the loss changes by less than ``tol`` (relative).

    Args:
        params: one parameter, theta (``[k]``).
        epsilon: ``[k]`` (or scalar) thresholds of constraint (3).
        lr: initial step size (adapted by the line search; kept between calls).
        steps_per_call: updates per :meth:`step`.
        tol: relative change of the loss that stops a call.

    Example:
        >>> from reirl_torch.objectives.functional import negative_dual
        >>> theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
        >>> fe, F, eps = torch.tensor([0.75, 0.25], dtype=torch.float64), torch.eye(2, dtype=torch.float64), 0.3
        >>> opt = ProximalGradient([theta], epsilon=eps, steps_per_call=200)
        >>> def closure():
        ...     opt.zero_grad()
        ...     loss = negative_dual(theta, fe, F, epsilon=eps)
        ...     loss.backward()
        ...     return loss
        >>> _ = opt.step(closure)
        >>> optimality_residual(theta, fe, F, None, eps) < 1e-6   # gap (0.25, -0.25) < 0.3: theta = 0
        True
    """

    def __init__(self, params, epsilon: torch.Tensor | float, lr: float = 1.0, steps_per_call: int = 100,
                 tol: float = 1e-12) -> None:
        if not lr > 0:
            raise ValueError(f"ProximalGradient: lr must be > 0, got {lr}")
        if steps_per_call < 1:
            raise ValueError(f"ProximalGradient: steps_per_call must be >= 1, got {steps_per_call}")
        super().__init__(params, {"lr": float(lr), "epsilon": epsilon, "steps_per_call": int(steps_per_call),
                                  "tol": float(tol)})
        if len(self.param_groups) != 1 or len(self.param_groups[0]["params"]) != 1:
            raise ValueError("ProximalGradient: optimizes theta alone (one parameter); a learnable feature map "
                             "makes the dual non-convex: use optimizer='adam' or 'subgradient' for it.")

    @torch.no_grad()
    def step(self, closure=None):  # type: ignore[override]
        if closure is None:
            raise ValueError("ProximalGradient: step needs a closure that recomputes the loss and its gradient")
        group = self.param_groups[0]
        (p,) = group["params"]
        state = self.state[p]
        lr = float(state.get("lr", group["lr"]))
        eps = torch.as_tensor(group["epsilon"], dtype=p.dtype, device=p.device).expand_as(p)

        def evaluate() -> float:
            with torch.enable_grad():
                value = closure()
            return float(value)

        loss = evaluate()
        first = torch.tensor(loss)
        for _ in range(group["steps_per_call"]):
            if p.grad is None or not math.isfinite(loss):
                break
            x = p.detach().clone()
            smooth = loss - float((eps * x.abs()).sum())
            g = p.grad.detach() - eps * torch.sign(x)
            while True:
                cand = x - lr * g
                cand = torch.sign(cand) * (cand.abs() - lr * eps).clamp(min=0.0)
                p.copy_(cand)
                new = evaluate()
                d = cand - x
                bound = smooth + float((g * d).sum()) + float((d * d).sum()) / (2 * lr)
                if math.isfinite(new) and new - float((eps * cand.abs()).sum()) <= bound + 1e-12 * (1 + abs(smooth)):
                    break
                lr *= 0.5
                if lr < 1e-30:  # no decrease is representable: stay at x
                    p.copy_(x)
                    evaluate()
                    state["lr"] = group["lr"]
                    return first
            done = abs(new - loss) <= group["tol"] * (1 + abs(loss))
            loss, lr = new, lr * 1.5
            if done:
                break
        state["lr"] = lr
        return first


@dataclass
class FitResult:
    """Outcome of :func:`fit_reirl`.

    Attributes:
        theta: ``[k]`` fitted reward weights (float64).
        negative_dual: final ``-g(theta)``.
        iterations: L-BFGS iterations taken.
        converged: True when the gradient-norm/step tolerance was met before ``max_iter``.
    """

    theta: torch.Tensor
    negative_dual: float
    iterations: int
    converged: bool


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


def fit_reirl(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    theta_init: torch.Tensor | None = None,
    max_iter: int = 500,
    tol: float = 1e-10,
    l2: float = 0.0,
    optimizer: str = "lbfgs",
    steps: int = 100,
    step_size: float = 0.01,
    distributed: bool = False,
) -> FitResult:
    """Maximize the RE-IRL dual g(theta) (minimize :func:`negative_dual`) in float64.

    ``optimizer="lbfgs"`` (default): L-BFGS to convergence. ``optimizer="subgradient"``: the paper's
    plain ascent along Eq. (8) from ``theta_init`` (default 0) with ``alpha_i = +1`` at ``theta_i = 0``,
    a fixed ``step_size`` and a fixed number of ``steps`` (:class:`Eq8Subgradient`); it needs no
    bounded dual (the number of steps is the regularizer), and ``max_iter``/``tol`` are unused.
    ``optimizer="proximal"``: FISTA with exact soft thresholding of ``sum_i eps_i |theta_i|``
    (:func:`fit_reirl_proximal`, ``max_iter`` iterations at most); use it whenever ``epsilon > 0``:
    L-BFGS treats the kinks at ``theta_i = 0`` as smooth and can stall (it then warns, with its
    distance to the optimality condition, :func:`optimality_residual`). ``converged`` is then
    "the optimality residual is below ``1e-4 (1 + max |f_hat|)``".

    The objective is convex in theta (section 4.2), so the result does not depend on a seed. When the
    expert's counts lie outside the convex hull of the sampled counts (common with few samples) the dual
    is unbounded: with ``l2 = 0`` L-BFGS's line search then drives theta . f to overflow and this
    function raises ``ValueError`` (the message says so). ``l2 > 0`` (a Gaussian prior on theta, not in
    the paper; ``REIRLModule`` and the recipes use 1.0) always gives a finite, unique maximizer;
    ``epsilon > 0`` bounds it only when the separation margin is below epsilon.

    Args:
        expert_counts: ``[k]`` mean expert counts f_hat.
        sample_counts: ``[N, k]`` sampled counts.
        log_weights: ``[N]`` ln U/pi, or None for samples from U.
        epsilon: slack of constraint (3).
        theta_init: starting point (default zeros).
        max_iter: L-BFGS iterations.
        tol: tolerance on gradient and step size.
        l2: optional ``l2/2 * |theta|^2`` added to the objective (not in the paper; 0 by default).
        optimizer: ``"lbfgs"``, ``"subgradient"`` or ``"proximal"`` (:data:`OPTIMIZERS`).
        steps: number of Eq. (8) steps (subgradient only).
        step_size: fixed step size (subgradient only).
        distributed: ``sample_counts``/``log_weights`` are this rank's shard of the samples (under
            ``torchrun``, an initialized ``torch.distributed``); ``expert_counts`` is the global f_hat. The
            loss is :func:`~reirl_torch.objectives.distributed.sharded_negative_dual` and the gradients are
            averaged over ranks, so every rank takes the same L-BFGS (or subgradient) steps as one process on all the data.

    Returns:
        :class:`FitResult` (subgradient: ``iterations = steps``, ``converged = False``: a fixed
        schedule, not a convergence test).

    Example:
        >>> fe = torch.tensor([1.0, 0.0], dtype=torch.float64)
        >>> F = torch.eye(2, dtype=torch.float64)
        >>> fit_reirl(fe, F, optimizer="subgradient", steps=1, step_size=0.1).theta
        tensor([ 0.0500, -0.0500], dtype=torch.float64)
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"fit_reirl: optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    _check_fit_args(expert_counts, sample_counts, log_weights, epsilon)
    validation.check_l2(l2)
    max_iter = validation.check_int(max_iter, "max_iter", minimum=1)
    validation.check_real(tol, "tol", low=0.0)
    if theta_init is not None:
        validation.check_theta(theta_init, "theta_init", k=expert_counts.shape[0])
    dtype = torch.float64
    fe = expert_counts.detach().to(dtype)
    fs = sample_counts.detach().to(dtype)
    lw = None if log_weights is None else log_weights.detach().to(dtype)
    eps = torch.as_tensor(epsilon, dtype=dtype)
    theta = torch.zeros(fe.shape[0], dtype=dtype) if theta_init is None else theta_init.detach().to(dtype).clone()
    theta.requires_grad_(True)
    dual = sharded_negative_dual if distributed else negative_dual
    if not distributed and bool((eps > 0).any()) and theta_zero_is_optimal(fe, fs, lw, eps):
        warnings.warn(ZERO_THETA_WARNING, RuntimeWarning, stacklevel=2)
    def closure_for(opt: torch.optim.Optimizer, eps_: torch.Tensor) -> Callable[[], torch.Tensor]:
        """The loss -g(theta) (+ l2/2 |theta|^2) and its gradient, averaged over ranks when sharded."""

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = dual(theta, fe, fs, lw, eps_)
            if l2:
                loss = loss + 0.5 * l2 * (theta * theta).sum()
            loss.backward()
            if distributed:
                average_gradients([theta])
            return loss

        return closure

    if optimizer == "subgradient":
        if steps < 0 or not step_size > 0:
            raise ValueError(f"fit_reirl(subgradient): steps must be >= 0 and step_size > 0, got {steps}, {step_size}")
        eps_k = eps.expand(fe.shape).clone()
        sub = Eq8Subgradient([theta], lr=step_size, epsilon=eps_k, steps_per_call=max(int(steps), 1))
        if steps > 0:
            sub.step(closure_for(sub, eps_k))
        with torch.no_grad():
            final = float(dual(theta, fe, fs, lw, eps_k))
        return FitResult(theta=theta.detach(), negative_dual=final, iterations=int(steps), converged=False)
    if optimizer == "proximal":
        th = fit_reirl_proximal(fe, fs, lw, eps, iterations=max_iter, tol=tol, l2=l2)
        with torch.no_grad():
            final = float(dual(th, fe, fs, lw, eps))  # -g(theta), as the other optimizers report it
        residual = optimality_residual(th, fe, fs, lw, eps, l2=l2)
        return FitResult(theta=th.detach(), negative_dual=final, iterations=max_iter,
                         converged=residual <= 1e-4 * (1.0 + float(fe.abs().max())))
    opt = torch.optim.LBFGS(
        [theta], lr=1.0, max_iter=max_iter, tolerance_grad=tol, tolerance_change=tol * 1e-2,
        history_size=20, line_search_fn="strong_wolfe",
    )
    opt.step(closure_for(opt, eps))
    state = opt.state[opt._params[0]]
    iterations = int(state.get("n_iter", 0))
    with torch.no_grad():
        final = float(dual(theta, fe, fs, lw, eps))
    if not distributed and bool((eps > 0).any()):
        residual = optimality_residual(theta.detach(), fe, fs, lw, eps, l2=l2)
        if residual > 1e-3 * (1.0 + float(fe.abs().max())):
            warnings.warn(
                f"fit_reirl(optimizer='lbfgs'): with epsilon > 0 the dual has kinks at theta_i = 0 that L-BFGS "
                f"treats as smooth; it stopped {residual:.3g} away from the optimality condition of Eq. (7) "
                "(it can stall at theta = 0 when a step along -gradient crosses the kinks uphill). Use "
                "optimizer='proximal' (FISTA, exact soft thresholding) for an exact solution.",
                RuntimeWarning, stacklevel=2)
    return FitResult(theta=theta.detach(), negative_dual=final, iterations=iterations, converged=iterations < max_iter)


def fit_reirl_proximal(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.05,
    iterations: int = 300,
    tol: float = 1e-7,
    l2: float = 0.0,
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
    :func:`fit_reirl`); ``fit_reirl(optimizer="proximal")`` calls this function.

    Returns:
        ``[k]`` theta.

    Example:
        >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
        >>> theta = fit_reirl_proximal(torch.tensor([0.75, 0.25], dtype=torch.float64), F, epsilon=0.0)
        >>> torch.softmax(F @ theta, 0).round(decimals=3)
        tensor([0.7500, 0.2500], dtype=torch.float64)
    """
    _check_fit_args(expert_counts, sample_counts, log_weights, epsilon)
    iterations = validation.check_int(iterations, "iterations", minimum=1)
    validation.check_real(tol, "tol", low=0.0)
    validation.check_l2(l2)
    fhat = expert_counts.to(torch.float64)
    F = sample_counts.to(torch.float64)
    eps = torch.as_tensor(epsilon, dtype=torch.float64)

    def smooth(th: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        th = th.detach().requires_grad_(True)
        val = negative_dual(th, fhat, F, log_weights, 0.0)
        if l2:
            val = val + 0.5 * l2 * (th * th).sum()
        (g,) = torch.autograd.grad(val, th)
        return val.detach(), g

    def prox(v: torch.Tensor, step: float) -> torch.Tensor:
        return torch.sign(v) * (v.abs() - step * eps).clamp(min=0.0)

    step = 1.0 / (float(((F - F.mean(0)) ** 2).sum(1).max().clamp(min=1e-12)) + float(l2))
    step *= 64.0  # optimistic start; backtracking below shrinks it when needed
    theta = torch.zeros(F.shape[1], dtype=torch.float64)
    y, t_k = theta.clone(), 1.0
    prev_obj = math.inf
    for _ in range(iterations):
        fy, gy = smooth(y)
        while True:
            cand = prox(y - step * gy, step)
            fc, _ = smooth(cand)
            d = cand - y
            if fc <= fy + gy @ d + (d @ d) / (2 * step) + 1e-12:
                break
            step *= 0.5
        t_next = (1 + math.sqrt(1 + 4 * t_k * t_k)) / 2
        y = cand + ((t_k - 1) / t_next) * (cand - theta)
        theta, t_k = cand, t_next
        obj = float(fc + (eps * theta.abs()).sum())
        if abs(prev_obj - obj) < tol * (1 + abs(obj)):
            break
        prev_obj = obj
    return theta

