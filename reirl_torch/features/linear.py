"""``LinearFeatures``: features linear in observation/action entries."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap, _get

__all__ = ["LinearFeatures"]


class LinearFeatures(FeatureMap):
    """Features linear in observation/action entries: their concatenation (plus an optional constant).

    Categorical entries (long) are one-hot encoded when listed in ``one_hot``.

    Args:
        in_keys: keys to read, e.g. ``[keys.OBSERVATION, keys.ACTION]``.
        in_dims: width of each key's last dim (1 for a scalar per step; the number of classes for ``one_hot``).
        one_hot: keys holding integer indices to one-hot encode.
        bias: append a constant-1 feature.
        names: optional feature names.

    Example:
        >>> from tensordict import TensorDict
        >>> fm = LinearFeatures([keys.OBSERVATION, keys.ACTION], [2, 3], one_hot=[keys.ACTION], bias=True)
        >>> td = TensorDict({keys.OBSERVATION: torch.ones(4, 2), keys.ACTION: torch.tensor([0, 1, 2, 0])}, [4])
        >>> fm(td).shape
        torch.Size([4, 6])
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        one_hot: Sequence[NestedKey] = (),
        bias: bool = False,
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        self._set_inputs(in_keys, in_dims)
        self.one_hot = [k for k in self.in_keys if k in list(one_hot)]
        self.bias = bias
        self.num_features = sum(self.in_dims) + int(bias)
        self._set_names(names, "linear_")

    def features(self, td: TensorDictBase) -> torch.Tensor:
        parts = []
        batch = td.batch_size
        for key, dim in zip(self.in_keys, self.in_dims):
            x = _get(td, key, "LinearFeatures")
            if key in self.one_hot:
                if x.shape == (*batch, 1):
                    x = x.squeeze(-1)
                x = nn.functional.one_hot(x.long(), dim)
            elif x.shape == tuple(batch):
                x = x.unsqueeze(-1)
            if tuple(x.shape) != (*batch, dim):
                raise ValueError(f"LinearFeatures: key {key!r} has shape {tuple(x.shape)}, expected {(*batch, dim)}.")
            parts.append(x.to(torch.get_default_dtype()))
        if self.bias:
            parts.append(torch.ones(*batch, 1, device=td.device))
        return torch.cat(parts, dim=-1)
