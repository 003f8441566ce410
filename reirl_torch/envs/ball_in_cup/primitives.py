"""Movement primitives: open-loop Gaussian-basis cup accelerations that end at rest."""

from __future__ import annotations

import torch

from reirl_torch.envs.ball_in_cup.model import CONTROL_DT, HORIZON

__all__ = ["MovementPrimitive"]


class MovementPrimitive:
    """Open-loop cup accelerations from Gaussian bases; the cup ends at rest.

    Per axis ``a(t_k) = sum_j w_j exp(-(t_k - c_j)^2 / (2 h^2))`` on the 100 Hz grid ``t_k = k * 10 ms``
    (held constant over each 10 ms step), ``num_bases`` centres equispaced on ``[0, duration]``,
    ``h`` = their spacing. The constraint ``sum_k a(t_k) = 0`` per axis (final cup velocity exactly zero)
    is built in: ``w = N z`` with ``N`` an orthonormal basis of the constraint's null space, so the policy
    parameters are ``z`` with ``3 * (num_bases - 1)`` entries (42 for 15 bases), laid out
    ``[x-block, y-block, z-block]``. Because the same ``N`` serves every axis, rotating a movement about
    the vertical axis rotates its x/y blocks of ``z``.

    Example:
        >>> mp = MovementPrimitive()
        >>> a = mp.accelerations(torch.randn(4, mp.num_params))
        >>> a.shape, bool(a.sum(1).abs().max() < 1e-9)
        (torch.Size([4, 200, 3]), True)
    """

    def __init__(self, num_bases: int = 15, duration: float = 1.5, horizon: int = HORIZON) -> None:
        self.num_bases, self.duration, self.horizon = int(num_bases), float(duration), int(horizon)
        t = torch.arange(horizon, dtype=torch.float64) * CONTROL_DT
        c = torch.linspace(0.0, duration, num_bases, dtype=torch.float64)
        h = duration / (num_bases - 1)
        self.phi = torch.exp(-0.5 * ((t[:, None] - c[None]) / h) ** 2)  # [T, nb]
        s = self.phi.sum(0, keepdim=True)  # constraint row [1, nb]
        # orthonormal null space of s
        _, _, vh = torch.linalg.svd(s)
        self.null = vh[1:].T.contiguous()  # [nb, nb-1]
        self.basis = self.phi @ self.null  # [T, nb-1]: a = basis @ z_axis
        self.params_per_axis = num_bases - 1
        self.num_params = 3 * self.params_per_axis

    def accelerations(self, z: torch.Tensor) -> torch.Tensor:
        """``[B, num_params]`` parameters -> ``[B, T, 3]`` cup accelerations (float64)."""
        if z.shape[-1] != self.num_params:
            raise ValueError(f"z has shape {tuple(z.shape)}; its last dim must be num_params = {self.num_params}.")
        zz = z.to(torch.float64).reshape(*z.shape[:-1], 3, self.params_per_axis)
        return torch.einsum("tp,...ap->...ta", self.basis, zz)

    def time_warp(self, z: torch.Tensor, factor: float) -> torch.Tensor:
        """Re-time movements: the cup path of ``z`` traversed ``factor`` times slower (> 1) or faster (< 1).

        The warped acceleration profile is ``a'(t) = a(t / factor) / factor^2`` (the same cup path on a
        stretched clock), projected by least squares onto this primitive's bases (which keep
        ``sum_k a(t_k) = 0``, so the cup still ends at rest). The ball does not follow the same path on the
        new clock (gravity does not rescale): a warped catch is a new movement that usually needs a local
        repair to catch again (``recipes/ball_in_cup/make_demos.py``).

        Args:
            z: ``[..., num_params]`` movement parameters.
            factor: positive finite time-scaling factor.

        Returns:
            ``[..., num_params]`` parameters of the re-timed movement.

        Example:
            >>> mp = MovementPrimitive()
            >>> z = torch.randn(2, mp.num_params, dtype=torch.float64)
            >>> bool(torch.allclose(mp.time_warp(z, 1.0), z, atol=1e-8))
            True
        """
        factor = float(factor)
        if not (factor > 0 and factor == factor and factor != float("inf")):
            raise ValueError(f"time_warp: factor must be a positive finite number, got {factor!r}.")
        t = torch.arange(self.horizon, dtype=torch.float64) * CONTROL_DT / factor
        c = torch.linspace(0.0, self.duration, self.num_bases, dtype=torch.float64)
        h = self.duration / (self.num_bases - 1)
        warped_basis = torch.exp(-0.5 * ((t[:, None] - c[None]) / h) ** 2) @ self.null / factor**2  # [T, nb-1]
        zz = z.to(torch.float64).reshape(*z.shape[:-1], 3, self.params_per_axis)
        a = torch.einsum("tp,...ap->...at", warped_basis, zz)  # [..., 3, T]
        sol = torch.linalg.lstsq(self.basis, a.reshape(-1, self.horizon).T).solution  # [nb-1, M]
        return sol.T.reshape(z.shape).to(z.dtype)

    def rotate(self, z: torch.Tensor, angle: float | torch.Tensor) -> torch.Tensor:
        """Rotate movements about the vertical axis by ``angle`` radians."""
        zz = z.reshape(*z.shape[:-1], 3, self.params_per_axis).clone()
        ang = torch.as_tensor(angle, dtype=z.dtype)
        c, s = torch.cos(ang), torch.sin(ang)
        x, y = zz[..., 0, :].clone(), zz[..., 1, :].clone()
        zz[..., 0, :] = c * x - s * y
        zz[..., 1, :] = s * x + c * y
        return zz.reshape(z.shape)
