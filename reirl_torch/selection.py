"""Regularization of a RE-IRL fit chosen from held-out demonstrations (plain torch).

``P(tau | theta) ∝ Q(tau) exp(theta . f(tau))``, so the log-likelihood of a demonstration relative to Q is
``theta . f(tau) - ln Z(theta)`` with ``Z(theta) = (1/N) sum_j w_j exp(theta . f_j)`` estimated from the
samples. :func:`select_regularization` applies the declared rule:

1. split the demonstrations into K folds, and the samples into K folds as well;
2. for every setting of the grid (``l2`` x epsilon scale), fit theta on the other K - 1 folds of both
   (:func:`reirl_torch.fit.fit_reirl`, to its residual tolerance);
3. score it by the held-out demonstrations' mean ``theta . f(tau_d) - ln Z_hat_d(theta)``, where ``Z_hat_d``
   uses the held-out samples only (a theta that over-fits the sampled tail would otherwise look good,
   because ``ln Z_hat`` on the samples it was fitted to is under-estimated) *and the held-out demonstration
   itself* (:func:`held_out_log_likelihood`: ``Z_hat_d = (sum_j w_j e^{theta.f_j} + w_d e^{theta.f_d}) /
   (sum_j w_j + w_d)``, as in guided cost learning). Without the demonstration's own term, a held-out
   demonstration outside the hull of the held-out samples' counts has a score that grows without bound
   as |theta| grows toward it, and the rule drifts to the grid's smallest l2; with it, the score is at
   most ``ln((sum_j w_j + w_d) / w_d)`` (``ln(M + 1)`` for equal weights);
4. choose the simplest setting (largest ``l2``, then largest epsilon scale) whose mean is within one
   standard error of the best mean (the "one standard error" rule). The standard error is that of the
   fold-wise difference to the best setting (paired: every setting is scored on the same folds, so the
   fold-to-fold spread they share cancels); with unpaired errors the band is so wide that the rule picks
   the most regularized setting whenever the signal is weak (measured on the synthetic task of the tests). A setting any of
   whose fold fits is unbounded, unattained or unconverged is not eligible.

The rule needs no true reward and no test start, so it is legitimate in every reproduction.

Example:
    >>> import torch
    >>> g = torch.Generator().manual_seed(0)
    >>> F = torch.randn(400, 3, generator=g, dtype=torch.float64)
    >>> demos = torch.randn(20, 3, generator=g, dtype=torch.float64) * 0.5 + 0.5
    >>> table = select_regularization(demos, F, grid={"l2": [0.1, 1.0, 10.0], "epsilon_scale": [0.0]})
    >>> sorted(table["choice"]) == ["epsilon_scale", "l2", "mean", "se"]
    True
"""

from __future__ import annotations

from reirl_torch.fit import DEFAULT_FOLDS, DEFAULT_GRID, held_out_log_likelihood, select_regularization

__all__ = ["DEFAULT_GRID", "DEFAULT_FOLDS", "select_regularization", "held_out_log_likelihood"]

