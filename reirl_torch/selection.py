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
   whose fold fits is unbounded or unconverged is not eligible.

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

import math

import torch

from reirl_torch import validation

__all__ = ["DEFAULT_GRID", "DEFAULT_FOLDS", "select_regularization", "held_out_log_likelihood"]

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


def _folds(n: int, k: int, generator: torch.Generator) -> list[torch.Tensor]:
    perm = torch.randperm(n, generator=generator)
    return [perm[i::k] for i in range(k)]


def select_regularization(
    demo_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    demo_log_weights: torch.Tensor | None = None,
    grid: dict | None = None,
    folds: int | None = None,
    seed: int = 0,
    optimizer: str = "lbfgs",
    tol: float | None = None,
    max_iter: int = 5000,
) -> dict:
    """The K-fold held-out rule of the module docstring over ``grid`` (default :data:`DEFAULT_GRID`).

    Args:
        demo_counts: ``[n, k]`` counts of each demonstration (n >= 2).
        sample_counts: ``[N, k]`` sampled counts (N >= K).
        log_weights: ``[N]`` ln U/pi, or None.
        epsilon: the thresholds the epsilon scale multiplies (scalar or ``[k]``).
        demo_log_weights: ``[n]`` ln U/pi of each demonstration under the sampler, when the sampler can
            score them; None means ``w_d = 1`` when ``log_weights`` is None (samples from U) and the mean
            sample weight otherwise (:func:`held_out_log_likelihood`).
        grid: ``{"l2": [...], "epsilon_scale": [...]}`` (and optionally ``"folds"``).
        folds: K (default ``grid["folds"]`` or :data:`DEFAULT_FOLDS`, at most n).
        seed: seed of the fold assignment (the same seed gives the same table).
        optimizer: ``fit_reirl``'s optimizer (``"proximal"`` is used where the epsilon scale is > 0).
        tol: residual tolerance of the fold fits (default ``fit_reirl``'s).
        max_iter: iteration cap of the fold fits.

    Returns:
        A JSON-able table: ``rule``, ``folds``, ``seed``, ``grid`` (one row per setting: ``l2``,
        ``epsilon_scale``, ``mean``, ``se``, ``fold_scores``, ``eligible``, ``se_of_difference_to_best``),
        ``best`` and ``choice``
        (``l2``, ``epsilon_scale``, ``mean``, ``se``).

    Raises:
        ValueError: fewer than 2 demonstrations or fewer samples than folds, or no eligible setting.
    """
    from reirl_torch.fit import fit_reirl

    validation.check_tensor(demo_counts, "demo_counts")
    validation.check_tensor(sample_counts, "sample_counts")
    if demo_counts.ndim != 2 or sample_counts.ndim != 2 or demo_counts.shape[1] != sample_counts.shape[1]:
        raise ValueError(f"select_regularization: demo_counts must be [n, k] and sample_counts [N, k] with the same k, "
                         f"got {tuple(demo_counts.shape)} and {tuple(sample_counts.shape)}.")
    grid = {**DEFAULT_GRID, **(grid or {})}
    n, N = demo_counts.shape[0], sample_counts.shape[0]
    K = int(folds or grid.get("folds") or DEFAULT_FOLDS)
    K = min(K, n)
    if K < 2:
        raise ValueError(f"regularization='auto' holds demonstrations out: it needs at least 2 demonstrations, got {n}; "
                         "give more demonstrations or set l2 by hand (regularization=None).")
    if N < K:
        raise ValueError(f"regularization='auto' splits the samples into {K} folds: it needs at least {K} sampled "
                         f"trajectories, got {N}; sample more or set l2 by hand.")
    l2s = [validation.check_l2(float(v)) for v in grid["l2"]]
    eps = torch.as_tensor(epsilon, dtype=torch.float64)
    scales = [float(v) for v in grid["epsilon_scale"]] if bool((eps > 0).any()) else [0.0]
    if not l2s or not scales:
        raise ValueError(f"select_regularization: the grid must list at least one l2 and one epsilon_scale, got {grid}.")
    gen = torch.Generator().manual_seed(int(seed))
    demo_folds, sample_folds = _folds(n, K, gen), _folds(N, K, gen)
    D = demo_counts.detach().to(torch.float64)
    F = sample_counts.detach().to(torch.float64)
    lw = None if log_weights is None else log_weights.detach().to(torch.float64)
    if demo_log_weights is not None:
        validation.check_tensor(demo_log_weights, "demo_log_weights")
        if demo_log_weights.shape != (n,):
            raise ValueError(f"select_regularization: demo_log_weights must be [n] = [{n}] (ln U/pi of each demonstration), "
                             f"got {tuple(demo_log_weights.shape)}; pass one value per demonstration or None.")
    lw_d = None if demo_log_weights is None else demo_log_weights.detach().to(torch.float64)
    rows = []
    for l2 in l2s:
        for scale in scales:
            scores, eligible = [], True
            for i in range(K):
                d_in = torch.cat([demo_folds[j] for j in range(K) if j != i])
                s_in = torch.cat([sample_folds[j] for j in range(K) if j != i])
                s_out = sample_folds[i]
                opt = "proximal" if scale > 0 and optimizer == "lbfgs" else optimizer
                kw = {} if tol is None else {"tol": tol}
                res = fit_reirl(D[d_in].mean(0), F[s_in], None if lw is None else lw[s_in], eps * scale, l2=l2,
                                optimizer=opt, max_iter=max_iter, warn=False, hull_test=False, **kw)
                eligible = eligible and res.status == "ok"
                ll = held_out_log_likelihood(res.theta, D[demo_folds[i]], F[s_out], None if lw is None else lw[s_out],
                                             None if lw_d is None else lw_d[demo_folds[i]])
                scores.append(float(ll.mean()))
            t = torch.tensor(scores, dtype=torch.float64)
            mean = float(t.mean())
            se = float(t.std(unbiased=True) / math.sqrt(K)) if K > 1 else 0.0
            rows.append({"l2": l2, "epsilon_scale": scale, "mean": mean if math.isfinite(mean) else None,
                         "se": se if math.isfinite(se) else None, "fold_scores": scores, "eligible": bool(eligible and math.isfinite(mean))})
    ok = [r for r in rows if r["eligible"]]
    if not ok:
        raise ValueError("regularization='auto': no setting of the grid gave a bounded, converged fit on every fold "
                         f"(grid {grid}); widen the grid (larger l2) or sample more trajectories.")
    best = max(ok, key=lambda r: r["mean"])

    def paired_se(r: dict) -> float:  # standard error of the fold-wise difference to the best setting
        d = torch.tensor(best["fold_scores"], dtype=torch.float64) - torch.tensor(r["fold_scores"], dtype=torch.float64)
        return float(d.std(unbiased=True) / math.sqrt(K))

    for r in rows:
        r["se_of_difference_to_best"] = paired_se(r) if r["eligible"] else None
    within = [r for r in ok if best["mean"] - r["mean"] <= r["se_of_difference_to_best"]]
    choice = max(within, key=lambda r: (r["l2"], r["epsilon_scale"]))
    pick = lambda r: {"l2": r["l2"], "epsilon_scale": r["epsilon_scale"], "mean": r["mean"], "se": r["se"]}  # noqa: E731
    return {
        "rule": f"{K}-fold over demonstrations and samples; score = mean held-out theta.f(tau_d) - ln Z_hat_d(theta), "
                "Z_hat_d over the held-out samples and the held-out demonstration itself; choice = largest l2 (then epsilon scale) within one paired standard error of the best mean",
        "folds": K,
        "seed": int(seed),
        "grid": rows,
        "best": pick(best),
        "choice": pick(choice),
    }
