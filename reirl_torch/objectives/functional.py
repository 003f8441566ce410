"""Pure tensor functions of Relative Entropy IRL (Boularias, Kober, Peters, AISTATS 2011).

Notation follows the paper: ``theta`` are the reward weights, ``f^tau`` the discounted feature counts
of a trajectory, ``f_hat`` the empirical expert counts, ``epsilon`` the slack of constraint (3), ``U``
the baseline policy of Q(tau) = D(tau) U(tau) and ``pi`` the policy that sampled the trajectories.

This module holds the dual and what is measured on it (its gradient, the Eq. (7) residual, the tilted
distribution's ESS and KL); the counts and importance weights it is fed are
:mod:`reirl_torch.objectives.counts`, the Hoeffding thresholds :mod:`reirl_torch.objectives.hoeffding`,
and every name of both is re-exported here.

Example:
    >>> import torch
    >>> from reirl_torch.objectives import discounted_feature_counts, negative_dual
    >>> f = torch.rand(20, 40, 3)                      # [N, T, k] per-step features
    >>> counts = discounted_feature_counts(f, gamma=0.99)
    >>> loss = negative_dual(torch.zeros(3, requires_grad=True), counts[:5].mean(0), counts)
    >>> loss.backward()
"""

from __future__ import annotations

import math

import torch

from reirl_torch.objectives.counts import (
    _check_finite, _check_result, _compute_dtype, discounted_feature_counts, log_importance_weights,
    mixture_log_importance_weights,
)
from reirl_torch.objectives.hoeffding import hoeffding_epsilon, hoeffding_epsilon_of_counts
from reirl_torch.objectives.logmeanexp import log_mean_exp_tilt
from reirl_torch.validation import check_epsilon, check_tensor, check_theta

__all__ = [
    "discounted_feature_counts",
    "log_importance_weights",
    "mixture_log_importance_weights",
    "negative_dual",
    "dual_gradient",
    "hoeffding_epsilon",
    "hoeffding_epsilon_of_counts",
    "effective_sample_size",
    "tilt_kl",
    "trust_region_scale",
    "normalized_log_weights",
    "theta_zero_is_optimal",
    "optimality_residual",
    "count_scale",
]



def _check_counts(theta: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None, *,
                  finite_counts: bool = True) -> int:
    """Checks shared by every function of ``(theta, sample_counts, log_weights)``; returns k.

    ``finite_counts=False`` leaves the counts' finiteness to the caller: the dual's functions see a NaN/inf
    count in their logits ``theta . f^tau`` (a product with any theta carries it) and only then locate it
    (:func:`_logits`), so they do not read the ``[N, k]`` matrix once more per call for it.
    """
    check_theta(theta, "theta")
    k = theta.shape[0]
    check_tensor(sample_counts, "sample_counts")
    if sample_counts.ndim != 2 or sample_counts.shape[1] != k:
        raise ValueError(
            f"sample_counts must be [N, k] = [N, {k}] discounted counts of the sampled trajectories, "
            f"got shape {tuple(sample_counts.shape)}."
        )
    if sample_counts.shape[0] == 0:
        raise ValueError("sample_counts is empty (N = 0): ln Z(theta) needs at least one sampled trajectory.")
    # sample_counts can be [10^6, 290]: an elementwise isfinite would allocate a 290M-entry mask, so it is
    # checked with one reduction (any NaN/inf makes the sum non-finite) and only then located.
    if finite_counts and sample_counts.is_floating_point() and not torch.isfinite(sample_counts.sum()):
        _check_finite("sample_counts", sample_counts)
    if log_weights is not None:
        check_tensor(log_weights, "log_weights")
        if log_weights.shape != (sample_counts.shape[0],):
            raise ValueError(
                f"log_weights must be [N] = [{sample_counts.shape[0]}] (one per sampled trajectory), "
                f"got shape {tuple(log_weights.shape)}."
            )
        if log_weights.is_floating_point():
            if torch.isnan(log_weights).any() or (log_weights == float("inf")).any():
                raise ValueError("log_weights contains NaN or +inf; compute them with log_importance_weights.")
            if (log_weights == float("-inf")).all():
                raise ValueError("every log_weight is -inf: no sampled trajectory has positive probability under U.")
    return k


def _check_dual_inputs(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None,
    epsilon: float | torch.Tensor,
) -> torch.Tensor:
    k = check_theta(theta, "theta").shape[0]
    check_tensor(expert_counts, "expert_counts")
    if expert_counts.shape != (k,):
        raise ValueError(
            f"expert_counts must be the [k] = [{k}] mean expert feature counts (f_hat) matching theta, "
            f"got shape {tuple(expert_counts.shape)}."
        )
    _check_counts(theta, sample_counts, log_weights, finite_counts=False)
    _check_finite("expert_counts", expert_counts)
    check_epsilon(epsilon, "epsilon", k=k)
    eps = torch.as_tensor(epsilon, dtype=theta.dtype, device=theta.device)
    if eps.ndim not in (0, 1) or (eps.ndim == 1 and eps.shape != (k,)):
        raise ValueError(f"epsilon must be a scalar or a [k] = [{k}] vector, got shape {tuple(eps.shape)}.")
    if not torch.isfinite(eps).all() or (eps < 0).any():
        raise ValueError(f"epsilon must be finite and >= 0 in {theta.dtype}, got {eps}.")
    return eps


def _matmul_dtype(theta: torch.Tensor, sample_counts: torch.Tensor) -> torch.dtype:
    """dtype of ``sample_counts @ theta``: the counts' own (float32/float64), so that the big matrix is
    never copied; theta (``[k]``) is cast instead. Half/integer counts are computed in theta's dtype."""
    if sample_counts.dtype in (torch.float32, torch.float64):
        return sample_counts.dtype
    return _compute_dtype(theta.dtype)


def _logits(theta: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None) -> torch.Tensor:
    """``theta . f^tau_j + ln w_j``, ``[N]``."""
    dtype = _matmul_dtype(theta, sample_counts)
    logits = (sample_counts.to(dtype) @ theta.to(dtype)).to(theta.dtype)
    if not torch.isfinite(logits).all():
        _raise_nonfinite_logits(theta, sample_counts)
    if log_weights is not None:
        logits = logits + log_weights.to(logits.dtype)
        if torch.isnan(logits).any():
            raise ValueError("theta . f^tau + ln w is NaN for some sampled trajectories; check log_weights.")
    return logits


def _raise_nonfinite_logits(theta: torch.Tensor, sample_counts: torch.Tensor) -> None:
    """A non-finite ``theta . f^tau``: a NaN/inf count (located and named), else an overflow of theta."""
    if sample_counts.is_floating_point():
        _check_finite("sample_counts", sample_counts)
    raise ValueError(
            "theta . f^tau overflowed to inf for some sampled trajectories "
            f"(|theta|_max = {theta.abs().max().item():.3g}). If an optimizer drove theta there, the dual is "
            "unbounded (the expert counts lie outside the convex hull of the sampled counts): regularize "
            "(fit_reirl(l2=...), REIRLModule(l2=...)), sample more trajectories, or sample closer to the expert "
            "(adaptive rounds, REIRLDataModule(resample_every=...)); otherwise rescale the features."
        )


ONE_PASS_MIN_ROWS: int | None = None
"""From this many sampled trajectories on (on the CPU, theta needing a gradient, the counts none),
:func:`negative_dual` takes ln Z and its gradient in one pass over the counts
(:func:`~reirl_torch.objectives.logmeanexp.log_mean_exp_tilt`); None (the default): never. Off because it did
not measure reliably faster: at one thread, N = 10^6, k = 290 (``benchmarks/bench_dual_speed.py``, interleaved,
shared cores) its median took 1.10x the two-read dual's in one run and 0.93x in another; the two
matrix-vector products are bound by the core about as much as by memory there, so reading each chunk once
saves little. Set it where memory is the bottleneck (several threads, larger k)."""


def _one_pass(theta: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None) -> bool:
    return (ONE_PASS_MIN_ROWS is not None and torch.is_grad_enabled() and theta.requires_grad
            and not sample_counts.requires_grad and sample_counts.shape[0] >= ONE_PASS_MIN_ROWS and sample_counts.device.type == "cpu"
            and sample_counts.dtype in (torch.float32, torch.float64) and theta.dtype in (torch.float32, torch.float64))


_OVERFLOW_FIX = "rescale the features or bound theta (l2 > 0)."


def negative_dual(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
) -> torch.Tensor:
    """Negative RE-IRL dual ``-g(theta)`` with the importance-sampled partition function.

    ``g(theta) = theta . f_hat - ln Z(theta) - sum_i |theta_i| epsilon_i`` (section 4.2), where
    ``ln Z(theta) ~= ln( (1/N) sum_j w_j exp(theta . f^tau_j) )`` with ``w_j = U(tau_j) / pi(tau_j)``
    (section 4.3), evaluated with ``logsumexp``. Its autograd gradient with respect to ``theta`` is minus the
    sample-based subgradient of Eq. (8) (self-normalized weights; ``alpha_i = sign(theta_i)``, with
    torch's convention ``sign(0) = 0`` at the kink).

    Args:
        theta: ``[k]`` reward weights.
        expert_counts: ``[k]`` empirical expert feature counts ``f_hat``.
        sample_counts: ``[N, k]`` discounted counts ``f^tau_j`` of the sampled trajectories.
        log_weights: ``[N]`` ``ln U(tau_j)/pi(tau_j)`` (see :func:`log_importance_weights`);
            ``None`` means the trajectories were sampled from ``U`` itself (all weights 1).
        epsilon: scalar or ``[k]`` thresholds of constraint (3), e.g. :func:`hoeffding_epsilon`.

    Returns:
        Scalar ``-g(theta)`` (minimize it).

    Example:
        >>> theta = torch.zeros(2, requires_grad=True)
        >>> negative_dual(theta, torch.tensor([1.0, 0.0]), torch.eye(2)).backward()
        >>> theta.grad  # -(f_hat - E_P[f]) = -([1, 0] - [0.5, 0.5])
        tensor([-0.5000,  0.5000])
    """
    eps = _check_dual_inputs(theta, expert_counts, sample_counts, log_weights, epsilon)
    if _one_pass(theta, sample_counts, log_weights):
        log_z, finite = log_mean_exp_tilt(theta, sample_counts, log_weights)
        if not finite:
            _raise_nonfinite_logits(theta, sample_counts)
    else:
        logits = _logits(theta, sample_counts, log_weights)
        log_z = torch.logsumexp(logits, dim=0) - math.log(sample_counts.shape[0])
    g = theta @ expert_counts.to(theta.dtype) - log_z - (theta.abs() * eps).sum()
    return _check_result("negative_dual", -g, _OVERFLOW_FIX)


def normalized_log_weights(
    theta: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """``ln P_hat(tau_j | theta)``: self-normalized log-weights of Eq. (8), ``[N]``, summing to 1 in exp.

    Raises:
        TypeError / ValueError: for a non-tensor, integer or non-finite theta, mismatched shapes, NaN/inf
            counts or NaN/+inf log-weights (as :func:`negative_dual`).

    Example:
        >>> normalized_log_weights(torch.zeros(2), torch.eye(2)).exp()
        tensor([0.5000, 0.5000])
    """
    _check_counts(theta, sample_counts, log_weights, finite_counts=False)
    return torch.log_softmax(_logits(theta, sample_counts, log_weights), dim=0)


def dual_gradient(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
) -> torch.Tensor:
    """Sample-based subgradient of g, Eq. (8), in closed form (ascent direction).

    ``f_hat_i - sum_j P_hat_j f^tau_ji - alpha_i epsilon_i`` with ``alpha_i = 1`` if ``theta_i >= 0``
    and ``-1`` otherwise (the paper's convention).

    Example:
        >>> dual_gradient(torch.zeros(2), torch.tensor([1.0, 0.0]), torch.eye(2))
        tensor([ 0.5000, -0.5000])
    """
    eps = _check_dual_inputs(theta, expert_counts, sample_counts, log_weights, epsilon)
    p = torch.log_softmax(_logits(theta, sample_counts, log_weights), dim=0).exp()
    alpha = torch.where(theta >= 0, 1.0, -1.0).to(theta.dtype)
    dtype = _matmul_dtype(theta, sample_counts)
    expected = (p.to(dtype) @ sample_counts.to(dtype)).to(theta.dtype)
    out = expert_counts.to(theta.dtype) - expected - alpha * eps
    return _check_result("dual_gradient", out, _OVERFLOW_FIX)


def effective_sample_size(log_weights: torch.Tensor) -> torch.Tensor:
    """Kish effective sample size of self-normalized weights: ``(sum w)^2 / sum w^2``, in log space.

    Args:
        log_weights: ``[N]`` unnormalized log-weights (e.g. ``theta . f^tau + ln U/pi``).

    Example:
        >>> effective_sample_size(torch.zeros(10))
        tensor(10.)
    """
    check_tensor(log_weights, "log_weights")
    if log_weights.ndim != 1 or log_weights.shape[0] == 0:
        raise ValueError(f"log_weights must be a non-empty [N] vector, got shape {tuple(log_weights.shape)}.")
    lw = log_weights if log_weights.is_floating_point() else log_weights.to(torch.get_default_dtype())
    lw = lw.to(_compute_dtype(lw.dtype))
    if torch.isnan(lw).any() or (lw == float("inf")).any():
        raise ValueError("log_weights contains NaN or +inf; effective_sample_size needs finite (or -inf) log-weights.")
    if (lw == float("-inf")).all():
        raise ValueError("every log_weight is -inf (all weights are 0): the effective sample size is undefined.")
    # shift by the max so that 2 * lw cannot overflow
    lw = lw - lw.max()
    return torch.exp(2 * torch.logsumexp(lw, 0) - torch.logsumexp(2 * lw, 0))


def tilt_kl(theta: torch.Tensor, sample_counts: torch.Tensor, log_weights: torch.Tensor | None = None) -> torch.Tensor:
    """``KL(P_theta || P_0)`` in nats over the samples: how far the tilt ``p_j ∝ w_j exp(theta . f_j)`` moved
    from the untilted ``p0_j ∝ w_j`` (both self-normalized). 0 at theta = 0, growing with ``|theta|``.

    ``KL = sum_j p_j theta . f_j - ln sum_j p0_j exp(theta . f_j)``: with Q = the sampler (``w = 1``) it is
    the sample estimate of ``KL(P(tau | theta) || Q)`` of Eq. (2).

    Example:
        >>> tilt_kl(torch.zeros(2), torch.eye(2)).item()
        0.0
        >>> round(tilt_kl(torch.tensor([math.log(3.0), 0.0]), torch.eye(2)).item(), 4)   # KL([3/4, 1/4] || [1/2, 1/2])
        0.1308
    """
    check_theta(theta, "theta")
    _check_counts(theta, sample_counts, log_weights)
    th = theta.detach().to(torch.float64)
    F = sample_counts.detach().to(torch.float64)
    lw = torch.zeros(F.shape[0], dtype=torch.float64) if log_weights is None else log_weights.detach().to(torch.float64)
    log_p0 = torch.log_softmax(lw, 0)
    tf = F @ th
    log_p = torch.log_softmax(tf + lw, 0)
    kl = (log_p.exp() * (log_p - log_p0)).sum()
    return kl.clamp(min=0.0)


def trust_region_scale(
    theta: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    *,
    max_kl: float | None = None,
    min_ess: float | None = None,
    iterations: int = 60,
) -> float:
    """The largest ``alpha`` in ``[0, 1]`` whose tilt ``alpha * theta`` stays inside a trust region around the sampler.

    One step of iterated RE-IRL (mirror descent toward the expert): with Q = the current sampler pi_k, the
    fitted distribution ``P_k ∝ pi_k exp(theta_k . f)`` is only estimated well while it stays close to pi_k.
    The region is ``KL(P_alpha || P_0) <= max_kl`` (:func:`tilt_kl`) and/or ``ESS(P_alpha) >= min_ess``
    (:func:`effective_sample_size`); both are monotone along the ray on which the fit's direction points, so
    alpha is found by bisection. Scaling the unconstrained maximizer back is a feasible step along the
    segment from 0 to it (the dual is concave, so g does not decrease along it), not the maximizer of g
    under the KL constraint.

    Args:
        theta: ``[k]`` the step's direction (e.g. the RE-IRL fit on pi_k's samples).
        sample_counts: ``[N, k]`` counts of pi_k's samples.
        log_weights: ``[N]`` ln Q/pi_k (None: Q = pi_k).
        max_kl: bound on ``KL(P_alpha || P_0)`` in nats.
        min_ess: floor on the tilted Kish ESS.
        iterations: bisection steps.

    Returns:
        alpha (1.0 when theta itself is inside the region).

    Raises:
        ValueError: when neither bound is given.

    Example:
        >>> F = torch.eye(2)
        >>> a = trust_region_scale(torch.tensor([10.0, 0.0]), F, max_kl=0.1)
        >>> 0 < a < 1, bool(tilt_kl(a * torch.tensor([10.0, 0.0]), F) <= 0.1 + 1e-9)
        (True, True)
    """
    if max_kl is None and min_ess is None:
        raise ValueError("trust_region_scale: give max_kl (nats) and/or min_ess (a floor on the tilted ESS).")
    if max_kl is not None and not max_kl >= 0:
        raise ValueError(f"trust_region_scale: max_kl must be >= 0 nats, got {max_kl}.")
    N = sample_counts.shape[0] if isinstance(sample_counts, torch.Tensor) and sample_counts.ndim == 2 else None
    if min_ess is not None and not (N is not None and 1.0 <= min_ess <= N):
        raise ValueError(f"trust_region_scale: min_ess must be in [1, N = {N}], got {min_ess}.")
    th = theta.detach().to(torch.float64)
    F = sample_counts.detach().to(torch.float64)
    lw = torch.zeros(F.shape[0], dtype=torch.float64) if log_weights is None else log_weights.detach().to(torch.float64)

    def inside(alpha: float) -> bool:
        t = alpha * th
        if max_kl is not None and float(tilt_kl(t, F, lw)) > max_kl:
            return False
        if min_ess is not None and float(effective_sample_size(F @ t + lw)) < min_ess:
            return False
        return True

    if inside(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(int(iterations)):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) else (lo, mid)
    return lo


def count_scale(expert_counts: torch.Tensor, sample_counts: torch.Tensor) -> float:
    """The unit of the feature counts: ``max_{i,j} |f^tau_ji - f_hat_i|``, the largest deviation of a sampled
    count from the expert's (1.0 when every sample equals ``f_hat``).

    :func:`optimality_residual` (``relative=True``) divides by it, so that counts rescaled by any ``c > 0``
    (x 1e20 or x 1e-8) give the same verdict; shifting every count by one vector leaves it unchanged too.
    (``1 + max |f_hat|`` is not such a unit: with counts x 1e-8 it passes a residual of 19% of ``|f_hat|``.)
    It is at least 1e-9 of the counts' magnitude: counts equal to ``f_hat`` to float precision (e.g. the
    saturated outputs of a learned feature map) have no unit of their own.

    Example:
        >>> count_scale(torch.tensor([1.0, 0.0]), torch.eye(2))
        1.0
        >>> count_scale(1e-8 * torch.tensor([1.0, 0.0], dtype=torch.float64), 1e-8 * torch.eye(2, dtype=torch.float64))
        1e-08
    """
    fe = expert_counts.detach().to(torch.float64)
    F = sample_counts.detach().to(torch.float64)
    dev = float((F - fe).abs().max())
    # counts that equal f_hat to float precision have no unit of their own: floor at 1e-9 of their magnitude
    floor = 1e-9 * max(float(fe.abs().max()), float(F.abs().max()))
    dev = max(dev, floor)
    return dev if dev > 0 and math.isfinite(dev) else 1.0


def optimality_residual(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    l2: float = 0.0,
    relative: bool = False,
) -> float:
    """How far ``theta`` is from maximizing the dual (6) (+ ``-l2/2 |theta|^2``): 0 at the optimum.

    With ``r = f_hat - E_P[f] - l2 theta`` (Eq. 7 without its kink term), the optimality condition is
    ``r_i = eps_i sign(theta_i)`` where ``theta_i != 0`` and ``|r_i| <= eps_i`` where ``theta_i = 0``;
    the residual is the largest violation over i (the max-norm distance of ``r`` from ``eps * d|theta|``).
    ``relative=True`` divides it by :func:`count_scale` (the counts' own unit), which makes it
    scale-invariant: this is the number :func:`reirl_torch.objectives.diagnostics.fit_diagnostics`
    compares with a tolerance.

    Example:
        >>> F = torch.eye(2, dtype=torch.float64)
        >>> fe = torch.tensor([0.75, 0.25], dtype=torch.float64)
        >>> theta = torch.log(fe) - torch.log(fe).mean()   # the exact maximizer with epsilon = 0, l2 = 0
        >>> optimality_residual(theta, fe, F) < 1e-12
        True
        >>> optimality_residual(torch.zeros(2, dtype=torch.float64), fe, F)   # |0.75 - 0.5|
        0.25
    """
    th = theta.detach().to(torch.float64)
    F = sample_counts.detach().to(torch.float64)
    lw = None if log_weights is None else log_weights.detach().to(torch.float64)
    r = expert_counts.detach().to(torch.float64) - normalized_log_weights(th, F, lw).exp() @ F - l2 * th
    eps = torch.as_tensor(epsilon, dtype=torch.float64).expand_as(r)
    nonzero = th != 0
    viol = torch.where(nonzero, (r - eps * torch.sign(th)).abs(), (r.abs() - eps).clamp(min=0.0))
    out = float(viol.max())
    return out / count_scale(expert_counts, F) if relative else out


def theta_zero_is_optimal(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None,
    epsilon: torch.Tensor | float,
) -> bool:
    """Whether theta = 0 maximizes the dual (6) with thresholds ``epsilon``, whatever ``l2 >= 0`` is added.

    At theta = 0, P(tau | theta) is the importance-weighted sample distribution, and the subgradient of
    Eq. (7) contains 0 exactly when ``|f_hat_i - E_P f_i| <= eps_i`` for every i (:func:`optimality_residual`
    of theta = 0 is 0). The dual is concave, so theta = 0 is then the maximizer. The learned reward is
    constant, and no policy can be recovered from it: the thresholds (e.g. Hoeffding's bound with few
    demonstrations) exceed every feature gap.

    Args:
        expert_counts: ``[k]`` f_hat.
        sample_counts: ``[N, k]`` sampled counts.
        log_weights: ``[N]`` ln U/pi, or None (pi = U).
        epsilon: scalar or ``[k]`` thresholds.

    Example:
        >>> F = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
        >>> theta_zero_is_optimal(torch.tensor([0.6, 0.5]), F, None, 0.2)
        True
        >>> theta_zero_is_optimal(torch.tensor([0.9, 0.5]), F, None, 0.2)
        False
    """
    zero = torch.zeros(sample_counts.shape[-1], dtype=torch.float64)
    return optimality_residual(zero, expert_counts, sample_counts, log_weights, epsilon) == 0.0
