"""``AbsorbingFeatures``: a base feature map plus the indicator of the absorbing state (fixed horizons).

On a fixed horizon T an episode that ends early (Hopper falls) moves to an absorbing state for its remaining
steps (``Trajectories.to_absorbing``, ``horizon_handling="absorbing"``). There the base features are 0 and
one extra feature, the absorbing-state indicator, is 1; its weight theta_abs is learned like any other, so
ending early is rewarded or penalized by the fit (the learned reward of a lived step is comparable with
theta_abs), never by the padding.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> from reirl_torch.features import LinearFeatures
    >>> fm = AbsorbingFeatures(LinearFeatures([keys.OBSERVATION], [1], bias=True))
    >>> td = TensorDict({keys.OBSERVATION: torch.tensor([[2.0], [0.0]]), keys.ABSORBING: torch.tensor([False, True])}, [2])
    >>> fm(td).tolist()
    [[2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    >>> fm.feature_names
    ['linear_0', 'linear_1', 'absorbing']
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap

__all__ = ["AbsorbingFeatures"]


class AbsorbingFeatures(FeatureMap):
    """``[base(s, a) * (1 - absorbing), absorbing]``: ``base.num_features + 1`` features.

    The absorbing flag is read from ``absorbing_key`` (``keys.ABSORBING``, written by
    ``Trajectories.to_absorbing``). A step without that key (a live env step, e.g. while PPO trains on the
    learned reward) is not absorbing. ``absorbing_aware`` is True: ``Trajectories.features`` accepts this
    map on trajectories with absorbing steps (and refuses maps that would read their zeroed entries as a state).

    Args:
        base: the feature map of the lived steps.
        absorbing_key: key of the bool ``[...]`` flag.
        name: name of the indicator feature.
    """

    absorbing_aware = True

    def __init__(self, base: FeatureMap, absorbing_key: NestedKey = keys.ABSORBING, name: str = "absorbing") -> None:
        super().__init__()
        if not isinstance(base, torch.nn.Module):
            raise TypeError(f"AbsorbingFeatures: base must be a feature map (nn.Module), got {type(base).__name__}.")
        self.base = base
        self.absorbing_key = absorbing_key
        self.in_keys = [*getattr(base, "in_keys", []), absorbing_key]
        self.num_features = int(base.num_features) + 1
        self.feature_names = [*getattr(base, "feature_names", [f"f{i}" for i in range(base.num_features)]), name]

    def features(self, td: TensorDictBase) -> torch.Tensor:
        f = self.base(td)
        a = td.get(self.absorbing_key, None)
        if a is None:
            a = torch.zeros(td.batch_size, dtype=torch.bool, device=f.device)
        if a.shape == (*td.batch_size, 1):
            a = a.squeeze(-1)
        if tuple(a.shape) != tuple(td.batch_size) or a.dtype != torch.bool:
            raise ValueError(f"AbsorbingFeatures: {self.absorbing_key!r} must be bool {tuple(td.batch_size)}, got "
                             f"{a.dtype} {tuple(a.shape)}.")
        a = a.unsqueeze(-1)
        lived = torch.where(a, torch.zeros((), dtype=f.dtype, device=f.device), f)
        return torch.cat([lived, a.to(f.dtype)], -1)
