"""Constructor arguments and a checkpoint's stored hyperparameters, by one table of per-name rules
(:data:`RULES`, applied by :func:`check_hparams`), with the combinations a rule alone cannot judge
(``l2_on``, the baseline U, the trusted modules).

Example:
    >>> check_hparams({"gamma": 0.99, "l2": 1.0})
    {'gamma': 0.99, 'l2': 1.0}
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from typing import Any

import torch

from reirl_torch.errors import MissingFileError, UserError
from reirl_torch.validation.config import check_feature_spec, check_local_path, check_plain_data
from reirl_torch.validation.envs import _factory_params, check_env
from reirl_torch.validation.numbers import (
    _MAX_SEED, check_delta, check_epsilon, check_gamma, check_int, check_iterations, check_l2, check_real,
    check_trajectory_budget,
)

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
