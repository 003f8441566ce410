"""Tensors handed to the objectives and stored in checkpoints: real and floating dtypes, finite entries,
theta's shape, and per-step log-probabilities that are probabilities' logs (not logits).

Example:
    >>> check_theta(torch.zeros(3), k=3).shape
    torch.Size([3])
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

def check_tensor(t: Any, name: str, *, floating: bool = False, allow_int: bool = True) -> torch.Tensor:
    """``t`` must be a real torch.Tensor (``floating``: of a floating dtype; else int/bool allowed when ``allow_int``)."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}; wrap it with torch.as_tensor(...).")
    if t.is_complex():
        raise TypeError(f"{name} must be real, got dtype {t.dtype}.")
    if floating and not t.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {t.dtype}; pass e.g. {name}.float() or .double().")
    if not allow_int and not t.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {t.dtype}.")
    return t


def check_finite(name: str, t: torch.Tensor, fix: str = "clean or drop the offending trajectories.") -> None:
    """Raise when a floating tensor has NaN/inf entries (naming the count and the first index)."""
    if not torch.is_floating_point(t):
        return
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).nonzero()
        first = tuple(bad[0].tolist())
        raise ValueError(
            f"{name} must be finite, but it has {bad.shape[0]} NaN/inf entries (first at index {first}: "
            f"{t[first].item()}); {fix}"
        )


def check_state_finite(state: Any, where: str = "checkpoint") -> None:
    """Every floating-point tensor of a module ``state_dict`` (feature tables, weights, theta) is finite.

    Raises:
        ValueError: naming the first key with NaN / inf entries.

    Example:
        >>> check_state_finite({"feature_map.table": torch.ones(2, 2)})
    """
    if not isinstance(state, Mapping):
        raise ValueError(f"{where}: state_dict must be a dict of tensors, got {type(state).__name__}.")
    for key, value in state.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(
                f"{where}: {key!r} has {bad} NaN/inf entries of {value.numel()}; the file is damaged or was "
                "written by a diverged fit. Refit, or resume from an earlier checkpoint.")


MAX_THETA_NORM = 1e4
"""The package's limit on |theta| for loaded state (``REIRLModule``'s default ``max_theta_norm``): a fit stops
(``UnboundedDualError``) before theta gets there, so a file beyond it is damaged, edited or diverged. A file's
own ``max_theta_norm`` (even ``null``) never raises it; only the caller can, by passing ``max_theta_norm``."""


def check_loaded_state(state: Any, where: str, max_theta_norm: float | None = MAX_THETA_NORM) -> None:
    """The one check of state read from a file, the same on load, resume, evaluate and ``--init-policy``:
    every floating tensor finite (:func:`check_state_finite`) and, where the state holds ``loss.theta``, a
    finite ``[k]`` theta with ``|theta| <= max_theta_norm`` (the package's :data:`MAX_THETA_NORM`).

    Raises:
        ValueError: naming ``where``, the key and the value.

    Example:
        >>> check_loaded_state({"loss.theta": torch.full((2,), 1e30)}, "x.ckpt")
        Traceback (most recent call last):
        ...
        ValueError: x.ckpt: |theta| = 1.41421e+30 exceeds the package's limit max_theta_norm = 10000, which no fit ...
    """
    if not isinstance(state, Mapping):
        raise ValueError(f"{where}: state_dict must be a dict of tensors, got {type(state).__name__}.")
    theta = state.get("loss.theta")
    if theta is None:
        check_state_finite(state, where)
        return
    try:
        check_theta(theta, "theta (loss.theta)")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e} The file is damaged or was written by a diverged fit; refit.") from None
    norm = float(theta.detach().double().norm())
    if max_theta_norm is not None and not norm <= float(max_theta_norm):
        raise ValueError(f"{where}: |theta| = {norm:g} exceeds the package's limit max_theta_norm = "
                         f"{float(max_theta_norm):g}, which no fit can produce (it stops first): the dual was "
                         "unbounded or the file was edited; refit.")
    check_state_finite(state, where)  # feature tables, network weights


def check_theta(theta: Any, name: str = "theta", k: int | None = None) -> torch.Tensor:
    """Reward weights: a floating ``[k]`` tensor with finite entries (integer theta is refused: it would
    truncate the counts it multiplies)."""
    check_tensor(theta, name, floating=True)
    if theta.ndim != 1 or (k is not None and theta.shape[0] != k):
        raise ValueError(f"{name} must be a [k] = [{k if k is not None else 'k'}] vector, got shape {tuple(theta.shape)}.")
    check_finite(name, theta.detach(), fix="start from zeros or a finite fitted theta.")
    return theta


def check_log_probs(name: str, lp: torch.Tensor, real: torch.Tensor | None, densities: bool) -> None:
    """Per-step log-probabilities on the real steps: no NaN, no ``+inf`` and, unless they are
    log-densities of continuous actions (``densities``), ``<= 0``."""
    v = lp if real is None else lp[real]
    if torch.isnan(v).any() or (v == float("inf")).any():
        raise ValueError(f"{name} contains NaN or +inf on real steps; log-probabilities must be finite and <= 0.")
    if not densities:
        tol = 1e-5 if v.dtype in (torch.float16, torch.bfloat16, torch.float32) else 1e-9
        pos = v > tol
        if pos.any():
            raise ValueError(
                f"{name} has {int(pos.sum())} positive entries (max {float(v.max()):.4g}): a probability of a "
                "discrete action is at most 1, so its log must be <= 0. Pass log-probabilities (e.g. "
                "log_softmax), not logits; for log-densities of continuous actions pass densities=True."
            )
