"""Policy recovery from a learned reward: tabular envs (paper protocol beside the planner) and any env.

Example:
    >>> sorted(RECOVERY_PRESETS)
    ['cartpole', 'hopper', 'pendulum']
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase

from reirl_torch.features import FeatureMap, LinearReward
from reirl_torch.ppo.evaluate import evaluate_policy, load_policy, random_policy_return, save_policy
from reirl_torch.ppo.loop import train_ppo
from reirl_torch.ppo.networks import PolicyConfig, _tabular_model, build_actor_critic
from reirl_torch.tabular_eval import evaluate_action_table, evaluate_planner, greedy_action_table

__all__ = ["RecoveryResult", "normalized_return", "recover_policy", "recover_from_reward", "recover_any_env",
           "recover_from_checkpoint", "RECOVERY_PRESETS"]


@dataclass(repr=False)
class RecoveryResult:
    """Outcome of :func:`recover_policy` / :func:`recover_from_checkpoint`.

    Attributes:
        actor: the trained stochastic PPO actor (``ProbabilisticActor``).
        policy: tabular envs: the greedy policy as a :class:`~reirl_torch.policies.TabularPolicy` (or the
            ``[S]`` tensor when not evaluated); other envs: the actor.
        action_table: ``[S]`` greedy actions (tabular; None otherwise).
        ppo_true_reward_per_step, planner_true_reward_per_step, ratio: paper-protocol figures of the greedy
            PPO policy and of the exact planner under the same theta (tabular; NaN otherwise).
        ppo_eval, planner_eval: the protocol's full records (tabular).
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
                    lines.append(f"  {name:>16}: {rec['mean']:10.3f} +- {rec['std']:.3f}")
            if math.isfinite(self.normalized_return):
                lines.append(f"  {'normalized':>16}: {self.normalized_return:10.3f}   (0 = random, 1 = expert)")
            elif self.expert_return is None:
                env = getattr(self.config, "env", None) or "<env>"
                lines.append(f"  {'normalized':>16}: not computed: no expert policy for env {env!r} to compare with "
                             f"(give recover_any_env(expert_policy=...) a save_policy file, or ship "
                             f"reirl_torch/data/{env}_expert.pt)")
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
            f"recover_policy(env_name_or_env=...): expected an env name or a TorchRL EnvBase, got "
            f"{type(env).__name__}."
        )
    if horizon is not None and getattr(env, "max_steps", horizon) != horizon:
        raise ValueError(
            f"recover_policy: the env truncates at max_steps={env.max_steps} but horizon={horizon}; build the "
            f"env with max_steps=horizon (or pass its name) so that trajectories are truncated at the horizon."
        )
    return env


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
    hidden: Sequence[int] = (64, 64),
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
    """PPO on a tabular env's learned reward ``theta . f``, scored by the paper protocol beside the planner.

    The env is wrapped with :class:`LearnedRewardTransform`, so PPO only ever sees the learned reward;
    trajectories are truncated at ``horizon`` (``truncated``, not ``terminated``: GAE bootstraps from
    V(s_H), so the discounted objective matches the planner's, gamma = ``model.gamma``). The loop is
    :func:`train_ppo`; the scoring is :mod:`reirl_torch.tabular_eval`.

    Args:
        env_name_or_env: a registered tabular env name (built with ``batch_size=[num_envs]``,
            ``max_steps=horizon``) or a batched tabular env truncating at ``horizon``.
        reward: the learned reward (feature map + theta).
        total_frames: env steps for training (rounded up to whole batches of ``num_envs * steps_per_batch``).
        num_envs, horizon, steps_per_batch: parallel envs, truncation, env steps per env per iteration
            (default ``horizon``).
        lr, num_epochs, minibatch_size, gamma (default ``model.gamma``), lmbda, clip_epsilon, entropy_coeff,
            critic_coeff, max_grad_norm, anneal_lr: PPO settings (see :func:`train_ppo`).
        input, hidden, embed_dim: network input ``"observation"`` / ``"state"`` / ``"both"`` (see
            :class:`TabularPolicyNet`); ``"both"`` is what reaches the planner on the racetrack.
        normalize_reward: train on ``theta / max|theta|`` (a positive rescale; the planner of
            :func:`reirl_torch.protocol.evaluate_reward` does the same). An unregularized RE-IRL fit can
            return ``|theta| ~ 1e6``, which PPO's critic cannot fit.
        standardize: :func:`train_ppo`'s reward standardization (``"none"``, ``"scale"``, ``"center"``;
            the tabular envs never terminate, so centering leaves the optimum unchanged).
        warm_start: demonstrations (:class:`~reirl_torch.data.Trajectories`) to behaviour-clone the actor
            from before PPO (:func:`reirl_torch.baselines.bc.behavioral_cloning`, ``bc_epochs`` epochs).
        evaluate: run the paper protocol on the greedy policy and the planner; otherwise NaN.
        eval_episodes: when > 0, also the true return of the greedy PPO policy, the expert and the uniform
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
    for name, v in (("total_frames", total_frames), ("num_envs", num_envs), ("horizon", horizon)):
        if int(v) < 1:
            raise ValueError(f"recover_policy: {name} must be >= 1, got {v}.")
    base_env = _make_env(env_name_or_env, num_envs, horizon, seed, env_kwargs)
    model = _tabular_model(base_env)
    if model is None:
        raise ValueError(
            "recover_policy: the env has no tabular model (env.model); use train_ppo(env, reward) for model-free "
            "envs, or recover_from_checkpoint."
        )
    gamma = float(model.gamma if gamma is None else gamma)
    train_reward = reward
    if normalize_reward:
        scale = reward.theta.detach().abs().max()
        if scale > 0 and torch.isfinite(scale):
            train_reward = LinearReward(reward.feature_map, reward.theta.detach() / scale)
    actor = None
    if warm_start is not None:
        from reirl_torch.baselines.bc import behavioral_cloning

        torch.manual_seed(seed)
        actor, _ = build_actor_critic(model, input=input, hidden=tuple(hidden), embed_dim=embed_dim)
        behavioral_cloning(actor, warm_start, epochs=bc_epochs, seed=seed)
    res = train_ppo(
        base_env, train_reward, total_frames=total_frames, frames_per_batch=num_envs * int(steps_per_batch or horizon),
        num_epochs=num_epochs, minibatch_size=minibatch_size, lr=lr, gamma=gamma, lmbda=lmbda,
        clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
        max_grad_norm=max_grad_norm, standardize=standardize, anneal_lr=anneal_lr, seed=seed, actor=actor,
        policy_config={"input": input, "embed_dim": embed_dim}, hidden=hidden,
        num_threads=num_threads, log_every=log_every, progress=progress,
    )
    actions = greedy_action_table(res.actor, model)
    ppo_eval = planner_eval = None
    policy: Any = actions
    ppo_r = planner_r = ratio = float("nan")
    if evaluate:
        ppo_eval, policy = evaluate_action_table(model, actions, seed=seed, **(protocol_kwargs or {}))
        planner_eval = evaluate_planner(model, reward.theta.detach(), seed=seed, **(protocol_kwargs or {}))
        ppo_r = float(ppo_eval["reward_per_step"])
        planner_r = float(planner_eval["reward_per_step"])
        ratio = ppo_r / planner_r if planner_r != 0 else float("nan")
    out = RecoveryResult(
        actor=res.actor, policy=policy, action_table=actions, ppo_true_reward_per_step=ppo_r,
        planner_true_reward_per_step=planner_r, ratio=ratio, ppo_eval=ppo_eval, planner_eval=planner_eval,
        frames=res.frames, wall_time_s=res.wall_time_s, cpu_time_s=res.cpu_time_s, history=res.history,
        config=res.config,
    )
    if eval_episodes > 0:
        _tabular_true_returns(out, model, horizon, eval_episodes, seed, env_kwargs)
    return out


def _tabular_true_returns(out: RecoveryResult, model: Any, horizon: int, episodes: int, seed: int,
                          env_kwargs: dict | None) -> None:
    from reirl_torch import envs, protocol
    from reirl_torch.policies import TabularPolicy

    name = getattr(model, "name", None)
    if name is None:
        return
    eval_env = envs.make(name, batch_size=[min(episodes, 1000)], seed=seed + 10_000, max_steps=horizon,
                         **(env_kwargs or {}))
    greedy = TabularPolicy(out.action_table.long(), num_actions=model.num_actions)
    out.true_return = evaluate_policy(eval_env, greedy, episodes, seed=seed + 10_000)
    out.expert_return = evaluate_policy(eval_env, protocol.expert_policy(model), episodes, seed=seed + 10_000)
    out.random_return = random_policy_return(eval_env, episodes, seed=seed + 10_000)
    out.normalized_return = normalized_return(out.true_return["mean"], out.expert_return["mean"],
                                              out.random_return["mean"])


RECOVERY_PRESETS: dict[str, dict[str, Any]] = {
    "cartpole": dict(total_frames=100_000, num_envs=8, frames_per_batch=256, num_epochs=20, minibatch_size=256,
                     lr=1e-3, gamma=0.98, lmbda=0.8, entropy_coeff=0.0, standardize="scale"),
    "pendulum": dict(total_frames=400_000, num_envs=32, frames_per_batch=4096, num_epochs=5, minibatch_size=512,
                     lr=1e-3, gamma=0.95, lmbda=0.95, entropy_coeff=0.0, standardize="center"),
    "hopper": dict(total_frames=1_000_000, num_envs=16, frames_per_batch=2048, num_epochs=10, minibatch_size=128,
                   lr=3e-4, gamma=0.99, lmbda=0.95, entropy_coeff=0.0, standardize="scale"),
}
"""PPO settings of ``reirl recover`` per built-in continuous env (declared before the control benchmarks;
the same settings train the experts on the true reward in ``recipes/<task>/make_demos.py``). Pendulum:
gamma 0.95 (a 20-step effective horizon; the swing-up is short) and a higher lr are the usual PPO
settings for it. CartPole: rl-baselines3-zoo's tuned PPO for CartPole-v1 (8 envs x 32 steps, 20 epochs,
gamma 0.98, lambda 0.8, lr 1e-3 annealed), chosen on 2026-12-18 by a rule declared before the runs, on
the true reward and seeds 100-104 (``benchmarks/bench_control_ppo_calibration.py``): the earlier
standard defaults (16 envs, 2048 frames per batch, 10 epochs of 256, gamma 0.99, lambda 0.95, lr 3e-4)
ended at 0.44 / 0.47 / 0.38 of the expert on 3 of 5 evaluation seeds on the true reward itself; they
trained the shipped CartPole expert and stay in ``reirl_torch.reproduce.control.EXPERT_PPO``. CartPole
never centres its reward (it terminates).
Hopper (gymnasium ``Hopper-v5``, ``reirl_torch.envs.locomotion``): the usual MuJoCo PPO settings (lr 3e-4,
2048 frames per batch, 10 epochs, gamma 0.99, lambda 0.95) with minibatches of 128 instead of 64 (half
the update cost on 2 cores) and 16 envs; 1M frames is the standard MuJoCo PPO budget. It terminates
(falls), so it is only ever scaled."""


def _expert_policy_path(env_name: str) -> Path:
    return Path(__file__).resolve().parent.parent / "data" / f"{env_name}_expert.pt"


def recover_from_reward(
    env_name: str, feature_map: FeatureMap, theta: torch.Tensor, **ppo_kwargs: Any
) -> RecoveryResult:
    """:func:`recover_policy` on tabular ``env_name`` with the reward ``LinearReward(feature_map, theta)``.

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
    eval_episodes: int = 10,
    env_kwargs: dict[str, Any] | None = None,
    expert_policy: str | os.PathLike | None = None,
    num_envs: int | None = None,
    progress: bool = False,
    **ppo_kwargs: Any,
) -> RecoveryResult:
    """PPO on a registered model-free env's learned reward, scored by the true return.

    PPO settings: :data:`RECOVERY_PRESETS` for the env (when it has one), overridden by ``ppo_kwargs``
    (any :func:`train_ppo` argument). The recovered policy is evaluated deterministically on
    ``eval_episodes`` episodes next to the expert (``expert_policy``, a :func:`save_policy` file; default:
    the shipped ``reirl_torch/data/<env>_expert.pt`` when it exists) and the uniform policy.
    """
    from reirl_torch import envs

    kw = {**RECOVERY_PRESETS.get(env_name, {}), **ppo_kwargs}
    B = int(num_envs or kw.pop("num_envs", 16))
    kw.pop("num_envs", None)
    env = envs.make(env_name, batch_size=[B], seed=seed, **(env_kwargs or {}))
    res = train_ppo(env, reward, seed=seed, progress=progress, **kw)
    eval_env = envs.make(env_name, batch_size=[eval_episodes], seed=seed + 10_000, **(env_kwargs or {}))
    out = RecoveryResult(
        actor=res.actor, policy=res.actor, action_table=None, frames=res.frames, wall_time_s=res.wall_time_s,
        cpu_time_s=res.cpu_time_s, history=res.history, config=res.config,
    )
    out.config.env, out.config.env_kwargs = env_name, dict(env_kwargs or {})
    out.true_return = evaluate_policy(eval_env, res.actor, eval_episodes, seed=seed + 10_000)
    out.random_return = random_policy_return(eval_env, eval_episodes, seed=seed + 10_000)
    path = Path(expert_policy) if expert_policy is not None else _expert_policy_path(env_name)
    if path.is_file():
        expert, _ = load_policy(path)
        out.expert_return = evaluate_policy(eval_env, expert, eval_episodes, seed=seed + 10_000)
        out.normalized_return = normalized_return(out.true_return["mean"], out.expert_return["mean"],
                                                  out.random_return["mean"])
    return out


def _reward_of_module(module: Any) -> LinearReward:
    feature_map = getattr(module.loss, "feature_map", None) if hasattr(module, "loss") else None
    theta = getattr(module.loss, "theta", None) if hasattr(module, "loss") else None
    if feature_map is None or theta is None:
        raise ValueError("the checkpoint's module has no loss.feature_map / loss.theta; it is not a RE-IRL fit.")
    return LinearReward(feature_map, theta.detach().reshape(-1).to(torch.get_default_dtype()))


def recover_from_checkpoint(
    ckpt_path: str, *, out: str | os.PathLike | None = None, eval_episodes: int | None = None, **ppo_kwargs: Any
) -> RecoveryResult:
    """Recover a policy from a RE-IRL Lightning checkpoint (``reirl recover --ckpt CKPT [--out DIR]``).

    Loads ``reirl_torch.lightning.REIRLModule.load_from_checkpoint(ckpt_path)``; its env
    (``hparams.env`` or ``hparams.env_name``, plus ``hparams.env_kwargs``) picks the path: a tabular env
    goes to :func:`recover_policy` (paper protocol beside the planner, plus the true return over
    ``eval_episodes`` episodes, default 100), any other registered env to :func:`recover_any_env`
    (default 10 episodes). ``env_name`` in ``ppo_kwargs`` overrides the checkpoint's; the other
    ``ppo_kwargs`` go to the PPO stage.

    With ``out``, writes ``out/policy.pt`` (:func:`save_policy`: weights-only, with its config) and
    ``out/recover.json`` (the summary, the settings and the training history).

    Raises:
        ValueError: when the checkpoint is missing/corrupt or names no env.
    """
    from reirl_torch.lightning import REIRLModule  # the lead's module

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
    reward = _reward_of_module(module)
    from reirl_torch import envs

    probe = envs.make(env_name, batch_size=[1], **(ppo_kwargs.get("env_kwargs") or {}))
    if _tabular_model(probe) is not None:
        res = recover_policy(env_name, reward, eval_episodes=100 if eval_episodes is None else eval_episodes,
                             **ppo_kwargs)
        if res.config is not None:
            res.config.env, res.config.env_kwargs = env_name, dict(ppo_kwargs.get("env_kwargs") or {})
    else:
        res = recover_any_env(env_name, reward, eval_episodes=10 if eval_episodes is None else eval_episodes,
                              **ppo_kwargs)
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
