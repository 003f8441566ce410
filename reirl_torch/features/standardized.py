"""``StandardizedFeatures``: features rescaled so that their trajectory counts have unit spread over the samples.

Section 5.3's 290 time-localized counts differ in scale by orders of magnitude (squared velocities against an
in-cup indicator); the reproduction (``reirl_torch.reproduce.ball_in_cup``) fits RE-IRL on the counts
standardized with the method's own N samples, ``F_i = (c_i - mu_i) / sigma_i``. This map does the same inside
the card's pipeline: ``f'_i(s_t, a_t) = f_i(s_t, a_t) / sigma_i``, with ``mu_i`` and ``sigma_i`` (ddof 1) the
mean and standard deviation of the base map's counts ``c_i(tau) = sum_t gamma^t f_i`` over the first round's
sampled trajectories. :class:`reirl_torch.lightning.REIRLModule` fits them at the start of the fit
(:meth:`StandardizedFeatures.fit_counts`); they are buffers, so a checkpoint carries them and the reward
it evaluates is the one that was fitted.

The counts of ``f'`` are ``c_i / sigma_i = F_i + mu_i / sigma_i``: the reproduction's standardized counts
shifted by one constant vector. The RE-IRL dual (Eq. 6, ``theta . f_hat - ln sum_j w_j exp(theta . f_j)``), the
held-out score of ``regularization="auto"`` (``theta . f(tau_d) - ln Z_hat_d``) and the count ranges of
Hoeffding's bound are unchanged by such a shift, so theta is the reproduction's, and a learned reward differs
from the reproduction's score of a movement by a constant (``theta . mu / sigma``), which no ranking (the
test search) sees. The features are returned in float64: a count whose mean lies ~100 standard deviations
from 0 (ball-in-a-cup has such features) loses ~1e-4 of a standard deviation when 200 float32 terms are summed.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch.features import TabularFeatures
    >>> fm = StandardizedFeatures(TabularFeatures(torch.tensor([[1.0, 0.0], [3.0, 1.0]]), key="state"))
    >>> fm.fit_counts(torch.tensor([[2.0, 0.0], [6.0, 2.0]]))
    >>> fm.count_std.tolist()
    [2.8284271247461903, 1.4142135623730951]
    >>> fm(TensorDict({"state": torch.tensor([1])}, [1])).dtype
    torch.float64
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from reirl_torch.features.base import FeatureMap

__all__ = ["StandardizedFeatures", "MIN_RELATIVE_STD", "count_scales"]

MIN_RELATIVE_STD = 1e-8
"""A feature whose counts spread less than ``MIN_RELATIVE_STD * (1 + |mu_i|)`` over the samples keeps scale 1
(the reproduction's rule: a constant feature is not blown up by a rounding-level spread)."""


def count_scales(counts: torch.Tensor, min_relative_std: float = MIN_RELATIVE_STD) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean, std)`` of ``[N, k]`` counts over the trajectories (std with ddof 1), a std below
    ``min_relative_std * (1 + |mean|)`` replaced by 1 (see :data:`MIN_RELATIVE_STD`).

    Example:
        >>> count_scales(torch.tensor([[1.0, 5.0], [3.0, 5.0]]))[1].tolist()
        [1.4142135381698608, 1.0]
    """
    mean, std = counts.mean(0), counts.std(0)
    return mean, torch.where(std > min_relative_std * (1 + mean.abs()), std, torch.ones_like(std))


class StandardizedFeatures(FeatureMap):
    """The features of ``base`` divided by the standard deviation of their counts over sampled trajectories.

    Args:
        base: the feature map to standardize (e.g. ``TimeGaussianFeatures(BallInCupFeatures(), 10, 200)``).
        min_relative_std: see :data:`MIN_RELATIVE_STD`.

    Buffers (saved with the module): ``count_mean`` ``[k]``, ``count_std`` ``[k]`` (float64) and
    ``num_trajectories`` (how many counts they came from; 0 = not fitted yet).

    Raises:
        RuntimeError: when features are asked for before :meth:`fit_counts` (or a loaded state) set the scales.
    """

    def __init__(self, base: FeatureMap, min_relative_std: float = MIN_RELATIVE_STD) -> None:
        super().__init__()
        if not isinstance(base, FeatureMap):
            raise TypeError(f"StandardizedFeatures(base=...) must be a FeatureMap, got {type(base).__name__}.")
        if not (float(min_relative_std) >= 0.0):
            raise ValueError(f"min_relative_std must be >= 0, got {min_relative_std!r}.")
        self.base = base
        self.absorbing_aware = bool(getattr(base, "absorbing_aware", False))  # a rescale keeps zeros zero
        self.min_relative_std = float(min_relative_std)
        self.in_keys = list(base.in_keys)
        self.num_features = base.num_features
        self.feature_names = list(base.feature_names)
        k = self.num_features
        self.register_buffer("count_mean", torch.zeros(k, dtype=torch.float64))
        self.register_buffer("count_std", torch.ones(k, dtype=torch.float64))
        self.register_buffer("num_trajectories", torch.zeros((), dtype=torch.float64))

    @property
    def fitted(self) -> bool:
        """Whether the scales were set (by :meth:`fit_counts` or a loaded state)."""
        return bool(self.num_trajectories > 0)

    def base_counts(self, trajectories, gamma: float) -> torch.Tensor:
        """``[N, k]`` float64 counts of the base map over ``trajectories`` (a ``reirl_torch.data.Trajectories``)."""
        from reirl_torch.objectives.functional import discounted_feature_counts

        f = self.base(trajectories.td).to(torch.float64)
        # a base that does not know absorbing steps has features 0 there (what AbsorbingFeatures around this map gives)
        steps = trajectories.mask if self.absorbing_aware else getattr(trajectories, "lived", trajectories.mask)
        f = torch.where(steps.unsqueeze(-1), f, torch.zeros((), dtype=f.dtype))
        return discounted_feature_counts(f, gamma, trajectories.mask)

    def fit_counts(self, counts: torch.Tensor) -> None:
        """Set ``count_mean`` / ``count_std`` from ``[N, k]`` counts of the base map (N >= 2; std with ddof 1)."""
        if not isinstance(counts, torch.Tensor) or counts.ndim != 2 or counts.shape[1] != self.num_features:
            raise ValueError(f"StandardizedFeatures.fit_counts needs [N, {self.num_features}] counts, got "
                             f"{tuple(getattr(counts, 'shape', ()))}.")
        if counts.shape[0] < 2:
            raise ValueError(f"StandardizedFeatures.fit_counts needs at least 2 trajectories for a standard deviation, got "
                             f"{counts.shape[0]}; sample more (data.num_samples >= 2).")
        c = counts.detach().to(torch.float64)
        if not bool(torch.isfinite(c).all()):
            raise ValueError("StandardizedFeatures.fit_counts: the counts have NaN/inf entries; check the base features.")
        mean, std = count_scales(c, self.min_relative_std)
        self.count_mean.copy_(mean)
        self.count_std.copy_(std)
        self.num_trajectories.fill_(float(c.shape[0]))

    def standardize(self, counts: torch.Tensor) -> torch.Tensor:
        """``(c - mu) / sigma`` of base-map counts ``[..., k]``: the reproduction's standardized counts."""
        return (counts.to(torch.float64) - self.count_mean) / self.count_std

    def features(self, td: TensorDictBase) -> torch.Tensor:
        if not self.fitted:
            raise RuntimeError(
                "StandardizedFeatures: the count scales are not set yet. REIRLModule sets them from the first round's "
                "samples at the start of the fit; from Python call fit_counts(base_counts(samples, gamma)) first.")
        return self.base(td).to(torch.float64) / self.count_std
