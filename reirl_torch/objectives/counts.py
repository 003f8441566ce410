"""What RE-IRL reads off recorded trajectories: the discounted feature counts ``f^tau`` and the log
importance weights ``ln U(tau) / pi(tau)`` of each sampled trajectory (one sampling policy, or a mixture
of several), with the checks of masks and results that every objective function shares.

Example:
    >>> f = torch.ones(2, 3, 1)                      # [N, T, k] per-step features
    >>> discounted_feature_counts(f, gamma=0.5).squeeze(-1).tolist()
    [1.75, 1.75]
"""

from __future__ import annotations

import math  # noqa: F401 - the docstring examples

import torch

from reirl_torch.validation import check_finite, check_gamma, check_gamma_representable, check_log_probs, check_tensor

__all__ = ["discounted_feature_counts", "log_importance_weights", "mixture_log_importance_weights"]


def _check_finite(name: str, t: torch.Tensor) -> None:
    check_finite(name, t)


def _check_mask(name: str, mask: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    check_tensor(mask, name)
    if mask.dtype != torch.bool:
        raise ValueError(f"{name} must be a bool tensor marking real steps, got dtype {mask.dtype}.")
    if mask.shape != shape:
        raise ValueError(f"{name} must have shape {tuple(shape)} (the [..., T] step dims), got {tuple(mask.shape)}.")
    return mask


def _check_result(name: str, out: torch.Tensor, fix: str) -> torch.Tensor:
    """Every public function returns finite values or raises: overflow is reported, never returned."""
    if not torch.isfinite(out.detach()).all():
        raise ValueError(f"{name} overflowed to inf/NaN (inputs too large for {out.dtype}); {fix}")
    return out


def _compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """float16/bfloat16 inputs are accumulated in float32 (their 8-11 bit mantissa cannot hold the
    discount of long horizons nor the sums); float32/float64 stay as they are."""
    return dtype if dtype in (torch.float32, torch.float64) else torch.float32


def discounted_feature_counts(
    features: torch.Tensor, gamma: float, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Discounted feature counts of each trajectory, section 2.

    ``f^tau = sum_t gamma^t f(s_t, a_t)`` with ``t = 0`` at the first step.

    Args:
        features: ``[..., T, k]`` per-step features. Must be finite.
        gamma: discount factor in ``(0, 1]``.
        mask: optional bool ``[..., T]``; False marks padding steps, which contribute nothing.
            Padding must still be finite (fill it with zeros).

    Returns:
        ``[..., k]`` discounted counts, in the features' dtype (float32 for float16/bfloat16 features,
        which are accumulated in float32; the default float dtype for integer/bool features).

    Raises:
        ValueError: on NaN/inf features, a bad ``gamma`` or a mask of the wrong shape/dtype.

    Example:
        >>> discounted_feature_counts(torch.ones(1, 3, 1), gamma=0.5)
        tensor([[1.7500]])
    """
    check_tensor(features, "features")
    if features.ndim < 2:
        raise ValueError(f"features must be [..., T, k], got shape {tuple(features.shape)}.")
    gamma = check_gamma(gamma)
    if not features.is_floating_point():  # int / bool indicator features
        features = features.to(torch.get_default_dtype())
    _check_finite("features", features)
    dtype = _compute_dtype(features.dtype)
    features = features.to(dtype)
    check_gamma_representable(gamma, dtype)
    T = features.shape[-2]
    discount = gamma ** torch.arange(T, device=features.device, dtype=dtype)
    if mask is not None:
        _check_mask("mask", mask, features.shape[:-1])
        discount = discount * mask.to(dtype)
    else:
        discount = discount.expand(features.shape[:-1])
    out = torch.einsum("...t,...tk->...k", discount, features)
    return _check_result("discounted_feature_counts", out, "rescale the features (e.g. standardize them).")


def log_importance_weights(
    baseline_log_prob: torch.Tensor,
    sampling_log_prob: torch.Tensor,
    mask: torch.Tensor | None = None,
    densities: bool = False,
) -> torch.Tensor:
    """Log importance weights ``ln U(tau) / pi(tau)`` of section 4.3 (the dynamics D(tau) cancel).

    ``ln U(tau) - ln pi(tau) = sum_t [ln U(a_t|s_t) - ln pi(a_t|s_t)]``, every step at exponent 1: a
    discounted sum ``sum_t gamma^t [...]`` is not the log of any density ratio (see
    :func:`mixture_log_importance_weights` for what to do on long horizons instead).

    Args:
        baseline_log_prob: ``[..., T]`` ln U(a_t | s_t) of the taken actions.
        sampling_log_prob: ``[..., T]`` ln pi(a_t | s_t) of the same actions under the sampling policy.
            An action that was sampled cannot have probability 0 under pi: ``-inf`` is an error.
        mask: optional bool ``[..., T]`` marking real steps.
        densities: the inputs are log-densities of continuous actions (may be > 0). By default they are
            log-probabilities of discrete actions and a positive entry is an error (logits passed by
            mistake).

    Returns:
        ``[...]`` log-weights (finite where U gives the action positive probability; ``-inf`` when U
        gives it probability 0, which means weight 0).

    Example:
        >>> log_importance_weights(torch.full((2, 3), -1.0), torch.full((2, 3), -2.0))
        tensor([3., 3.])
    """
    check_tensor(baseline_log_prob, "baseline_log_prob")
    check_tensor(sampling_log_prob, "sampling_log_prob")
    if baseline_log_prob.shape != sampling_log_prob.shape:
        raise ValueError(
            f"baseline_log_prob {tuple(baseline_log_prob.shape)} and sampling_log_prob "
            f"{tuple(sampling_log_prob.shape)} must have the same [..., T] shape."
        )
    if baseline_log_prob.ndim < 1:
        raise ValueError("baseline_log_prob must be [..., T] per-step log-probabilities, got a scalar.")
    if not baseline_log_prob.is_floating_point():
        baseline_log_prob = baseline_log_prob.to(torch.get_default_dtype())
    if not sampling_log_prob.is_floating_point():
        sampling_log_prob = sampling_log_prob.to(torch.get_default_dtype())
    if mask is not None:
        _check_mask("mask", mask, sampling_log_prob.shape)
    real = mask if mask is not None else torch.ones_like(sampling_log_prob, dtype=torch.bool)
    s = sampling_log_prob[real]
    if (s == float("-inf")).any():
        idx = tuple((real & (sampling_log_prob == float("-inf"))).nonzero()[0].tolist())
        raise ValueError(
            f"sampling_log_prob is -inf at index {idx}: the sampling policy gives an observed action "
            "probability 0, so the trajectory could not have been sampled from it. Record the log-probability "
            "of the policy that actually acted."
        )
    check_log_probs("sampling_log_prob", sampling_log_prob, real, densities)
    check_log_probs("baseline_log_prob", baseline_log_prob, real, densities)
    dtype = torch.promote_types(_compute_dtype(baseline_log_prob.dtype), _compute_dtype(sampling_log_prob.dtype))
    diff = baseline_log_prob.to(dtype) - sampling_log_prob.to(dtype)
    diff = torch.where(real, diff, torch.zeros_like(diff))
    out = diff.sum(-1)
    if torch.isnan(out).any() or (out == float("inf")).any():
        raise ValueError("log_importance_weights overflowed to +inf/NaN: the log-densities are too large; check the policies.")
    return out


def mixture_log_importance_weights(
    baseline_log_prob: torch.Tensor,
    component_log_probs: torch.Tensor,
    component_sizes: torch.Tensor | list[int] | list[float],
    mask: torch.Tensor | None = None,
    densities: bool = False,
) -> torch.Tensor:
    """Log importance weights against a mixture of sampling policies (guided cost learning's weights).

    ``ln w(tau) = ln U(tau) - ln sum_m (N_m / N) pi_m(tau)`` with ``ln pi_m(tau) = sum_t ln pi_m(a_t|s_t)``:
    the trajectories of all M components are pooled and each is weighted against the mixture density
    they were jointly drawn from (section 4.3's ``U / pi`` with pi the mixture). With M = 1 it is
    :func:`log_importance_weights`.

    Every sum runs over the same steps as the feature counts (the ``mask``'s): the log-weight of a fixed
    horizon of T steps (or of a segment of L steps) is the log of the ratio of the two path densities of
    those steps, ``prod_t U(a_t|s_t) / pi(a_t|s_t)`` (the chain rule; the dynamics cancel). A *discounted*
    sum ``sum_t gamma^t ln U/pi`` is not the log of any density ratio (a path density is a product of
    per-step conditionals, each with exponent 1), so it is never used; discounting the counts instead
    changes only which distribution P(tau | theta) of Eq. (6) is fitted. With ``gamma < 1`` on a long
    horizon the counts stop seeing steps after ``~1 / (1 - gamma)`` while the log-weight keeps summing
    their noise; ``gamma = 1`` on a fixed horizon (with an absorbing state for episodes that end early) or
    short segments make both sides sum the same steps alike.

    Args:
        baseline_log_prob: ``[..., T]`` ln U(a_t | s_t).
        component_log_probs: ``[..., T, M]`` ln pi_m(a_t | s_t) of the same actions under every component.
        component_sizes: ``[M]`` N_m, the number of trajectories drawn from each component (> 0).
        mask: optional bool ``[..., T]``: the steps that count (absorbing steps carry log-probability 0).
        densities: continuous actions (log-densities may be > 0).

    Returns:
        ``[...]`` log-weights.

    Example:
        >>> lu = torch.full((2, 3), -1.0)
        >>> lp = torch.stack([torch.full((2, 3), -1.0), torch.full((2, 3), -2.0)], -1)  # pi_1 = U
        >>> w = mixture_log_importance_weights(lu, lp, [1, 1]).exp()   # U / (U/2 + U e^{-3}/2)
        >>> torch.allclose(w, torch.full((2,), 2 / (1 + math.exp(-3.0)), dtype=torch.float64))
        True
    """
    check_tensor(baseline_log_prob, "baseline_log_prob")
    check_tensor(component_log_probs, "component_log_probs")
    if component_log_probs.shape[:-1] != baseline_log_prob.shape or component_log_probs.ndim < 2:
        raise ValueError(
            f"component_log_probs must be [..., T, M] with [..., T] = {tuple(baseline_log_prob.shape)} "
            f"(baseline_log_prob's shape), got {tuple(component_log_probs.shape)}."
        )
    sizes = torch.as_tensor(component_sizes, dtype=torch.float64)
    M = component_log_probs.shape[-1]
    if sizes.shape != (M,) or not torch.isfinite(sizes).all() or (sizes <= 0).any():
        raise ValueError(f"component_sizes must be [M] = [{M}] positive counts N_m, got {sizes.tolist()}.")
    real = mask if mask is not None else torch.ones_like(baseline_log_prob, dtype=torch.bool)
    if mask is not None:
        _check_mask("mask", mask, baseline_log_prob.shape)
    check_log_probs("baseline_log_prob", baseline_log_prob, real, densities)
    lp = component_log_probs.to(torch.float64)
    if torch.isnan(lp[real]).any() or (lp[real] == float("inf")).any():
        raise ValueError("component_log_probs has NaN/+inf on real steps; record ln pi_m(a|s) of every component.")
    per_component = torch.where(real.unsqueeze(-1), lp, torch.zeros((), dtype=torch.float64)).sum(-2)  # [..., M]
    log_mix = torch.logsumexp(per_component + (sizes / sizes.sum()).log(), -1)
    if (log_mix == float("-inf")).any():
        idx = tuple((log_mix == float("-inf")).nonzero()[0].tolist())
        raise ValueError(f"trajectory {idx} has probability 0 under every mixture component: it cannot have been sampled "
                         "from the mixture; record the log-probabilities of the policies that acted.")
    log_u = torch.where(real, baseline_log_prob.to(torch.float64), torch.zeros((), dtype=torch.float64)).sum(-1)
    return log_u - log_mix
