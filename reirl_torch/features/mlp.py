"""``MLPFeatures``: learned (neural) reward features."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap, _get

__all__ = ["MLPFeatures"]


class MLPFeatures(FeatureMap):
    """Learned features: an MLP on float keys (e.g. the gridworld's (x, y) coordinates).

    With a learned feature map the RE-IRL dual is no longer concave in the joint parameters
    (theta, MLP weights): fits find a local optimum that depends on the initialization seed.

    Args:
        in_keys: float keys concatenated as the input.
        in_dims: width of each key.
        num_features: k.
        hidden: widths of the hidden layers.
        output_activation: bounds the features (default ``nn.Sigmoid``: features in (0, 1), which keeps
            theta . f on a scale comparable to indicator features).

    Example:
        >>> from tensordict import TensorDict
        >>> fm = MLPFeatures([keys.OBSERVATION], [2], num_features=4)
        >>> fm(TensorDict({keys.OBSERVATION: torch.rand(5, 2)}, [5])).shape
        torch.Size([5, 4])
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        num_features: int = 8,
        hidden: Sequence[int] = (64, 64),
        output_activation: type[nn.Module] | None = nn.Sigmoid,
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        self._set_inputs(in_keys, in_dims)
        layers: list[nn.Module] = []
        width = sum(self.in_dims)
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, num_features))
        if output_activation is not None:
            layers.append(output_activation())
        self.net = nn.Sequential(*layers)
        self.num_features = num_features
        self._set_names(names, "mlp_")

    def features(self, td: TensorDictBase) -> torch.Tensor:
        xs = []
        for key, dim in zip(self.in_keys, self.in_dims):
            x = _get(td, key, "MLPFeatures")
            if x.shape == tuple(td.batch_size):
                x = x.unsqueeze(-1)
            if tuple(x.shape) != (*td.batch_size, dim):
                raise ValueError(f"MLPFeatures: key {key!r} has shape {tuple(x.shape)}, expected {(*td.batch_size, dim)}.")
            xs.append(x.to(self.net[0].weight.dtype))
        return self.net(torch.cat(xs, -1))
