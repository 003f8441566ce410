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
    """Learned features: an MLP on observation (and action) keys, with input normalization.

    With a learned feature map the RE-IRL dual is no longer concave in the joint parameters
    (theta, MLP weights): fits find a local optimum that depends on the initialization seed (use Adam,
    ``l2`` on theta and weight decay on the MLP).

    Inputs are standardized, ``(x - loc) / scale``, with statistics of the real steps of the
    demonstrations and samples (:meth:`update_normalization`; ``REIRLModule`` does it once at the start
    of a fit). They are buffers, so they are saved in the checkpoint and a resumed fit or a loaded reward
    uses the same ones. Until fitted, the normalization is the identity. One-hot inputs (integer actions
    listed in ``one_hot``) are not normalized.

    Args:
        in_keys: keys concatenated as the input, e.g. ``[("next", "observation")]`` (reward on the entered
            state) or ``["observation", "action"]`` (on the state and action of the step).
        in_dims: width of each key (the number of classes for a ``one_hot`` key).
        num_features: k.
        hidden: widths of the hidden layers.
        output_activation: bounds the features (default ``nn.Sigmoid``: features in (0, 1), which keeps
            theta . f on a scale comparable to indicator features); None for linear outputs.
        names: optional feature names.
        one_hot: keys holding integer indices (discrete actions) to one-hot encode.
        normalize: standardize the (non one-hot) inputs with the fitted statistics.

    Example:
        >>> from tensordict import TensorDict
        >>> from reirl_torch import keys
        >>> fm = MLPFeatures([keys.OBSERVATION, keys.ACTION], [2, 3], num_features=4, one_hot=[keys.ACTION])
        >>> td = TensorDict({keys.OBSERVATION: 5 + torch.rand(6, 2), keys.ACTION: torch.tensor([0, 1, 2, 0, 1, 2])}, [6])
        >>> fm.update_normalization(td)
        >>> fm(td).shape, bool(fm.input_loc[0] > 4)
        (torch.Size([6, 4]), True)
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        num_features: int = 8,
        hidden: Sequence[int] = (64, 64),
        output_activation: type[nn.Module] | None = nn.Sigmoid,
        names: Sequence[str] | None = None,
        one_hot: Sequence[NestedKey] = (),
        normalize: bool = True,
    ) -> None:
        super().__init__()
        self._set_inputs(in_keys, in_dims)
        one_hot = list(one_hot)
        unknown = [k for k in one_hot if k not in self.in_keys]
        if unknown:
            raise ValueError(f"MLPFeatures: one_hot keys {unknown} are not among in_keys {self.in_keys}.")
        self.one_hot = [k for k in self.in_keys if k in one_hot]
        self.normalize = bool(normalize)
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
        d = sum(self.in_dims)
        scaled = torch.cat([torch.full((dim,), key not in self.one_hot) for key, dim in zip(self.in_keys, self.in_dims)])
        self.register_buffer("normalized_inputs", scaled)
        self.register_buffer("input_loc", torch.zeros(d))
        self.register_buffer("input_scale", torch.ones(d))
        self.register_buffer("input_m2", torch.zeros(d))
        self.register_buffer("input_count", torch.zeros((), dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        # checkpoints written before input normalization existed: identity normalization
        for name in ("normalized_inputs", "input_loc", "input_scale", "input_m2", "input_count"):
            if prefix + name not in state_dict:
                state_dict[prefix + name] = getattr(self, name).clone()
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs)

    def raw_inputs(self, td: TensorDictBase) -> torch.Tensor:
        """``[*td.batch_size, sum(in_dims)]`` concatenated (one-hot encoded) inputs, before normalization."""
        xs = []
        batch = tuple(td.batch_size)
        for key, dim in zip(self.in_keys, self.in_dims):
            x = _get(td, key, "MLPFeatures")
            if key in self.one_hot:
                if x.shape == (*batch, 1):
                    x = x.squeeze(-1)
                if x.is_floating_point():
                    raise ValueError(f"MLPFeatures: one_hot key {key!r} must hold integer indices, got dtype {x.dtype}.")
                if x.numel() and (x.min() < 0 or x.max() >= dim):
                    raise ValueError(f"MLPFeatures: one_hot key {key!r} has indices outside [0, {dim}).")
                x = nn.functional.one_hot(x.long(), dim)
            elif x.shape == batch:
                x = x.unsqueeze(-1)
            if tuple(x.shape) != (*batch, dim):
                raise ValueError(f"MLPFeatures: key {key!r} has shape {tuple(x.shape)}, expected {(*batch, dim)}.")
            xs.append(x.to(self.net[0].weight.dtype))
        return torch.cat(xs, -1)

    @torch.no_grad()
    def input_moments(self, td: TensorDictBase, mask: torch.Tensor | None = None) -> torch.Tensor:
        """``[1 + 2 d]`` float64 ``(count, mean, M2)`` of the inputs of ``td``'s steps (``mask``: the real ones)."""
        if mask is None and keys.MASK in td.keys() and td.batch_dims >= 1:
            mask = td.get(keys.MASK)
        x = self.raw_inputs(td).to(torch.float64)
        x = x[mask] if mask is not None else x.reshape(-1, x.shape[-1])
        d = x.shape[-1]
        if x.shape[0] == 0:
            return torch.zeros(1 + 2 * d, dtype=torch.float64)
        mean = x.mean(0)
        return torch.cat([torch.tensor([float(x.shape[0])], dtype=torch.float64), mean, ((x - mean) ** 2).sum(0)])

    @staticmethod
    def combine_moments(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Chan's parallel update: the ``(count, mean, M2)`` of the union of two sets of steps."""
        d = (a.shape[0] - 1) // 2
        n_a, n_b = float(a[0]), float(b[0])
        if n_b == 0:
            return a.clone()
        if n_a == 0:
            return b.clone()
        n = n_a + n_b
        delta = b[1 : 1 + d] - a[1 : 1 + d]
        mean = a[1 : 1 + d] + delta * (n_b / n)
        m2 = a[1 + d :] + b[1 + d :] + delta**2 * (n_a * n_b / n)
        return torch.cat([torch.tensor([n], dtype=torch.float64), mean, m2])

    @torch.no_grad()
    def merge_moments(self, moments: torch.Tensor) -> None:
        """Merge ``(count, mean, M2)`` (:meth:`input_moments`) into the running statistics."""
        d = self.input_loc.shape[0]
        mine = torch.cat([self.input_count.reshape(1).to(torch.float64), self.input_loc.to(torch.float64), self.input_m2.to(torch.float64)])
        total = self.combine_moments(mine, moments.to(torch.float64))
        n, mean, m2 = total[0], total[1 : 1 + d], total[1 + d :]
        if n == 0:
            return
        std = (m2 / n).sqrt()
        scale = torch.where(std > 1e-6, std, torch.ones_like(std))
        keep = self.normalized_inputs
        self.input_loc.copy_(torch.where(keep, mean, 0.0).to(self.input_loc.dtype))
        self.input_m2.copy_(torch.where(keep, m2, 0.0).to(self.input_m2.dtype))
        self.input_scale.copy_(torch.where(keep, scale, 1.0).to(self.input_scale.dtype))
        self.input_count.fill_(float(n))

    @torch.no_grad()
    def update_normalization(self, td: TensorDictBase, mask: torch.Tensor | None = None) -> None:
        """Merge the inputs of ``td``'s steps (``mask``: the real ones) into the running mean/variance.

        Chan's parallel update of (count, mean, M2); ``scale`` = std, floored at 1e-6 (1 for constant
        inputs). Call it on demonstrations and samples before fitting.
        """
        self.merge_moments(self.input_moments(td, mask))

    @property
    def normalization_fitted(self) -> bool:
        return bool(self.input_count > 0)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        x = self.raw_inputs(td)
        if self.normalize:
            x = (x - self.input_loc.to(x.dtype)) / self.input_scale.to(x.dtype)
        return self.net(x)
