"""Actions an env is given or a policy wrote: integer actions within a ``Categorical`` spec, finite
continuous actions within a ``Bounded`` one, named by their key (an invalid action is an error).

Example:
    >>> check_categorical_action(torch.tensor([0, 2]), 3, (2,)).tolist()
    [0, 2]
"""

from __future__ import annotations

import math
from typing import Any

import torch

from reirl_torch.validation.tensors import check_tensor

def check_categorical_action(action: Any, num_actions: int, shape: tuple, key: Any = "action") -> torch.Tensor:
    """Actions of a ``Categorical(num_actions)`` spec: an integer tensor of ``shape`` with values in
    ``[0, num_actions)``. Returns it as int64 ``shape``.

    The common case (an int64 tensor of the right shape) costs one ``aminmax`` reduction (~5 us at
    B = 4096), so envs run it on every step."""
    if type(action) is torch.Tensor and action.dtype is torch.int64 and action.shape == shape and action.numel():
        lo, hi = torch.aminmax(action)
        if lo.item() >= 0 and hi.item() < num_actions:
            return action
    if action is None:
        raise ValueError(f"the input tensordict has no {key!r} entry; set td[{key!r}] to an int64 tensor of shape {shape}.")
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"{key!r} must be a torch.Tensor, got {type(action).__name__}.")
    if action.dtype.is_floating_point or action.dtype == torch.bool or action.is_complex():
        raise TypeError(
            f"{key!r} must be an integer action index in [0, {num_actions}), got dtype {action.dtype}; "
            "cast a sampled index with .long() (a float or one-hot action is not an index)."
        )
    if tuple(action.shape) != tuple(shape):
        if action.numel() == math.prod(shape) and action.shape[-1:] == (1,):
            action = action.reshape(shape)
        else:
            raise ValueError(f"{key!r} must have shape {tuple(shape)} (one index per env), got {tuple(action.shape)}.")
    if action.dtype != torch.int64:
        action = action.long()
    if action.numel():
        lo, hi = (v.item() for v in torch.aminmax(action))
        if lo < 0 or hi >= num_actions:
            bad = ((action < 0) | (action >= num_actions)).nonzero()[0].tolist()
            raise ValueError(
                f"{key!r} must be in [0, {num_actions}) (the action spec), got {int(action[tuple(bad)])} at env "
                f"index {tuple(bad)} (min {int(lo)}, max {int(hi)}); an out-of-range action would step another "
                "(state, action) row."
            )
    return action


def check_continuous_action(action: Any, shape: tuple | None = None, key: Any = "action") -> torch.Tensor:
    """Continuous actions: a floating tensor (of ``shape`` when given) with finite entries."""
    if action is None:
        raise ValueError(f"the input has no {key!r} entry.")
    check_tensor(action, str(key), floating=True)
    if shape is not None and tuple(action.shape) != tuple(shape):
        raise ValueError(f"{key!r} must have shape {tuple(shape)}, got {tuple(action.shape)}.")
    if not torch.isfinite(action).all():
        n = int((~torch.isfinite(action)).sum())
        raise ValueError(f"{key!r} has {n} NaN/inf entries; actions must be finite (check the policy's output).")
    return action


def check_rollout_actions(actions: Any, action_dim: int = 3) -> torch.Tensor:
    """Open-loop action sequences ``[B, T, action_dim]`` with ``B >= 1``, ``T >= 1`` and finite entries
    (MuJoCo resets silently on NaN controls and crashes on an empty batch, so both are refused first)."""
    check_tensor(actions, "actions", floating=True)
    if actions.ndim != 3 or actions.shape[-1] != action_dim:
        raise ValueError(f"actions must be [B, T, {action_dim}], got shape {tuple(actions.shape)}.")
    B, T, _ = actions.shape
    if B == 0:
        raise ValueError("actions is an empty batch (B = 0): pass at least one action sequence [B >= 1, T, 3].")
    if T == 0:
        raise ValueError("actions has T = 0 steps: a rollout needs at least one step; pass [B, T >= 1, 3].")
    if not torch.isfinite(actions).all():
        bad = (~torch.isfinite(actions)).nonzero()[0].tolist()
        raise ValueError(
            f"actions has NaN/inf entries (first at [b, t, i] = {bad}); MuJoCo would reset and return finite "
            "observations silently. Check the policy / movement-primitive parameters."
        )
    return actions


def check_action(spec: Any, action: Any, key: Any = "action", where: str = "env") -> torch.Tensor:
    """One step's action against a (batched) TorchRL leaf spec, before the env steps: the shape
    ``spec.shape`` (batch + action dims; a trailing 1 is accepted for an index), an integer index in
    ``[0, n)`` for a ``Categorical(n)``, a finite float within ``[low, high]`` for a ``Bounded`` box, and
    ``spec.is_in`` for any other spec. Raises rather than asserts, so it holds under ``python -O``.

    Returns:
        the action (an index of shape ``[..., 1]`` reshaped to the spec's shape).

    Raises:
        ValueError / TypeError: naming ``where``, the key, what was given and what the spec expects.

    Example:
        >>> from torchrl.data import Categorical
        >>> check_action(Categorical(3, shape=(2,)), torch.tensor([0, 2])).tolist()
        [0, 2]
    """
    from torchrl.data import Bounded, Categorical

    expected = tuple(spec.shape)
    if action is None:
        raise ValueError(f"{where}: the input has no {key!r} entry; set it to a tensor of shape {expected} ({spec.dtype}).")
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"{where}: action {key!r} must be a torch.Tensor of shape {expected}, got {type(action).__name__}.")
    discrete = not spec.dtype.is_floating_point
    if tuple(action.shape) != expected:
        if discrete and action.shape[-1:] == (1,) and action.numel() == math.prod(expected) and isinstance(spec, Categorical):
            action = action.reshape(expected)
        else:
            ev = _event_dims(spec)
            raise ValueError(
                f"{where}: action {key!r} has shape {tuple(action.shape)}, expected {expected} (batch "
                f"{expected[:len(expected) - ev]} + action {expected[len(expected) - ev:]}); reshape the policy's output.")
    if action.is_complex() or action.dtype == torch.bool and not spec.dtype == torch.bool:
        raise TypeError(f"{where}: action {key!r} has dtype {action.dtype}; the action spec is {spec.dtype}.")
    if discrete and action.is_floating_point():
        raise TypeError(f"{where}: action {key!r} has dtype {action.dtype} (e.g. {action.flatten()[:3].tolist()}); this "
                        f"action space is discrete ({spec.dtype}): pass integer indices (.long()), never a float.")
    if isinstance(spec, Categorical):
        n = int(spec.space.n)
        if action.numel():
            lo, hi = (v.item() for v in torch.aminmax(action))
            if lo < 0 or hi >= n:
                bad = action[(action < 0) | (action >= n)].flatten()[:5].tolist()
                raise ValueError(f"{where}: action {key!r} must be an index in [0, {n}), got {bad}; fix the policy.")
        return action
    if not discrete:
        if not bool(torch.isfinite(action).all()):
            n_bad = int((~torch.isfinite(action)).sum())
            raise ValueError(f"{where}: action {key!r} has {n_bad} NaN/inf entries; actions must be finite (check the policy).")
        if isinstance(spec, Bounded):
            low, high = spec.space.low.to(torch.float64), spec.space.high.to(torch.float64)
            a = action.to(torch.float64)
            tol = 1e-6 * torch.clamp(high - low, min=1.0)
            out = (a < low - tol) | (a > high + tol)
            if bool(out.any()):
                raise ValueError(
                    f"{where}: action {key!r} is outside the box [{low.min().item():g}, "
                    f"{high.max().item():g}] of the action spec (e.g. {a[out].flatten()[:3].tolist()}); act inside it (e.g. a TanhNormal "
                    "rescaled to the box): an env must not clip it, or the recorded action would not be the one executed.")
        return action
    if not bool(spec.is_in(action.to(spec.dtype))):
        raise ValueError(f"{where}: action {key!r} is not in the action spec {type(spec).__name__}; fix the policy.")
    return action


def _event_dims(spec: Any) -> int:
    """Action dims of a batched leaf spec (0 for an index, 1 for a box / one-hot)."""
    from torchrl.data import Categorical

    return 0 if isinstance(spec, Categorical) else 1 if len(spec.shape) else 0


def check_actions_in_spec(spec: Any, action: torch.Tensor, batch_dims: int, key: Any = "action") -> None:
    """Recorded actions (``[*batch, *event]``, any leading batch dims) must lie in a TorchRL action spec:
    ``Categorical(n)``: integer in ``[0, n)``; ``Bounded``: finite and within ``[low, high]``; any other
    floating spec: finite. Used on collector output, so that a buggy policy is an error, not data."""
    from torchrl.data import Bounded, Categorical

    if not isinstance(action, torch.Tensor):
        raise ValueError(f"the collected data has no tensor under {key!r}.")
    if isinstance(spec, Categorical):
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"the policy wrote {key!r} of dtype {action.dtype}; a Categorical({spec.n}) action is an integer index.")
        if action.numel():
            lo, hi = (v.item() for v in torch.aminmax(action))
            if lo < 0 or hi >= spec.n:
                raise ValueError(f"the policy wrote {key!r} outside the action spec [0, {spec.n}) (min {lo}, max {hi}); fix the policy.")
        return
    if action.is_floating_point() and not torch.isfinite(action).all():
        raise ValueError(f"the policy wrote NaN/inf into {key!r}; fix the policy.")
    if isinstance(spec, Bounded) and action.numel():
        event = spec.shape[batch_dims:]
        low = spec.space.low.reshape(-1, *event)[0].to(action.dtype)
        high = spec.space.high.reshape(-1, *event)[0].to(action.dtype)
        if (action < low).any() or (action > high).any():
            raise ValueError(f"the policy wrote {key!r} outside the action spec bounds [{low.min().item()}, {high.max().item()}]; clip or fix the policy.")


def check_recorded_actions(spec: Any, action: Any, mask: Any, where: str, key: Any = "action") -> None:
    """Actions read from a file or a dataset (``[N, T, *event]``, real steps where ``mask`` ``[N, T]``) must be
    actions of the env whose ``action_spec`` is ``spec`` (batch ``[1]``): for ``Categorical(n)`` integers in
    ``[0, n)`` (a float action is refused, never rounded), for a box the env's event shape, finite and within
    its bounds. Checked before any work, so that a demonstration the env could not have produced is an error.

    Raises:
        UserError: naming ``where``, the offending value and the env's range.

    Example:
        >>> from torchrl.data import Categorical
        >>> check_recorded_actions(Categorical(5, shape=(1,)), torch.tensor([[9]]), None, "demos.pt")
        Traceback (most recent call last):
        ...
        reirl_torch.errors.UserError: demos.pt: action 9 under 'action' is outside the env's actions [0, 5) ...
    """
    from torchrl.data import Bounded, Categorical

    from reirl_torch.errors import UserError

    if not isinstance(action, torch.Tensor):
        raise UserError(f"{where}: no tensor under {key!r}; demonstrations need the actions taken.")
    event = tuple(spec.shape[1:])
    real = action if mask is None else action[mask.bool()]  # [S, *event] (or [S, 1] for a trailing 1)
    if isinstance(spec, Categorical):
        if action.is_floating_point() or action.dtype == torch.bool:
            raise UserError(f"{where}: {key!r} holds {action.dtype} actions, but the env's actions are integers in "
                            f"[0, {spec.n}); a discrete action is never rounded. Write the file with integer actions.")
        if real.numel():
            lo, hi = (int(v) for v in torch.aminmax(real))
            if lo < 0 or hi >= spec.n:
                bad = hi if hi >= spec.n else lo
                raise UserError(f"{where}: action {bad} under {key!r} is outside the env's actions [0, {spec.n}) "
                                "(those demonstrations are of another env or corrupt); fix the file.")
        return
    if not action.is_floating_point():
        raise UserError(f"{where}: {key!r} holds {action.dtype} actions, but the env's actions are continuous "
                        f"(event shape {list(event)}).")
    if tuple(real.shape[1:]) != event and not (not event and tuple(real.shape[1:]) == (1,)):
        raise UserError(f"{where}: {key!r} has actions of shape {list(real.shape[1:])} per step, but the env's are "
                        f"{list(event)}; these demonstrations are of another env.")
    if not torch.isfinite(real).all():
        raise UserError(f"{where}: {key!r} holds NaN/inf actions; fix the file.")
    if isinstance(spec, Bounded) and real.numel():
        low = spec.space.low.reshape(-1, *event)[0].to(real.dtype)
        high = spec.space.high.reshape(-1, *event)[0].to(real.dtype)
        outside = ((real < low) | (real > high)).reshape(real.shape[0], -1).any(-1)
        if outside.any():
            raise UserError(f"{where}: action {real[outside][0].tolist()} under {key!r} is outside the env's box "
                            f"[{low.min().item():g}, {high.max().item():g}]; an action is never clipped. Fix the file.")
