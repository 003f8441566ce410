"""The two ``torch.optim`` optimizers of the RE-IRL dual that plain torch lacks: the paper's Eq. (8)
subgradient ascent with its kink convention at ``theta_i = 0``, and a proximal-gradient step that handles
``sum_i eps_i |theta_i|`` exactly. ``fit_reirl`` and ``REIRLModule`` both step them.

Example:
    >>> theta = torch.zeros(2, requires_grad=True)
    >>> opt = Eq8Subgradient([theta], lr=0.1)
    >>> opt.defaults["lr"]
    0.1
"""

from __future__ import annotations

import math

import torch

from reirl_torch.objectives.functional import optimality_residual  # noqa: F401 - the docstring examples

__all__ = ["Eq8Subgradient", "ProximalGradient"]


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
