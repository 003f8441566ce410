"""``fit_reward``: one fit of a :class:`REIRLModule` on a :class:`REIRLDataModule` with a plain Lightning
``Trainer`` (scripts and benchmarks; ``reirl fit`` is the configurable path).

Example:
    >>> from reirl_torch.lightning import REIRLDataModule, REIRLModule
    >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=3, num_samples=8,
    ...                      demo_horizon=8, num_envs=8)
    >>> fit_reward(REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0), dm, max_epochs=1).theta.shape
    torch.Size([3])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning.pytorch as L

from reirl_torch.lightning.datamodule import REIRLDataModule
from reirl_torch.lightning.module import REIRLModule

__all__ = ["fit_reward"]

def fit_reward(
    module: REIRLModule,
    datamodule: REIRLDataModule,
    *,
    max_epochs: int = 20,
    seed: int = 0,
    default_root_dir: str | Path | None = None,
    quiet: bool = True,
    **trainer_kwargs: Any,
) -> REIRLModule:
    """Fit ``module`` on ``datamodule`` with a plain ``Trainer`` (no logger/checkpoints when ``quiet``).

    A convenience for scripts and benchmarks; ``reirl fit`` (LightningCLI) is the configurable path.
    ``trainer_kwargs`` override the Trainer's settings, e.g. ``strategy="ddp", devices=2`` (see the
    README's "Scaling" section).

    Example:
        >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=3, num_samples=8,
        ...                      demo_horizon=8, num_envs=8)
        >>> fit_reward(REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0), dm, max_epochs=1).theta.shape
        torch.Size([3])
    """
    from reirl_torch.seeding import derive

    L.seed_everything(derive(seed), verbose=False)
    settings: dict[str, Any] = dict(
        max_epochs=max_epochs,
        logger=not quiet,
        enable_checkpointing=not quiet,
        enable_progress_bar=not quiet,
        enable_model_summary=not quiet,
        deterministic=True,
        accelerator="cpu",
        devices=1,
        default_root_dir=default_root_dir,
    )
    trainer = L.Trainer(**{**settings, **trainer_kwargs})
    trainer.fit(module, datamodule=datamodule)
    return module
