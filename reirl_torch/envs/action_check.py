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

import warnings
from typing import Any

from tensordict import TensorDictBase
from torchrl.envs import Transform, TransformedEnv

from reirl_torch.validation import check_action

__all__ = ["ActionCheck", "with_action_check"]

# wrapping an env made by make() in another TransformedEnv (a StepCounter, PPO's reward) merges the two,
# as intended; TorchRL's notice about it would follow every collection on such an env
warnings.filterwarnings("ignore", message=r"Nested TransformedEnvs are automatically unwrapped", category=UserWarning)


class ActionCheck(Transform):
    """A TorchRL transform that validates every action leaf of the parent env's ``full_action_spec`` on the
    way in (``inv``), before the wrapped env steps."""

    def __init__(self, name: str = "env") -> None:
        super().__init__()
        self.name = name

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        spec = self.parent.full_action_spec if self.parent is not None else None
        if spec is None:
            return tensordict
        for key in spec.keys(True, True):
            given = tensordict.get(key, None)
            action = check_action(spec[key], given, key=key if isinstance(key, str) else tuple(key), where=self.name)
            if action is not given:
                tensordict.set(key, action)
        return tensordict


def with_action_check(env: Any, name: str) -> Any:
    """``env`` wrapped in :class:`ActionCheck` (tabular envs check their actions themselves)."""
    from reirl_torch.envs.tabular import TabularEnv

    if isinstance(env, TabularEnv) or isinstance(env, TransformedEnv) and any(
            isinstance(t, ActionCheck) for t in getattr(env.transform, "transforms", [env.transform])):
        return env
    return TransformedEnv(env, ActionCheck(name))
