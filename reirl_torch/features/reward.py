"""``LinearReward``: the per-step learned reward theta . f as a TensorDict module (section 2)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.features.absorbing import AbsorbingFeatures
from reirl_torch.features.base import FeatureMap

__all__ = ["LinearReward"]


class LinearReward(TensorDictModuleBase):
    """Per-step learned reward ``theta . f`` written into the tensordict (section 2).

    Any TorchRL component can consume it: e.g. ``out_key=("next", "reward")`` to replace the env's reward.

    With an :class:`~reirl_torch.features.AbsorbingFeatures` map the reward is relative to the absorbing state:
    ``theta . f - theta_abs`` (``theta_abs`` = the indicator's weight, ``theta[-1]``). An env that terminates pays
    nothing after its last step, which is what the absorbing state is then worth; and on a fixed horizon only
    differences of theta . f are identified (with a constant base feature, theta_1 and theta_abs shift together),
    so ``theta . f`` of a lived step alone has no meaning. An absorbing step's reward is 0.

    Args:
        feature_map: the feature map f.
        theta: ``[k]`` reward weights.
        out_key: where to write the reward; ``[..., 1]`` when ``unsqueeze=True`` (TorchRL's reward shape).

    Example:
        >>> from tensordict import TensorDict
        >>> from reirl_torch.features import TabularFeatures
        >>> r = LinearReward(TabularFeatures(torch.eye(2), key=keys.STATE), torch.tensor([0.5, -1.0]))
        >>> r(TensorDict({keys.STATE: torch.tensor([0, 1])}, [2]))[keys.LEARNED_REWARD]
        tensor([ 0.5000, -1.0000])
    """

    def __init__(
        self,
        feature_map: FeatureMap,
        theta: torch.Tensor,
        out_key: NestedKey = keys.LEARNED_REWARD,
        unsqueeze: bool = False,
    ) -> None:
        super().__init__()
        if theta.shape != (feature_map.num_features,):
            raise ValueError(
                f"theta must have shape ({feature_map.num_features},) to match {type(feature_map).__name__}, "
                f"got {tuple(theta.shape)}."
            )
        self.feature_map = feature_map
        self.register_buffer("theta", theta.detach().clone().to(torch.get_default_dtype()))
        self.in_keys = list(feature_map.in_keys)
        self.out_keys = [out_key]
        self.unsqueeze = unsqueeze

    def reward(self, td: TensorDictBase) -> torch.Tensor:
        """``[*td.batch_size]`` reward theta . f (minus theta_abs with an ``AbsorbingFeatures`` map)."""
        f = self.feature_map(td)
        theta = self.theta.to(f.dtype)
        r = f @ theta
        if isinstance(self.feature_map, AbsorbingFeatures):
            r = r - theta[-1]
        return r

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        r = self.reward(td)
        td.set(self.out_keys[0], r.unsqueeze(-1) if self.unsqueeze else r)
        return td
