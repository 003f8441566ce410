"""RE-IRL objectives: pure tensor functions and the ``REIRLLoss`` TorchRL loss module."""

from reirl_torch.objectives.distributed import (
    average_gradients,
    global_mean,
    shard_seed,
    sharded_log_partition,
    sharded_negative_dual,
)
from reirl_torch.objectives.functional import (
    discounted_feature_counts,
    dual_gradient,
    effective_sample_size,
    hoeffding_epsilon,
    hoeffding_epsilon_of_counts,
    log_importance_weights,
    mixture_log_importance_weights,
    negative_dual,
    normalized_log_weights,
    optimality_residual,
    theta_zero_is_optimal,
    tilt_kl,
    trust_region_scale,
)

__all__ = [
    "average_gradients",
    "global_mean",
    "shard_seed",
    "sharded_log_partition",
    "sharded_negative_dual",
    "discounted_feature_counts",
    "dual_gradient",
    "effective_sample_size",
    "hoeffding_epsilon",
    "hoeffding_epsilon_of_counts",
    "log_importance_weights",
    "mixture_log_importance_weights",
    "negative_dual",
    "normalized_log_weights",
    "theta_zero_is_optimal",
    "optimality_residual",
    "tilt_kl",
    "trust_region_scale",
    "REIRLLoss",
]


def __getattr__(name):  # lazy: REIRLLoss pulls in torchrl
    if name == "REIRLLoss":
        from reirl_torch.objectives.reirl_loss import REIRLLoss

        return REIRLLoss
    raise AttributeError(name)
