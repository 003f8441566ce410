"""Policy recovery from a learned reward with TorchRL PPO (the one module of reirl_torch that holds PPO).

RE-IRL returns reward weights theta (section 4); to act, a policy must be trained on the learned reward
``R(s, a) = theta . f(s, a)``. This module does that model-free on any TorchRL env, with TorchRL's
``ClipPPOLoss`` + ``GAE`` + ``Collector``; where the env exposes its exact model (the tabular envs) the
exact planner is the reference, and the paper-protocol scoring lives in :mod:`reirl_torch.tabular_eval`.

One trajectory through this file: the env is wrapped with :class:`LearnedRewardTransform` (PPO sees
theta . f, the env's reward is kept under ``("next", keys.TRUE_REWARD)``); :func:`build_actor_critic`
builds the actor for the env's action spec (``Categorical`` for discrete actions, ``TanhNormal``
rescaled to the box for bounded continuous ones) and a value net, with the input encoder its observation
spec calls for (a ``Categorical`` ``keys.STATE`` index is embedded); :func:`train_ppo` runs the loop;
:func:`evaluate_policy` reports the true return over evaluation episodes; :func:`save_policy` /
:func:`load_policy` store the actor weights-only with its :class:`PolicyConfig`.

**Reward standardization** (``standardize=``): the learned reward's mean/std are measured once, on the
first collected batch (under the initial policy), and then frozen so that PPO optimizes a fixed reward.
``"scale"`` divides by the root mean square ``sqrt(E[r^2])`` only: a positive rescale leaves the optimal
policy unchanged on every env, and puts the per-step magnitude at 1 (dividing by the std instead blows a
reward dominated by its mean, such as a large survival bonus, up to tens per step, with values in the
thousands that the critic fits badly: measured on CartPole, 0.27 of the expert on seed 0). ``"center"`` also subtracts the mean: that changes the optimal policy on envs whose episodes can
terminate early (a negative per-step reward makes ending the episode attractive, a positive one makes
surviving attractive), so use it only on envs that never terminate (Pendulum, the tabular tasks).

Files (one per step): ``transform.py`` (the learned reward in the env), ``networks.py`` (actor/critic
per action type), ``loop.py`` (:func:`train_ppo`), ``evaluate.py`` (true return, policy files),
``recover.py`` (``reirl recover``: :func:`recover_and_evaluate`, one path for every env; the env picks the evaluator).

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("cartpole", batch_size=[8], seed=0)
    >>> res = train_ppo(env, None, total_frames=256, frames_per_batch=128, seed=0)
    >>> res.frames, res.config.kind
    (256, 'categorical')
"""

from __future__ import annotations

from reirl_torch.ppo.evaluate import SavedPolicy, evaluate_policy, load_policy, random_policy_return, save_policy
from reirl_torch.ppo.loop import STANDARDIZE, PPOResult, train_ppo
from reirl_torch.ppo.networks import (
    PolicyConfig,
    PolicyNet,
    TabularPolicyNet,
    _input_nets,
    build_actor_critic,
    policy_config_for,
    set_obs_stats,
    state_observations,
)
from reirl_torch.ppo.recover import (
    RECOVERY_PRESETS,
    ExactModelEvaluator,
    RecoveryResult,
    ReturnEvaluator,
    evaluator_for,
    normalized_return,
    recover_and_evaluate,
    recover_any_env,
    recover_from_checkpoint,
    recover_from_reward,
    recover_policy,
)
from reirl_torch.ppo.transform import LearnedRewardTransform, make_learned_reward_env
from reirl_torch.tabular_eval import evaluate_action_table, evaluate_planner, greedy_action_table

__all__ = [
    "LearnedRewardTransform",
    "SavedPolicy",
    "make_learned_reward_env",
    "PolicyConfig",
    "PolicyNet",
    "TabularPolicyNet",
    "policy_config_for",
    "build_actor_critic",
    "set_obs_stats",
    "state_observations",
    "PPOResult",
    "train_ppo",
    "STANDARDIZE",
    "evaluate_policy",
    "random_policy_return",
    "save_policy",
    "load_policy",
    "RecoveryResult",
    "normalized_return",
    "recover_and_evaluate",
    "evaluator_for",
    "ReturnEvaluator",
    "ExactModelEvaluator",
    "recover_policy",
    "recover_from_reward",
    "recover_any_env",
    "recover_from_checkpoint",
    "RECOVERY_PRESETS",
    "greedy_action_table",
    "evaluate_action_table",
    "evaluate_planner",
]
