"""reirl_torch: Relative Entropy Inverse Reinforcement Learning (Boularias, Kober, Peters, AISTATS 2011).

Core (plain torch): :mod:`reirl_torch.objectives` (negative dual, importance weights, ``REIRLLoss``),
:mod:`reirl_torch.features` (feature maps), :mod:`reirl_torch.data` (``Trajectories``),
:mod:`reirl_torch.fit` (L-BFGS fit of theta). Envs: :mod:`reirl_torch.envs` (racetrack, gridworld,
ball-in-a-cup). Adapters: :mod:`reirl_torch.lightning` (Lightning fit, checkpoints) and
:mod:`reirl_torch.ppo` (TorchRL PPO policy recovery).

Example:
    >>> import torch, reirl_torch
    >>> theta = torch.zeros(3, requires_grad=True)
    >>> reirl_torch.negative_dual(theta, torch.ones(3), torch.rand(10, 3)).backward()
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# Imported on first use (PEP 562), so that ``import reirl_torch`` and ``reirl --help`` cost next to nothing:
# tensordict, TorchRL, Lightning and MuJoCo load only with the modules that need them.
_LAZY = {
    "Trajectories": "reirl_torch.data",
    "discounted_feature_counts": "reirl_torch.objectives",
    "effective_sample_size": "reirl_torch.objectives",
    "hoeffding_epsilon": "reirl_torch.objectives",
    "log_importance_weights": "reirl_torch.objectives",
    "negative_dual": "reirl_torch.objectives",
}

__all__ = [*_LAZY, "__version__"]

if TYPE_CHECKING:  # for type checkers and IDEs: the same names, imported eagerly
    from reirl_torch.data import Trajectories
    from reirl_torch.objectives import (
        discounted_feature_counts,
        effective_sample_size,
        hoeffding_epsilon,
        log_importance_weights,
        negative_dual,
    )


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f"{__name__}.{name}")  # a subpackage: reirl_torch.envs.make(...)
        raise AttributeError(f"module 'reirl_torch' has no attribute {name!r}; public names: {', '.join(__all__)}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
