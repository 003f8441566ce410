"""Whether a RE-IRL fit can be trusted: bounded dual, Eq. (7) residual, tilted ESS (plain torch + scipy).

One function, :func:`fit_diagnostics`, is called by :func:`reirl_torch.fit.fit_reirl`, by
``REIRLModule`` (``reirl fit`` prints it) and by every ``reirl reproduce`` record. It reports

* ``bounded``: the dual g(theta) (6) is bounded above. With ``l2 = 0`` that holds if and only if the
  epsilon-box around f_hat meets the convex hull of the sampled counts with ``w_j > 0``: some ``lambda >= 0``,
  ``sum_j lambda_j = 1`` has ``|f_hat_i - sum_j lambda_j f_ji| <= eps_i`` for every i. This is decided
  exactly by a linear feasibility problem (:func:`hull_meets_epsilon_box`, HiGHS), never by watching
  ``|theta|``. With ``l2 > 0`` the dual is always bounded (``hull_feasible`` still says whether the data
  alone bound it).
* ``attained``: the bounded dual's supremum is reached at a finite theta. With ``l2 > 0`` always. With
  ``l2 = 0`` and ``epsilon = 0`` if and only if f_hat lies in the *relative interior* of that hull (some
  ``lambda_j > 0`` for every distinct sampled count); on the hull's boundary (e.g. an expert that never reaches
  a state every sampler reaches sometimes: f_hat_i equals the sampled minimum) the supremum is approached only
  as ``|theta| -> infinity`` along the face's normal, so the fitted theta is wherever the optimizer met its
  tolerance, not a quantity of the data. Decided by a second LP (:func:`hull_relative_interior_margin`). With
  ``epsilon > 0`` the same LP is a sufficient test only, and ``attained`` is None where it does not pass.
* ``optimality_residual``: Eq. (7)'s violation at theta in the counts' own unit
  (:func:`~reirl_torch.objectives.functional.optimality_residual` with ``relative=True``), and
  ``converged``: that residual is ``<= tolerance`` (:data:`RESIDUAL_TOL` by default).
* ``tilted_ess`` / ``max_weight``: Kish effective sample size and largest self-normalized weight of the
  fitted distribution ``p_j ∝ w_j exp(theta . f_j)``; an ESS of ~1 means ln Z rests on one trajectory.

Example:
    >>> import torch
    >>> F = torch.eye(2, dtype=torch.float64)
    >>> d = fit_diagnostics(torch.zeros(2, dtype=torch.float64), torch.tensor([1.5, -0.5]), F)
    >>> d.bounded, d.converged, d.status        # f_hat = (1.5, -0.5) lies outside the segment [e1, e2]
    (False, False, 'unbounded')
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

from reirl_torch.objectives.functional import (
    count_scale,
    effective_sample_size,
    normalized_log_weights,
    optimality_residual,
)

__all__ = ["RESIDUAL_TOL", "FitDiagnostics", "fit_diagnostics", "hull_meets_epsilon_box", "hull_relative_interior_margin",
           "INTERIOR_TOL", "HULL_LP_TIME_LIMIT", "FIT_STATUSES", "TILTED_ESS_FLOOR"]

RESIDUAL_TOL = 1e-6
"""Default tolerance on the relative Eq. (7) residual (``optimality_residual / count_scale``): a fit is
``converged`` when its residual is at most this. 1e-6 of the counts' unit is far below any sampling
error of ``f_hat`` (which is ``O(1/sqrt(n))`` of it) and reachable in float64 by L-BFGS/FISTA."""

TILTED_ESS_FLOOR = 0.05
"""A trusted fit whose tilted ESS is below this fraction of N gets the verdict ``"ok, low ESS"``
(:meth:`FitDiagnostics.verdict`). The same 5% as ``REIRLModule``'s training-time ESS report: below it, the
fitted distribution's expectations and ln Z rest on a handful of the N trajectories (an ESS of 1: on one)."""

FIT_STATUSES = ("ok", "unbounded", "unattained", "unconverged")
"""``FitDiagnostics.status``: a record whose status is not ``"ok"`` is a failed fit, not a result."""


@dataclass(frozen=True)
class FitDiagnostics:
    """Trust diagnostics of one RE-IRL fit (see the module docstring).

    Attributes:
        bounded: the dual (with its l2 term) is bounded above; None when not tested (sharded samples).
        hull_feasible: the epsilon-box around f_hat meets the hull of the counts with w_j > 0 (the data alone
            bound the dual); None when not tested.
        attained: the dual's supremum is reached at a finite theta (True whenever ``l2 > 0``); False when
            f_hat lies on the boundary of the sampled hull (``l2 = epsilon = 0``); None when not decided.
        optimality_residual: Eq. (7) residual divided by ``count_scale`` (scale-invariant).
        tolerance: the tolerance ``converged`` was decided with.
        converged: ``optimality_residual <= tolerance``.
        tilted_ess: Kish ESS of ``p_j ∝ w_j exp(theta . f_j)``.
        max_weight: ``max_j p_j``.
        num_samples: N.
        theta_norm: ``|theta|_2``.
    """

    bounded: bool | None
    hull_feasible: bool | None
    optimality_residual: float
    tolerance: float
    converged: bool
    tilted_ess: float
    max_weight: float
    num_samples: int
    theta_norm: float
    attained: bool | None = None

    @property
    def status(self) -> str:
        """``"unbounded"`` (bounded is False), else ``"unattained"`` (attained is False), else ``"unconverged"``
        (not converged), else ``"ok"``."""
        if self.bounded is False:
            return "unbounded"
        if self.attained is False:
            return "unattained"
        return "ok" if self.converged else "unconverged"

    @property
    def trusted(self) -> bool:
        """The fit is a result: bounded (or untested) and converged."""
        return self.status == "ok"

    def as_dict(self) -> dict:
        """Plain values (JSON-able), ``status`` included."""
        return {**asdict(self), "status": self.status}

    def problem(self) -> str | None:
        """What is wrong and what to change (None when :attr:`trusted`)."""
        if self.status == "unbounded":
            return (
                "the RE-IRL dual is unbounded: the expert's counts f_hat (within the epsilon box) lie outside the "
                f"convex hull of the {self.num_samples} sampled counts (exact LP test), so g(theta) grows without "
                "limit and theta is not a result. Change one of: l2 > 0 (or regularization='auto'), more samples "
                "(or samples closer to the expert), a larger epsilon, or fewer features than samples."
            )
        if self.status == "unattained":
            return (
                "the RE-IRL dual is bounded but its maximum is not attained: the expert's counts f_hat lie on the "
                f"boundary of the convex hull of the {self.num_samples} sampled counts (exact LP test of the relative "
                "interior), e.g. a feature whose expert count equals its smallest or largest sampled count. g(theta) "
                "then rises toward its supremum only as |theta| -> infinity, so theta is where the optimizer met its "
                "tolerance, not a result. Change one of: l2 > 0 (or regularization='auto'), epsilon > 0, samples on "
                "both sides of f_hat in that feature (a sampler that does what the expert never does and one that does "
                "it less), or drop the feature."
            )
        if self.status == "unconverged":
            fix = ("Raise the iteration cap (max_iter / trainer.max_epochs); after a step optimizer (sgd, adam), use "
                   "optimizer='lbfgs' (fixed features) or optimizer='bilevel' (a learnable feature map such as "
                   "MLPFeatures), which solve theta exactly at every step; or use optimizer='proximal' when epsilon > 0")
            if self.attained is not True:  # l2 > 0 makes the maximum attained: advise it only where it is not
                fix += "; or add l2 > 0 when the optimum is at infinity (f_hat on the boundary of the sampled hull)"
            return (
                f"the RE-IRL fit did not converge: its Eq. (7) optimality residual is {self.optimality_residual:.3g} "
                f"of the counts' unit, above the tolerance {self.tolerance:g}, so theta is not the maximizer of the "
                f"dual. {fix}."
            )
        return None

    def low_ess(self, floor: float = TILTED_ESS_FLOOR) -> bool:
        """Whether the fitted distribution rests on few samples: ``tilted_ess < floor * num_samples``."""
        return self.tilted_ess < floor * self.num_samples

    def verdict(self, floor: float = TILTED_ESS_FLOOR) -> str:
        """One word for the whole fit: :attr:`status`, or ``"ok, low ESS"`` for a trusted fit whose
        :meth:`low_ess` holds (theta is the dual's maximizer on these samples, but ln Z rests on a few).

        Example:
            >>> F = torch.eye(2, dtype=torch.float64)
            >>> fe = torch.tensor([0.982, 0.018], dtype=torch.float64)   # f_hat near one sample
            >>> d = fit_diagnostics(torch.log(fe) - torch.log(fe).mean(), fe, F)
            >>> d.status, round(d.tilted_ess, 2), d.verdict(floor=0.6)
            ('ok', 1.04, 'ok, low ESS')
        """
        return "ok, low ESS" if self.status == "ok" and self.low_ess(floor) else self.status

    def low_ess_advice(self, floor: float = TILTED_ESS_FLOOR) -> str:
        """What a low tilted ESS means and what to change (for the verdict line)."""
        return (f"tilted ESS {self.tilted_ess:.1f} < {100 * floor:g}% of N = {self.num_samples}: ln Z(theta) rests on "
                "a few trajectories; sample more, sample closer to the expert (data.resample_every), shorten the "
                "horizon, or raise l2")


HULL_LP_TIME_LIMIT = 30.0
"""Seconds :func:`hull_meets_epsilon_box` gives HiGHS's default (simplex) solve before it re-solves with HiGHS's
interior point method: the dual simplex stalled for over 15 minutes on one 300 x 290 ball-in-a-cup problem
that the interior point method decides (infeasible) in 0.4 s; the decided problems take well under a second."""


def _centred_distinct_counts(expert_counts: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None,
                             epsilon: float | torch.Tensor) -> tuple:
    """``(D, eps)`` for the hull LPs: the distinct counts with ``w_j > 0``, centred at f_hat and divided by
    :func:`count_scale` (``[m, k]`` numpy), and epsilon in that unit (``[k]``); ``(None, None)`` when no sample has
    weight > 0."""
    fe = expert_counts.detach().to(torch.float64).cpu()
    F = sample_counts.detach().to(torch.float64).cpu()
    if log_weights is not None:
        F = F[log_weights.detach().cpu() > float("-inf")]
    if F.shape[0] == 0:
        return None, None
    scale = count_scale(fe, F)
    D = torch.unique((F - fe) / scale, dim=0).numpy()  # duplicates removed
    return D, (torch.as_tensor(epsilon, dtype=torch.float64).expand(fe.shape) / scale).numpy()


def _linprog(c, options: dict, what: str, shape: tuple, **lp):
    """HiGHS's simplex, re-solved by its interior point method when the simplex stops undecided (status 1); the
    result has status 0 (solved) or 2 (infeasible), else a RuntimeError naming ``what`` and the counts' shape."""
    from scipy.optimize import linprog

    res = linprog(c, method="highs", options=options, **lp)
    if res.status == 1:  # HiGHS's simplex can stall on these degenerate problems: its interior point decides them
        res = linprog(c, method="highs-ipm", options=options, **lp)
    if res.status not in (0, 2):
        raise RuntimeError(f"{what}: the LP solver did not decide ({res.message}); report this with the counts' "
                           f"shape {shape}.")
    return res


def hull_meets_epsilon_box(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
) -> bool:
    """Exact test of section 4.2's boundedness: does ``{f : |f - f_hat| <= eps}`` meet ``conv{f_j : w_j > 0}``?

    A linear feasibility problem in ``lambda`` (one variable per distinct sampled count vector), solved by
    ``scipy.optimize.linprog`` (HiGHS) on counts centred at ``f_hat`` and divided by :func:`count_scale`
    (so the verdict does not depend on the counts' unit); a simplex solve that has not decided within
    :data:`HULL_LP_TIME_LIMIT` seconds is re-solved by HiGHS's interior point method.

    Example:
        >>> F = torch.eye(2, dtype=torch.float64)
        >>> hull_meets_epsilon_box(torch.tensor([0.5, 0.5]), F), hull_meets_epsilon_box(torch.tensor([1.2, 0.0]), F)
        (True, False)
        >>> hull_meets_epsilon_box(torch.tensor([1.2, 0.0]), F, epsilon=0.2)
        True
    """
    import numpy as np

    D, eps = _centred_distinct_counts(expert_counts, sample_counts, log_weights, epsilon)
    if D is None:
        return False
    m = D.shape[0]
    # |D^T lambda| <= eps  <=>  D^T lambda <= eps and -D^T lambda <= eps
    res = _linprog(np.zeros(m), {"time_limit": HULL_LP_TIME_LIMIT}, "hull_meets_epsilon_box", tuple(sample_counts.shape),
                   A_ub=np.vstack([D.T, -D.T]), b_ub=np.concatenate([eps, eps]), A_eq=np.ones((1, m)), b_eq=np.ones(1),
                   bounds=(0, None))
    return res.status == 0  # 2: infeasible


INTERIOR_TOL = 1e-6
"""f_hat is in the hull's relative interior when :func:`hull_relative_interior_margin` exceeds this: the margin is
``m * min_j lambda_j`` of the best representation, about f_hat's distance to the boundary in the counts' unit, so a
point nearer the boundary than the fit's residual tolerance (:data:`RESIDUAL_TOL`) counts as on it."""


def hull_relative_interior_margin(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
) -> float:
    """How far inside the sampled hull f_hat's epsilon box reaches: ``m * max min_j lambda_j`` (0 on the boundary).

    The LP ``max t`` over ``lambda_j = t + mu_j`` (``mu >= 0``, ``sum lambda = 1``) with ``|f_hat - sum_j lambda_j
    f_j| <= eps``, over the ``m`` distinct count vectors with ``w_j > 0``, on counts centred at f_hat and divided by
    :func:`count_scale`. A point of a finite set's hull is in its relative interior if and only if some convex
    combination with every coefficient > 0 gives it; with ``epsilon = 0`` and ``l2 = 0`` this is exactly when the
    dual's maximum is attained (the exponential family's mean-value condition). Returns ``-inf`` when the box misses
    the hull (the dual is unbounded) and at most 1 (f_hat the centroid of all m points).

    Example:
        >>> F = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
        >>> round(hull_relative_interior_margin(torch.tensor([1 / 3, 1 / 3]), F), 6)  # the centroid
        1.0
        >>> hull_relative_interior_margin(torch.tensor([0.5, 0.0]), F)  # on an edge
        0.0
    """
    import numpy as np

    D, eps = _centred_distinct_counts(expert_counts, sample_counts, log_weights, epsilon)
    if D is None:
        return float("-inf")
    m = D.shape[0]
    # variables [mu (m), t]; D^T lambda = D^T mu + t D^T 1
    col = D.sum(0)[:, None]
    c = np.zeros(m + 1)
    c[-1] = -1.0
    res = _linprog(c, {"time_limit": HULL_LP_TIME_LIMIT, "primal_feasibility_tolerance": 1e-10},
                   "hull_relative_interior_margin", tuple(sample_counts.shape),
                   A_ub=np.vstack([np.hstack([D.T, col]), np.hstack([-D.T, -col])]), b_ub=np.concatenate([eps, eps]),
                   A_eq=np.hstack([np.ones((1, m)), np.full((1, 1), float(m))]), b_eq=np.ones(1),
                   bounds=[(0, None)] * (m + 1))
    if res.status == 2:
        return float("-inf")
    return float(m * -res.fun) + 0.0  # t >= 0; + 0.0 turns -0.0 into 0.0


def fit_diagnostics(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    l2: float = 0.0,
    tolerance: float = RESIDUAL_TOL,
    test_bounded: bool = True,
    hull_test: bool = True,
    hull_feasible: bool | None = None,
) -> FitDiagnostics:
    """Trust diagnostics of ``theta`` as a fit of the dual (6) (+ ``-l2/2 |theta|^2``) on these counts.

    Args:
        theta: ``[k]`` fitted weights.
        expert_counts: ``[k]`` f_hat.
        sample_counts: ``[N, k]`` sampled counts.
        log_weights: ``[N]`` ln U/pi, or None (pi = U).
        epsilon: thresholds of constraint (3).
        l2: the prior strength the fit used.
        tolerance: on the relative residual (default :data:`RESIDUAL_TOL`).
        test_bounded: run the LP (False: ``bounded = hull_feasible = None``, e.g. for a rank's shard).
        hull_test: run the LP also when ``l2 > 0`` (where the dual is bounded anyway and the LP only says
            whether the data alone bound it); False leaves ``hull_feasible = None`` there.
        hull_feasible: the LP's answer when the caller already has it (not recomputed).

    Returns:
        :class:`FitDiagnostics`.

    Example:
        >>> F = torch.eye(2, dtype=torch.float64)
        >>> fe = torch.tensor([0.75, 0.25], dtype=torch.float64)
        >>> d = fit_diagnostics(torch.log(fe) - torch.log(fe).mean(), fe, F)
        >>> d.status, round(d.tilted_ess, 3), round(d.max_weight, 3)
        ('ok', 1.6, 0.75)
    """
    th = theta.detach().to(torch.float64)
    fe = expert_counts.detach().to(torch.float64)
    fs = sample_counts.detach().to(torch.float64)
    lw = None if log_weights is None else log_weights.detach().to(torch.float64)
    residual = optimality_residual(th, fe, fs, lw, epsilon, l2=l2, relative=True)
    logp = normalized_log_weights(th, fs, lw)
    feasible = hull_feasible
    if feasible is None and test_bounded and (hull_test or not l2 > 0):
        feasible = hull_meets_epsilon_box(fe, fs, lw, epsilon)
    bounded = None if not test_bounded else (True if l2 > 0 else bool(feasible))
    attained = None
    if l2 > 0:
        attained = True
    elif bounded is False:
        attained = False
    elif bounded:  # l2 = 0: is f_hat (its epsilon box) in the relative interior of the hull?
        inside = hull_relative_interior_margin(fe, fs, lw, epsilon) > INTERIOR_TOL
        exact = not bool((torch.as_tensor(epsilon, dtype=torch.float64) > 0).any())
        attained = True if inside else (False if exact else None)
    return FitDiagnostics(
        attained=attained,
        bounded=bounded,
        hull_feasible=feasible,
        optimality_residual=residual if math.isfinite(residual) else float("inf"),
        tolerance=float(tolerance),
        converged=bool(residual <= tolerance),
        tilted_ess=float(effective_sample_size(logp)),
        max_weight=float(logp.max().exp()),
        num_samples=int(fs.shape[0]),
        theta_norm=float(th.norm()),
    )
