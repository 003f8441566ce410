"""Lightning adapter: ``REIRLDataModule`` and ``REIRLModule`` (the only module that imports Lightning).

One pipeline for any TorchRL env (discrete or continuous actions): demonstrations (a file or a
registered expert) and trajectories sampled under a policy pi (any TensorDict module recording
``keys.SAMPLING_LOG_PROB``) -> importance weights ``ln w(tau) = sum_t ln U(a_t|s_t) - ln pi(a_t|s_t)``
against a baseline U (default: the uniform density over a bounded action spec) -> ``REIRLLoss`` ->
Lightning fit of theta (and of a neural feature map) -> checkpoint. The tabular envs of the paper are one
instance (their exact expert and uniform sampling, unchanged).

``__init__`` signatures are the config (LightningCLI); every argument is a plain value, so
``save_hyperparameters()`` stores a checkpoint that ``REIRLModule.load_from_checkpoint(path)`` rebuilds
with no other code and loads with ``weights_only=True``.

Example:
    >>> import lightning.pytorch as L
    >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=4, num_samples=16,
    ...                      demo_horizon=10, sample_horizon=10, num_envs=8)
    >>> module = REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0)
    >>> trainer = L.Trainer(max_epochs=2, logger=False, enable_checkpointing=False,
    ...                     enable_progress_bar=False, enable_model_summary=False)
    >>> trainer.fit(module, datamodule=dm)
    >>> module.theta.shape
    torch.Size([3])
"""

from __future__ import annotations

# The adapters live in one module per job; every name is re-exported here, so that recipes, checkpoints,
# docs and users' code keep ``reirl_torch.lightning.REIRLModule`` etc.
from reirl_torch.lightning.checkpoint_io import (  # noqa: F401
    CLASS_PATHS_KEY,
    DIAGNOSTICS_KEY,
    SELECTION_KEY,
    TRUSTED_ENV_VAR,
    AtomicCheckpointIO,
    _restore_selection,
    loader_trusted_modules,
)
from reirl_torch.lightning.datamodule import (  # noqa: F401
    REIRLDataModule,
    _env_model_cached,
    _global_seed,
    _is_plain,
    _subsample_demos,
    env_model,
    make_env,
)
from reirl_torch.lightning.module import (  # noqa: F401
    ESS_WARN_FRACTION,
    MODULE_RESIDUAL_TOL,
    REIRLModule,
    UnboundedDualError,
    load_reirl_checkpoint,
)
from reirl_torch.lightning.trainer import fit_reward  # noqa: F401

__all__ = ["REIRLDataModule", "REIRLModule", "UnboundedDualError", "load_reirl_checkpoint", "fit_reward", "AtomicCheckpointIO"]
