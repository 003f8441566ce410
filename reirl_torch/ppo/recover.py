"""Policy recovery from a learned reward: one path for every env, make the env -> PPO on the learned reward
(:func:`~reirl_torch.ppo.train_ppo`) -> evaluate (:func:`recover_and_evaluate`).

The evaluator is the one thing that depends on the env (:func:`evaluator_for`): an env that exposes its
exact model (``env.model``) gets :class:`ExactModelEvaluator` (the greedy action table scored by the
paper's protocol beside the exact planner under the same theta, and rollouts of the greedy policy, the
exact expert and the uniform policy); any other env gets :class:`ReturnEvaluator` (true-return rollouts of
the recovered actor, the expert of a policy file and the uniform policy). The PPO settings come from the
caller, or per env name from :data:`RECOVERY_PRESETS`.

The result type is :mod:`reirl_torch.ppo.recovery_result`, the evaluators :mod:`reirl_torch.ppo.evaluators`, the
presets :mod:`reirl_torch.ppo.presets`; every name is re-exported here.

Example:
    >>> sorted(RECOVERY_PRESETS)
    ['cartpole', 'gridworld', 'halfcheetah', 'hopper', 'pendulum', 'racetrack', 'racetrack_long']
"""


from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase

from reirl_torch import keys
from reirl_torch.features import FeatureMap, LinearReward
from reirl_torch.ppo.evaluate import load_policy, save_policy
from reirl_torch.ppo.evaluators import (  # noqa: F401 - re-exported
    ExactModelEvaluator, ReturnEvaluator, _exact_model, _expert_policy_path, evaluator_for,
)
from reirl_torch.ppo.loop import train_ppo
from reirl_torch.ppo.networks import build_actor_critic
from reirl_torch.ppo.presets import _MUJOCO_PPO, _PLANNER_COMPARISON, MUJOCO_NORMALIZATION, RECOVERY_PRESETS  # noqa: F401
from reirl_torch.ppo.recovery_result import RecoveryResult, normalized_return

__all__ = ["RecoveryResult", "normalized_return", "recover_and_evaluate", "evaluator_for", "ReturnEvaluator",
           "ExactModelEvaluator", "recover_policy", "recover_from_reward", "recover_any_env", "recover_from_checkpoint",
           "RECOVERY_PRESETS"]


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
    from reirl_torch.validation import check_loaded_state

    weights = states[-1]["weights"]
    if not isinstance(weights, dict):
        raise ValueError(f"init_policy={INIT_POLICY_LAST_ROUND!r}: checkpoint {ckpt_path}: the last PPO round's weights "
                         f"are not a dict of tensors ({type(weights).__name__}); refit.")
    check_loaded_state(weights, f"init_policy={INIT_POLICY_LAST_ROUND!r}: checkpoint {ckpt_path}, the last PPO round")
    try:
        return ppo_round_actor(states[-1])
    except (TypeError, KeyError, RuntimeError, ValueError) as e:
        raise ValueError(f"init_policy={INIT_POLICY_LAST_ROUND!r}: checkpoint {ckpt_path}: the last PPO round does not "
                         f"rebuild ({type(e).__name__}: {' '.join(str(e).split())[:200]}); refit.") from None


def check_init_actor(actor: Any, env_name: str, env_kwargs: dict | None, where: str) -> None:
    """An initial actor must act in ``env_name``: the env it was saved for (when its config names one) and its
    observation width and actions (number or box size) against the env's specs.

    Raises:
        ValueError: naming ``where``, both envs or both sizes, and the fix.
    """
    config = getattr(actor, "policy_config", None)
    if config is None:
        return
    if config.env and config.env != env_name:
        raise ValueError(f"{where} was saved for env {config.env!r}, but the checkpoint fits {env_name!r}; give a policy of "
                         f"{env_name!r} or no --init-policy.")
    from reirl_torch.envs import make as make_env

    env = make_env(env_name, batch_size=[1], **{k: v for k, v in (env_kwargs or {}).items() if k != "batch_size"})
    spec = env.action_spec
    n = getattr(getattr(spec, "space", None), "n", None)
    width = env.observation_spec[keys.OBSERVATION].shape[-1] if keys.OBSERVATION in env.observation_spec.keys() else None
    have = (config.kind, config.action_dim, config.obs_dim if config.input != "state" else None)
    want = ("categorical" if n is not None else "tanh_normal", n if n is not None else spec.shape[-1],
            width if config.input != "state" else None)
    if have != want:
        raise ValueError(f"{where} is a {have[0]} actor with {have[1]} actions on {have[2]}-wide observations, but env "
                         f"{env_name!r} needs {want[0]} with {want[1]} on {want[2]}; give a policy of {env_name!r}.")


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
    if actor0 is not None:
        check_init_actor(actor0, env_name, ppo_kwargs.get("env_kwargs"), f"--init-policy {init_policy}")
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
