"""How a recovered policy is scored, the one part of recovery that depends on the env: an env that exposes its
exact model (``env.model``) gets :class:`ExactModelEvaluator` (the greedy action table by the paper's protocol
beside the exact planner, and rollouts of the greedy policy, the exact expert and the uniform policy); any
other env gets :class:`ReturnEvaluator` (true-return rollouts of the recovered actor, the expert of a policy
file and the uniform policy). :func:`evaluator_for` picks one.

Example:
    >>> from reirl_torch import envs
    >>> type(evaluator_for(envs.make("racetrack", batch_size=[1]))).__name__
    'ExactModelEvaluator'
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from torchrl.envs import TransformedEnv

from reirl_torch.ppo.evaluate import evaluate_policy, load_policy, random_policy_return
from reirl_torch.ppo.recovery_result import RecoveryResult, normalized_return
from reirl_torch.tabular_eval import evaluate_action_table, evaluate_planner, greedy_action_table

__all__ = ["ReturnEvaluator", "ExactModelEvaluator", "evaluator_for"]


def _expert_policy_path(env_name: str) -> Path:
    return Path(__file__).resolve().parent.parent / "data" / f"{env_name}_expert.pt"


def _exact_model(env: Any) -> Any | None:
    """The env's exact model (``env.model``, also through a ``TransformedEnv``), or None."""
    model = getattr(env, "model", None)
    if model is None and isinstance(env, TransformedEnv):
        model = getattr(env.base_env, "model", None)
    return model


class ReturnEvaluator:
    """Scores a recovered policy by its true (env) return over rollouts, next to the expert's and random's.

    On ``episodes`` evaluation episodes of a fresh env ``envs.make(env_name, ...)`` (at most 1000 in
    parallel, seed ``seed + 10_000``, truncated at ``horizon`` when given): :func:`evaluate_policy` of
    :meth:`policy` (deterministic), of :meth:`expert` when there is one, and of the uniform policy; then
    the normalized return. Nothing is rolled out with ``episodes=0`` or without an env name.

    Args:
        env_name: the registry name of the env (None: no rollouts).
        episodes: evaluation episodes (default :attr:`default_episodes`).
        horizon: ``max_steps`` of the evaluation env (default: the env's own).
        env_kwargs: extra kwargs of ``reirl_torch.envs.make``.
        expert_policy: a :func:`save_policy` file of the expert (default: the shipped
            ``reirl_torch/data/<env>_expert.pt`` when it exists).

    Example:
        >>> ReturnEvaluator("cartpole").episodes, ReturnEvaluator("cartpole").discount is None
        (10, True)
    """

    default_episodes = 10
    discount: float | None = None
    """The discount of the reference the evaluation compares with (None: none); :func:`recover_and_evaluate`
    trains PPO with it unless told otherwise, so that both optimize the same objective."""

    def __init__(self, env_name: str | None, *, episodes: int | None = None, horizon: int | None = None,
                 env_kwargs: dict[str, Any] | None = None, expert_policy: str | os.PathLike | None = None) -> None:
        self.env_name = env_name
        self.episodes = self.default_episodes if episodes is None else int(episodes)
        if self.episodes < 0:
            raise ValueError(f"{type(self).__name__}: episodes must be >= 0, got {episodes}.")
        self.horizon = horizon
        self.env_kwargs = dict(env_kwargs or {})
        self.expert_policy = expert_policy

    def policy(self, out: RecoveryResult) -> Any:
        """The policy rolled out: the recovered actor."""
        return out.actor

    def expert(self) -> Any | None:
        """The expert to compare with: the ``expert_policy`` file, else the env's shipped one, else None."""
        if self.expert_policy is not None:
            path = Path(self.expert_policy)
        elif self.env_name is not None:
            path = _expert_policy_path(self.env_name)
        else:
            return None
        return load_policy(path)[0] if path.is_file() else None

    def __call__(self, out: RecoveryResult, reward: Any, seed: int) -> None:
        """Fill ``out``'s evaluation fields for the learned ``reward`` (in place)."""
        self.true_returns(out, seed)

    def true_returns(self, out: RecoveryResult, seed: int) -> None:
        """``out.true_return``, ``expert_return``, ``random_return`` and ``normalized_return`` by rollouts."""
        if self.episodes < 1 or self.env_name is None:
            return
        from reirl_torch import envs

        kw = dict(self.env_kwargs)
        if self.horizon is not None:
            kw["max_steps"] = self.horizon
        eval_env = envs.make(self.env_name, batch_size=[min(self.episodes, 1000)], seed=seed + 10_000, **kw)
        out.true_return = evaluate_policy(eval_env, self.policy(out), self.episodes, seed=seed + 10_000)
        out.random_return = random_policy_return(eval_env, self.episodes, seed=seed + 10_000)
        expert = self.expert()
        if expert is not None:
            out.expert_return = evaluate_policy(eval_env, expert, self.episodes, seed=seed + 10_000)
            out.normalized_return = normalized_return(out.true_return["mean"], out.expert_return["mean"],
                                                      out.random_return["mean"])


class ExactModelEvaluator(ReturnEvaluator):
    """Scores a recovered policy with the env's exact model: the paper's protocol beside the exact planner.

    The actor is read out as its ``[S]`` greedy action table (:func:`greedy_action_table`); with
    ``protocol``, that table and the exact planner under the same theta are scored by the paper's protocol
    (:func:`evaluate_action_table`, :func:`evaluate_planner`; ``ratio`` = PPO / planner true reward per
    step). The rollouts of :class:`ReturnEvaluator` then run the greedy table, next to the exact expert
    (the model's optimal policy; an ``expert_policy`` file replaces it) and the uniform policy. The
    reference discount is the model's gamma.

    Args:
        model: the env's exact model (``env.model``).
        env_name: registry name for the rollouts (default: the model's ``name``).
        protocol: run the paper's protocol (otherwise its figures stay NaN).
        protocol_kwargs: extra kwargs of :func:`reirl_torch.protocol.evaluate` (``num_trials``, ``horizon``).
        episodes, horizon, env_kwargs, expert_policy: as for :class:`ReturnEvaluator` (100 episodes by default).

    Example:
        >>> from reirl_torch import envs
        >>> ev = ExactModelEvaluator(envs.make("racetrack", batch_size=[1]).model)
        >>> ev.env_name, ev.episodes, ev.discount
        ('racetrack', 100, 0.99)
    """

    default_episodes = 100

    def __init__(self, model: Any, env_name: str | None = None, *, protocol: bool = True,
                 protocol_kwargs: dict[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(env_name or getattr(model, "name", None), **kwargs)
        self.model = model
        self.discount = float(model.gamma)
        self.protocol = bool(protocol)
        self.protocol_kwargs = dict(protocol_kwargs or {})

    def policy(self, out: RecoveryResult) -> Any:
        """The policy rolled out: the greedy action table."""
        from reirl_torch.policies import TabularPolicy

        return TabularPolicy(out.action_table.long(), num_actions=self.model.num_actions)

    def expert(self) -> Any:
        """The model's optimal policy under the true reward (or the ``expert_policy`` file)."""
        from reirl_torch import protocol

        return super().expert() if self.expert_policy is not None else protocol.expert_policy(self.model)

    def __call__(self, out: RecoveryResult, reward: Any, seed: int) -> None:
        actions = greedy_action_table(out.actor, self.model)
        out.action_table, out.policy = actions, actions
        if self.protocol:
            out.ppo_eval, out.policy = evaluate_action_table(self.model, actions, seed=seed, **self.protocol_kwargs)
            out.planner_eval = evaluate_planner(self.model, reward.theta.detach(), seed=seed, **self.protocol_kwargs)
            out.ppo_true_reward_per_step = float(out.ppo_eval["reward_per_step"])
            out.planner_true_reward_per_step = float(out.planner_eval["reward_per_step"])
            planner_r = out.planner_true_reward_per_step
            out.ratio = out.ppo_true_reward_per_step / planner_r if planner_r != 0 else float("nan")
        self.true_returns(out, seed)


def evaluator_for(
    env: Any,
    *,
    env_name: str | None = None,
    episodes: int | None = None,
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    expert_policy: str | os.PathLike | None = None,
    protocol: bool = True,
    protocol_kwargs: dict[str, Any] | None = None,
) -> ReturnEvaluator:
    """The evaluator of a recovered policy on ``env``: :class:`ExactModelEvaluator` when the env exposes
    its exact model (``env.model``), else :class:`ReturnEvaluator`. ``protocol`` / ``protocol_kwargs``
    only concern the exact one.

    Example:
        >>> from reirl_torch import envs
        >>> type(evaluator_for(envs.make("gridworld", batch_size=[1], size=5))).__name__
        'ExactModelEvaluator'
        >>> type(evaluator_for(envs.make("cartpole", batch_size=[1]), env_name="cartpole")).__name__
        'ReturnEvaluator'
    """
    kw = dict(episodes=episodes, horizon=horizon, env_kwargs=env_kwargs, expert_policy=expert_policy)
    model = _exact_model(env)
    if model is not None:
        return ExactModelEvaluator(model, env_name, protocol=protocol, protocol_kwargs=protocol_kwargs, **kw)
    return ReturnEvaluator(env_name, **kw)
