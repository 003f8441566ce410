"""Model-free Maximum Margin Planning for continuous movements (the paper's MMP baseline, section 5).

MMP (Ratliff et al., 2006) minimizes the structured hinge

    c(theta) = lambda/2 |theta|^2 + max_tau [theta . f^tau + l(tau)] - theta . f_hat,

whose subgradient is ``lambda theta + f^{tau*} - f_hat`` with ``tau*`` the loss-augmented optimal
trajectory. Model-free, the inner planner cannot be solved exactly; here it is the loss-augmented best of
a set of sampled trajectories (the same N sampled movements RE-IRL gets), so MMP's feature expectations
come from the planner's rollouts and the comparison is at an equal number of samples. The loss is the
mean absolute distance between a trajectory's (standardized) features and the expert's,
``l(tau) = mean_i |f_i^tau - f_hat_i|``.

Example:
    >>> import torch
    >>> F = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    >>> theta = mmp_subgradient(torch.tensor([1.0, 0.0]), F, iterations=50)
    >>> int((F @ theta).argmax())
    0
"""

from __future__ import annotations

import torch

__all__ = ["mmp_subgradient"]


def mmp_subgradient(
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    *,
    iterations: int = 200,
    lr: float = 1.0,
    regularization: float = 0.1,
    loss_scale: float = 1.0,
) -> torch.Tensor:
    """Subgradient descent on the MMP hinge with a sampled planner; returns the averaged theta.

    Args:
        expert_counts: ``[k]`` expert feature counts ``f_hat``.
        sample_counts: ``[N, k]`` feature counts of the planner's candidate trajectories.
        iterations: subgradient steps (step size ``lr / sqrt(t)``).
        lr: base step size.
        regularization: lambda.
        loss_scale: multiplier of the loss l(tau) in the loss-augmented planner.

    Returns:
        ``[k]`` theta (average of the iterates).
    """
    if sample_counts.ndim != 2 or expert_counts.shape != sample_counts.shape[1:]:
        raise ValueError(
            f"sample_counts must be [N, k] and expert_counts [k]; got {tuple(sample_counts.shape)} and "
            f"{tuple(expert_counts.shape)}."
        )
    F = sample_counts.to(torch.float64)
    fhat = expert_counts.to(torch.float64)
    loss = loss_scale * (F - fhat).abs().mean(1)  # [N]
    theta = torch.zeros_like(fhat)
    avg = torch.zeros_like(fhat)
    for t in range(1, iterations + 1):
        star = int((F @ theta + loss).argmax())
        grad = regularization * theta + F[star] - fhat
        theta = theta - (lr / t**0.5) * grad
        avg += (theta - avg) / t
    return avg
