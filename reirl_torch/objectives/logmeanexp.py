"""ln Z(theta) of section 4.3 and its gradient in one pass over the sampled counts (an online logsumexp).

``ln Z(theta) = ln (1/N) sum_j exp(theta . f^tau_j + ln w_j)``; its gradient in theta is the tilted mean
``E_P[f] = sum_j P_j f^tau_j`` (Eq. (8)'s second term). Autograd computes the two with two reads of the
``[N, k]`` counts (``counts @ theta`` forward, ``p @ counts`` backward). :func:`log_mean_exp_tilt` reads
each chunk of rows once while it is in cache: it forms the chunk's logits, folds them into a running
maximum ``m``, a running sum ``s = sum exp(l - m)`` and a running weighted sum ``a = sum exp(l - m) f``
(both rescaled by ``exp(m_old - m_new)`` when the maximum moves), so ``ln Z = m + ln s - ln N`` and
``E_P[f] = a / s`` come out of the same pass; the backward only scales the saved gradient. The sums
are accumulated in float64 whatever the counts' dtype.

It is what :func:`reirl_torch.objectives.negative_dual` uses for large N when theta needs a gradient and the
counts do not (``tests/test_objectives_logmeanexp.py`` checks values and gradients against the two-read
path). A second derivative (``create_graph=True``) is taken through autograd's own ops on the saved inputs:
exact, at the two-read cost.

Example:
    >>> import torch
    >>> theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    >>> counts = torch.eye(2, dtype=torch.float64)
    >>> log_z, finite = log_mean_exp_tilt(theta, counts, None, chunk_rows=1)
    >>> log_z.backward(); round(log_z.item(), 6), theta.grad.tolist(), finite
    (0.0, [0.5, 0.5], True)
"""

from __future__ import annotations

import math

import torch
from torch.autograd.function import once_differentiable

__all__ = ["log_mean_exp_tilt", "CHUNK_ROWS"]

CHUNK_ROWS = 4096
"""Rows per chunk: 4096 x 290 float32 counts are 4.75 MB, about what a core's share of cache holds."""


class _LogMeanExpTilt(torch.autograd.Function):
    @staticmethod
    def forward(ctx, theta: torch.Tensor, counts: torch.Tensor, log_weights: torch.Tensor | None,  # type: ignore[override]
                chunk_rows: int, flags: list) -> torch.Tensor:
        n = counts.shape[0]
        mm = counts.dtype
        th = theta.detach().to(mm)
        acc_dtype = torch.float64
        m = torch.tensor(-math.inf, dtype=acc_dtype, device=counts.device)
        s = torch.zeros((), dtype=acc_dtype, device=counts.device)
        a = torch.zeros(counts.shape[1], dtype=acc_dtype, device=counts.device)
        logits = torch.empty(n, dtype=theta.dtype, device=counts.device)
        finite = True
        for lo in range(0, n, chunk_rows):
            c = counts[lo : lo + chunk_rows]
            lc = (c @ th).to(theta.dtype)
            finite = finite and bool(torch.isfinite(lc).all())
            if log_weights is not None:
                lc = lc + log_weights[lo : lo + chunk_rows].to(lc.dtype)
            logits[lo : lo + chunk_rows] = lc
            l64 = lc.to(acc_dtype)
            m_new = torch.maximum(m, l64.max())
            if not bool(torch.isfinite(m_new)):  # every logit so far is -inf (zero weight): nothing to add yet
                continue
            rescale = torch.exp(m - m_new)
            e = torch.exp(l64 - m_new)
            s = s * rescale + e.sum()
            a = a * rescale + (e.to(mm) @ c).to(acc_dtype)
            m = m_new
        flags.append(finite)
        lse = m + torch.log(s)
        ctx.save_for_backward((a / s).to(theta.dtype), logits, lse.to(theta.dtype), theta, counts,
                              log_weights if log_weights is not None else torch.empty(0))
        ctx.has_log_weights = log_weights is not None
        return (lse - math.log(n)).to(theta.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        mean_f, logits, lse, theta, counts, log_weights = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: the gradient recomputed with autograd ops, differentiable
            lw = log_weights if ctx.has_log_weights else None
            p = torch.softmax(_plain_logits(theta, counts, lw), 0)
            g_theta = grad * (p.to(counts.dtype) @ counts).to(theta.dtype)
            g_lw = grad * p if ctx.has_log_weights else None
            return g_theta, None, g_lw, None, None
        return _saved_grads(ctx, grad, mean_f, logits, lse)


def _plain_logits(theta: torch.Tensor, counts: torch.Tensor, log_weights: torch.Tensor | None) -> torch.Tensor:
    logits = (counts @ theta.to(counts.dtype)).to(theta.dtype)
    return logits if log_weights is None else logits + log_weights.to(logits.dtype)


@once_differentiable
def _saved_grads(ctx, grad, mean_f, logits, lse):  # noqa: ANN001, ANN202
    g_theta = grad * mean_f if ctx.needs_input_grad[0] else None
    g_lw = grad * torch.exp(logits - lse) if ctx.has_log_weights and ctx.needs_input_grad[2] else None
    return g_theta, None, g_lw, None, None


def log_mean_exp_tilt(theta: torch.Tensor, counts: torch.Tensor, log_weights: torch.Tensor | None,
                      chunk_rows: int = CHUNK_ROWS) -> tuple[torch.Tensor, bool]:
    """``(ln (1/N) sum_j exp(theta . f_j + ln w_j), whether every theta . f_j was finite)``, one pass over ``counts``.

    The first value is differentiable in ``theta`` (and ``log_weights``), with the gradient formed during the
    pass; ``counts`` gets none (call it only when they need none). The flag is False when some
    ``theta . f_j`` (before ``ln w_j``) is inf or NaN; the caller raises then (the value is not usable).

    Example:
        >>> log_mean_exp_tilt(torch.tensor([1.0]), torch.tensor([[0.0], [0.0]]), None)[0].item()
        0.0
    """
    flags: list = []
    out = _LogMeanExpTilt.apply(theta, counts, log_weights, int(chunk_rows), flags)
    return out, flags[0]
