"""The 29 per-step reward features of section 5.3 (:class:`BallInCupFeatures`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup.model import CUP_DEPTH, in_cup

__all__ = ["FEATURE_NAMES", "ball_in_cup_features", "BallInCupFeatures"]

_BASE_FEATURE_NAMES = [
    "cup_x", "cup_y", "cup_z", "cup_vx", "cup_vy", "cup_vz",
    "ball_rel_x", "ball_rel_y", "ball_rel_z", "ball_rel_vx", "ball_rel_vy", "ball_rel_vz",
    "distance", "angle",
]  # fmt: skip
FEATURE_NAMES = _BASE_FEATURE_NAMES + [f"{n}^2" for n in _BASE_FEATURE_NAMES] + ["in_cup"]
"""The 29 per-step features of section 5.3, in order."""


def ball_in_cup_features(observation: torch.Tensor) -> torch.Tensor:
    """The 29 per-step features (:data:`FEATURE_NAMES`) of ``[..., 12]`` observations -> ``[..., 29]``.

    Absolute cup position (the cup starts at the origin) and velocity; ball position and velocity relative
    to the rim centre (cup origin + 8 cm up); ball-rim distance; ball-cup angle ``atan2(|r_xy|, r_z)``
    (0 = ball straight above the rim, pi = hanging below); the squares of these 14; binary in-cup.
    """
    cup_p, cup_v = observation[..., 0:3], observation[..., 3:6]
    rim = cup_p.clone()
    rim[..., 2] = rim[..., 2] + CUP_DEPTH
    r = observation[..., 6:9] - rim
    rv = observation[..., 9:12] - cup_v
    dist = torch.linalg.vector_norm(r, dim=-1, keepdim=True)
    angle = torch.atan2(torch.linalg.vector_norm(r[..., :2], dim=-1), r[..., 2]).unsqueeze(-1)
    base = torch.cat([cup_p, cup_v, r, rv, dist, angle], dim=-1)
    inside = in_cup(observation).to(base.dtype).unsqueeze(-1)
    return torch.cat([base, base * base, inside], dim=-1)


try:  # the lead's FeatureMap base (reirl_torch.features)
    from reirl_torch.features import FeatureMap as _FeatureMap
except ImportError:  # pragma: no cover - standalone use
    _FeatureMap = torch.nn.Module  # type: ignore[misc, assignment]


class BallInCupFeatures(_FeatureMap):
    """FeatureMap of the 29 section-5.3 features, read from ``("next", "observation")`` (the state reached).

    Wrap with ``reirl_torch.features.TimeGaussianFeatures(BallInCupFeatures(), num_bases=10,
    horizon=HORIZON)`` for the paper's 290 time-localized features.

    Example:
        >>> from tensordict import TensorDict
        >>> fm = BallInCupFeatures()
        >>> td = TensorDict({("next", "observation"): torch.zeros(2, 5, 12)}, [2, 5])
        >>> fm(td).shape, fm.num_features
        (torch.Size([2, 5, 29]), 29)
    """

    def __init__(self, key=(keys.NEXT, keys.OBSERVATION)) -> None:
        super().__init__()
        self.key = key
        self.in_keys = [key]
        self.num_features = len(FEATURE_NAMES)
        self.feature_names = list(FEATURE_NAMES)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        return ball_in_cup_features(td.get(self.key))

    def forward(self, td: TensorDictBase) -> torch.Tensor:  # same as FeatureMap.forward when it exists
        if _FeatureMap is not torch.nn.Module:
            return super().forward(td)
        return self.features(td)
