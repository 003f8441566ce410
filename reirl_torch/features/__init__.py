"""Reward feature maps: ``nn.Module``s from a step tensordict to ``[..., k]`` features.

The reward of RE-IRL is linear in the features, ``R(s, a) = sum_i theta_i f_i(s, a)`` (section 2);
a feature map may itself be learned (:class:`MLPFeatures`), in which case the dual is no longer concave.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> from reirl_torch.features import TabularFeatures, TimeGaussianFeatures, LinearReward
    >>> fmap = TabularFeatures(torch.eye(3), key=keys.STATE, names=["a", "b", "c"])
    >>> td = TensorDict({keys.STATE: torch.tensor([[0, 2]]), keys.STEP_COUNT: torch.tensor([[0, 1]])}, [1, 2])
    >>> fmap(td).shape
    torch.Size([1, 2, 3])
    >>> TimeGaussianFeatures(fmap, num_bases=4, horizon=2)(td).shape
    torch.Size([1, 2, 12])
    >>> LinearReward(fmap, torch.tensor([1.0, 2.0, 3.0]))(td)[keys.LEARNED_REWARD]
    tensor([[1., 3.]])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from reirl_torch import keys

__all__ = [
    "FeatureMap",
    "LinearFeatures",
    "TabularFeatures",
    "TimeGaussianFeatures",
    "MLPFeatures",
    "LinearReward",
]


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
        self.register_buffer("table", table.to(dtype))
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


class LinearReward(TensorDictModuleBase):
    """Per-step learned reward ``theta . f`` written into the tensordict (section 2).

    Any TorchRL component can consume it: e.g. ``out_key=("next", "reward")`` to replace the env's reward.

    Args:
        feature_map: the feature map f.
        theta: ``[k]`` reward weights.
        out_key: where to write the reward; ``[..., 1]`` when ``unsqueeze=True`` (TorchRL's reward shape).

    Example:
        >>> from tensordict import TensorDict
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
        """``[*td.batch_size]`` reward theta . f."""
        f = self.feature_map(td)
        return f @ self.theta.to(f.dtype)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        r = self.reward(td)
        td.set(self.out_keys[0], r.unsqueeze(-1) if self.unsqueeze else r)
        return td
