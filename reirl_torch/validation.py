"""One validation layer for user-facing settings, tensors, actions and checkpoint contents.

Every public entry point (the ``REIRLLoss`` / ``REIRLModule`` / ``REIRLDataModule`` constructors, the
functional objectives, ``fit_reirl``, the envs, the ``reirl`` CLI and checkpoint loading) checks its
inputs here, so a setting is judged by the same rule wherever it comes from. Every check raises
``TypeError`` (wrong kind of value) or ``ValueError`` (wrong value) naming the argument, what it got and
the fix, before any work is done; nothing here imports user code.

The per-name rules of :data:`RULES` are applied by :func:`check_hparams` to constructor arguments and to
the hyperparameters stored in a checkpoint alike.

Example:
    >>> check_gamma(0.99)
    0.99
    >>> check_gamma(2.0)
    Traceback (most recent call last):
    ...
    ValueError: gamma must be a number in (0, 1], got 2.0; use a discount factor such as 0.99.
"""

from __future__ import annotations

import inspect
import math
import numbers
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "UserError",
    "MissingFileError",
    "RULES",
    "check_real",
    "check_int",
    "check_gamma",
    "check_gamma_representable",
    "check_epsilon",
    "check_delta",
    "check_l2",
    "check_tensor",
    "check_finite",
    "check_theta",
    "check_gym_id",
    "check_action",
    "check_state_finite",
    "check_log_probs",
    "check_samples_list",
    "check_reproduce_args",
    "check_rollout_actions",
    "check_features_for_env",
    "check_local_path",
    "check_plain_data",
    "check_feature_spec",
    "check_env",
    "check_hparams",
    "check_categorical_action",
    "check_continuous_action",
]

# the largest gridworld side accepted from a config or checkpoint: size n needs ~1 KB * n^2 of
# transition tables (n = 1000: ~1 GB); larger sizes are refused before anything is allocated
MAX_GRID_SIZE = 1000
# Lightning's own names for ``--ckpt_path`` that it resolves to local files itself
LIGHTNING_CKPT_ALIASES = ("last", "best", "hpc", "registry")


# ---------------------------------------------------------------------------------------------- numbers
def _fix(fix: str) -> str:
    return f"; {fix}" if fix else "."


def check_real(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    fix: str = "",
) -> float:
    """A finite real number within ``[low, high]`` (open ends as flagged), as a Python float.

    Raises:
        TypeError: for a non-number (bools, strings, multi-element tensors included).
        ValueError: for NaN/inf or a value outside the range.

    Example:
        >>> check_real(0.5, "lr", low=0.0, low_open=True)
        0.5
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_complex():
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}{_fix(fix)}")
    v = float(value)
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    bad = not math.isfinite(v)
    if low is not None and (v < low or (low_open and v == low)):
        bad = True
    if high is not None and (v > high or (high_open and v == high)):
        bad = True
    if bad:
        raise ValueError(f"{name} must be a finite number in {rng}, got {value!r}{_fix(fix)}")
    return v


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


def check_int(value: Any, name: str, *, minimum: int | None = 1, maximum: int | None = None, fix: str = "") -> int:
    """An integer (not a bool, not a float) with ``minimum <= value <= maximum``.

    Example:
        >>> check_int(3, "num_envs")
        3
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_floating_point():
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}{_fix(fix)}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name} must be an integer {rng}, got {v}{_fix(fix)}")
    return v


def check_gamma(gamma: Any, name: str = "gamma") -> float:
    """Discount factor in ``(0, 1]``."""
    try:
        return check_real(gamma, name, low=0.0, high=1.0, low_open=True)
    except ValueError:
        raise ValueError(f"{name} must be a number in (0, 1], got {gamma!r}; use a discount factor such as 0.99.") from None


def check_gamma_representable(gamma: float, dtype: torch.dtype, name: str = "gamma") -> None:
    """Refuse a ``gamma < 1`` that ``dtype`` rounds to 1 (the counts would silently stop discounting)."""
    if gamma < 1.0 and float(torch.tensor(gamma, dtype=dtype)) >= 1.0:
        raise ValueError(
            f"{name} = {gamma} rounds to 1.0 in {dtype}, so the counts would not be discounted; compute in "
            "float64 (pass float64 features) or use a smaller gamma."
        )


def check_epsilon(epsilon: Any, name: str = "epsilon", k: int | None = None) -> Any:
    """Slack of constraint (3): a finite number >= 0, or a ``[k]`` vector of them. Returns it unchanged
    (a tensor stays a tensor)."""
    if isinstance(epsilon, (list, tuple)):
        epsilon = torch.as_tensor(epsilon, dtype=torch.float64) if all(
            isinstance(e, numbers.Real) and not isinstance(e, bool) for e in epsilon
        ) else epsilon
    if isinstance(epsilon, torch.Tensor):
        if epsilon.is_complex() or epsilon.dtype == torch.bool:
            raise TypeError(f"{name} must be a real tensor, got dtype {epsilon.dtype}.")
        if epsilon.ndim > 1 or (epsilon.ndim == 1 and k is not None and epsilon.shape[0] != k):
            raise ValueError(f"{name} must be a scalar or a [k] = [{k if k is not None else 'k'}] vector, got shape {tuple(epsilon.shape)}.")
        e = epsilon.detach()
        if e.numel() and (not torch.isfinite(e).all() or (e < 0).any()):
            raise ValueError(
                f"{name} must be finite and >= 0 (the slack of constraint (3)), got {e.tolist()}; use 0 for the "
                "hard constraint or hoeffding_epsilon(...)."
            )
        return epsilon
    check_real(epsilon, name, low=0.0, fix="epsilon is the slack of constraint (3); use 0 or hoeffding_epsilon(...).")
    return epsilon


def check_delta(delta: Any, name: str = "hoeffding_delta") -> float:
    """Confidence probability of Hoeffding's bound, in ``(0, 1)``."""
    return check_real(delta, name, low=0.0, high=1.0, low_open=True, high_open=True, fix="use e.g. 0.5 (section 4.1).")


def check_l2(l2: Any, name: str = "l2") -> float:
    """Weight of the ``l2/2 |theta|^2`` prior: finite and >= 0 (a negative weight makes the objective unbounded)."""
    return check_real(l2, name, low=0.0, fix="a negative l2 rewards large theta and the fit diverges; use 0 or e.g. 1.0.")


# ---------------------------------------------------------------------------------------------- tensors
def check_tensor(t: Any, name: str, *, floating: bool = False, allow_int: bool = True) -> torch.Tensor:
    """``t`` must be a real torch.Tensor (``floating``: of a floating dtype; else int/bool allowed when ``allow_int``)."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}; wrap it with torch.as_tensor(...).")
    if t.is_complex():
        raise TypeError(f"{name} must be real, got dtype {t.dtype}.")
    if floating and not t.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {t.dtype}; pass e.g. {name}.float() or .double().")
    if not allow_int and not t.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {t.dtype}.")
    return t


def check_finite(name: str, t: torch.Tensor, fix: str = "clean or drop the offending trajectories.") -> None:
    """Raise when a floating tensor has NaN/inf entries (naming the count and the first index)."""
    if not torch.is_floating_point(t):
        return
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).nonzero()
        first = tuple(bad[0].tolist())
        raise ValueError(
            f"{name} must be finite, but it has {bad.shape[0]} NaN/inf entries (first at index {first}: "
            f"{t[first].item()}); {fix}"
        )


def check_state_finite(state: Any, where: str = "checkpoint") -> None:
    """Every floating-point tensor of a module ``state_dict`` (feature tables, weights, theta) is finite.

    Raises:
        ValueError: naming the first key with NaN / inf entries.

    Example:
        >>> check_state_finite({"feature_map.table": torch.ones(2, 2)})
    """
    if not isinstance(state, Mapping):
        raise ValueError(f"{where}: state_dict must be a dict of tensors, got {type(state).__name__}.")
    for key, value in state.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(
                f"{where}: {key!r} has {bad} NaN/inf entries of {value.numel()}; the file is damaged or was "
                "written by a diverged fit. Refit, or resume from an earlier checkpoint.")


def check_theta(theta: Any, name: str = "theta", k: int | None = None) -> torch.Tensor:
    """Reward weights: a floating ``[k]`` tensor with finite entries (integer theta is refused: it would
    truncate the counts it multiplies)."""
    check_tensor(theta, name, floating=True)
    if theta.ndim != 1 or (k is not None and theta.shape[0] != k):
        raise ValueError(f"{name} must be a [k] = [{k if k is not None else 'k'}] vector, got shape {tuple(theta.shape)}.")
    check_finite(name, theta.detach(), fix="start from zeros or a finite fitted theta.")
    return theta


def check_log_probs(name: str, lp: torch.Tensor, real: torch.Tensor | None, densities: bool) -> None:
    """Per-step log-probabilities on the real steps: no NaN, no ``+inf`` and, unless they are
    log-densities of continuous actions (``densities``), ``<= 0``."""
    v = lp if real is None else lp[real]
    if torch.isnan(v).any() or (v == float("inf")).any():
        raise ValueError(f"{name} contains NaN or +inf on real steps; log-probabilities must be finite and <= 0.")
    if not densities:
        tol = 1e-5 if v.dtype in (torch.float16, torch.bfloat16, torch.float32) else 1e-9
        pos = v > tol
        if pos.any():
            raise ValueError(
                f"{name} has {int(pos.sum())} positive entries (max {float(v.max()):.4g}): a probability of a "
                "discrete action is at most 1, so its log must be <= 0. Pass log-probabilities (e.g. "
                "log_softmax), not logits; for log-densities of continuous actions pass densities=True."
            )


# ---------------------------------------------------------------------------------------------- CLI lists
def check_samples_list(text: Any, name: str = "--samples") -> tuple[int, ...]:
    """Parse a comma-separated list of positive integers (``"10,20,50"``).

    Example:
        >>> check_samples_list("10, 20")
        (10, 20)
    """
    if not isinstance(text, str):
        raise TypeError(f"{name} must be a comma-separated string of integers, got {type(text).__name__}.")
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(p == "" for p in parts):
        raise ValueError(f"{name} must be a comma-separated list of positive integers such as 10,20,50; got {text!r}.")
    out = []
    for p in parts:
        try:
            n = int(p)
        except ValueError:
            raise ValueError(f"{name}: {p!r} is not an integer; pass e.g. {name} 10,20,50.") from None
        if n < 1:
            raise ValueError(f"{name}: every number of sampled trajectories must be >= 1, got {n} in {text!r}.")
        check_trajectory_budget(n, None, f"{name} {n}")
        out.append(n)
    return tuple(out)


BYTES_PER_STEP = 8  # the least one recorded step costs (one float64 / int64 action, nothing else)


def _memory_bytes() -> int:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 2**40  # unknown: 1 TiB


def check_trajectory_budget(count: Any, horizon: Any, name: str) -> None:
    """Refuse a number of trajectories (times their horizon) that cannot fit this machine's memory even at
    :data:`BYTES_PER_STEP` bytes per step, before any work (else: an allocation error or a run that never ends).

    Example:
        >>> check_trajectory_budget(100, 50, "num_samples")
    """
    if count is None or isinstance(count, bool) or not isinstance(count, numbers.Integral):
        return
    steps = int(count) * (int(horizon) if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool) else 1)
    need, have = steps * BYTES_PER_STEP, _memory_bytes()
    if need > have:
        h = f" x horizon {int(horizon)}" if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool) else ""
        raise ValueError(f"{name}: {int(count)} trajectories{h} = {steps} steps need at least {need} bytes "
                         f"({BYTES_PER_STEP} per step), more than this machine's {have} bytes of memory; use a smaller number.")


def check_reproduce_args(seeds: Any = 1, samples: Any = (1,), demos: Any = 1, seed: Any = 0) -> None:
    """Arguments of the reproductions: ``seeds >= 1`` runs, ``samples`` a non-empty list of positive
    integers, ``demos >= 1``, a base ``seed >= 0`` (an empty run would write an empty results.json)."""
    check_int(seeds, "seeds", minimum=1, maximum=MAX_SEEDS,
              fix=f"a reproduction runs every method once per seed: give 1 to {MAX_SEEDS:,} (e.g. --seeds 5).")
    check_int(demos, "demos", minimum=1, fix="RE-IRL needs at least one expert demonstration.")
    check_int(seed, "seed", minimum=0, maximum=_MAX_SEED, fix="seeds are in [0, 2**32 - 1].")
    if isinstance(samples, str):
        raise TypeError(f"samples must be a sequence of integers, got the string {samples!r}; use check_samples_list to parse it.")
    try:
        items = list(samples)
    except TypeError:
        raise TypeError(f"samples must be a sequence of positive integers, got {type(samples).__name__}.") from None
    if not items:
        raise ValueError("samples is empty: pass at least one number of sampled trajectories, e.g. (10, 20, 50).")
    for n in items:
        check_int(n, f"samples entry {n!r}", minimum=1)


# ---------------------------------------------------------------------------------------------- paths
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://")


from reirl_torch.errors import MissingFileError, UserError  # noqa: E402  (the user-error class, re-exported)


def check_local_path(path: Any, name: str = "checkpoint") -> Path:
    """A plain local filesystem path. URLs (``http://``, ``s3://``, ``file://``, ...) are refused: remote
    files are never fetched, so nothing from the network is ever deserialized."""
    if isinstance(path, Path):
        return path
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a local file path, got {type(path).__name__}.")
    s = os.fspath(path)
    if isinstance(s, bytes):
        s = s.decode(errors="replace")
    if _URL.match(s) or s.startswith(("hf:", "simplecache:")):
        raise ValueError(
            f"{name} {s!r} is not a local path: remote checkpoints are refused (nothing is downloaded or "
            "unpickled from a URL). Download the file yourself, check it, and pass its local path."
        )
    if not s:
        raise ValueError(f"{name} is empty; pass the path of a local .ckpt file.")
    return Path(s)


# ---------------------------------------------------------------------------------------------- plain data
def check_plain_data(value: Any, name: str, depth: int = 0) -> None:
    """Config/checkpoint values must be plain data (None, bool, numbers, strings, lists, str-keyed dicts)."""
    if depth > 16:
        raise ValueError(f"{name} is nested more than 16 levels deep.")
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain_data(v, f"{name}[{i}]", depth + 1)
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{name} must have string keys, got key {k!r} ({type(k).__name__}).")
            check_plain_data(v, f"{name}[{k!r}]", depth + 1)
        return
    raise TypeError(f"{name} must be plain data (numbers, strings, lists, dicts), got {type(value).__name__}.")


_CLASS_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)+$")


def check_feature_spec(spec: Any, name: str = "features", trusted: tuple[str, ...] = ("reirl_torch",)) -> None:
    """Structure of a feature-map spec (see ``reirl_torch.features.factory``), checked without importing:
    ``"model"``, ``"onehot"`` or ``{"class_path": "<trusted module>.Class", "init_args": {...}}`` with
    nested specs allowed. The module must exist (located, not executed, for submodules of trusted packages).
    """
    if isinstance(spec, str):
        if spec not in ("model", "onehot"):
            raise ValueError(f"{name}: unknown feature spec {spec!r}; use 'model', 'onehot' or a {{'class_path', 'init_args'}} dict.")
        return
    if not isinstance(spec, Mapping):
        raise TypeError(f"{name} must be 'model', 'onehot' or a dict with 'class_path', got {type(spec).__name__} {spec!r}.")
    extra = set(spec) - {"class_path", "init_args"}
    if "class_path" not in spec or extra:
        raise ValueError(f"{name} must be a dict with 'class_path' and optional 'init_args' only, got keys {sorted(map(str, spec))}.")
    path = spec["class_path"]
    if not isinstance(path, str) or not _CLASS_PATH.match(path):
        raise ValueError(f"{name}.class_path must be a dotted 'package.module.Class' name, got {path!r}.")
    if not any(path == t or path.startswith(t + ".") for t in trusted):
        from reirl_torch.trust import trust_hint

        hint = trust_hint(path.rpartition(".")[0])
        raise ValueError(
            f"{name}.class_path {path!r} lies outside the trusted modules {list(trusted)}; a checkpoint or "
            f"config cannot choose what gets imported. {hint[0].upper()}{hint[1:]} (Python: trusted_modules=[...])."
        )
    module_name = path.rpartition(".")[0]
    if module_name == "reirl_torch" or module_name.startswith("reirl_torch."):
        # located, not executed (find_spec imports only the parent packages, which are ours); modules of
        # other trusted packages are not touched here at all (their parents' __init__ would run)
        import importlib.util

        try:
            found = importlib.util.find_spec(module_name)
        except (ImportError, ValueError):
            found = None
        if found is None:
            raise ValueError(f"{name}.class_path {path!r}: module {module_name!r} does not exist.")
    init_args = spec.get("init_args", {})
    if init_args is None:
        init_args = {}
    if not isinstance(init_args, Mapping):
        raise TypeError(f"{name}.init_args must be a dict, got {type(init_args).__name__}.")
    for k, v in init_args.items():
        if isinstance(v, Mapping) and "class_path" in v:
            check_feature_spec(v, f"{name}.init_args.{k}", trusted)
        else:
            check_plain_data(v, f"{name}.init_args[{k!r}]")


# ---------------------------------------------------------------------------------------------- envs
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


def check_categorical_action(action: Any, num_actions: int, shape: tuple, key: Any = "action") -> torch.Tensor:
    """Actions of a ``Categorical(num_actions)`` spec: an integer tensor of ``shape`` with values in
    ``[0, num_actions)``. Returns it as int64 ``shape``.

    The common case (an int64 tensor of the right shape) costs one ``aminmax`` reduction (~5 us at
    B = 4096), so envs run it on every step."""
    if type(action) is torch.Tensor and action.dtype is torch.int64 and action.shape == shape and action.numel():
        lo, hi = torch.aminmax(action)
        if lo.item() >= 0 and hi.item() < num_actions:
            return action
    if action is None:
        raise ValueError(f"the input tensordict has no {key!r} entry; set td[{key!r}] to an int64 tensor of shape {shape}.")
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"{key!r} must be a torch.Tensor, got {type(action).__name__}.")
    if action.dtype.is_floating_point or action.dtype == torch.bool or action.is_complex():
        raise TypeError(
            f"{key!r} must be an integer action index in [0, {num_actions}), got dtype {action.dtype}; "
            "cast a sampled index with .long() (a float or one-hot action is not an index)."
        )
    if tuple(action.shape) != tuple(shape):
        if action.numel() == math.prod(shape) and action.shape[-1:] == (1,):
            action = action.reshape(shape)
        else:
            raise ValueError(f"{key!r} must have shape {tuple(shape)} (one index per env), got {tuple(action.shape)}.")
    if action.dtype != torch.int64:
        action = action.long()
    if action.numel():
        lo, hi = (v.item() for v in torch.aminmax(action))
        if lo < 0 or hi >= num_actions:
            bad = ((action < 0) | (action >= num_actions)).nonzero()[0].tolist()
            raise ValueError(
                f"{key!r} must be in [0, {num_actions}) (the action spec), got {int(action[tuple(bad)])} at env "
                f"index {tuple(bad)} (min {int(lo)}, max {int(hi)}); an out-of-range action would step another "
                "(state, action) row."
            )
    return action


def check_continuous_action(action: Any, shape: tuple | None = None, key: Any = "action") -> torch.Tensor:
    """Continuous actions: a floating tensor (of ``shape`` when given) with finite entries."""
    if action is None:
        raise ValueError(f"the input has no {key!r} entry.")
    check_tensor(action, str(key), floating=True)
    if shape is not None and tuple(action.shape) != tuple(shape):
        raise ValueError(f"{key!r} must have shape {tuple(shape)}, got {tuple(action.shape)}.")
    if not torch.isfinite(action).all():
        n = int((~torch.isfinite(action)).sum())
        raise ValueError(f"{key!r} has {n} NaN/inf entries; actions must be finite (check the policy's output).")
    return action


def check_rollout_actions(actions: Any, action_dim: int = 3) -> torch.Tensor:
    """Open-loop action sequences ``[B, T, action_dim]`` with ``B >= 1``, ``T >= 1`` and finite entries
    (MuJoCo resets silently on NaN controls and crashes on an empty batch, so both are refused first)."""
    check_tensor(actions, "actions", floating=True)
    if actions.ndim != 3 or actions.shape[-1] != action_dim:
        raise ValueError(f"actions must be [B, T, {action_dim}], got shape {tuple(actions.shape)}.")
    B, T, _ = actions.shape
    if B == 0:
        raise ValueError("actions is an empty batch (B = 0): pass at least one action sequence [B >= 1, T, 3].")
    if T == 0:
        raise ValueError("actions has T = 0 steps: a rollout needs at least one step; pass [B, T >= 1, 3].")
    if not torch.isfinite(actions).all():
        bad = (~torch.isfinite(actions)).nonzero()[0].tolist()
        raise ValueError(
            f"actions has NaN/inf entries (first at [b, t, i] = {bad}); MuJoCo would reset and return finite "
            "observations silently. Check the policy / movement-primitive parameters."
        )
    return actions


def check_action(spec: Any, action: Any, key: Any = "action", where: str = "env") -> torch.Tensor:
    """One step's action against a (batched) TorchRL leaf spec, before the env steps: the shape
    ``spec.shape`` (batch + action dims; a trailing 1 is accepted for an index), an integer index in
    ``[0, n)`` for a ``Categorical(n)``, a finite float within ``[low, high]`` for a ``Bounded`` box, and
    ``spec.is_in`` for any other spec. Raises rather than asserts, so it holds under ``python -O``.

    Returns:
        the action (an index of shape ``[..., 1]`` reshaped to the spec's shape).

    Raises:
        ValueError / TypeError: naming ``where``, the key, what was given and what the spec expects.

    Example:
        >>> from torchrl.data import Categorical
        >>> check_action(Categorical(3, shape=(2,)), torch.tensor([0, 2])).tolist()
        [0, 2]
    """
    from torchrl.data import Bounded, Categorical

    expected = tuple(spec.shape)
    if action is None:
        raise ValueError(f"{where}: the input has no {key!r} entry; set it to a tensor of shape {expected} ({spec.dtype}).")
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"{where}: action {key!r} must be a torch.Tensor of shape {expected}, got {type(action).__name__}.")
    discrete = not spec.dtype.is_floating_point
    if tuple(action.shape) != expected:
        if discrete and action.shape[-1:] == (1,) and action.numel() == math.prod(expected) and isinstance(spec, Categorical):
            action = action.reshape(expected)
        else:
            ev = _event_dims(spec)
            raise ValueError(
                f"{where}: action {key!r} has shape {tuple(action.shape)}, expected {expected} (batch "
                f"{expected[:len(expected) - ev]} + action {expected[len(expected) - ev:]}); reshape the policy's output.")
    if action.is_complex() or action.dtype == torch.bool and not spec.dtype == torch.bool:
        raise TypeError(f"{where}: action {key!r} has dtype {action.dtype}; the action spec is {spec.dtype}.")
    if discrete and action.is_floating_point():
        raise TypeError(f"{where}: action {key!r} has dtype {action.dtype} (e.g. {action.flatten()[:3].tolist()}); this "
                        f"action space is discrete ({spec.dtype}): pass integer indices (.long()), never a float.")
    if isinstance(spec, Categorical):
        n = int(spec.space.n)
        if action.numel():
            lo, hi = (v.item() for v in torch.aminmax(action))
            if lo < 0 or hi >= n:
                bad = action[(action < 0) | (action >= n)].flatten()[:5].tolist()
                raise ValueError(f"{where}: action {key!r} must be an index in [0, {n}), got {bad}; fix the policy.")
        return action
    if not discrete:
        if not bool(torch.isfinite(action).all()):
            n_bad = int((~torch.isfinite(action)).sum())
            raise ValueError(f"{where}: action {key!r} has {n_bad} NaN/inf entries; actions must be finite (check the policy).")
        if isinstance(spec, Bounded):
            low, high = spec.space.low.to(torch.float64), spec.space.high.to(torch.float64)
            a = action.to(torch.float64)
            tol = 1e-6 * torch.clamp(high - low, min=1.0)
            out = (a < low - tol) | (a > high + tol)
            if bool(out.any()):
                raise ValueError(
                    f"{where}: action {key!r} is outside the box [{low.min().item():g}, "
                    f"{high.max().item():g}] of the action spec (e.g. {a[out].flatten()[:3].tolist()}); act inside it (e.g. a TanhNormal "
                    "rescaled to the box): an env must not clip it, or the recorded action would not be the one executed.")
        return action
    if not bool(spec.is_in(action.to(spec.dtype))):
        raise ValueError(f"{where}: action {key!r} is not in the action spec {type(spec).__name__}; fix the policy.")
    return action


def _event_dims(spec: Any) -> int:
    """Action dims of a batched leaf spec (0 for an index, 1 for a box / one-hot)."""
    from torchrl.data import Categorical

    return 0 if isinstance(spec, Categorical) else 1 if len(spec.shape) else 0


def check_actions_in_spec(spec: Any, action: torch.Tensor, batch_dims: int, key: Any = "action") -> None:
    """Recorded actions (``[*batch, *event]``, any leading batch dims) must lie in a TorchRL action spec:
    ``Categorical(n)``: integer in ``[0, n)``; ``Bounded``: finite and within ``[low, high]``; any other
    floating spec: finite. Used on collector output, so that a buggy policy is an error, not data."""
    from torchrl.data import Bounded, Categorical

    if not isinstance(action, torch.Tensor):
        raise ValueError(f"the collected data has no tensor under {key!r}.")
    if isinstance(spec, Categorical):
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"the policy wrote {key!r} of dtype {action.dtype}; a Categorical({spec.n}) action is an integer index.")
        if action.numel():
            lo, hi = (v.item() for v in torch.aminmax(action))
            if lo < 0 or hi >= spec.n:
                raise ValueError(f"the policy wrote {key!r} outside the action spec [0, {spec.n}) (min {lo}, max {hi}); fix the policy.")
        return
    if action.is_floating_point() and not torch.isfinite(action).all():
        raise ValueError(f"the policy wrote NaN/inf into {key!r}; fix the policy.")
    if isinstance(spec, Bounded) and action.numel():
        event = spec.shape[batch_dims:]
        low = spec.space.low.reshape(-1, *event)[0].to(action.dtype)
        high = spec.space.high.reshape(-1, *event)[0].to(action.dtype)
        if (action < low).any() or (action > high).any():
            raise ValueError(f"the policy wrote {key!r} outside the action spec bounds [{low.min().item()}, {high.max().item()}]; clip or fix the policy.")


# ---------------------------------------------------------------------------------------------- hparams
def _opt(rule: Callable[[Any, str], Any]) -> Callable[[Any, str], Any]:
    def check(value: Any, name: str) -> Any:
        return None if value is None else rule(value, name)

    return check


def _positive_real(value: Any, name: str) -> float:
    return check_real(value, name, low=0.0, low_open=True)


def _nonneg_real(value: Any, name: str) -> float:
    return check_real(value, name, low=0.0)


def _positive_int(value: Any, name: str) -> int:
    return check_int(value, name, minimum=1)


MAX_ITERATIONS = 10**7
"""The most iterations one call of a solver may be given (L-BFGS / subgradient steps per epoch, ``max_iter``):
fits stop on the residual tolerance, so this is only a guard against a typo that would never finish."""

MAX_SEEDS = 10_000
"""The most seeds one reproduction may run (each seed is a full run of every method)."""


def check_iterations(value: Any, name: str) -> int:
    """An iteration count in ``[1, MAX_ITERATIONS]``.

    Example:
        >>> check_iterations(300, "lbfgs_max_iter")
        300
    """
    return check_int(value, name, minimum=1, maximum=MAX_ITERATIONS,
                     fix=f"fits stop on the residual tolerance; give at most {MAX_ITERATIONS:,} (a few thousand is plenty).")


def _nonneg_int(value: Any, name: str) -> int:
    return check_int(value, name, minimum=0)


def _optimizer(value: Any, name: str) -> str:
    if value not in ("lbfgs", "adam", "subgradient", "proximal", "bilevel"):
        raise ValueError(f"{name} must be 'lbfgs', 'adam', 'subgradient', 'proximal' or 'bilevel', got {value!r}.")
    return value


def _str_path(value: Any, name: str) -> Any:
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"{name} must be a file path, got {type(value).__name__}.")
    from reirl_torch.resources import is_package_path, resolve_path

    if is_package_path(value):  # a shipped file, package://reirl_torch/...: it must exist
        resolve_path(value, name)
        return value
    check_local_path(value, name)
    return value


_MAX_SEED = 2**32 - 1  # = reirl_torch.seeding.MAX_SEED (what numpy and Lightning's seed_everything accept)


def _seed_value(value: Any, name: str) -> int:
    return check_int(value, name, minimum=0, maximum=_MAX_SEED, fix="seeds are in [0, 2**32 - 1].")


def _round_trainer(value: Any, name: str) -> str:
    from reirl_torch.rounds import round_trainers

    if not isinstance(value, str) or value not in round_trainers():
        raise ValueError(f"{name} must be a registered round trainer {round_trainers()}, got {value!r}; register yours "
                         "with reirl_torch.adaptive.register_round_trainer(name, train, rebuild).")
    return value


def _existing_path(value: Any, name: str) -> Any:
    """A local file or folder the user named as input, which must exist (checked before any work).

    ``package://reirl_torch/...`` names a shipped file (resolved, and it must exist); ``minari:<dataset_id>``
    names a local Minari dataset, which its loader checks (it never downloads)."""
    from reirl_torch.resources import is_package_path, resolve_path

    if is_package_path(value):
        resolve_path(value, name)
        return value
    if isinstance(value, str) and value.startswith("minari:"):
        if not value[len("minari:"):].strip():
            raise UserError(f"{name} {value!r} names no dataset; give minari:<dataset_id>, e.g. minari:cartpole/expert-v0.")
        return value
    path = check_local_path(_str_path(value, name), name)
    if not path.exists():
        raise MissingFileError(f"{name} {value} does not exist (relative paths start at the working folder "
                               f"{os.getcwd()}); give the path of an existing file or folder.")
    return value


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


#: Rules by argument name, shared by the constructors (``check_hparams``) and checkpoint loading.
BASELINES = ("uniform", "sampling", "mixture")
"""The named baselines U of ``REIRLDataModule(baseline=...)`` (else None or a ``class_path`` spec)."""


def check_baseline(value: Any, name: str = "baseline") -> Any:
    """``None``, one of :data:`BASELINES`, or a ``{"class_path": ..., "init_args": ...}`` spec (built later, trusted
    modules only).

    Example:
        >>> check_baseline("mixture")
        'mixture'
    """
    if value is None or isinstance(value, dict):
        if isinstance(value, dict):
            check_plain_data(value, name)
        return value
    if isinstance(value, str) and value in BASELINES:
        return value
    raise ValueError(f"{name} must be None, one of {list(BASELINES)} or a {{'class_path': ..., 'init_args': ...}} spec "
                     f"of a module with log_prob(observation, action) / log_prob_td(td), got {value!r}.")


RULES: dict[str, Callable[[Any, str], Any]] = {
    "baseline": check_baseline,
    "gamma": _opt(check_gamma),
    "epsilon": lambda v, n: check_epsilon(v, n),
    "hoeffding_delta": _opt(check_delta),
    "l2": _opt(check_l2),
    "lr": _positive_real,
    "weight_decay": _nonneg_real,
    "lbfgs_max_iter": check_iterations,
    "subgradient_steps": check_iterations,
    "max_theta_norm": _opt(_positive_real),
    "ess_warn_fraction": lambda v, n: check_real(v, n, low=0.0, high=1.0),
    "samples_path": _opt(_existing_path),
    "subgradient_lr": _positive_real,
    "optimizer": _optimizer,
    "num_demos": _opt(_positive_int),
    "num_samples": _positive_int,
    "num_envs": _positive_int,
    "num_workers": _positive_int,
    "demo_horizon": _opt(_positive_int),
    "sample_horizon": _opt(_positive_int),
    "resample_every": _nonneg_int,
    "resample_size": _opt(_positive_int),
    "max_rounds": _opt(_nonneg_int),
    "num_shards": _opt(_positive_int),
    "seed": _opt(_seed_value),
    "demos_path": _opt(_existing_path),
    "regularization": lambda v, n: _regularization(v, n),
    "l2_on": lambda v, n: _l2_on(v, n),
    "hoeffding_range": lambda v, n: _hoeffding_range(v, n),
    "residual_tol": _positive_real,
    "round_trainer": _round_trainer,
}


def _hoeffding_range(value: Any, name: str) -> str:
    """``hoeffding_range``: ``"steps"`` (section 4.1 as written) or ``"counts"`` (the sampled counts' range)."""
    if value not in ("steps", "counts"):
        raise ValueError(f"{name} must be 'steps' (the per-step feature range x sum_t gamma^t, section 4.1 as written) "
                         f"or 'counts' (the range of the sampled trajectories' counts), got {value!r}.")
    return value


def _l2_on(value: Any, name: str) -> str:
    """``l2_on``: ``"theta"`` (the prior ``l2/2 |theta|^2``) or ``"reward"`` (``l2/2 mean_u r(u)^2`` over the
    distinct inputs: ``reirl_torch.features.mlp.RewardPrior``)."""
    if value not in ("theta", "reward"):
        raise ValueError(f"{name} must be 'theta' (l2/2 |theta|^2) or 'reward' (l2/2 times the mean squared reward over "
                         f"the data's distinct inputs; learnable MLPFeatures with optimizer='bilevel'), got {value!r}.")
    return value


def check_l2_on(l2_on: str, optimizer: str, feature_map: Any, epsilon: Any, hoeffding_delta: Any, l2: float,
                regularization: Any) -> str:
    """The combination ``l2_on="reward"`` needs: optimizer ``"bilevel"``, an ``MLPFeatures`` feature map, no epsilon
    (the epsilon box is in the features' own basis, which the prior's whitened basis does not keep), ``l2 > 0``
    and no ``regularization="auto"``. Raises before any work, naming the setting and the fix.

    Example:
        >>> check_l2_on("theta", "lbfgs", None, 0.0, None, 1.0, None)
        'theta'
    """
    _l2_on(l2_on, "l2_on")
    if l2_on == "theta":
        return l2_on
    where = "REIRLModule(l2_on='reward')"
    if optimizer != "bilevel":
        raise ValueError(f"{where} is the prior of the bilevel fit of a learnable feature map; got optimizer={optimizer!r}. "
                         "Use optimizer='bilevel', or l2_on='theta'.")
    if not callable(getattr(feature_map, "features_of_inputs", None)):  # MLPFeatures (duck-typed: no upward import)
        raise ValueError(f"{where} needs MLPFeatures (the prior is over their distinct raw inputs); got "
                         f"{type(feature_map).__name__}. Use features: reirl_torch.features.MLPFeatures, or l2_on='theta'.")
    if hoeffding_delta is not None or bool((torch.as_tensor(epsilon) != 0).any()):
        raise ValueError(f"{where} needs epsilon = 0 and hoeffding_delta = None (got epsilon={epsilon!r}, "
                         f"hoeffding_delta={hoeffding_delta!r}): the epsilon box is in the features' basis. Drop them, or "
                         "use l2_on='theta'.")
    if not l2 > 0:
        raise ValueError(f"{where} needs l2 > 0, got l2={l2!r}: the prior is what keeps the reward finite. Give l2 > 0 "
                         "(e.g. 1.0).")
    if regularization is not None:
        raise ValueError(f"{where} with regularization={regularization!r}: the held-out selection needs a fixed feature "
                         "map. Set l2 by hand (regularization: null).")
    return l2_on


def _regularization(value: Any, name: str) -> Any:
    """``regularization``: None (l2/epsilon as given) or ``"auto"`` (held-out selection)."""
    if value not in (None, "auto"):
        raise ValueError(f"{name} must be None or 'auto' (choose l2 and the epsilon scale from held-out "
                         f"demonstrations), got {value!r}.")
    return value


def check_trusted_modules(value: Any, name: str = "trusted_modules") -> tuple[str, ...]:
    """``None`` (-> ``("reirl_torch",)``) or a list of dotted module names, e.g. ``["reirl_torch", "my_pkg"]``;
    ``reirl_torch`` is always included."""
    if value is None:
        return ("reirl_torch",)
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a list of module names like ['reirl_torch', 'my_pkg'], got {value!r}.")
    for t in value:
        if not isinstance(t, str) or not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*", t):
            raise ValueError(f"{name} entries must be dotted module names like 'my_pkg' or 'my_pkg.features', got {t!r}.")
    return ("reirl_torch", *(t for t in value if t != "reirl_torch"))  # reirl_torch is always trusted


def check_hparams(
    hparams: Any, target: Callable[..., Any] | None = None, where: str = "", trusted: tuple[str, ...] | None = None
) -> dict:
    """Check a dict of constructor arguments by :data:`RULES` (and ``env``/``env_kwargs`` by :func:`check_env`).

    Args:
        hparams: the arguments (e.g. a checkpoint's ``hyper_parameters``).
        target: the class/function they are for; unknown argument names are refused when given.
        where: prefix for messages (e.g. ``"checkpoint runs/x.ckpt: "``); any defect is then a ValueError.
        trusted: module prefixes a feature ``class_path`` may name. Default: ``reirl_torch`` plus the
            arguments' own ``trusted_modules`` (a config the user wrote). Checkpoint loading passes only
            what the caller trusts, never the file's own list.

    Returns:
        The arguments as a plain dict.
    """
    if not isinstance(hparams, Mapping):
        raise ValueError(f"{where}hyperparameters must be a dict of constructor arguments, got {type(hparams).__name__}.")
    hp = dict(hparams)
    try:
        for k in hp:
            if not isinstance(k, str):
                raise TypeError(f"hyperparameter names must be strings, got {k!r}.")
        if target is not None:
            params = _factory_params(target)
            if params is not None and not params[1]:
                unknown = sorted(set(hp) - params[0])
                if unknown:
                    raise ValueError(f"unknown argument(s) {unknown} for {getattr(target, '__name__', target)}; accepted: {sorted(params[0] - {'self'})}.")
        if trusted is None:  # the trusted modules given with the arguments (a config, a constructor call)
            trusted = check_trusted_modules(hp.get("trusted_modules"))
        for k, v in hp.items():
            if k in ("env", "env_kwargs", "trusted_modules") or k.startswith("_"):
                continue
            if k == "features":
                check_feature_spec(v, k, trusted=tuple(trusted))
                continue
            rule = RULES.get(k)
            if rule is not None:
                rule(v, k)
            else:
                check_plain_data(v, k)
        for count, horizon in (("num_demos", "demo_horizon"), ("num_samples", "sample_horizon"), ("resample_size", "sample_horizon")):
            if count in hp or horizon in hp:
                check_trajectory_budget(hp.get(count, 1), hp.get(horizon), f"{count}/{horizon}")
        if "env" in hp:
            check_env(hp["env"], hp.get("env_kwargs"))
        elif hp.get("env_kwargs") is not None and not isinstance(hp["env_kwargs"], Mapping):
            raise TypeError(f"env_kwargs must be a dict, got {type(hp['env_kwargs']).__name__}.")
    except (TypeError, ValueError) as e:
        if where:  # content of a file: every defect is a ValueError naming the file
            raise ValueError(f"{where}{e}") from None
        raise
    return hp
