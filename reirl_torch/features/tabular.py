"""``TabularFeatures``: a feature-table lookup by an integer index (state or feature row)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap, _get

__all__ = ["TabularFeatures"]


class TabularFeatures(FeatureMap):
    """Lookup ``table[index]``: index (state, or a tabular env's feature row) -> feature row.

    Args:
        table: ``[F, k]`` feature table (``torch.eye(F)`` for one-hot features).
        key: integer key read from the tensordict; tabular envs write ``("next", keys.FEATURE_INDEX)``
            for rewards on transitions, ``keys.STATE`` gives state features.
        names: optional feature names.

    Example:
        >>> TabularFeatures.one_hot(4, key=keys.STATE).num_features
        4
    """

    def __init__(
        self,
        table: torch.Tensor,
        key: NestedKey = (keys.NEXT, keys.FEATURE_INDEX),
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if table.ndim != 2:
            raise ValueError(f"table must be [F, k], got shape {tuple(table.shape)}.")
        if not torch.isfinite(table).all():
            raise ValueError("table must be finite (it has NaN/inf entries).")
        # a float64 table stays float64 (exact counts for analysis); anything else becomes the default dtype
        dtype = table.dtype if table.dtype == torch.float64 else torch.get_default_dtype()
        # a copy, never a view of the caller's tensor (e.g. a cached env model's feature table): loading a
        # checkpoint into this buffer must not write through into the env's ground truth
        self.register_buffer("table", table.detach().to(dtype).clone())
        self.key = key
        self.in_keys = [key]
        self.num_features = table.shape[1]
        self._set_names(names, "tabular_")

    @classmethod
    def one_hot(cls, num: int, key: NestedKey = keys.STATE) -> TabularFeatures:
        """One indicator feature per index."""
        return cls(torch.eye(num), key=key, names=[f"onehot_{i}" for i in range(num)])

    def features(self, td: TensorDictBase) -> torch.Tensor:
        idx = _get(td, self.key, "TabularFeatures")
        if idx.shape == (*td.batch_size, 1):
            idx = idx.squeeze(-1)
        if idx.dtype.is_floating_point:
            raise ValueError(f"TabularFeatures: key {self.key!r} must hold integer indices, got dtype {idx.dtype}.")
        if idx.numel() and (idx.min() < 0 or idx.max() >= self.table.shape[0]):
            raise ValueError(
                f"TabularFeatures: key {self.key!r} has indices in [{idx.min().item()}, {idx.max().item()}], "
                f"outside the table's {self.table.shape[0]} rows."
            )
        return self.table[idx.long()]
