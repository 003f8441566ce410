"""One validation layer for user-facing settings, tensors, actions and checkpoint contents.

Every public entry point (the ``REIRLLoss`` / ``REIRLModule`` / ``REIRLDataModule`` constructors, the
functional objectives, ``fit_reirl``, the envs, the ``reirl`` CLI and checkpoint loading) checks its
inputs here, so a setting is judged by the same rule wherever it comes from. Every check raises
``TypeError`` (wrong kind of value) or ``ValueError`` (wrong value) naming the argument, what it got and
the fix, before any work is done; nothing here imports user code.

The per-name rules of :data:`RULES` are applied by :func:`check_hparams` to constructor arguments and to
the hyperparameters stored in a checkpoint alike.

One module per kind of input, every name re-exported here: :mod:`~reirl_torch.validation.numbers` (ranges, the
paper's gamma / epsilon / delta / l2, counts and budgets), :mod:`~reirl_torch.validation.tensors` (dtypes,
finiteness, theta, log-probabilities), :mod:`~reirl_torch.validation.actions` (actions against their spec),
:mod:`~reirl_torch.validation.config` (local paths, plain data, trusted feature specs),
:mod:`~reirl_torch.validation.envs` (env names and ``env_kwargs``) and :mod:`~reirl_torch.validation.hparams`
(:data:`RULES`, :func:`check_hparams`).

Example:
    >>> check_gamma(0.99)
    0.99
    >>> check_gamma(2.0)
    Traceback (most recent call last):
    ...
    ValueError: gamma must be a number in (0, 1], got 2.0; use a discount factor such as 0.99.
"""

from __future__ import annotations

from reirl_torch.errors import MissingFileError, UserError
from reirl_torch.validation.actions import (
    _event_dims, check_action, check_actions_in_spec, check_categorical_action, check_continuous_action,
    check_recorded_actions, check_rollout_actions,
)
from reirl_torch.validation.config import (
    _CLASS_PATH, _URL, LIGHTNING_CKPT_ALIASES, check_feature_spec, check_local_path, check_plain_data,
)
from reirl_torch.validation.envs import (
    MAX_GRID_SIZE, MODEL_SCALE_FIELDS, _check_env_kwarg, _factory_params, check_batch_size, check_env,
    check_features_for_env,
    check_gym_id, check_model_scale,
)
from reirl_torch.validation.hparams import (
    BASELINES, RULES, _existing_path, _hoeffding_range, _l2_on, _nonneg_int, _nonneg_real, _opt, _optimizer,
    _positive_int, _positive_real, _regularization, _round_trainer, _seed_value, _str_path, check_baseline,
    check_hparams, check_l2_on, check_trusted_modules,
)
from reirl_torch.validation.numbers import (
    _MAX_SEED, BYTES_PER_STEP, MAX_ITERATIONS, MAX_SEEDS, _fix, _memory_bytes, check_delta, check_epsilon,
    check_gamma, check_gamma_representable, check_int, check_iterations, check_l2, check_real, check_reproduce_args,
    check_samples_list, check_trajectory_budget,
)
from reirl_torch.validation.tensors import (
    MAX_THETA_NORM, check_finite, check_loaded_state, check_log_probs, check_state_finite, check_tensor, check_theta,
)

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
    "check_state_finite", "check_loaded_state", "MAX_THETA_NORM", "check_batch_size",
    "check_log_probs",
    "check_samples_list",
    "check_reproduce_args",
    "check_rollout_actions", "check_recorded_actions",
    "check_features_for_env",
    "check_local_path",
    "check_plain_data",
    "check_feature_spec",
    "check_env",
    "check_hparams",
    "check_categorical_action",
    "check_continuous_action",
]
