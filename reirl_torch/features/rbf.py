"""Radial basis features: bounded bumps on the (scaled) inputs, a reward that does not grow off the data.

``f_k(x) = exp(-||x / scale - c_k||^2 / (2 sigma^2))`` for ``K`` fixed centers ``c_k`` (plus a constant when
``bias``). Every feature lies in ``[0, 1]`` and vanishes far from every center, so a learned reward
``theta . f`` is bounded and tends to ``theta_bias`` off the data, instead of growing without bound along
``theta`` as a linear reward in the observations does. An RL stage that maximizes it gains nothing by leaving the
states the centers cover, unless the fit put the bumps there below the constant. Bounded is not the same as
right, though: the reward can still prefer states of the samples that the expert does not visit. The map stays
linear in theta, so the dual stays concave (section 4.2).

:meth:`RBFFeatures.from_states` places the centers by k-means on a set of states and sets ``sigma`` by the
median heuristic (the median distance between two centers).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> fm = RBFFeatures([keys.OBSERVATION], [2], centers=[[0.0, 0.0], [1.0, 1.0]], bandwidth=1.0)
    >>> td = TensorDict({keys.OBSERVATION: torch.tensor([[0.0, 0.0], [100.0, 0.0]])}, [2])
    >>> [[round(v, 3) for v in row] for row in fm(td).tolist()]  # 1, bump at (0, 0), bump at (1, 1)
    [[1.0, 1.0, 0.368], [1.0, 0.0, 0.0]]
    >>> fm.feature_names
    ['1', 'rbf0', 'rbf1']
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch.features.base import FeatureMap

__all__ = ["RBFFeatures", "kmeans_centers"]


def kmeans_centers(x: torch.Tensor, num_centers: int, *, seed: int = 0, iterations: int = 25) -> torch.Tensor:
    """``num_centers`` k-means centers of the rows of ``x`` ([n, d]): k-means++ seeding, then Lloyd's iterations.

    Deterministic for a given ``seed`` (its own generator; the global RNG is not touched). A cluster that
    empties keeps its previous center.

    Raises:
        ValueError: ``x`` is not a finite [n, d] matrix with n >= ``num_centers`` >= 1.
    """
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim != 2 or not torch.isfinite(x).all():
        raise ValueError(f"kmeans_centers: x must be a finite [n, d] matrix, got shape {tuple(x.shape)}"
                         f"{'' if x.ndim != 2 else ' with non-finite entries'}.")
    k = int(num_centers)
    if not 1 <= k <= x.shape[0]:
        raise ValueError(f"kmeans_centers: num_centers must be in [1, n = {x.shape[0]}], got {num_centers}.")
    g = torch.Generator().manual_seed(int(seed))
    centers = [x[int(torch.randint(x.shape[0], (1,), generator=g))]]
    d2 = ((x - centers[0]) ** 2).sum(-1)
    for _ in range(1, k):
        probs = d2 / d2.sum() if float(d2.sum()) > 0 else torch.full_like(d2, 1.0 / len(d2))
        c = x[int(torch.multinomial(probs, 1, generator=g))]
        centers.append(c)
        d2 = torch.minimum(d2, ((x - c) ** 2).sum(-1))
    c = torch.stack(centers)
    for _ in range(int(iterations)):
        assign = torch.cdist(x, c).argmin(-1)
        sums = torch.zeros_like(c).index_add_(0, assign, x)
        counts = torch.bincount(assign, minlength=k).to(x.dtype)
        c = torch.where(counts[:, None] > 0, sums / counts.clamp(min=1)[:, None], c)
    return c


class RBFFeatures(FeatureMap):
    """Gaussian radial bases ``exp(-||x - c_k||^2 / (2 sigma^2))`` of ``x = concat(inputs) / scale``.

    Args:
        in_keys: keys to read, e.g. ``[["next", "observation"]]`` (float entries).
        in_dims: width of each key's last dim (1 for a scalar per step).
        centers: ``K`` centers in the scaled input space, ``[K, sum(in_dims)]`` (nested lists keep a
            feature spec checkpoint-safe).
        bandwidth: sigma (> 0), in the scaled input space.
        scale: per-input-dimension divisor (length ``sum(in_dims)``, positive; default 1).
        bias: put the constant feature 1 first (on envs that terminate it carries the "keep going" value).
        names: optional feature names (default ``rbf0``, ``rbf1``, ...; ``1`` for the constant).

    Raises:
        ValueError: centers of the wrong shape or non-finite, a non-positive bandwidth or scale.
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        centers: Sequence[Sequence[float]] | torch.Tensor,
        bandwidth: float,
        scale: Sequence[float] | None = None,
        bias: bool = True,
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        self._set_inputs([tuple(k) if isinstance(k, list) else k for k in in_keys], in_dims)
        d = sum(self.in_dims)
        c = torch.as_tensor(centers, dtype=torch.float32)
        if c.ndim != 2 or c.shape[1] != d or c.shape[0] < 1 or not torch.isfinite(c).all():
            raise ValueError(f"RBFFeatures: centers must be a finite [K >= 1, sum(in_dims) = {d}] matrix, got shape "
                             f"{list(c.shape)}.")
        bw = float(bandwidth)
        if not bw > 0 or bw == float("inf"):
            raise ValueError(f"RBFFeatures: bandwidth must be a finite number > 0, got {bandwidth!r}.")
        scale_t = torch.ones(d) if scale is None else torch.as_tensor(list(scale), dtype=torch.float32)
        if scale_t.shape != (d,) or not (scale_t > 0).all():
            raise ValueError(f"RBFFeatures: scale must have sum(in_dims) = {d} positive entries, got "
                             f"{list(scale_t.shape)} {scale_t.tolist()}.")
        self.register_buffer("centers", c)
        self.register_buffer("scale", scale_t)
        self.bandwidth = bw
        self.bias = bool(bias)
        self.num_features = c.shape[0] + int(self.bias)
        if names is None:
            names = (["1"] if self.bias else []) + [f"rbf{k}" for k in range(c.shape[0])]
        self._set_names(names, "rbf")

    @classmethod
    def from_states(
        cls,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        states: torch.Tensor,
        num_centers: int,
        *,
        scale: Sequence[float] | None = None,
        seed: int = 0,
        bias: bool = True,
    ) -> "RBFFeatures":
        """Centers by :func:`kmeans_centers` of ``states / scale`` ([n, sum(in_dims)], raw inputs), sigma by the
        median heuristic: the median distance between two distinct centers (1 when there are none, e.g. K = 1).

        Example:
            >>> import torch
            >>> fm = RBFFeatures.from_states(["observation"], [2], torch.randn(500, 2), 8, seed=0)
            >>> fm.num_features, fm.bandwidth > 0
            (9, True)
        """
        d = sum(int(v) for v in in_dims)
        x = torch.as_tensor(states, dtype=torch.float64)
        if x.ndim != 2 or x.shape[1] != d:
            raise ValueError(f"RBFFeatures.from_states: states must be [n, sum(in_dims) = {d}], got {list(x.shape)}.")
        s = torch.ones(d, dtype=torch.float64) if scale is None else torch.as_tensor(list(scale), dtype=torch.float64)
        if s.shape != (d,) or not (s > 0).all():
            raise ValueError(f"RBFFeatures.from_states: scale must have {d} positive entries, got {s.tolist()}.")
        c = kmeans_centers(x / s, num_centers, seed=seed)
        dist = torch.pdist(c) if c.shape[0] > 1 else torch.ones(1, dtype=torch.float64)
        dist = dist[dist > 0]
        bandwidth = float(dist.median()) if dist.numel() else 1.0
        return cls(in_keys, in_dims, c.tolist(), bandwidth, scale=None if scale is None else s.tolist(), bias=bias)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        batch = td.batch_size
        dtype = torch.get_default_dtype()
        x = self._concat_inputs(td) / self.scale.to(dtype)
        c = self.centers.to(dtype)
        d2 = ((x.unsqueeze(-2) - c) ** 2).sum(-1)  # [*batch, K]
        out = torch.exp(-d2 / (2.0 * self.bandwidth**2))
        if self.bias:
            out = torch.cat([torch.ones(*batch, 1, device=x.device, dtype=dtype), out], -1)
        return out
