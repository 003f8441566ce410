"""Env names and their arguments, checked against the registries of names (the envs themselves are never
built or imported here): registered names and ``gym:`` ids, ``env_kwargs`` their factory accepts and within
range, feature specs an env can serve, and changed-dynamics specs.

Example:
    >>> check_env("gridworld", {"size": 5})
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

import torch

from reirl_torch.errors import UserError
from reirl_torch.validation.config import check_plain_data
from reirl_torch.validation.numbers import _MAX_SEED, check_gamma, check_int, check_real

# the largest gridworld side accepted from a config or checkpoint: size n needs ~1 KB * n^2 of
# transition tables (n = 1000: ~1 GB); larger sizes are refused before anything is allocated
MAX_GRID_SIZE = 1000


MODEL_SCALE_FIELDS = ("body_mass", "actuator_gear", "geom_friction", "dof_damping")


def check_model_scale(model_scale: Any, name: str = "model_scale") -> dict[str, dict[str, float]]:
    """A changed-dynamics spec ``{field: {element name: factor}}`` (fields :data:`MODEL_SCALE_FIELDS`, factors
    finite and > 0), as plain dicts; ``None`` is ``{}``. The element names are checked against the model by
    :func:`reirl_torch.envs.locomotion.apply_model_scale`.

    Example:
        >>> check_model_scale({"body_mass": {"torso": 2}})
        {'body_mass': {'torso': 2.0}}
    """
    if model_scale is None:
        return {}
    if not isinstance(model_scale, dict):
        raise TypeError(f"{name} must be a dict {{field: {{element name: factor}}}}, got {type(model_scale).__name__} "
                        f"{model_scale!r}; e.g. {{'actuator_gear': {{'bthigh': 0.5}}}}.")
    out: dict[str, dict[str, float]] = {}
    for field, entries in model_scale.items():
        if field not in MODEL_SCALE_FIELDS:
            raise ValueError(f"{name}: unknown field {field!r}; known: {list(MODEL_SCALE_FIELDS)}.")
        if not isinstance(entries, dict) or not entries:
            raise TypeError(f"{name}[{field!r}] must be a non-empty dict {{element name: factor}}, got {entries!r}.")
        out[field] = {}
        for elem, factor in entries.items():
            if not isinstance(elem, str) or not elem:
                raise TypeError(f"{name}[{field!r}]: element names must be non-empty strings, got {elem!r}.")
            out[field][elem] = check_real(factor, f"{name}[{field!r}][{elem!r}]", low=0.0, low_open=True,
                                          fix="a factor multiplies the model's value and must be > 0")
    return out


def _factory_params(factory: Callable[..., Any]) -> tuple[set[str], bool] | None:
    try:
        # a class's own __init__ (TorchRL envs have a metaclass whose __call__ takes *args, **kwargs)
        sig = inspect.signature(factory.__init__ if isinstance(factory, type) else factory)
    except (TypeError, ValueError):
        return None
    names = {p.name for p in sig.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    var_kw = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    return names, var_kw


def _check_env_kwarg(env: str, key: str, value: Any) -> None:
    where = f"env_kwargs[{key!r}] of env {env!r}"
    if key == "gamma":
        check_gamma(value, where)
    elif key in ("max_steps", "max_episode_steps") and value is not None:
        check_int(value, where, minimum=1)
    elif key in ("seed", "reward_seed") and value is not None:
        check_int(value, where, minimum=0, maximum=_MAX_SEED, fix="seeds are in [0, 2**32 - 1].")
    elif key == "size" and env == "gridworld":
        check_int(value, where, minimum=2, maximum=MAX_GRID_SIZE,
                  fix=f"a {value}x{value} grid needs ~{1e-9 * 1024 * float(value) ** 2:.1f} GB of tables" if isinstance(value, int) else "")
    elif key == "batch_size":
        raise ValueError(f"{where}: batch_size is set by the data module (num_envs), not through env_kwargs.")


def check_batch_size(batch_size: Any, where: str = "batch_size") -> list[int]:
    """An env's batch size: a list of integers, each >= 1 (``[B]``; an int B is ``[B]``). Returns it as a list.

    Example:
        >>> check_batch_size([4])
        [4]
    """
    import numbers

    dims = [batch_size] if isinstance(batch_size, numbers.Integral) and not isinstance(batch_size, bool) else batch_size
    if isinstance(dims, torch.Size):
        dims = list(dims)
    if not isinstance(dims, (list, tuple)) or not all(isinstance(d, numbers.Integral) and not isinstance(d, bool)
                                                      for d in dims):
        raise ValueError(f"{where} must be a list of integers like [8], got {batch_size!r}.")
    for d in dims:
        check_int(d, f"{where} {list(dims)}", minimum=1, fix="an env needs at least one copy: give e.g. batch_size=[8].")
    return [int(d) for d in dims]


def check_env(env: Any, env_kwargs: Any = None) -> None:
    """``env`` must be a registered env name and ``env_kwargs`` plain data with keys its factory accepts
    and values within the documented ranges (checked before anything is built)."""
    from reirl_torch.envs import registry as _envs  # names only; the envs are built elsewhere

    if not isinstance(env, str):
        raise TypeError(f"env must be a registered env name (str), got {type(env).__name__} {env!r}.")
    if env.startswith(_envs.GYM_PREFIX):  # any gymnasium id through TorchRL's GymEnv (kwargs go to GymEnv)
        if len(env) == len(_envs.GYM_PREFIX):
            raise ValueError(f"env {env!r} names no gymnasium id; write e.g. 'gym:Pendulum-v1'.")
        check_gym_id(env[len(_envs.GYM_PREFIX):])
        if env_kwargs is not None:
            if not isinstance(env_kwargs, Mapping):
                raise TypeError(f"env_kwargs must be a dict, got {type(env_kwargs).__name__} {env_kwargs!r}.")
            check_plain_data(dict(env_kwargs), "env_kwargs")
        return
    known = _envs.registered()
    if env not in known:
        raise ValueError(
            f"unknown env {env!r}; registered envs: {known}, or '{_envs.GYM_PREFIX}<gymnasium id>'. Register yours "
            f"with reirl_torch.envs.register(), or, for the reirl CLI, an entry point in the {_envs.ENTRY_POINT_GROUP!r} "
            "group of your package (README: Bring your own)."
        )
    if env_kwargs is None:
        return
    if not isinstance(env_kwargs, Mapping):
        raise TypeError(f"env_kwargs must be a dict, got {type(env_kwargs).__name__} {env_kwargs!r}.")
    check_plain_data(dict(env_kwargs), "env_kwargs")
    params = _factory_params(_envs._resolve(env)[0])  # (loads an installed entry point on first use)
    for key, value in env_kwargs.items():
        if params is not None and not params[1] and key not in params[0]:
            raise ValueError(f"env_kwargs key {key!r} is not an argument of env {env!r}; it accepts {sorted(params[0] - {'self'})}.")
        _check_env_kwarg(env, key, value)


def check_features_for_env(features: Any, env: str, model: Any) -> None:
    """``"model"``/``"onehot"`` features are tables of a tabular env model; refuse them for other envs
    with what to do instead."""
    if isinstance(features, str) and features in ("model", "onehot") and model is None:
        hint = (
            " Ball-in-a-cup is fit with the 290 time-localized, standardized features of section 5.3: "
            "`reirl fit --config recipes/ball_in_cup.yaml` (its model.features), or run `reirl reproduce ball_in_cup` "
            "(reirl_torch.reproduce.ball_in_cup); the 29 per-step features alone are features="
            "{'class_path': 'reirl_torch.envs.ball_in_cup.BallInCupFeatures'}."
            if env == "ball_in_cup" else ""
        )
        raise ValueError(
            f"features={features!r} needs the tabular model of the env, and env {env!r} has none; pass a "
            "feature map spec such as {'class_path': 'reirl_torch.features.MLPFeatures', 'init_args': {...}}."
            + hint
        )


def check_gym_id(env_id: str, where: str = "env") -> None:
    """A ``gym:`` id must name a registered gymnasium env. The ``"module:Id"`` form (gymnasium imports
    ``module`` to register it) is accepted only for a trusted module (``--trust``).

    Raises:
        UserError: for an unknown id (gymnasium's suggestion included) or an untrusted module.
    """
    if ":" in env_id:
        from reirl_torch.trust import is_trusted, trust_hint, trusted_modules

        module = env_id.split(":", 1)[0]
        if not module or not all(p.isidentifier() for p in module.split(".")):
            raise UserError(f"{where} 'gym:{env_id}': {module!r} is not a module name; write e.g. gym:Pendulum-v1.")
        if not is_trusted(module, trusted_modules()):
            raise UserError(f"{where} 'gym:{env_id}' would import module {module!r} (gymnasium's 'module:Id' form), "
                            f"outside the trusted modules {list(trusted_modules())}; nothing was imported. "
                            f"{trust_hint(module)[0].upper()}{trust_hint(module)[1:]}.")
    import gymnasium

    try:
        gymnasium.spec(env_id)
    except gymnasium.error.Error as e:
        raise UserError(f"{where} 'gym:{env_id}' is not a registered gymnasium env ({' '.join(str(e).split())}); "
                        "write an installed id, e.g. gym:Pendulum-v1 or gym:CartPole-v1.") from None
