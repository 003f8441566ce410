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

from reirl_torch.data import Trajectories
from reirl_torch.objectives import (
    discounted_feature_counts,
    effective_sample_size,
    hoeffding_epsilon,
    log_importance_weights,
    negative_dual,
)

__version__ = "0.1.0"

__all__ = [
    "Trajectories",
    "discounted_feature_counts",
    "effective_sample_size",
    "hoeffding_epsilon",
    "log_importance_weights",
    "negative_dual",
    "__version__",
]
