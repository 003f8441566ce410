"""The thresholds ``epsilon_i`` of constraint (3) from Hoeffding's bound (section 4.1), in its two
readings: the per-step feature range times ``sum_t gamma^t`` as written, or the range of the sampled
trajectories' own counts.

Example:
    >>> hoeffding_epsilon(10, 0.5, 0.99, 40, 0.0, 1.0).item() > 0
    True
"""

from __future__ import annotations

import math

import torch

from reirl_torch.objectives.counts import _check_result
from reirl_torch.validation import check_delta, check_finite, check_gamma, check_int, check_real, check_tensor

__all__ = ["hoeffding_epsilon", "hoeffding_epsilon_of_counts"]


def hoeffding_epsilon(
    num_demos: int,
    delta: float,
    gamma: float,
    horizon: int,
    feature_min: torch.Tensor | float,
    feature_max: torch.Tensor | float,
) -> torch.Tensor:
    """Thresholds ``epsilon_i`` of constraint (3) from Hoeffding's bound, section 4.1, as written.

    ``epsilon_i = sqrt(-ln(1 - delta) / (2 n)) * (gamma^(H+1) - 1) / (gamma - 1) * (max f_i - min f_i)``.

    Args:
        num_demos: n, the number of demonstrated trajectories.
        delta: confidence probability in (0, 1).
        gamma: discount factor in (0, 1]; ``gamma = 1`` uses the limit ``H + 1``.
        horizon: H.
        feature_min: ``min_{s,a} f_i(s, a)`` (scalar or ``[k]``).
        feature_max: ``max_{s,a} f_i(s, a)`` (scalar or ``[k]``).

    Example:
        >>> hoeffding_epsilon(10, 0.5, 0.99, 40, 0.0, 1.0).item() > 0
        True
    """
    num_demos = check_int(num_demos, "num_demos", minimum=1, fix="there are no demonstrations to bound.")
    delta = check_delta(delta, "delta")
    gamma = check_gamma(gamma)
    horizon = check_int(horizon, "horizon", minimum=1)
    fmin = _feature_bound(feature_min, "feature_min")
    fmax = _feature_bound(feature_max, "feature_max")
    if fmin.shape != fmax.shape and fmin.ndim and fmax.ndim:
        raise ValueError(f"feature_min {tuple(fmin.shape)} and feature_max {tuple(fmax.shape)} must have the same [k] shape.")
    if (fmax < fmin).any():
        raise ValueError(f"feature_max {fmax} must be >= feature_min {fmin}.")
    geometric = (horizon + 1) if gamma == 1.0 else (gamma ** (horizon + 1) - 1.0) / (gamma - 1.0)
    out = math.sqrt(-math.log(1.0 - delta) / (2.0 * num_demos)) * geometric * (fmax - fmin)
    return _check_result("hoeffding_epsilon", out, "the feature range is too large; rescale the features.")


def hoeffding_epsilon_of_counts(num_demos: int, delta: float, counts: torch.Tensor) -> torch.Tensor:
    """Section 4.1's thresholds with the range of the sampled trajectories' counts in place of the bound on it.

    ``epsilon_i = sqrt(-ln(1 - delta) / (2 n)) * (max_j f_i^{tau_j} - min_j f_i^{tau_j})`` over the ``[N, k]``
    counts ``counts``: the second reading of section 4.1 (the range of the counts themselves, where
    :func:`hoeffding_epsilon` bounds it by the per-step range times ``sum_t gamma^t``).

    Example:
        >>> hoeffding_epsilon_of_counts(2, 0.5, torch.tensor([[0.0, 1.0], [2.0, 1.0]])).tolist()
        [0.8325546383857727, 0.0]
    """
    num_demos = check_int(num_demos, "num_demos", minimum=1, fix="there are no demonstrations to bound.")
    delta = check_delta(delta, "delta")
    check_tensor(counts, "counts")
    if counts.ndim != 2 or counts.shape[0] < 1:
        raise ValueError(f"counts must be [N, k] trajectory feature counts with N >= 1, got shape {tuple(counts.shape)}.")
    out = math.sqrt(-math.log(1.0 - delta) / (2.0 * num_demos)) * (counts.max(0).values - counts.min(0).values)
    return _check_result("hoeffding_epsilon_of_counts", out, "the counts' range is too large; rescale the features.")


def _feature_bound(value: torch.Tensor | float, name: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        check_tensor(value, name)
        if value.ndim > 1:
            raise ValueError(f"{name} must be a scalar or a [k] vector, got shape {tuple(value.shape)}.")
        t = value.detach().to(torch.get_default_dtype())
    else:
        t = torch.tensor(check_real(value, name), dtype=torch.get_default_dtype())
    check_finite(name, t, fix=f"pass the finite range of each feature (representable in {t.dtype}).")
    return t
