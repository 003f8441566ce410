"""``TimeGaussianFeatures``: a per-step map localized in time by Gaussian bases (section 5.3)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap, _get

__all__ = ["TimeGaussianFeatures"]


class TimeGaussianFeatures(FeatureMap):
    """Localize a per-step map in time with ``B`` equispaced Gaussians over the horizon (section 5.3).

    ``f_{i,j}(s_t, a_t) = f_i(s_t, a_t) * phi_j(t)`` with ``phi_j(t) = exp(-(t - c_j)^2 / (2 sigma^2))``,
    ``c_j`` equispaced on ``[0, horizon - 1]``; ``k * B`` features (29 * 10 = 290 in the paper).
    With ``normalize=True`` the ``phi_j(t)`` sum to 1 at every t (normalized Gaussian weighting).
    The time index is read from ``keys.STEP_COUNT`` (0 at the first step).

    Args:
        base: the per-step feature map.
        num_bases: B.
        horizon: number of steps T the bases span.
        width: sigma in steps; default ``horizon / num_bases``.
        normalize: normalize the bases to sum to 1 at every step.
        step_key: key of the step count.

    Example:
        >>> from reirl_torch.features import TabularFeatures
        >>> fm = TimeGaussianFeatures(TabularFeatures.one_hot(29), num_bases=10, horizon=200)
        >>> fm.num_features, fm.feature_names[10]
        (290, 'onehot_1@t0')
    """

    def __init__(
        self,
        base: FeatureMap,
        num_bases: int = 10,
        horizon: int = 100,
        width: float | None = None,
        normalize: bool = False,
        step_key: NestedKey = keys.STEP_COUNT,
    ) -> None:
        super().__init__()
        if num_bases < 1 or horizon < 1:
            raise ValueError(f"num_bases and horizon must be >= 1, got {num_bases} and {horizon}.")
        self.base = base
        self.absorbing_aware = bool(getattr(base, "absorbing_aware", False))  # zero base features stay zero
        self.num_bases = num_bases
        self.horizon = horizon
        self.step_key = step_key
        self.normalize = normalize
        centers = torch.linspace(0.0, horizon - 1.0, num_bases) if num_bases > 1 else torch.zeros(1)
        self.register_buffer("centers", centers)
        self.width = float(width) if width is not None else horizon / num_bases
        if self.width <= 0:
            raise ValueError(f"width must be > 0, got {self.width}.")
        self.in_keys = [*base.in_keys, step_key]
        self.num_features = base.num_features * num_bases
        self.feature_names = [f"{n}@t{j}" for n in base.feature_names for j in range(num_bases)]

    def basis(self, t: torch.Tensor) -> torch.Tensor:
        """``[..., B]`` basis values at steps ``t``."""
        z = (t.to(self.centers.dtype).unsqueeze(-1) - self.centers) / self.width
        phi = torch.exp(-0.5 * z * z)
        if self.normalize:
            phi = phi / phi.sum(-1, keepdim=True)
        return phi

    def features(self, td: TensorDictBase) -> torch.Tensor:
        t = _get(td, self.step_key, "TimeGaussianFeatures")
        if t.shape == (*td.batch_size, 1):
            t = t.squeeze(-1)
        if tuple(t.shape) != tuple(td.batch_size):
            raise ValueError(
                f"TimeGaussianFeatures: {self.step_key!r} has shape {tuple(t.shape)}, expected {tuple(td.batch_size)}."
            )
        f = self.base(td)
        phi = self.basis(t).to(f.dtype)
        return (f.unsqueeze(-1) * phi.unsqueeze(-2)).flatten(-2)
