"""``MLPFeatures``: learned (neural) reward features, and the reward-space prior of bilevel fits
(:class:`RewardPrior`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from reirl_torch import keys
from reirl_torch.features.base import FeatureMap, _get

__all__ = ["MLPFeatures", "RewardPrior"]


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

    def features_of_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """``[..., k]`` features of raw (concatenated, one-hot encoded) inputs ``x`` (:meth:`raw_inputs`)."""
        x = x.to(self.net[0].weight.dtype)
        if self.normalize:
            x = (x - self.input_loc.to(x.dtype)) / self.input_scale.to(x.dtype)
        return self.net(x)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        return self.features_of_inputs(self.raw_inputs(td))


@dataclass
class RewardPrior:
    """The prior ``l2/2 * mean_u (theta . f_phi(u))^2`` over the distinct inputs u of the data, for bilevel fits.

    With a learnable feature map, ``l2/2 |theta|^2`` does not regularize the reward: the outer steps on phi
    can make the features larger, saturate them or align them, so that the same reward costs a smaller
    ``|theta|``. Where the expert's counts lie outside the hull of the sampled counts in some direction (the
    gridworld's goal, which uniform samples rarely enter), the likelihood grows without bound along it, and the
    outer steps then spend every feature on that direction. This prior is on the reward's values instead: it is
    the same for every phi that gives the same reward on the data's inputs. In the whitened basis
    ``f~(u) = sqrt(m) P[u]`` of the features over the m distinct inputs (``F_U / sqrt(m) = P S R^T``, the thin SVD;
    ``mean_u f~ f~^T = I``) it is the plain ``l2/2 |theta~|^2`` with ``theta~ = S R^T theta``, so the inner problem is
    :func:`reirl_torch.fit.fit_reirl` on the whitened counts. The inputs are the distinct rows of the raw inputs of
    every real step (demonstrations and samples), each counted once: a prior on the reward of each input (state),
    not of each visit, so that a rarely visited input (the goal) is regularized like any other. For one
    indicator feature per input it is ``l2 / m`` times the plain prior.

    ``outer_residual``: the Eq. (7) residual (relative, :func:`~reirl_torch.objectives.functional.optimality_residual`)
    of the reward ``r(u) = theta . f(u)`` as a reward of the inputs themselves, i.e. of the fit with one indicator
    feature per distinct input and prior ``l2 / m``. That problem is convex and no feature map can do better
    than its optimum, so a residual below the tolerance certifies that the outer problem is solved (globally),
    whatever phi is. It reaches 0 when the features span every reward on the m inputs (m <= k, as for discrete
    inputs); with more distinct inputs than features (continuous inputs) it need not.

    Cost: ``[N, m]`` visit counts; m is the number of distinct inputs, which for continuous inputs is every
    step of the data, and the prior then is per step. Meant for discrete (finitely many) inputs.

    Attributes:
        inputs: ``[m, d]`` the distinct raw inputs.
        expert_visits: ``[m]`` mean discounted visits of each input by the demonstrations (float64).
        sample_visits: ``[N, m]`` discounted visits by each sampled trajectory (float64).

    Example:
        >>> from tensordict import TensorDict
        >>> from reirl_torch.data import Trajectories
        >>> fm = MLPFeatures([("next", "observation")], [2], num_features=3, hidden=[8], normalize=False)
        >>> obs = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
        >>> t = Trajectories(TensorDict({"next": {"observation": obs}, "mask": torch.ones(2, 2, dtype=torch.bool)}, [2, 2]), validate=False)
        >>> prior = RewardPrior.from_trajectories(fm, t, t, gamma=0.5)
        >>> prior.inputs.shape, prior.sample_visits.tolist()
        (torch.Size([2, 2]), [[0.5, 1.0], [1.5, 0.0]])
    """

    inputs: torch.Tensor
    expert_visits: torch.Tensor
    sample_visits: torch.Tensor

    @classmethod
    @torch.no_grad()
    def from_trajectories(cls, feature_map: MLPFeatures, expert, sampled, gamma: float) -> "RewardPrior":
        """Distinct inputs and discounted visit counts (``sum_t gamma^t [x_t = u]``, real steps only) of the
        demonstrations ``expert`` and the samples ``sampled`` (:class:`reirl_torch.data.Trajectories`)."""
        if not isinstance(feature_map, MLPFeatures):
            raise ValueError(f"RewardPrior needs MLPFeatures (distinct raw inputs), got {type(feature_map).__name__}; "
                             "use l2_on='theta' for other feature maps.")
        xs, masks = [], []
        for t in (expert, sampled):
            xs.append(feature_map.raw_inputs(t.td).to(torch.float64))
            masks.append(t.mask)
        real = torch.cat([x[m] for x, m in zip(xs, masks)])
        inputs, inverse = torch.unique(real, dim=0, return_inverse=True)
        m = inputs.shape[0]
        visits, start = [], 0
        for x, mask in zip(xs, masks):
            n, T = mask.shape
            idx = torch.zeros(n, T, dtype=torch.long)
            count = int(mask.sum())
            idx[mask] = inverse[start:start + count]
            start += count
            w = torch.where(mask, float(gamma) ** torch.arange(T, dtype=torch.float64), torch.zeros((), dtype=torch.float64))
            visits.append(torch.zeros(n, m, dtype=torch.float64).scatter_add_(1, idx, w))
        return cls(inputs.to(feature_map.net[0].weight.dtype), visits[0].mean(0), visits[1])

    @property
    def num_inputs(self) -> int:
        return int(self.inputs.shape[0])

    def mean_squared_reward(self, feature_map: MLPFeatures, theta: torch.Tensor) -> torch.Tensor:
        """``mean_u (theta . f_phi(u))^2``, differentiable in phi (the outer step's prior term)."""
        return (feature_map.features_of_inputs(self.inputs) @ theta.to(self.inputs.dtype)).pow(2).mean()

    @torch.no_grad()
    def basis(self, feature_map: MLPFeatures) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(sqrt(m) P [m, r], R [k, r], S [r])`` of the thin SVD ``F_U / sqrt(m) = P S R^T`` (float64), with
        the numerical rank r: singular values above ``S_max * max(m, k) * eps`` of the features' dtype (the
        convention of ``numpy.linalg.matrix_rank``)."""
        F = feature_map.features_of_inputs(self.inputs)
        eps = torch.finfo(F.dtype).eps
        F = F.to(torch.float64)
        m = F.shape[0]
        P, S, Rh = torch.linalg.svd(F / math.sqrt(m), full_matrices=False)
        keep = S > S.max() * max(F.shape) * eps
        return P[:, keep] * math.sqrt(m), Rh[keep].T, S[keep]

    @torch.no_grad()
    def whitened_counts(self, feature_map: MLPFeatures) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(f~_hat [r], f~ of the samples [N, r], R [k, r], S [r])``: the counts in the whitened basis, where
        the prior is the plain ``l2/2 |theta~|^2``; ``theta = R (theta~ / S)``."""
        Pm, R, S = self.basis(feature_map)
        return self.expert_visits @ Pm, self.sample_visits @ Pm, R, S

    @torch.no_grad()
    def outer_residual(self, feature_map: MLPFeatures, theta: torch.Tensor, log_weights: torch.Tensor | None,
                       l2: float) -> float:
        """The relative Eq. (7) residual of the reward ``theta . f(u)`` on the inputs themselves (class docstring)."""
        from reirl_torch.objectives.functional import optimality_residual

        r = feature_map.features_of_inputs(self.inputs).to(torch.float64) @ theta.detach().to(torch.float64)
        return optimality_residual(r, self.expert_visits, self.sample_visits, log_weights, 0.0,
                                   l2=float(l2) / self.num_inputs, relative=True)
