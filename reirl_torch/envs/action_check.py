"""Every env built by :func:`reirl_torch.envs.make` checks each action against its action spec before it
steps (gymnasium-backed envs and envs of your own included), with :func:`reirl_torch.validation.check_action`:
an invalid action is an error, never clipped, rounded or passed on, so recorded data holds the action that
was executed. Tabular envs run the same checks in their own ``_step``.

Example:
    >>> import torch
    >>> from reirl_torch import envs
    >>> env = envs.make("gym:CartPole-v1")
    >>> td = env.reset().set("action", torch.tensor(0.7))
    >>> env.step(td)
    Traceback (most recent call last):
    ...
    TypeError: gym:CartPole-v1: action 'action' has dtype torch.float32 (e.g. [0.699999988079071]); this action space is discrete (torch.int64): pass integer indices (.long()), never a float.
"""

from __future__ import annotations

from typing import Any

from tensordict import TensorDictBase

from reirl_torch.validation import check_action

__all__ = ["check_actions", "with_action_check"]


def check_actions(env: Any, tensordict: TensorDictBase, name: str) -> TensorDictBase:
    """Every action leaf of ``env.full_action_spec`` in ``tensordict``, checked (a reshaped index is set back)."""
    spec = env.full_action_spec
    for key in spec.keys(True, True):
        given = tensordict.get(key, None)
        action = check_action(spec[key], given, key=key, where=name)
        if action is not given:
            tensordict = tensordict.clone(False).set(key, action)
    return tensordict


def with_action_check(env: Any, name: str) -> Any:
    """``env`` itself, its ``_step`` preceded by :func:`check_actions` (tabular envs check their actions
    themselves). The env keeps its type and transforms: nothing that wraps it later sees a difference."""
    from reirl_torch.envs.tabular import TabularEnv

    if isinstance(env, TabularEnv) or getattr(env, "_reirl_action_check", False):
        return env
    unchecked = env._step

    def _step(tensordict: TensorDictBase) -> TensorDictBase:
        return unchecked(check_actions(env, tensordict, name))

    env._step = _step
    env._reirl_action_check = True
    return env
