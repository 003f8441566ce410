"""What the held-out rule of ``regularization="auto"`` scores and splits: the declared grid and number of
folds, the held-out log-likelihood of a demonstration (its own term in the normalizer), and the folds
(whole groups kept together). The rule itself, which fits every fold, is
:func:`reirl_torch.selection.select_regularization` (described there).

Example:
    >>> held_out_log_likelihood(torch.zeros(2), torch.eye(2), torch.eye(2)).tolist()
    [0.0, 0.0]
"""

from __future__ import annotations

import math  # noqa: F401 - the docstring examples

import torch

__all__ = ["DEFAULT_GRID", "DEFAULT_FOLDS", "held_out_log_likelihood"]

DEFAULT_GRID: dict[str, list[float]] = {
    "l2": [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0],
    "epsilon_scale": [0.0, 1.0],
}
"""The declared grid of ``regularization="auto"``: ``l2`` over six decades (the prior ``l2/2 |theta|^2``;
1000 is where ball-in-a-cup's hand-tuned optimum was measured, 0.01 is close to the unregularized dual)
times an epsilon scale (0: no slack; 1: the thresholds the user gave, e.g. Hoeffding's). When the given
epsilon is 0 the scale is moot and only 0 is tried."""

DEFAULT_FOLDS = 5
"""K of the K-fold rule (fewer when there are fewer demonstrations)."""


def held_out_log_likelihood(theta: torch.Tensor, demo_counts: torch.Tensor, sample_counts: torch.Tensor,
                            log_weights: torch.Tensor | None = None, demo_log_weights: torch.Tensor | None = None,
                            *, demo_in_normalizer: bool = True) -> torch.Tensor:
    """``theta . f(tau_d) - ln Z_hat_d(theta)`` for each demonstration d, ``[n]``.

    With ``demo_in_normalizer=True`` (the rule's score) demonstration d is one of the background samples
    of its own normalizer, as in guided cost learning and noise-contrastive estimation:

        ``Z_hat_d(theta) = (sum_j w_j exp(theta . f_j) + w_d exp(theta . f_d)) / (sum_j w_j + w_d)``

    over the given (held-out) samples j = 1..M, computed with ``logsumexp``. ``w_j = U/pi`` of sample j
    (``exp(log_weights)``, 1 when None: samples from U). ``w_d`` is the demonstration's own ``U/pi``:
    ``exp(demo_log_weights)`` when the sampler's log-probability of the demonstration is known; when
    ``log_weights`` is None the sampler is U itself, so ``w_d = 1`` exactly; otherwise (a sampler pi that
    cannot score the demonstration) ``w_d`` is the mean sample weight ``(1/M) sum_j w_j`` (the weight an
    average sample carries, so the demonstration counts as one more of the M samples). Because the
    demonstration's own term is in ``Z_hat_d``, the score is at most ``ln((sum_j w_j + w_d) / w_d)``
    (``ln(M + 1)`` with the mean weight) for every theta, including a demonstration outside the hull of
    the samples' counts, where the plain estimate lets the score grow without bound along the separating
    direction. As M grows the added term's share vanishes, so the estimate stays consistent.

    With ``demo_in_normalizer=False`` it is the plain estimate ``ln Z_hat = logsumexp_j(theta . f_j + ln w_j)
    - ln M`` of earlier versions (unbounded above when ``f_d`` is outside the samples' hull); it is kept for
    comparison.

    Example:
        >>> held_out_log_likelihood(torch.zeros(2), torch.eye(2), torch.eye(2))
        tensor([0., 0.], dtype=torch.float64)
        >>> far = torch.tensor([[1.5, -0.5]])
        >>> held_out_log_likelihood(torch.tensor([100.0, -100.0]), far, torch.eye(2), demo_in_normalizer=False)
        tensor([100.6931], dtype=torch.float64)
        >>> float(held_out_log_likelihood(torch.tensor([100.0, -100.0]), far, torch.eye(2))) <= math.log(3)
        True
    """
    th = theta.detach().to(torch.float64)
    F = sample_counts.to(torch.float64)
    M = F.shape[0]
    lw = torch.zeros(M, dtype=torch.float64) if log_weights is None else log_weights.detach().to(torch.float64)
    logits = F @ th + lw
    theta_f_d = demo_counts.to(torch.float64) @ th
    if not demo_in_normalizer:
        return theta_f_d - (torch.logsumexp(logits, 0) - math.log(M))
    if demo_log_weights is not None:
        lw_d = demo_log_weights.detach().to(torch.float64).expand_as(theta_f_d)
    elif log_weights is None:
        lw_d = torch.zeros_like(theta_f_d)
    else:
        lw_d = torch.full_like(theta_f_d, float(torch.logsumexp(lw, 0) - math.log(M)))
    log_sum_w = torch.logsumexp(lw, 0)
    log_num = torch.logaddexp(torch.logsumexp(logits, 0).expand_as(theta_f_d), theta_f_d + lw_d)
    log_den = torch.logaddexp(log_sum_w.expand_as(lw_d), lw_d)
    return theta_f_d - (log_num - log_den)


def _folds(n: int, k: int, generator: torch.Generator, groups: torch.Tensor | None = None) -> list[torch.Tensor]:
    """K folds of ``range(n)``; with ``groups`` (``[n]`` ids), whole groups are dealt out, so every row of a group
    lands in the same fold (with ``groups = arange(n)`` the folds are exactly the ungrouped ones)."""
    if groups is None:
        perm = torch.randperm(n, generator=generator)
        return [perm[i::k] for i in range(k)]
    ids, inverse = torch.unique(groups, return_inverse=True)
    perm = torch.randperm(len(ids), generator=generator)
    members = [torch.nonzero(inverse == g).flatten() for g in range(len(ids))]
    return [torch.cat([members[int(g)] for g in perm[i::k]]) for i in range(k)]


def _check_groups(groups: torch.Tensor | None, rows: int, name: str, what: str) -> torch.Tensor | None:
    if groups is None:
        return None
    groups = torch.as_tensor(groups)
    if groups.shape != (rows,) or groups.is_floating_point() or groups.is_complex():
        raise ValueError(f"select_regularization: {name} must be an integer tensor of shape [{rows}] (the {what} each "
                         f"row belongs to, e.g. the source index of Trajectories.segments(L, return_source=True)), got "
                         f"{groups.dtype} of shape {tuple(groups.shape)}; pass one id per row or None.")
    return groups
