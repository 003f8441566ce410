"""No-fit controls: rewards that need no fit, which every learned reward must beat to count as recovered.

Each control is resolvable by name for an env (:func:`controls_for`, :func:`control_reward`,
:func:`control_theta`) and produces what the same policy stage consumes as a learned reward:

* ``"no_fit"``: ``theta = f_hat - E_pi f``, the mean difference of the discounted feature counts between
  the demonstrations and the samples (importance-weighted when the samples carry log weights). With an l2
  prior the fit tends to it, scaled, as l2 grows (the dual's optimum is ``(f_hat - E_w f) / l2`` in the
  limit), and a planner or a search that ranks by score ignores the scale.
* ``"survival"``: +1 per step alive; only for envs whose episodes can end early (on a fixed horizon it is a
  constant, and no policy prefers anything under it).
* ``"progress"``: the env's forward speed alone (locomotion only: ``qvel[0]`` of the next observation).
* ``"random_theta"``: a unit-norm Gaussian theta, seeded.
* ``"true"``: the env's true reward (the ceiling of the table, not a control to beat).

The linear controls (``no_fit``, ``random_theta``, and ``true`` on a tabular model) are weights ``theta``
over the learner's features: :func:`control_theta` gives them to an exact planner
(:func:`reirl_torch.protocol.plan_reward`); :func:`control_reward` wraps every control as a reward module
with ``reward(step_td) -> [*batch]``, what :func:`reirl_torch.ppo.train_ppo` takes (a
:class:`~reirl_torch.features.LinearReward`, :class:`SurvivalReward`, :class:`ProgressReward`,
:class:`EnvReward`).

What an env allows is declared per env in :data:`ENV_TRAITS` (:func:`register_env_traits` adds one).

Example:
    >>> controls_for("racetrack")
    ('no_fit', 'random_theta', 'true')
    >>> controls_for("hopper")
    ('no_fit', 'survival', 'progress', 'random_theta', 'true')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from reirl_torch import keys
from reirl_torch.errors import UserError

__all__ = ["CONTROLS", "LINEAR_CONTROLS", "EnvTraits", "ENV_TRAITS", "register_env_traits", "controls_for",
           "check_control", "no_fit_theta", "random_theta", "control_theta", "control_reward", "SurvivalReward",
           "ProgressReward", "EnvReward"]

CONTROLS = ("no_fit", "survival", "progress", "random_theta", "true")
LINEAR_CONTROLS = ("no_fit", "random_theta", "true")
"""The controls that are a theta over the learner's features (``true`` only where the env's model has one)."""


@dataclass(frozen=True)
class EnvTraits:
    """What the controls need to know of an env.

    Attributes:
        terminates_early: its episodes can end before the horizon (``survival`` applies).
        forward_speed: ``(key, index)`` of the forward speed in a step tensordict (``progress`` applies), or None.
        tabular: the env has an exact model (``true`` is its ``true_theta`` over the model's features).
    """

    terminates_early: bool
    forward_speed: tuple[NestedKey, int] | None = None
    tabular: bool = False


_NEXT_OBS = (keys.NEXT, keys.OBSERVATION)
ENV_TRAITS: dict[str, EnvTraits] = {
    "racetrack": EnvTraits(False, tabular=True),
    "racetrack_long": EnvTraits(False, tabular=True),
    "gridworld": EnvTraits(False, tabular=True),
    "cartpole": EnvTraits(True),
    "pendulum": EnvTraits(False),
    "ball_in_cup": EnvTraits(False),
    "hopper": EnvTraits(True, (_NEXT_OBS, 5)),
    "hopper_v4": EnvTraits(True, (_NEXT_OBS, 5)),
    "halfcheetah": EnvTraits(False, (_NEXT_OBS, 8)),
    "halfcheetah_weak_back_leg": EnvTraits(False, (_NEXT_OBS, 8)),
}
"""Per registered env: termination, the forward speed's place (Hopper: observation 5, HalfCheetah: 8, both
``qvel[0]``, the torso's x velocity after the step), an exact model."""


def register_env_traits(env: str, traits: EnvTraits) -> None:
    """Declare what the controls need to know of ``env`` (replaces an earlier declaration).

    Example:
        >>> register_env_traits("my_chain", EnvTraits(terminates_early=False))
        >>> controls_for("my_chain")
        ('no_fit', 'random_theta', 'true')
        >>> del ENV_TRAITS["my_chain"]
    """
    if not isinstance(env, str) or not env:
        raise UserError(f"register_env_traits: env must be an env name, got {env!r}.")
    if not isinstance(traits, EnvTraits):
        raise UserError(f"register_env_traits({env!r}, ...): give an EnvTraits, got {type(traits).__name__}.")
    ENV_TRAITS[env] = traits


def _traits(env: str) -> EnvTraits:
    if env not in ENV_TRAITS:
        raise UserError(f"env {env!r} declares no control traits (known: {sorted(ENV_TRAITS)}); declare them with "
                        "reirl_torch.controls.register_env_traits(env, EnvTraits(terminates_early=..., forward_speed=...)).")
    return ENV_TRAITS[env]


def controls_for(env: str) -> tuple[str, ...]:
    """The controls that apply to ``env``, in :data:`CONTROLS` order."""
    t = _traits(env)
    return tuple(c for c in CONTROLS if (c != "survival" or t.terminates_early) and (c != "progress" or t.forward_speed))


def check_control(name: str, env: str) -> None:
    """Raise a :class:`~reirl_torch.errors.UserError` naming the env and the controls that apply, unless
    control ``name`` applies to ``env``.

    Example:
        >>> check_control("survival", "gridworld")
        Traceback (most recent call last):
        ...
        reirl_torch.errors.UserError: control 'survival' does not apply to env 'gridworld' (its episodes never end before the horizon, so +1 per step is a constant); the controls of 'gridworld' are no_fit, random_theta, true.
    """
    if name not in CONTROLS:
        raise UserError(f"unknown control {name!r}; the controls are {', '.join(CONTROLS)}.")
    applies = controls_for(env)
    if name not in applies:
        why = {"survival": "its episodes never end before the horizon, so +1 per step is a constant",
               "progress": "it is not a locomotion task with a forward speed"}.get(name, "")
        raise UserError(f"control {name!r} does not apply to env {env!r} ({why}); the controls of {env!r} are "
                        f"{', '.join(applies)}.")


def no_fit_theta(expert_counts: torch.Tensor, sample_counts: torch.Tensor,
                 log_weights: torch.Tensor | None = None) -> torch.Tensor:
    """``[k]`` ``f_hat - E_pi f``: the demonstrations' mean discounted counts minus the samples' mean (weighted by
    ``softmax(log_weights)`` when given), float64.

    Args:
        expert_counts: ``[k]`` the demonstrations' mean counts, or ``[n, k]`` their per-trajectory counts.
        sample_counts: ``[N, k]`` the samples' counts.
        log_weights: ``[N]`` log importance weights of the samples (None: uniform).

    Example:
        >>> no_fit_theta(torch.tensor([1.0, 0.0]), torch.tensor([[0.0, 0.0], [0.0, 2.0]])).tolist()
        [1.0, -1.0]
    """
    f_hat = torch.as_tensor(expert_counts, dtype=torch.float64)
    f_hat = f_hat.mean(0) if f_hat.ndim == 2 else f_hat
    f = torch.as_tensor(sample_counts, dtype=torch.float64)
    if f.ndim != 2 or f.shape[0] == 0 or f_hat.shape != (f.shape[1],):
        raise UserError(f"no_fit_theta: expert counts {tuple(f_hat.shape)} and sample counts {tuple(f.shape)} do not "
                        "match; give [k] (or [n, k]) and [N, k] with N >= 1 over the same k features.")
    if log_weights is None:
        w = torch.full((f.shape[0],), 1.0 / f.shape[0], dtype=torch.float64)
    else:
        lw = torch.as_tensor(log_weights, dtype=torch.float64).reshape(-1)
        if lw.shape != (f.shape[0],):
            raise UserError(f"no_fit_theta: log_weights has shape {tuple(lw.shape)}, the samples are {f.shape[0]}.")
        w = torch.softmax(lw, 0)
    theta = f_hat - w @ f
    if not torch.isfinite(theta).all():
        raise UserError("no_fit_theta: the counts are not finite; check the demonstrations and samples.")
    return theta


def random_theta(num_features: int, seed: int) -> torch.Tensor:
    """``[k]`` unit-norm Gaussian weights from a generator seeded by ``seed`` (float64).

    Example:
        >>> bool(torch.equal(random_theta(3, 0), random_theta(3, 0))), round(float(random_theta(3, 0).norm()), 6)
        (True, 1.0)
    """
    if int(num_features) < 1:
        raise UserError(f"random_theta: num_features must be >= 1, got {num_features}.")
    z = torch.randn(int(num_features), generator=torch.Generator().manual_seed(int(seed)), dtype=torch.float64)
    return z / z.norm()


def control_theta(name: str, env: str, *, num_features: int | None = None, expert_counts: torch.Tensor | None = None,
                  sample_counts: torch.Tensor | None = None, log_weights: torch.Tensor | None = None,
                  true_theta: torch.Tensor | None = None, seed: int = 0) -> torch.Tensor:
    """The weights of a linear control on ``env`` (:data:`LINEAR_CONTROLS`), for an exact planner or a
    :class:`~reirl_torch.features.LinearReward`.

    ``no_fit`` needs ``expert_counts`` and ``sample_counts`` (and ``log_weights`` when the samples are weighted);
    ``random_theta`` needs ``num_features`` and ``seed``; ``true`` needs ``true_theta`` (a tabular model's).

    Example:
        >>> control_theta("true", "gridworld", true_theta=torch.tensor([1.0, -1.0, 0.0])).tolist()
        [1.0, -1.0, 0.0]
    """
    check_control(name, env)
    if name == "no_fit":
        if expert_counts is None or sample_counts is None:
            raise UserError(f"control 'no_fit' on {env!r} needs expert_counts and sample_counts (the discounted counts "
                            "of the demonstrations and of the samples).")
        return no_fit_theta(expert_counts, sample_counts, log_weights)
    if name == "random_theta":
        if num_features is None:
            raise UserError(f"control 'random_theta' on {env!r} needs num_features (the learner's feature count).")
        return random_theta(num_features, seed)
    if name == "true":
        if true_theta is None:
            raise UserError(f"control 'true' on {env!r} is a theta only with an exact model's true_theta; otherwise use "
                            "control_reward('true', ...), the env's own reward.")
        return torch.as_tensor(true_theta, dtype=torch.float64).clone()
    raise UserError(f"control {name!r} is not linear in the features (the linear ones are {', '.join(LINEAR_CONTROLS)}); "
                    f"use control_reward({name!r}, ...) for a policy stage.")


class SurvivalReward(nn.Module):
    """+1 on every step (what ``survival`` pays): ``reward(td) -> ones(td.batch_size)``.

    Example:
        >>> from tensordict import TensorDict
        >>> SurvivalReward().reward(TensorDict({}, [3])).tolist()
        [1.0, 1.0, 1.0]
    """

    def reward(self, td: TensorDictBase) -> torch.Tensor:
        return torch.ones(td.batch_size, device=td.device)


class ProgressReward(nn.Module):
    """The forward speed ``td[key][..., index]`` (what ``progress`` pays).

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": TensorDict({"observation": torch.tensor([[0.0, 2.5]])}, [1])}, [1])
        >>> ProgressReward(("next", "observation"), 1).reward(td).tolist()
        [2.5]
    """

    def __init__(self, key: NestedKey, index: int) -> None:
        super().__init__()
        self.key, self.index = key, int(index)

    def reward(self, td: TensorDictBase) -> torch.Tensor:
        x = td.get(self.key, None)
        if x is None:
            raise KeyError(f"ProgressReward reads {self.key!r}, which the step tensordict does not have.")
        return x[..., self.index].to(torch.get_default_dtype())


class EnvReward(nn.Module):
    """The env's own reward of the step (what ``true`` pays to a policy stage): ``("next", TRUE_REWARD)`` when a
    :class:`~reirl_torch.ppo.LearnedRewardTransform` kept it there, else ``("next", REWARD)``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": TensorDict({"reward": torch.tensor([[2.0]])}, [1])}, [1])
        >>> EnvReward().reward(td).tolist()
        [2.0]
    """

    def reward(self, td: TensorDictBase) -> torch.Tensor:
        nxt = td.get(keys.NEXT)
        r = nxt.get(keys.TRUE_REWARD, None)
        r = nxt.get(keys.REWARD) if r is None else r
        return r.reshape(td.batch_size).to(torch.get_default_dtype())


def control_reward(name: str, env: str, *, feature_map: Any = None, seed: int = 0, **theta_kwargs: Any) -> Any:
    """Control ``name`` on ``env`` as a reward module for a policy stage (``reward(step_td) -> [*batch]``).

    The linear controls need ``feature_map`` (the learner's) and :func:`control_theta`'s arguments
    (``theta_kwargs``); ``true`` without ``true_theta`` is the env's own reward (:class:`EnvReward`).

    Example:
        >>> type(control_reward("survival", "cartpole")).__name__
        'SurvivalReward'
    """
    check_control(name, env)
    if name == "survival":
        return SurvivalReward()
    if name == "progress":
        key, index = _traits(env).forward_speed  # type: ignore[misc]
        return ProgressReward(key, index)
    if name == "true" and theta_kwargs.get("true_theta") is None:
        return EnvReward()
    from reirl_torch.features import LinearReward

    if feature_map is None:
        raise UserError(f"control {name!r} on {env!r} is a theta over the learner's features: pass feature_map=.")
    if name == "random_theta":
        theta_kwargs.setdefault("num_features", feature_map.num_features)
    theta = control_theta(name, env, seed=seed, **theta_kwargs)
    return LinearReward(feature_map, theta.to(torch.get_default_dtype()))
