"""The expert's return that a recovered policy is normalized by, on an env that ships no expert policy.

``reirl recover`` scores a policy as ``(R - R_random) / (R_expert - R_random)``. ``R_expert`` comes from the
first of:

1. ``--expert-return R`` (:func:`given_expert_return`): a number the user knows (a published score, the
   return of their own expert);
2. the env's expert policy (a shipped ``<env>_expert.pt`` or an exact model's optimal policy), rolled out
   on the evaluation episodes (:mod:`reirl_torch.ppo.recover`);
3. the demonstrations the fit used, when they carry the env's reward (``("next", "reward")``; an ``.npz``
   with ``rews``): their mean undiscounted return (:func:`demonstrations_return`).

Example:
    >>> given_expert_return(-110.0)["mean"], given_expert_return(-110.0)["source"]
    (-110.0, '--expert-return')
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["given_expert_return", "demonstrations_return", "checkpoint_demos_return"]


def given_expert_return(value: float) -> dict[str, Any]:
    """The record of an expert return the user gave (no episodes behind it: std 0)."""
    if not math.isfinite(float(value)):
        from reirl_torch.errors import UserError

        raise UserError(f"--expert-return {value!r} must be a finite number, e.g. --expert-return -110.")
    return {"mean": float(value), "std": 0.0, "num_episodes": 0, "returns": [], "source": "--expert-return"}


def demonstrations_return(demos: Any, source: str) -> dict[str, Any] | None:
    """Mean and std of the undiscounted return of each demonstration (its real steps), or None when the
    demonstrations carry no ``("next", "reward")``."""
    from reirl_torch import keys

    if (keys.NEXT, keys.REWARD) not in demos.td.keys(include_nested=True):
        return None
    reward = demos.td.get((keys.NEXT, keys.REWARD)).reshape(*demos.mask.shape, -1).sum(-1)
    returns = (reward * demos.mask).sum(-1).double()
    std = float(returns.std()) if returns.numel() > 1 else 0.0
    return {"mean": float(returns.mean()), "std": std, "num_episodes": int(returns.numel()),
            "returns": [float(r) for r in returns], "source": source}


def checkpoint_demos_return(ckpt_path: str | Path) -> dict[str, Any] | None:
    """:func:`demonstrations_return` of the ``demos_path`` a fit's checkpoint names (None when it names none,
    the file is gone, or its demonstrations carry no reward)."""
    from reirl_torch.checkpoints import read_checkpoint
    from reirl_torch.errors import UserError
    from reirl_torch.demo_files import load_demonstrations_from

    ckpt = read_checkpoint(str(ckpt_path), name="--ckpt")
    path = (ckpt.get("datamodule_hyper_parameters") or {}).get("demos_path") if isinstance(ckpt, dict) else None
    if not path:
        return None
    try:
        demos = load_demonstrations_from(path)
    except (UserError, OSError):  # the file moved since the fit: no score from it (the report says how to give one)
        return None
    return demonstrations_return(demos, f"the mean return of the fit's demonstrations ({path})")
