"""Base class of reward feature maps and the shared key lookup."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn


__all__ = ["FeatureMap"]


def _get(td: TensorDictBase, key: NestedKey, who: str) -> torch.Tensor:
    value = td.get(key, None)
    if value is None:
        raise KeyError(
            f"{who} reads key {key!r}, which the tensordict does not have; its keys are "
            f"{sorted(map(str, td.keys(include_nested=True, leaves_only=True)))}. Pass the right key."
        )
    return value


class FeatureMap(nn.Module):
    """Base class: ``forward(td) -> [*td.batch_size, num_features]``.

    Subclasses set ``in_keys``, ``num_features`` and ``feature_names`` and implement :meth:`features`.
    The base's ``forward`` checks the output shape, so a subclass that returns the wrong width fails
    with a message naming it.
    """

    in_keys: list[NestedKey]
    num_features: int
    feature_names: list[str]

    def features(self, td: TensorDictBase) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        out = self.features(td)
        expected = (*td.batch_size, self.num_features)
        if tuple(out.shape) != expected:
            raise ValueError(
                f"{type(self).__name__} returned features of shape {tuple(out.shape)}, expected {expected} "
                f"(tensordict batch {tuple(td.batch_size)} + num_features {self.num_features})."
            )
        return out

    def _concat_inputs(self, td: TensorDictBase) -> torch.Tensor:
        """The float inputs ``in_keys`` concatenated on the last dim, ``[*td.batch_size, sum(in_dims)]`` (a scalar
        per step counts as width 1); a missing key or a wrong width raises, naming the map and the key."""
        batch = td.batch_size
        parts = []
        for key, dim in zip(self.in_keys, self.in_dims):
            x = _get(td, key, type(self).__name__)
            if x.shape == tuple(batch):
                x = x.unsqueeze(-1)
            if tuple(x.shape) != (*batch, dim):
                raise ValueError(f"{type(self).__name__}: key {key!r} has shape {tuple(x.shape)}, expected {(*batch, dim)}.")
            parts.append(x.to(torch.get_default_dtype()))
        return torch.cat(parts, -1)

    def _set_inputs(self, in_keys: Sequence[NestedKey], in_dims: Sequence[int]) -> None:
        if len(in_keys) != len(in_dims):
            raise ValueError(f"in_keys ({len(in_keys)}) and in_dims ({len(in_dims)}) must have the same length.")
        self.in_keys = list(in_keys)
        self.in_dims = [int(d) for d in in_dims]

    def _set_names(self, names: Sequence[str] | None, prefix: str) -> None:
        if names is None:
            names = [f"{prefix}{i}" for i in range(self.num_features)]
        names = list(names)
        if len(names) != self.num_features:
            raise ValueError(f"names has {len(names)} entries, expected num_features = {self.num_features}.")
        self.feature_names = names
