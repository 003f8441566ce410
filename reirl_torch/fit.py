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
from reirl_torch.held_out import DEFAULT_FOLDS, DEFAULT_GRID, _check_groups, _folds, held_out_log_likelihood
from reirl_torch.objectives.distributed import average_gradients, sharded_negative_dual
from reirl_torch.objectives.diagnostics import RESIDUAL_TOL, FitDiagnostics, fit_diagnostics, hull_meets_epsilon_box
from reirl_torch.objectives.functional import count_scale, negative_dual, optimality_residual, theta_zero_is_optimal
from reirl_torch.optimizers import Eq8Subgradient, ProximalGradient
from reirl_torch.proximal import _check_fit_args, _fista, fit_reirl_proximal

__all__ = ["FitResult", "fit_reirl", "fit_reirl_proximal", "optimality_residual", "Eq8Subgradient", "ProximalGradient",
           "OPTIMIZERS", "DEFAULT_L2", "FitDiagnostics", "fit_diagnostics", "warn_if_untrusted",
           "DEFAULT_GRID", "DEFAULT_FOLDS", "select_regularization", "held_out_log_likelihood"]

OPTIMIZERS = ("lbfgs", "subgradient", "proximal")
"""``fit_reirl`` optimizers: ``"lbfgs"`` (converged maximizer of the dual) and ``"subgradient"`` (the
paper's Eq. (8) ascent from theta = 0 with a fixed step size and a fixed number of steps)."""
ZERO_THETA_WARNING = (
    "RE-IRL fit: theta = 0 is the optimum: every feature gap |f_hat_i - E_P f_i| at theta = 0 is within its "
    "threshold epsilon_i, so the learned reward is constant and no policy can be recovered from it. Lower "
    "epsilon (a smaller hoeffding_delta), give more demonstrations (epsilon falls as 1/sqrt(n)), or use "
    "features whose expert counts differ more from the samples'."
)
"""The warning of :func:`fit_reirl` and ``REIRLModule`` when :func:`theta_zero_is_optimal` holds."""


@dataclass
class FitResult:
    """Outcome of :func:`fit_reirl`.

    Attributes:
        theta: ``[k]`` fitted reward weights (float64).
        negative_dual: final ``-g(theta)`` (without the l2 term).
        iterations: optimizer iterations taken.
        converged: the Eq. (7) residual (relative to the counts' unit) is below the tolerance
            (``diagnostics.converged``); never "the step budget ran out" nor "theta stopped moving".
        diagnostics: :class:`~reirl_torch.objectives.diagnostics.FitDiagnostics` (bounded, residual,
            tilted ESS, max weight, status).
        selection: the held-out selection table of ``regularization="auto"`` (see
            :func:`reirl_torch.selection.select_regularization`), else None.
        l2: the prior strength of this fit (the chosen one under ``regularization="auto"``).
        epsilon: the thresholds of this fit (``[k]`` list or scalar; the chosen ones under ``"auto"``).
    """

    theta: torch.Tensor
    negative_dual: float
    iterations: int
    converged: bool
    diagnostics: FitDiagnostics | None = None
    selection: dict | None = None
    l2: float = 0.0
    epsilon: float | list[float] = 0.0

    @property
    def status(self) -> str:
        """``"ok"``, ``"unbounded"``, ``"unattained"`` or ``"unconverged"`` (:attr:`FitDiagnostics.status`)."""
        return self.diagnostics.status if self.diagnostics is not None else ("ok" if self.converged else "unconverged")



def warn_if_untrusted(diagnostics: FitDiagnostics, where: str, stacklevel: int = 3) -> None:
    """One ``RuntimeWarning`` saying what is wrong and what to change, when the fit is not a result."""
    problem = diagnostics.problem()
    if problem is not None:
        warnings.warn(f"{where}: {problem}", RuntimeWarning, stacklevel=stacklevel)


DEFAULT_L2 = 1.0
"""The library's default prior strength ``l2`` (``fit_reirl``, ``REIRLModule``, the recipes and the
reproductions): ``l2/2 |theta|^2`` keeps the dual bounded when ``f_hat`` is outside the sampled hull (few
samples, many features) at a cost of ``l2 theta`` in Eq. (7). ``regularization="auto"`` chooses it from
held-out demonstrations instead."""


def fit_reirl(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    theta_init: torch.Tensor | None = None,
    max_iter: int = 5000,
    tol: float = RESIDUAL_TOL,
    l2: float | None = None,
    optimizer: str = "lbfgs",
    steps: int = 100,
    step_size: float = 0.01,
    distributed: bool = False,
    regularization: str | None = None,
    expert_trajectory_counts: torch.Tensor | None = None,
    selection_grid: dict | None = None,
    demo_groups: torch.Tensor | None = None,
    sample_groups: torch.Tensor | None = None,
    seed: int = 0,
    warn: bool = True,
    hull_test: bool = True,
) -> FitResult:
    """Maximize the RE-IRL dual g(theta) (minimize :func:`negative_dual`) in float64, to a tolerance.

    The fit runs until the Eq. (7) optimality residual, in the counts' own unit
    (:func:`~reirl_torch.objectives.functional.optimality_residual` with ``relative=True``), is at most
    ``tol``, or until the safety cap of ``max_iter`` iterations; ``converged`` says which. It is solved on
    counts centred at ``f_hat`` and divided by their unit (:func:`~reirl_torch.objectives.functional.count_scale`),
    which leaves the dual's value unchanged and makes the fit scale-invariant: counts x 1e20 or x 1e-8 give
    the same theta up to that factor and the same verdict. Every result carries
    :func:`~reirl_torch.objectives.diagnostics.fit_diagnostics` (``bounded`` by an exact LP test, ``attained``
    by a second LP (at ``l2 = 0``: is f_hat in the relative interior of the sampled hull?), ``optimality_residual``,
    ``tilted_ess``, ``max_weight``); an unbounded, unattained or unconverged fit warns, saying what
    to change. An unbounded dual (``l2 = 0`` and ``f_hat``'s epsilon box outside the sampled hull) is
    detected before any step: theta is then ``theta_init`` (zeros), ``status == "unbounded"``, and it is not a result.

    ``optimizer="lbfgs"`` (default): L-BFGS. ``optimizer="proximal"``: FISTA with exact soft thresholding of
    ``sum_i eps_i |theta_i|`` (:func:`fit_reirl_proximal`); use it whenever ``epsilon > 0``: L-BFGS treats
    the kinks at ``theta_i = 0`` as smooth and can stall (then ``converged`` is False).
    ``optimizer="subgradient"``: the paper's plain ascent along Eq. (8) from ``theta_init`` (default 0) with
    ``alpha_i = +1`` at ``theta_i = 0``, a fixed ``step_size`` and a fixed number of ``steps``
    (:class:`Eq8Subgradient`); it is the paper's schedule, not a solver, and ``converged`` reports whether it
    happened to meet the tolerance.

    ``l2`` (a Gaussian prior on theta, not in the paper; None: :data:`DEFAULT_L2` = 1.0 for ``"lbfgs"`` and
    ``"proximal"``, 0 for ``"subgradient"``, the paper's schedule whose step count regularizes) always gives
    a finite, unique maximizer. ``regularization="auto"`` chooses ``l2`` and an epsilon scale from held-out
    demonstrations (:func:`reirl_torch.selection.select_regularization`: K-fold over the demonstrations'
    counts ``expert_trajectory_counts`` and over the samples, scored by the held-out log-likelihood
    ``theta . f(tau) - ln Z_hat(theta)``; default grid :data:`reirl_torch.selection.DEFAULT_GRID`:
    ``l2 in {0.01, 0.1, 1, 10, 100, 1000}`` x epsilon scale ``{0, 1}`` (scale 1 = the given ``epsilon``)),
    then fits all the data with the choice; the table is ``result.selection``.

    Args:
        expert_counts: ``[k]`` mean expert counts f_hat (with ``"auto"``: the mean of
            ``expert_trajectory_counts``).
        sample_counts: ``[N, k]`` sampled counts.
        log_weights: ``[N]`` ln U/pi, or None for samples from U.
        epsilon: slack of constraint (3).
        theta_init: starting point (default zeros).
        max_iter: safety cap on the iterations (L-BFGS / FISTA).
        tol: tolerance on the relative Eq. (7) residual (default :data:`RESIDUAL_TOL`).
        l2: ``l2/2 * |theta|^2`` added to the objective (None: see above).
        optimizer: ``"lbfgs"``, ``"subgradient"`` or ``"proximal"`` (:data:`OPTIMIZERS`).
        steps: number of Eq. (8) steps (subgradient only).
        step_size: fixed step size (subgradient only).
        distributed: ``sample_counts``/``log_weights`` are this rank's shard of the samples (under
            ``torchrun``, an initialized ``torch.distributed``); ``expert_counts`` is the global f_hat. The
            loss is :func:`~reirl_torch.objectives.distributed.sharded_negative_dual` and the gradients are
            averaged over ranks, so every rank takes the same L-BFGS (or subgradient) steps as one process on
            all the data. The LP test needs every sample, so ``diagnostics.bounded`` is None then.
        regularization: None (use ``l2``/``epsilon`` as given) or ``"auto"``.
        expert_trajectory_counts: ``[n, k]`` per-demonstration counts (required by ``"auto"``).
        selection_grid: ``{"l2": [...], "epsilon_scale": [...], "folds": K}`` overriding the default grid.
        demo_groups, sample_groups: ``"auto"`` only: the demonstration / sampled episode of each row of
            ``expert_trajectory_counts`` / ``sample_counts`` when those are segments, so that a fold holds
            out whole episodes (:func:`select_regularization`).
        seed: seed of the fold assignment (``"auto"`` only).
        warn: warn when the fit is not trusted.
        hull_test: with ``l2 > 0``, still run the LP for ``diagnostics.hull_feasible`` (whether the data alone
            bound the dual); the held-out rule's fold fits skip it.

    Returns:
        :class:`FitResult`.

    Example:
        >>> fe = torch.tensor([1.0, 0.0], dtype=torch.float64)
        >>> F = torch.eye(2, dtype=torch.float64)
        >>> fit_reirl(fe, F, optimizer="subgradient", steps=1, step_size=0.1, warn=False).theta
        tensor([ 0.0500, -0.0500], dtype=torch.float64)
        >>> res = fit_reirl(torch.tensor([0.75, 0.25]), F, l2=0.0)
        >>> res.converged, res.diagnostics.bounded, res.theta.round(decimals=4)
        (True, True, tensor([ 0.5493, -0.5493], dtype=torch.float64))
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"fit_reirl: optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    if regularization not in (None, "auto", "fixed"):
        raise ValueError(f"fit_reirl: regularization must be None, 'fixed' or 'auto', got {regularization!r}")
    _check_fit_args(expert_counts, sample_counts, log_weights, epsilon)
    if l2 is None:
        l2 = 0.0 if optimizer == "subgradient" else DEFAULT_L2
    validation.check_l2(l2)
    max_iter = validation.check_iterations(max_iter, "max_iter")
    validation.check_real(tol, "tol", low=0.0)
    if theta_init is not None:
        validation.check_theta(theta_init, "theta_init", k=expert_counts.shape[0])
    if regularization == "auto":
        if expert_trajectory_counts is None:
            raise ValueError("fit_reirl(regularization='auto'): pass expert_trajectory_counts, the [n, k] counts of "
                             "each demonstration (the rule holds demonstrations out).")
        if distributed:
            raise ValueError("fit_reirl(regularization='auto') needs every sample in one process; use distributed=False.")
        table = select_regularization(expert_trajectory_counts, sample_counts, log_weights, epsilon,
                                      grid=selection_grid, seed=seed, optimizer=optimizer, tol=tol, max_iter=max_iter,
                                      demo_groups=demo_groups, sample_groups=sample_groups)
        eps_c = torch.as_tensor(epsilon, dtype=torch.float64) * table["choice"]["epsilon_scale"]
        res = fit_reirl(expert_trajectory_counts.to(torch.float64).mean(0), sample_counts, log_weights, eps_c,
                        theta_init=theta_init, max_iter=max_iter, tol=tol, l2=table["choice"]["l2"],
                        optimizer="proximal" if table["choice"]["epsilon_scale"] > 0 and optimizer == "lbfgs" else optimizer,
                        steps=steps, step_size=step_size, warn=warn)
        res.selection = table
        return res
    dtype = torch.float64
    fe = expert_counts.detach().to(dtype)
    fs = sample_counts.detach().to(dtype)
    lw = None if log_weights is None else log_weights.detach().to(dtype)
    eps = torch.as_tensor(epsilon, dtype=dtype)
    k = fe.shape[0]
    eps_out: float | list[float] = float(eps) if eps.ndim == 0 else [float(e) for e in eps]
    # the fit is solved in the counts' own unit: f' = (f - f_hat) / s, theta' = s theta, eps' = eps / s,
    # l2' = l2 / s^2 (theta . f - theta . f_hat, the l1 and the l2 terms are unchanged)
    scale = count_scale(fe, fs)
    if distributed:
        s_t = torch.tensor(scale if scale != 1.0 or bool((fs != fe).any()) else 0.0, dtype=dtype)
        torch.distributed.all_reduce(s_t, op=torch.distributed.ReduceOp.MAX)
        scale = float(s_t) if float(s_t) > 0 else 1.0
    fs_n = (fs - fe) / scale
    fe_n = torch.zeros(k, dtype=dtype)
    eps_n = eps / scale
    l2_n = float(l2) / scale ** 2
    theta0 = torch.zeros(k, dtype=dtype) if theta_init is None else theta_init.detach().to(dtype) * scale

    feasible: bool | None = None

    def diagnose(th_n: torch.Tensor) -> FitDiagnostics:
        th = th_n / scale
        if distributed:
            return _sharded_diagnostics(th_n, fs_n, lw, eps_n, l2_n, tol, scale)
        return fit_diagnostics(th, fe, fs, lw, eps, l2=l2, tolerance=tol, hull_test=hull_test, hull_feasible=feasible)

    def residual(th_n: torch.Tensor) -> float:  # relative Eq. (7) residual, in the normalized unit (cheap: no LP)
        if distributed:
            return _sharded_diagnostics(th_n, fs_n, lw, eps_n, l2_n, tol, scale).optimality_residual
        return optimality_residual(th_n, fe_n, fs_n, lw, eps_n, l2=l2_n)

    def result(th_n: torch.Tensor, iterations: int, diag: FitDiagnostics) -> FitResult:
        th = (th_n / scale).detach()
        with torch.no_grad():
            final = float(dual(th_n.detach(), fe_n, fs_n, lw, eps_n))  # -g(theta): invariant to the change of unit
        if warn:
            warn_if_untrusted(diag, f"fit_reirl(optimizer={optimizer!r})", stacklevel=4)
        return FitResult(theta=th, negative_dual=final, iterations=iterations, converged=diag.converged,
                         diagnostics=diag, l2=float(l2), epsilon=eps_out)

    dual = sharded_negative_dual if distributed else negative_dual
    if not distributed and bool((eps > 0).any()) and theta_zero_is_optimal(fe, fs, lw, eps):
        warnings.warn(ZERO_THETA_WARNING, RuntimeWarning, stacklevel=2)
    if optimizer != "subgradient" and not distributed and not l2 > 0:
        feasible = hull_meets_epsilon_box(fe, fs, lw, eps)
        if not feasible:
            return result(theta0, 0, diagnose(theta0))  # unbounded: no step is a result (the warning says so)
    theta = theta0.clone().requires_grad_(True)

    def closure_for(opt: torch.optim.Optimizer, eps_: torch.Tensor) -> Callable[[], torch.Tensor]:
        """The loss -g(theta) (+ l2/2 |theta|^2) and its gradient, averaged over ranks when sharded."""

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = dual(theta, fe_n, fs_n, lw, eps_)
            if l2_n:
                loss = loss + 0.5 * l2_n * (theta * theta).sum()
            loss.backward()
            if distributed:
                average_gradients([theta])
            return loss

        return closure

    if optimizer == "subgradient":
        if steps < 0 or not step_size > 0:
            raise ValueError(f"fit_reirl(subgradient): steps must be >= 0 and step_size > 0, got {steps}, {step_size}")
        # the paper's schedule is stated in the original unit: a step of step_size on theta is step_size * s^2
        # on theta' (the gradient in theta' is 1/s of the one in theta)
        eps_k = eps_n.expand(fe.shape).clone()
        sub = Eq8Subgradient([theta], lr=step_size * scale ** 2, epsilon=eps_k, steps_per_call=max(int(steps), 1))
        if steps > 0:
            sub.step(closure_for(sub, eps_k))
        th = theta.detach()
        return result(th, int(steps), diagnose(th))
    if optimizer == "proximal":
        th, iters = _fista(fe_n, fs_n, lw, eps_n, l2_n, theta0, max_iter, tol, distributed=distributed,
                           residual_fn=residual)
        return result(th, iters, diagnose(th))
    opt = torch.optim.LBFGS(
        [theta], lr=1.0, max_iter=LBFGS_CHUNK, tolerance_grad=1e-3 * tol, tolerance_change=1e-16,
        history_size=20, line_search_fn="strong_wolfe",
    )
    closure = closure_for(opt, eps_n)
    iterations, r, best, stalled = 0, residual(theta.detach()), math.inf, 0
    while r > tol and iterations < max_iter:
        opt.param_groups[0]["max_iter"] = min(LBFGS_CHUNK, max_iter - iterations)
        opt.step(closure)
        done = int(opt.state[opt._params[0]].get("n_iter", 0))
        progressed = done > iterations
        iterations = done
        r = residual(theta.detach())
        stalled = stalled + 1 if r > 0.5 * best else 0
        best = min(best, r)
        if not progressed or stalled >= 4:
            break  # L-BFGS cannot move, or no longer reduces the residual (e.g. at the kinks of epsilon > 0)
    th = theta.detach()
    if r > tol and bool((eps_n > 0).any()) and iterations < max_iter:
        # L-BFGS treats the kinks at theta_i = 0 as smooth and stalls near them: finish with the exact prox
        th, more = _fista(fe_n, fs_n, lw, eps_n, l2_n, th, max_iter - iterations, tol, distributed=distributed,
                          residual_fn=residual)
        iterations += more
    return result(th, iterations, diagnose(th))


LBFGS_CHUNK = 25
"""L-BFGS iterations between two checks of the residual in :func:`fit_reirl`."""


def _sharded_diagnostics(th_n, fs_n, lw, eps_n, l2_n, tol, scale) -> FitDiagnostics:
    """Residual (from the rank-averaged gradient of the smooth part) and ESS of the global tilted distribution;
    the LP needs every sample, so ``bounded`` is None."""
    th = th_n.detach().clone().requires_grad_(True)
    loss = sharded_negative_dual(th, torch.zeros_like(th), fs_n, lw, 0.0) + 0.5 * l2_n * (th * th).sum()
    loss.backward()
    average_gradients([th])
    r = -th.grad.detach()
    e = torch.as_tensor(eps_n, dtype=r.dtype).expand_as(r)
    t = th.detach()
    viol = torch.where(t != 0, (r - e * torch.sign(t)).abs(), (r.abs() - e).clamp(min=0.0))
    residual = float(viol.max())  # already in the counts' unit
    logits = fs_n @ t + (0.0 if lw is None else lw)
    stats = torch.stack([torch.logsumexp(logits, 0), torch.logsumexp(2 * logits, 0), logits.max(),
                         torch.tensor(float(fs_n.shape[0]), dtype=logits.dtype)])
    gathered = [torch.empty_like(stats) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(gathered, stats)
    G = torch.stack(gathered)
    lz, lz2 = torch.logsumexp(G[:, 0], 0), torch.logsumexp(G[:, 1], 0)
    return FitDiagnostics(bounded=None, hull_feasible=None, optimality_residual=residual, tolerance=float(tol),
                          converged=residual <= tol, tilted_ess=float(torch.exp(2 * lz - lz2)),
                          max_weight=float(torch.exp(G[:, 2].max() - lz)), num_samples=int(G[:, 3].sum()),
                          theta_norm=float(t.norm() / scale))



# ------------------------------------------------------------------------------------------------------------
# Regularization chosen from held-out demonstrations (``regularization="auto"``). It lives here, next to
# ``fit_reirl``, because each calls the other (the rule fits every fold with ``fit_reirl``); what it scores
# and splits is :mod:`reirl_torch.held_out`, and its public home is :mod:`reirl_torch.selection` (the rule's
# description is there).


def select_regularization(
    demo_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    demo_log_weights: torch.Tensor | None = None,
    demo_groups: torch.Tensor | None = None,
    sample_groups: torch.Tensor | None = None,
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
        demo_groups: ``[n]`` integer ids: rows with the same id are held out together. When the dual's
            trajectories are segments (``Trajectories.segments``), pass each segment's demonstration (the
            ``return_source`` index): segments of one demonstration are not independent, and a fold that
            holds out some of them while fitting on the others scores the fit on data it has seen. Folds
            are then dealt over demonstrations, and K is at most their number.
        sample_groups: ``[N]`` the same for the samples (the sampled episode of each segment).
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
        (``l2``, ``epsilon_scale``, ``mean``, ``se``), and ``best_at_grid_edge``: ``"smallest l2"`` when the best
        mean is at the grid's smallest l2 (the held-out score may still rise below it: the data do not bound
        the fit there, e.g. when every demonstration sits on a face of the samples' hull), ``"largest l2"``
        at its largest, else None.

    Raises:
        ValueError: fewer than 2 demonstrations or fewer samples than folds, or no eligible setting.
    """
    validation.check_tensor(demo_counts, "demo_counts")
    validation.check_tensor(sample_counts, "sample_counts")
    if demo_counts.ndim != 2 or sample_counts.ndim != 2 or demo_counts.shape[1] != sample_counts.shape[1]:
        raise ValueError(f"select_regularization: demo_counts must be [n, k] and sample_counts [N, k] with the same k, "
                         f"got {tuple(demo_counts.shape)} and {tuple(sample_counts.shape)}.")
    grid = {**DEFAULT_GRID, **(grid or {})}
    n, N = demo_counts.shape[0], sample_counts.shape[0]
    demo_groups = _check_groups(demo_groups, n, "demo_groups", "demonstration")
    sample_groups = _check_groups(sample_groups, N, "sample_groups", "sampled episode")
    n_units = n if demo_groups is None else int(torch.unique(demo_groups).numel())
    N_units = N if sample_groups is None else int(torch.unique(sample_groups).numel())
    K = int(folds or grid.get("folds") or DEFAULT_FOLDS)
    K = min(K, n_units)
    if K < 2:
        raise ValueError(f"regularization='auto' holds demonstrations out: it needs at least 2 demonstrations, got {n_units}"
                         f"{'' if demo_groups is None else f' (demo_groups has {n_units} distinct ids over {n} rows)'}; "
                         "give more demonstrations or set l2 by hand (regularization=None).")
    if N_units < K:
        raise ValueError(f"regularization='auto' splits the samples into {K} folds: it needs at least {K} sampled "
                         f"trajectories, got {N_units}"
                         f"{'' if sample_groups is None else f' (sample_groups has {N_units} distinct ids over {N} rows)'}; "
                         "sample more or set l2 by hand.")
    l2s = [validation.check_l2(float(v)) for v in grid["l2"]]
    eps = torch.as_tensor(epsilon, dtype=torch.float64)
    scales = [float(v) for v in grid["epsilon_scale"]] if bool((eps > 0).any()) else [0.0]
    if not l2s or not scales:
        raise ValueError(f"select_regularization: the grid must list at least one l2 and one epsilon_scale, got {grid}.")
    gen = torch.Generator().manual_seed(int(seed))
    demo_folds, sample_folds = _folds(n, K, gen, demo_groups), _folds(N, K, gen, sample_groups)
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
        "rule": f"{K}-fold over demonstrations and samples{'' if demo_groups is None and sample_groups is None else ' (whole groups per fold)'}; score = mean held-out theta.f(tau_d) - ln Z_hat_d(theta), "
                "Z_hat_d over the held-out samples and the held-out demonstration itself; choice = largest l2 (then epsilon scale) within one paired standard error of the best mean",
        "folds": K,
        "seed": int(seed),
        "grid": rows,
        "best": pick(best),
        "choice": pick(choice),
        "best_at_grid_edge": ("smallest l2" if best["l2"] == min(l2s) and len(set(l2s)) > 1 else
                              "largest l2" if best["l2"] == max(l2s) and len(set(l2s)) > 1 else None),
    }
