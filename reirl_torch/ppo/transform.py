"""The learned reward inside a TorchRL env: :class:`LearnedRewardTransform` (theta . f, standardized).

Example:
    >>> from reirl_torch import envs
    >>> env = make_learned_reward_env(envs.make("pendulum", batch_size=[2]), None)
    >>> env.rollout(2)["next", "true_reward"].shape
    torch.Size([2, 2, 1])
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from reirl_torch import keys

__all__ = ["LearnedRewardTransform", "make_learned_reward_env"]


class LearnedRewardTransform(Transform):
    """Replace the env's reward by the learned reward ``(theta . f - loc) / scale`` of each step (section 2).

    The feature map reads keys of a *step* tensordict: root entries at time t (``keys.STATE``,
    ``keys.OBSERVATION``, ``keys.ACTION``, ``keys.STEP_COUNT``, ...) and the ``"next"`` entries at t+1
    (tabular envs write the transition's feature row under ``("next", keys.FEATURE_INDEX)``). A
    transform's ``_step`` gets the two halves separately, so it builds that view: ``root.exclude("next")``
    with ``"next"`` set to the step's output (shallow: no tensor is copied). The env's own reward is kept
    under ``("next", true_reward_key)`` for reporting.

    ``loc`` / ``scale`` (buffers, default 0 / 1) standardize the reward; :func:`train_ppo` sets them from
    its first batch (see the module docstring for when the shift is safe). With ``reward=None`` the
    env's reward passes through unchanged and is also copied to ``true_reward_key`` (plain PPO, or a
    reward rewritten later per batch, as GAIL does).

    Args:
        reward: the learned reward: a :class:`~reirl_torch.features.LinearReward` (feature map + theta),
            any module with a ``reward(step_td) -> [*batch]`` method, or None.
        reward_key: the env's reward key (default ``keys.REWARD``).
        true_reward_key: where the env's reward is kept (default ``keys.TRUE_REWARD``).

    Example:
        >>> import torch
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> env = envs.make("racetrack", batch_size=[2], seed=0)
        >>> t = LearnedRewardTransform(LinearReward(TabularFeatures(env.model.feature_table),
        ...                                         torch.tensor([0.0, 0.0, 1.0])))
        >>> TransformedEnv(env, t).rollout(2)["next", "reward"].flatten().tolist()
        [1.0, 1.0, 1.0, 1.0]
    """

    def __init__(
        self,
        reward: Any | None,
        reward_key: NestedKey = keys.REWARD,
        true_reward_key: NestedKey = keys.TRUE_REWARD,
    ) -> None:
        if reward is not None and not callable(getattr(reward, "reward", None)):
            raise TypeError(
                f"LearnedRewardTransform(reward=...): expected a reirl_torch.features.LinearReward (or a module "
                f"with a reward(step_td) method), got {type(reward).__name__}; build one with "
                f"LinearReward(feature_map, theta)."
            )
        super().__init__(in_keys=[], out_keys=[])
        self.reward = reward
        self.reward_key = reward_key
        self.true_reward_key = true_reward_key
        self.register_buffer("loc", torch.zeros(()))
        self.register_buffer("scale", torch.ones(()))

    def set_standardization(self, loc: float, scale: float) -> None:
        """Set the affine map ``r -> (r - loc) / scale`` (``scale > 0``)."""
        if not (math.isfinite(loc) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"LearnedRewardTransform: need finite loc and scale > 0, got loc={loc}, scale={scale}.")
        self.loc.fill_(float(loc))
        self.scale.fill_(float(scale))

    def learned_reward(self, step: TensorDictBase) -> torch.Tensor:
        """``[*batch, 1]`` standardized learned reward of a step tensordict (root at t + ``"next"`` at t+1)."""
        with torch.no_grad():
            r = self.reward.reward(step).unsqueeze(-1).to(torch.float32)
            return (r - self.loc) / self.scale

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        true_r = next_tensordict.get(self.reward_key, None)
        if true_r is None:
            raise KeyError(
                f"LearnedRewardTransform: the env's step output has no reward under {self.reward_key!r}; "
                f"pass reward_key= with the env's reward key (env.reward_key)."
            )
        next_tensordict.set(self.true_reward_key, true_r.clone())
        if self.reward is not None:
            step = tensordict.exclude(keys.NEXT)
            step.set(keys.NEXT, next_tensordict)
            next_tensordict.set(self.reward_key, self.learned_reward(step).reshape(true_r.shape))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # the true reward is declared in the observation spec (so collectors keep it); reset has none
        shape = (*tensordict_reset.batch_size, 1)
        tensordict_reset.set(self.true_reward_key, torch.zeros(shape, device=tensordict_reset.device))
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline use on a collected step batch: rewrite ``("next", reward)`` from the learned reward."""
        nxt = tensordict.get(keys.NEXT)
        true_r = nxt.get(self.reward_key, None)
        if self.true_reward_key not in nxt.keys() and true_r is not None:
            nxt.set(self.true_reward_key, true_r.clone())
        if self.reward is None:
            return tensordict
        r = self.learned_reward(tensordict)
        nxt.set(self.reward_key, r.reshape(true_r.shape) if true_r is not None else r)
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        reward_spec = self.parent.full_reward_spec[self.reward_key] if self.parent is not None else None
        shape = reward_spec.shape if reward_spec is not None else (*observation_spec.shape, 1)
        observation_spec[self.true_reward_key] = Unbounded(
            shape=shape, dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec


def make_learned_reward_env(env: EnvBase, reward: Any | None) -> TransformedEnv:
    """``TransformedEnv(env, LearnedRewardTransform(reward))``.

    Example:
        >>> import torch
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> env = envs.make("racetrack", batch_size=[2], seed=0)
        >>> r = LinearReward(TabularFeatures(env.model.feature_table), env.model.true_theta)
        >>> make_learned_reward_env(env, r).rollout(1)["next", "true_reward"].shape
        torch.Size([2, 1, 1])
    """
    return TransformedEnv(env, LearnedRewardTransform(reward, reward_key=env.reward_key))
