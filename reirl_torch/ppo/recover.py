"""Policy recovery from a learned reward: one path for every env, make the env -> PPO on the learned reward
(:func:`~reirl_torch.ppo.train_ppo`) -> evaluate (:func:`recover_and_evaluate`).

The evaluator is the one thing that depends on the env (:func:`evaluator_for`): an env that exposes its
exact model (``env.model``) gets :class:`ExactModelEvaluator` (the greedy action table scored by the
paper's protocol beside the exact planner under the same theta, and rollouts of the greedy policy, the
exact expert and the uniform policy); any other env gets :class:`ReturnEvaluator` (true-return rollouts of
the recovered actor, the expert of a policy file and the uniform policy). The PPO settings come from the
caller, or per env name from :data:`RECOVERY_PRESETS`.

Example:
    >>> sorted(RECOVERY_PRESETS)
    ['cartpole', 'gridworld', 'hopper', 'pendulum', 'racetrack', 'racetrack_long']
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase, TransformedEnv

from reirl_torch import keys
from reirl_torch.features import FeatureMap, LinearReward
from reirl_torch.ppo.evaluate import evaluate_policy, load_policy, random_policy_return, save_policy
from reirl_torch.ppo.loop import train_ppo
from reirl_torch.ppo.networks import PolicyConfig, build_actor_critic
from reirl_torch.tabular_eval import evaluate_action_table, evaluate_planner, greedy_action_table

__all__ = ["RecoveryResult", "normalized_return", "recover_and_evaluate", "evaluator_for", "ReturnEvaluator",
           "ExactModelEvaluator", "recover_policy", "recover_from_reward", "recover_any_env", "recover_from_checkpoint",
           "RECOVERY_PRESETS"]


@dataclass(repr=False)
class RecoveryResult:
    """Outcome of :func:`recover_and_evaluate` (and of :func:`recover_policy` / :func:`recover_from_checkpoint`).

    Attributes:
        actor: the trained stochastic PPO actor (``ProbabilisticActor``).
        policy: with an exact model (:class:`ExactModelEvaluator`): the greedy policy as a
            :class:`~reirl_torch.policies.TabularPolicy` (or the ``[S]`` tensor without the protocol);
            otherwise the actor.
        action_table: ``[S]`` greedy actions (exact model; None otherwise).
        ppo_true_reward_per_step, planner_true_reward_per_step, ratio: paper-protocol figures of the greedy
            PPO policy and of the exact planner under the same theta (exact model; NaN otherwise).
        ppo_eval, planner_eval: the protocol's full records (exact model).
        frames, wall_time_s, cpu_time_s, history: from :class:`PPOResult`.
        true_return, expert_return, random_return: :func:`evaluate_policy` records (mean, std, returns)
            of the recovered policy, the expert and the uniform policy on the same evaluation episodes.
        normalized_return: ``(R - R_random) / (R_expert - R_random)`` of the mean true returns.
        config: the actor's :class:`PolicyConfig`.
    """

    actor: Any
    policy: Any
    action_table: torch.Tensor | None
    ppo_true_reward_per_step: float = float("nan")
    planner_true_reward_per_step: float = float("nan")
    ratio: float = float("nan")
    ppo_eval: Any = None
    planner_eval: Any = None
    frames: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    history: list[dict] = field(default_factory=list)
    true_return: dict | None = None
    expert_return: dict | None = None
    random_return: dict | None = None
    normalized_return: float = float("nan")
    config: PolicyConfig | None = None

    def summary(self) -> dict[str, Any]:
        """The headline figures as a flat dict (what ``reirl recover`` prints and saves)."""
        out: dict[str, Any] = {}
        if self.action_table is not None:
            out.update(ppo_true_reward_per_step=self.ppo_true_reward_per_step,
                       planner_true_reward_per_step=self.planner_true_reward_per_step, ratio=self.ratio)
        for name, rec in (("ppo", self.true_return), ("expert", self.expert_return), ("random", self.random_return)):
            if rec is not None:
                out[f"{name}_return_mean"] = rec["mean"]
                out[f"{name}_return_std"] = rec["std"]
        if self.true_return is not None:  # None (JSON null) without an expert to normalize by
            out["normalized_return"] = self.normalized_return if math.isfinite(self.normalized_return) else None
            out["eval_episodes"] = self.true_return["num_episodes"]
        out.update(frames=self.frames, wall_time_s=round(self.wall_time_s, 2), cpu_time_s=round(self.cpu_time_s, 2))
        if isinstance(self.ppo_eval, dict):
            for k in ("steps_to_goal", "goal_reached_fraction", "offtrack_rate"):
                out[f"ppo_{k}"] = self.ppo_eval.get(k)
        return out

    def report(self) -> str:
        """Human-readable lines: true return mean +- std next to the expert's and random's."""
        lines = []
        if self.true_return is not None:
            n = self.true_return["num_episodes"]
            lines.append(f"true return over {n} evaluation episodes (mean +- std):")
            for name, rec in (("recovered (PPO)", self.true_return), ("expert", self.expert_return),
                              ("random", self.random_return)):
                if rec is not None:
                    source = f"   ({rec['source']})" if rec.get("source") else ""
                    lines.append(f"  {name:>16}: {rec['mean']:10.3f} +- {rec['std']:.3f}{source}")
            if math.isfinite(self.normalized_return):
                lines.append(f"  {'normalized':>16}: {self.normalized_return:10.3f}   (0 = random, 1 = expert)")
            elif self.expert_return is None:
                env = getattr(self.config, "env", None) or "<env>"
                lines.append(f"  {'normalized':>16}: not computed: no expert return for env {env!r} to compare with "
                             "(give reirl recover --expert-return R, the expert's mean return, or fit from "
                             "demonstrations that carry the env's reward: an .npz with rews, a file with "
                             "('next', 'reward'))")
            else:
                lines.append(f"  {'normalized':>16}: not computed: the expert's and random's returns are equal")
        if self.action_table is not None and math.isfinite(self.ratio):
            lines.append(f"paper protocol: PPO {self.ppo_true_reward_per_step:.4f} / planner "
                         f"{self.planner_true_reward_per_step:.4f} true reward per step = {self.ratio:.3f}")
        lines.append(f"PPO frames {self.frames}, wall {self.wall_time_s:.1f} s")
        return "\n".join(lines)

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.summary().items())
        return f"RecoveryResult({body})"


def normalized_return(r: float, expert: float, random: float) -> float:
    """``(r - random) / (expert - random)`` (NaN when expert == random)."""
    return (r - random) / (expert - random) if expert != random else float("nan")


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


def _make_env(env_name_or_env: Any, num_envs: int, horizon: int | None, seed: int, env_kwargs: dict | None) -> EnvBase:
    if isinstance(env_name_or_env, str):
        from reirl_torch import envs

        kw = dict(env_kwargs or {})
        if horizon is not None:
            kw["max_steps"] = horizon
        return envs.make(env_name_or_env, batch_size=[num_envs], seed=seed, **kw)
    env = env_name_or_env
    if not isinstance(env, EnvBase):
        raise TypeError(
            f"recover_and_evaluate(env=...): expected an env name or a TorchRL EnvBase, got {type(env).__name__}."
        )
    if horizon is not None and getattr(env, "max_steps", horizon) != horizon:
        raise ValueError(
            f"recover_and_evaluate: the env truncates at max_steps={env.max_steps} but horizon={horizon}; build the "
            f"env with max_steps=horizon (or pass its name) so that trajectories are truncated at the horizon."
        )
    return env


def _unit_scale(reward: LinearReward) -> LinearReward:
    """``theta / max|theta|``: a positive rescale (the same optimal policy) to unit largest weight."""
    scale = reward.theta.detach().abs().max()
    if scale > 0 and torch.isfinite(scale):
        return LinearReward(reward.feature_map, reward.theta.detach() / scale)
    return reward


def recover_and_evaluate(
    env: Any,
    reward: Any,
    *,
    seed: int = 0,
    num_envs: int = 16,
    horizon: int | None = None,
    steps_per_batch: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    normalize_reward: bool = False,
    warm_start: Any | None = None,
    bc_epochs: int = 200,
    init_actor: Any | None = None,
    evaluator: ReturnEvaluator | None = None,
    eval_episodes: int | None = None,
    expert_policy: str | os.PathLike | None = None,
    evaluate: bool = True,
    protocol_kwargs: dict[str, Any] | None = None,
    **ppo_kwargs: Any,
) -> RecoveryResult:
    """A policy for a learned reward, on any env: make the env, train PPO on the reward, evaluate.

    1. The env: ``envs.make(env, batch_size=[num_envs], seed=seed, max_steps=horizon, **env_kwargs)`` for a
       name, or a batched env as given (truncating at ``horizon`` when given).
    2. :func:`train_ppo` on the learned reward (``ppo_kwargs``: any of its arguments). Trajectories are
       truncated at the horizon (``truncated``, not ``terminated``: GAE bootstraps from V(s_H)). When
       ``frames_per_batch`` is not given and a horizon (or ``steps_per_batch``) is, one PPO iteration is
       ``num_envs * (steps_per_batch or horizon)`` frames. ``gamma`` defaults to the evaluator's
       :attr:`~ReturnEvaluator.discount` (the exact planner's, so that both optimize the same objective),
       else to :func:`train_ppo`'s.
    3. The evaluator (default :func:`evaluator_for` of the env, with ``eval_episodes``, ``expert_policy``,
       ``evaluate`` (the paper's protocol) and ``protocol_kwargs``) fills the result's figures.

    Args:
        env: a registered env name or a batched TorchRL env.
        reward: the learned reward: a :class:`~reirl_torch.features.LinearReward` (or, without
            ``normalize_reward`` and an exact model, any module :class:`LearnedRewardTransform` accepts).
        normalize_reward: train on ``theta / max|theta|`` (a positive rescale: the optimal policy is
            unchanged; an unregularized RE-IRL fit can return ``|theta| ~ 1e6``, which PPO's critic cannot
            fit). The exact planner always gets the reward as given.
        warm_start: demonstrations (:class:`~reirl_torch.data.Trajectories`) to behaviour-clone the actor
            from before PPO (:func:`reirl_torch.baselines.bc.behavioral_cloning`, ``bc_epochs`` epochs).
        init_actor: a trained actor to start PPO from instead (e.g. :func:`initial_actor`'s: a saved
            behaviour-cloned policy, or the fit's last PPO round); not with ``warm_start``.

    Returns:
        :class:`RecoveryResult`; its ``config`` names the env (``env``, ``env_kwargs``) when given by name.

    Raises:
        ValueError: for a non-positive ``num_envs``, ``horizon`` or ``total_frames``, an env whose
            ``max_steps`` is not ``horizon``, or both ``warm_start`` and ``init_actor``.

    Example:
        >>> from reirl_torch import keys
        >>> from reirl_torch.features import LinearFeatures
        >>> r = LinearReward(LinearFeatures([("next", keys.OBSERVATION)], [4]), torch.zeros(4))
        >>> res = recover_and_evaluate("cartpole", r, num_envs=4, total_frames=64, frames_per_batch=32,
        ...                            eval_episodes=2)
        >>> res.true_return["num_episodes"], res.action_table is None
        (2, True)
    """
    for name, v in (("total_frames", ppo_kwargs.get("total_frames", 1)), ("num_envs", num_envs),
                    ("horizon", 1 if horizon is None else horizon)):
        if int(v) < 1:
            raise ValueError(f"recover_and_evaluate: {name} must be >= 1, got {v}.")
    if warm_start is not None and init_actor is not None:
        raise ValueError("recover_and_evaluate: give warm_start (demonstrations to clone) or init_actor (a trained "
                         "actor), not both.")
    env_name = env if isinstance(env, str) else None
    base_env = _make_env(env, int(num_envs), horizon, seed, env_kwargs)
    if evaluator is None:
        evaluator = evaluator_for(base_env, env_name=env_name, episodes=eval_episodes, horizon=horizon,
                                  env_kwargs=env_kwargs, expert_policy=expert_policy, protocol=evaluate,
                                  protocol_kwargs=protocol_kwargs)
    if evaluator.discount is not None:
        ppo_kwargs.setdefault("gamma", evaluator.discount)
    if "frames_per_batch" not in ppo_kwargs and (steps_per_batch or horizon):
        ppo_kwargs["frames_per_batch"] = int(num_envs) * int(steps_per_batch or horizon)
    actor = init_actor
    if (actor is not None or warm_start is not None) and ppo_kwargs.get("obs_norm") == "running":
        ppo_kwargs["obs_norm"] = "first_batch"  # a trained actor keeps the input statistics it was trained with
    if warm_start is not None:
        from reirl_torch.baselines.bc import behavioral_cloning

        torch.manual_seed(seed)  # the networks train_ppo would build, behaviour-cloned first
        actor, _ = build_actor_critic(base_env, **{"hidden": tuple(ppo_kwargs.get("hidden", (64, 64))),
                                                   **(ppo_kwargs.get("policy_config") or {})})
        behavioral_cloning(actor, warm_start, epochs=bc_epochs, seed=seed)
    res = train_ppo(base_env, _unit_scale(reward) if normalize_reward else reward, seed=seed, actor=actor,
                    **ppo_kwargs)
    out = RecoveryResult(
        actor=res.actor, policy=res.actor, action_table=None, frames=res.frames, wall_time_s=res.wall_time_s,
        cpu_time_s=res.cpu_time_s, history=res.history, config=res.config,
    )
    if env_name is not None:
        out.config.env, out.config.env_kwargs = env_name, dict(env_kwargs or {})
    evaluator(out, reward, seed)
    return out


def recover_policy(
    env_name_or_env: Any,
    reward: LinearReward,
    *,
    total_frames: int = 2_000_000,
    num_envs: int = 500,
    horizon: int = 50,
    lr: float = 1e-3,
    seed: int = 0,
    steps_per_batch: int | None = None,
    num_epochs: int = 4,
    minibatch_size: int = 4096,
    gamma: float | None = None,
    lmbda: float = 0.95,
    clip_epsilon: float = 0.2,
    entropy_coeff: float = 0.01,
    critic_coeff: float = 0.5,
    max_grad_norm: float = 0.5,
    input: str = "both",
    hidden: tuple[int, ...] = (64, 64),
    embed_dim: int = 32,
    anneal_lr: bool = True,
    normalize_reward: bool = True,
    standardize: str = "none",
    warm_start: Any | None = None,
    bc_epochs: int = 200,
    evaluate: bool = True,
    eval_episodes: int = 0,
    protocol_kwargs: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    num_threads: int | None = 1,
    log_every: int = 0,
    progress: bool = False,
) -> RecoveryResult:
    """:func:`recover_and_evaluate` with the PPO settings measured against the exact planner on the racetrack
    (``benchmarks/bench_ppo.py``), spelt as explicit arguments.

    On an env with an exact model (the tabular tasks) the greedy PPO policy is scored by the paper's
    protocol beside the planner (:class:`ExactModelEvaluator`); on any other env by its true return (with
    ``input="observation"`` where the env has no discrete state index).

    Args:
        env_name_or_env: a registered env name (built with ``batch_size=[num_envs]``, ``max_steps=horizon``)
            or a batched env truncating at ``horizon``.
        reward: the learned reward (feature map + theta).
        total_frames: env steps for training (rounded up to whole batches of ``num_envs * steps_per_batch``).
        num_envs, horizon, steps_per_batch: parallel envs, truncation, env steps per env per iteration
            (default ``horizon``).
        lr, num_epochs, minibatch_size, gamma (default: the evaluator's, ``model.gamma`` with an exact
            model), lmbda, clip_epsilon, entropy_coeff, critic_coeff, max_grad_norm, anneal_lr: PPO settings
            (see :func:`train_ppo`).
        input, hidden, embed_dim: network input ``"observation"`` / ``"state"`` / ``"both"`` (see
            :class:`~reirl_torch.ppo.PolicyNet`); ``"both"`` is what reaches the planner on the racetrack.
        normalize_reward: train on ``theta / max|theta|`` (see :func:`recover_and_evaluate`; the planner of
            :func:`reirl_torch.protocol.evaluate_reward` does the same).
        standardize: :func:`train_ppo`'s reward standardization (``"none"``, ``"scale"``, ``"center"``;
            the tabular envs never terminate, so centering leaves the optimum unchanged there).
        warm_start, bc_epochs: behaviour cloning before PPO (see :func:`recover_and_evaluate`).
        evaluate: run the paper's protocol on the greedy policy and the planner; otherwise NaN.
        eval_episodes: when > 0, also the true return of the recovered policy, the expert and the uniform
            policy over this many episodes of ``horizon`` steps (:func:`evaluate_policy`).
        protocol_kwargs: extra kwargs of :func:`reirl_torch.protocol.evaluate` (``num_trials``, ``horizon``).
        env_kwargs: extra kwargs of ``reirl_torch.envs.make`` when ``env_name_or_env`` is a name.
        num_threads, log_every, progress: see :func:`train_ppo`.

    Example:
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> m = envs.make("racetrack", batch_size=[1]).model
        >>> r = LinearReward(TabularFeatures(m.feature_table), m.true_theta)
        >>> res = recover_policy("racetrack", r, total_frames=2000, num_envs=20, horizon=50, evaluate=False)
        >>> res.action_table.shape
        torch.Size([5100])
    """
    ppo: dict[str, Any] = dict(
        total_frames=total_frames, num_epochs=num_epochs, minibatch_size=minibatch_size, lr=lr, lmbda=lmbda,
        clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
        max_grad_norm=max_grad_norm, standardize=standardize, anneal_lr=anneal_lr,
        policy_config={"input": input, "embed_dim": embed_dim}, hidden=hidden, num_threads=num_threads,
        log_every=log_every, progress=progress,
    )
    if gamma is not None:
        ppo["gamma"] = float(gamma)
    return recover_and_evaluate(
        env_name_or_env, reward, seed=seed, num_envs=num_envs, horizon=horizon, steps_per_batch=steps_per_batch,
        env_kwargs=env_kwargs, normalize_reward=normalize_reward, warm_start=warm_start, bc_epochs=bc_epochs,
        eval_episodes=eval_episodes, evaluate=evaluate, protocol_kwargs=protocol_kwargs, **ppo,
    )


_PLANNER_COMPARISON = dict(total_frames=2_000_000, num_envs=500, horizon=50, num_epochs=4, minibatch_size=4096,
                           lr=1e-3, entropy_coeff=0.01, standardize="none", normalize_reward=True)

MUJOCO_NORMALIZATION: dict[str, Any] = dict(obs_norm="running", reward_norm="return", loss_critic_type="l2")
"""What the MuJoCo presets add to the usual MuJoCo PPO settings: running observation statistics, the reward divided
by the running std of the discounted return, an MSE value loss (as CleanRL's and SB3's MuJoCo PPO). Chosen on
2026-12-23 from ``benchmarks/bench_ppo_mujoco.py`` (PPO on the true reward from scratch, 250k steps: Hopper 1159 +- 262
against 596 +- 67 without it on 3 of 3 seeds, HalfCheetah 1643 against 1296 on seed 0), declared before its 1M-step
validation; the reproductions that ran before it keep their settings (``reirl_torch.reproduce.control.PINNED_PPO``).
A warm-started actor keeps the input statistics it was trained with (``obs_norm`` falls back to ``"first_batch"``)."""

_MUJOCO_PPO = dict(total_frames=1_000_000, num_envs=16, frames_per_batch=2048, num_epochs=10, minibatch_size=128,
                   lr=3e-4, gamma=0.99, lmbda=0.95, entropy_coeff=0.0, standardize="scale", **MUJOCO_NORMALIZATION)

RECOVERY_PRESETS: dict[str, dict[str, Any]] = {
    "cartpole": dict(total_frames=100_000, num_envs=8, frames_per_batch=256, num_epochs=20, minibatch_size=256,
                     lr=1e-3, gamma=0.98, lmbda=0.8, entropy_coeff=0.0, standardize="scale"),
    "pendulum": dict(total_frames=400_000, num_envs=32, frames_per_batch=4096, num_epochs=5, minibatch_size=512,
                     lr=1e-3, gamma=0.95, lmbda=0.95, entropy_coeff=0.0, standardize="center"),
    "hopper": dict(_MUJOCO_PPO),
    "halfcheetah": dict(_MUJOCO_PPO),
    **{name: dict(_PLANNER_COMPARISON) for name in ("racetrack", "racetrack_long", "gridworld")},
}
"""PPO settings of ``reirl recover`` per built-in env (:func:`recover_and_evaluate` arguments: ``num_envs``,
``horizon``, ``normalize_reward`` and any :func:`train_ppo` argument).
The tabular tasks (racetrack, racetrack_long, gridworld) share :func:`recover_policy`'s defaults, the
settings of ``benchmarks/bench_ppo.py`` (declared there before its runs: 500 envs x 50 steps per batch, 4
epochs of 4096, lr 1e-3, entropy 0.01, the reward scaled to unit largest weight, gamma the model's);
the gridworld runs them as they are, not retuned. The continuous envs' settings were declared before the
control benchmarks;
the same settings train the experts on the true reward in ``recipes/<task>/make_demos.py``). Pendulum:
gamma 0.95 (a 20-step effective horizon; the swing-up is short) and a higher lr are the usual PPO
settings for it. CartPole: rl-baselines3-zoo's tuned PPO for CartPole-v1 (8 envs x 32 steps, 20 epochs,
gamma 0.98, lambda 0.8, lr 1e-3 annealed), chosen on 2026-12-18 by a rule declared before the runs, on
the true reward and seeds 100-104 (``benchmarks/bench_control_ppo_calibration.py``): the earlier
standard defaults (16 envs, 2048 frames per batch, 10 epochs of 256, gamma 0.99, lambda 0.95, lr 3e-4)
ended at 0.44 / 0.47 / 0.38 of the expert on 3 of 5 evaluation seeds on the true reward itself; they
trained the shipped CartPole expert and stay in ``reirl_torch.reproduce.control.EXPERT_PPO``. CartPole
never centres its reward (it terminates).
Hopper and HalfCheetah (gymnasium ``Hopper-v5`` / ``HalfCheetah-v5``, ``reirl_torch.envs.locomotion``): the
usual MuJoCo PPO settings (lr 3e-4, 2048 frames per batch, 10 epochs, gamma 0.99, lambda 0.95) with minibatches
of 128 instead of 64 (half the update cost on 2 cores) and 16 envs, plus :data:`MUJOCO_NORMALIZATION`; 1M frames
is the standard MuJoCo PPO budget. The learned reward is only ever scaled (Hopper terminates when it falls)."""


def recover_from_reward(
    env_name: str, feature_map: FeatureMap, theta: torch.Tensor, **ppo_kwargs: Any
) -> RecoveryResult:
    """:func:`recover_policy` on ``env_name`` with the reward ``LinearReward(feature_map, theta)``.

    Example:
        >>> from reirl_torch.features import TabularFeatures
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> res = recover_from_reward("racetrack", TabularFeatures(m.feature_table), m.true_theta,
        ...                           total_frames=1000, num_envs=20, evaluate=False)
        >>> res.frames
        1000
    """
    theta = torch.as_tensor(theta).detach().to(torch.get_default_dtype())
    return recover_policy(env_name, LinearReward(feature_map, theta), **ppo_kwargs)


def recover_any_env(
    env_name: str,
    reward: Any,
    *,
    seed: int = 0,
    eval_episodes: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    expert_policy: str | os.PathLike | None = None,
    num_envs: int | None = None,
    progress: bool = False,
    **ppo_kwargs: Any,
) -> RecoveryResult:
    """:func:`recover_and_evaluate` on a registered env with its :data:`RECOVERY_PRESETS` settings.

    PPO settings: the env's preset (when it has one), overridden by ``ppo_kwargs`` (any
    :func:`recover_and_evaluate` or :func:`train_ppo` argument); ``num_envs`` defaults to the preset's, else
    16. The evaluator is :func:`evaluator_for`'s: the recovered policy is evaluated on ``eval_episodes``
    episodes (default 10; 100 with an exact model) next to the expert (``expert_policy``, a
    :func:`save_policy` file; default: the shipped ``reirl_torch/data/<env>_expert.pt`` when it exists, or
    the exact expert of an env with an exact model) and the uniform policy.
    """
    kw = {**RECOVERY_PRESETS.get(env_name, {}), **ppo_kwargs}
    B = int(num_envs or kw.pop("num_envs", 16))
    kw.pop("num_envs", None)
    return recover_and_evaluate(env_name, reward, seed=seed, num_envs=B, env_kwargs=env_kwargs,
                                eval_episodes=eval_episodes, expert_policy=expert_policy, progress=progress, **kw)


def _reward_of_module(module: Any) -> LinearReward:
    feature_map = getattr(module.loss, "feature_map", None) if hasattr(module, "loss") else None
    theta = getattr(module.loss, "theta", None) if hasattr(module, "loss") else None
    if feature_map is None or theta is None:
        raise ValueError("the checkpoint's module has no loss.feature_map / loss.theta; it is not a RE-IRL fit.")
    return LinearReward(feature_map, theta.detach().reshape(-1).to(torch.get_default_dtype()))


INIT_POLICY_LAST_ROUND = "last_round"
"""``init_policy`` value of :func:`recover_from_checkpoint` (``reirl recover --init-policy last_round``): start PPO
from the actor of the fit's last model-free PPO round."""


def initial_actor(ckpt_path: str | os.PathLike, init_policy: str | os.PathLike | None) -> Any | None:
    """The actor ``reirl recover --init-policy`` starts PPO from (None: a fresh one).

    Args:
        ckpt_path: the RE-IRL Lightning checkpoint (read with ``torch.load(weights_only=True)``).
        init_policy: None; :data:`INIT_POLICY_LAST_ROUND` (the actor of the fit's last PPO round, stored
            in the checkpoint's data-module state: what ``reirl reproduce locomotion`` continues from); or
            a :func:`save_policy` file (local, or ``package://reirl_torch/data/<file>`` such as the shipped
            behaviour-cloned Hopper actor ``package://reirl_torch/data/hopper_bc.pt``).

    Raises:
        ValueError: for a remote path, a missing or foreign policy file, or ``last_round`` on a fit that ran
            no PPO round (naming the checkpoint and the fix).

    Example:
        >>> initial_actor("any.ckpt", None) is None
        True
    """
    if init_policy is None:
        return None
    from reirl_torch.validation import check_local_path

    if str(init_policy) != INIT_POLICY_LAST_ROUND:
        from reirl_torch.resources import is_package_path, resolve_path

        path = (resolve_path(init_policy, "init_policy") if is_package_path(init_policy)
                else check_local_path(init_policy, "init_policy"))
        return load_policy(path, log_prob_key=keys.PPO_LOG_PROB)[0]
    from reirl_torch.adaptive import ppo_round_actor
    from reirl_torch.checkpoints import read_checkpoint

    ckpt = read_checkpoint(ckpt_path)
    states = [st for value in ckpt.values() if isinstance(value, dict) and isinstance(value.get("round_states"), list)
              for st in value["round_states"] if isinstance(st, dict) and st.get("trainer") == "ppo" and "weights" in st]
    if not states:
        raise ValueError(
            f"init_policy={INIT_POLICY_LAST_ROUND!r}: checkpoint {ckpt_path} holds no PPO round (the fit ran no "
            "model-free 'ppo' round: data.resample_every / round_trainer: ppo); pass a save_policy file instead "
            "(e.g. package://reirl_torch/data/hopper_bc.pt) or no --init-policy."
        )
    return ppo_round_actor(states[-1])


def recover_from_checkpoint(
    ckpt_path: str, *, out: str | os.PathLike | None = None, eval_episodes: int | None = None,
    init_policy: str | os.PathLike | None = None, expert_return: float | None = None, **ppo_kwargs: Any
) -> RecoveryResult:
    """Recover a policy from a RE-IRL Lightning checkpoint (``reirl recover --ckpt CKPT [--out DIR]``).

    Loads ``reirl_torch.lightning.REIRLModule.load_from_checkpoint(ckpt_path)`` and recovers a policy for
    its reward on its env (``hparams.env`` or ``hparams.env_name``, plus ``hparams.env_kwargs``) with
    :func:`recover_any_env`: the env's :data:`RECOVERY_PRESETS`, and the evaluator of :func:`evaluator_for`
    (with an exact model: the paper's protocol beside the planner, and ``eval_episodes`` rollouts, default
    100; otherwise the true return over ``eval_episodes`` episodes, default 10). ``env_name`` in
    ``ppo_kwargs`` overrides the checkpoint's; the other ``ppo_kwargs`` go to :func:`recover_and_evaluate`.

    ``init_policy`` (:func:`initial_actor`): PPO starts from a saved policy or from the fit's last PPO
    round (``"last_round"``) instead of a fresh actor; it is read before any training.

    ``expert_return`` (``--expert-return``) normalizes the true return by that number; without it and
    without an expert policy for the env, by the mean return of the fit's demonstrations when they carry
    rewards (:mod:`reirl_torch.ppo.expert_return`).

    With ``out``, writes ``out/policy.pt`` (:func:`save_policy`: weights-only, with its config) and
    ``out/recover.json`` (the summary, the settings and the training history).

    Raises:
        ValueError: when the checkpoint is missing/corrupt or names no env.
    """
    from reirl_torch.lightning import REIRLModule  # the lead's module
    from reirl_torch.ppo import expert_return as expert_return_mod

    from reirl_torch.validation import check_local_path

    check_local_path(ckpt_path)  # remote paths are refused before anything is read
    if not Path(ckpt_path).is_file():
        raise ValueError(f"recover_from_checkpoint: checkpoint {ckpt_path} does not exist.")
    module = REIRLModule.load_from_checkpoint(ckpt_path, map_location="cpu")
    hp = module.hparams
    env_name = ppo_kwargs.pop("env_name", None) or hp.get("env_name", None) or hp.get("env", None)
    if env_name is None:
        raise ValueError(
            f"recover_from_checkpoint({ckpt_path!r}): the checkpoint's hparams have no 'env'/'env_name' "
            f"(hparams: {sorted(hp)}); pass env_name=..."
        )
    if hp.get("env_kwargs") and "env_kwargs" not in ppo_kwargs:
        ppo_kwargs["env_kwargs"] = {
            k: v for k, v in dict(hp["env_kwargs"]).items() if k not in ("batch_size", "seed", "max_steps")
        }
    actor0 = initial_actor(ckpt_path, init_policy)
    given = None if expert_return is None else expert_return_mod.given_expert_return(expert_return)  # (before any work)
    res = recover_any_env(env_name, _reward_of_module(module), eval_episodes=eval_episodes, init_actor=actor0,
                          **ppo_kwargs)
    if res.true_return is not None and (given is not None or res.expert_return is None):
        record = given if given is not None else expert_return_mod.checkpoint_demos_return(ckpt_path)
        if record is not None and res.random_return is not None:
            res.expert_return = record
            res.normalized_return = normalized_return(res.true_return["mean"], record["mean"], res.random_return["mean"])
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        summary = res.summary()
        save_policy(out / "policy.pt", res.actor, res.config, extra={"checkpoint": str(ckpt_path), **summary})
        config = {"checkpoint": str(ckpt_path), "env": env_name, "policy": asdict(res.config) if res.config else None,
                  "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in ppo_kwargs.items()}}
        tmp = out / ".config.json.tmp"
        tmp.write_text(json.dumps(config, indent=1, default=str))
        os.replace(tmp, out / "config.json")
        record = {
            "checkpoint": str(ckpt_path), "env": env_name, "summary": summary,
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in ppo_kwargs.items()},
            "true_return": res.true_return, "expert_return": res.expert_return, "random_return": res.random_return,
            "history": res.history,
        }
        tmp = out / ".recover.json.tmp"
        tmp.write_text(json.dumps(record, indent=1, default=str))
        os.replace(tmp, out / "recover.json")
    return res
