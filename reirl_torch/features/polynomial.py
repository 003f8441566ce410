"""Polynomial features: every monomial up to a degree of the (scaled) concatenated inputs.

A fixed, generic basis for low-dimensional continuous tasks (the CartPole and Pendulum recipes): the
learned reward ``theta . f`` is then a polynomial of the observation (and action), linear in theta, so
the RE-IRL dual stays concave (section 4.2), unlike an MLP feature map.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> fm = PolynomialFeatures([keys.OBSERVATION], [2], degree=2, bias=True)
    >>> td = TensorDict({keys.OBSERVATION: torch.tensor([[2.0, 3.0]])}, [1])
    >>> fm(td).tolist()  # 1, x, y, x^2, xy, y^2
    [[1.0, 2.0, 3.0, 4.0, 6.0, 9.0]]
    >>> fm.feature_names
    ['1', 'x0', 'x1', 'x0^2', 'x0*x1', 'x1^2']
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch.features.base import FeatureMap

__all__ = ["PolynomialFeatures"]


class PolynomialFeatures(FeatureMap):
    """Monomials of degree 1..``degree`` (plus a constant when ``bias``) of ``x = concat(inputs) / scale``.

    Args:
        in_keys: keys to read, e.g. ``[["next", "observation"], "action"]`` (float entries).
        in_dims: width of each key's last dim (1 for a scalar per step).
        degree: highest total degree (>= 1).
        scale: per-input-dimension divisor (length ``sum(in_dims)``; default 1): put the inputs on a
            unit scale so that theta's l2 prior treats the features alike.
        bias: include the constant feature 1 (on envs that terminate it carries the "keep going" value).
        names: optional feature names (default ``x0``, ``x0*x1``, ``x0^2``, ...).

    Raises:
        ValueError: for a degree < 1, a scale of the wrong length or a non-positive scale.
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        in_dims: Sequence[int],
        degree: int = 2,
        scale: Sequence[float] | None = None,
        bias: bool = True,
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        self._set_inputs([tuple(k) if isinstance(k, list) else k for k in in_keys], in_dims)
        if int(degree) < 1:
            raise ValueError(f"PolynomialFeatures: degree must be >= 1, got {degree}.")
        d = sum(self.in_dims)
        scale_t = torch.ones(d) if scale is None else torch.as_tensor(list(scale), dtype=torch.float32)
        if scale_t.shape != (d,) or not (scale_t > 0).all():
            raise ValueError(
                f"PolynomialFeatures: scale must have sum(in_dims) = {d} positive entries, got {list(scale_t.shape)} "
                f"{scale_t.tolist()}."
            )
        self.register_buffer("scale", scale_t)
        self.degree = int(degree)
        self.bias = bool(bias)
        self.monomials = [m for k in range(1, self.degree + 1) for m in itertools.combinations_with_replacement(range(d), k)]
        self.num_features = len(self.monomials) + int(self.bias)
        if names is None:
            def name(m: tuple[int, ...]) -> str:
                return "*".join(f"x{i}" if c == 1 else f"x{i}^{c}" for i, c in sorted({i: m.count(i) for i in m}.items()))
            names = (["1"] if self.bias else []) + [name(m) for m in self.monomials]
        self._set_names(names, "poly_")

    def features(self, td: TensorDictBase) -> torch.Tensor:
        batch = td.batch_size
        x = self._concat_inputs(td) / self.scale.to(torch.get_default_dtype())
        cols = [torch.ones(*batch, device=x.device, dtype=x.dtype)] if self.bias else []
        for m in self.monomials:
            col = x[..., m[0]]
            for i in m[1:]:
                col = col * x[..., i]
            cols.append(col)
        return torch.stack(cols, -1)
