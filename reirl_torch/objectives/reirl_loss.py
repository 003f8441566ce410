"""``REIRLLoss``: the negative RE-IRL dual as a TorchRL ``LossModule``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from reirl_torch import keys, validation
from reirl_torch.data import Trajectories
from reirl_torch.features import FeatureMap
from reirl_torch.objectives.distributed import global_mean, sharded_dual_diagnostics, sharded_negative_dual
from reirl_torch.objectives.functional import (
    effective_sample_size,
    negative_dual,
    normalized_log_weights,
)

__all__ = ["REIRLLoss"]


def _global_count_and_spread(
    sample_counts: torch.Tensor, log_weights: torch.Tensor | None, group: Any
) -> tuple[torch.Tensor, torch.Tensor]:
    """Global N and max - min of ln w over every rank's samples (the same on every rank)."""
    import torch.distributed as dist

    from reirl_torch.objectives.distributed import _distributed

    n = torch.tensor(float(sample_counts.shape[0]), dtype=torch.float64)
    if log_weights is None:
        hi = lo = torch.zeros((), dtype=torch.float64)
    else:
        hi, lo = log_weights.detach().max().to(torch.float64), log_weights.detach().min().to(torch.float64)
    if _distributed(group):
        stats = torch.stack([n, hi, -lo])
        dist.all_reduce(stats[:1], group=group)
        top = stats[1:].clone()
        dist.all_reduce(top, op=dist.ReduceOp.MAX, group=group)
        n, hi, lo = stats[0], top[0], -top[1]
    return n, hi - lo


class REIRLLoss(LossModule):
    """Negative dual ``-g(theta)`` of Relative Entropy IRL (section 4.2, gradient Eq. (8)).

    The input TensorDict holds either trajectories, ``td["expert"]`` ``[M, T]`` and ``td["sampled"]``
    ``[N, T]`` (features computed here, so gradients reach a learnable feature map; ``td["log_weights"]``
    overrides the per-step log-probabilities, e.g. for a mixture of sampling policies), or precomputed
    counts ``td["expert_counts"]`` ``[k]``, ``td["sample_counts"]`` ``[N, k]`` and optionally
    ``td["log_weights"]`` ``[N]`` (fast path for fixed feature maps). Importance weights
    ``ln U(tau)/pi(tau)`` are taken from the sampled trajectories' ``baseline_log_prob`` /
    ``sampling_log_prob``; without ``baseline_log_prob`` the samples are taken to come from U.

    Args:
        feature_map: the reward feature map f.
        gamma: discount of the feature counts.
        epsilon: slack of constraint (3) (scalar or ``[k]``), e.g. from ``hoeffding_epsilon``.
        theta_init: initial ``[k]`` reward weights (default zeros).
        distributed: the sampled trajectories are sharded over the ranks of ``process_group``
            (``reirl_torch.objectives.distributed``): ln Z is combined over ranks by a differentiable
            all-gather, ``td["expert"]`` is this rank's share of the demonstrations (averaged over ranks,
            weighted by their number; replicated demonstrations are fine) while ``td["expert_counts"]`` is
            the global f_hat. Every rank then gets the same loss and, once ``theta.grad`` is averaged over
            ranks (DDP does it), the exact single-process gradient. Every rank must call forward.
            ``REIRLModule`` sets it under a multi-process Trainer. No effect without a process group.
        process_group: the group of the shards (default: the world).
        l2: weight of the Gaussian prior ``l2/2 |theta|^2`` (not in the paper; output as ``loss_l2``): it
            keeps theta finite when the expert's counts lie outside the convex hull of the sampled counts,
            where the dual is unbounded. The L1 term ``sum_i epsilon_i |theta_i|`` of section 4.2 is part of
            ``loss_dual``.

    Returns (forward):
        TensorDict with the losses ``loss_dual`` (-g(theta), L1/epsilon term included) and ``loss_l2``
        (sum them, as TorchRL does with ``loss_*`` entries) and detached diagnostics: ``ess`` (effective
        sample size of the self-normalized weights P_hat of Eq. (8)), ``ess_fraction`` (``ess / N``),
        ``feature_gap`` (max_i |f_hat_i - E_P[f_i]|), ``max_weight`` (largest normalized weight),
        ``log_weight_spread`` (max - min of the importance log-weights ln U(tau)/pi(tau); 0 when the
        samples come from U), ``num_samples`` (N) and ``theta_norm``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reirl_torch.features import TabularFeatures
        >>> loss = REIRLLoss(TabularFeatures(torch.eye(3), key="state"), gamma=0.9)
        >>> td = TensorDict({"expert_counts": torch.tensor([1.0, 0.0, 0.0]), "sample_counts": torch.rand(8, 3)}, [])
        >>> out = loss(td)
        >>> out["loss_dual"].backward()
        >>> sorted(out.keys())[:4]
        ['ess', 'ess_fraction', 'feature_gap', 'log_weight_spread']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(expert="demos")``)."""

        expert: NestedKey = keys.EXPERT
        sampled: NestedKey = keys.SAMPLED
        expert_counts: NestedKey = keys.EXPERT_COUNTS
        sample_counts: NestedKey = keys.SAMPLE_COUNTS
        log_weights: NestedKey = keys.LOG_WEIGHTS

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = [
        "loss_dual", "loss_l2", "ess", "ess_fraction", "feature_gap", "max_weight", "log_weight_spread",
        "num_samples", "theta_norm",
    ]

    def __init__(
        self,
        feature_map: FeatureMap,
        gamma: float,
        epsilon: float | torch.Tensor = 0.0,
        theta_init: torch.Tensor | None = None,
        distributed: bool = False,
        process_group: Any = None,
        l2: float = 0.0,
    ) -> None:
        super().__init__()
        self.distributed = bool(distributed)
        self.process_group = process_group
        self.l2 = float(validation.check_l2(l2, "l2"))  # the constructors' rule: a real >= 0 (True is refused)
        self.feature_map = feature_map
        self.gamma = validation.check_gamma(gamma)
        k = feature_map.num_features
        validation.check_epsilon(epsilon, "epsilon", k=k)
        if theta_init is None:
            theta = torch.zeros(k)
        else:
            if isinstance(theta_init, torch.Tensor):
                validation.check_tensor(theta_init, "theta_init")
            theta = torch.as_tensor(theta_init, dtype=torch.get_default_dtype()).detach().clone()
            if theta.shape != (k,):
                raise ValueError(f"theta_init must have shape ({k},) to match the feature map, got {tuple(theta.shape)}.")
            validation.check_theta(theta, "theta_init", k=k)
        self.theta = nn.Parameter(theta)
        eps = torch.as_tensor(epsilon, dtype=torch.get_default_dtype())
        if eps.ndim == 0:
            eps = eps.expand(k)
        if eps.shape != (k,):
            raise ValueError(f"epsilon must be a scalar or a [k] = [{k}] vector, got shape {tuple(eps.shape)}.")
        # always [k], so a fitted (e.g. Hoeffding) threshold round-trips through state_dict
        self.register_buffer("epsilon", eps.clone())

    def _forward_value_estimator_keys(self, **kwargs) -> None:  # no value estimator in RE-IRL
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.expert, self.tensor_keys.sampled]

    def counts(self, trajectories: Trajectories | TensorDictBase) -> torch.Tensor:
        """``[N, k]`` discounted feature counts of a batch of trajectories."""
        if not isinstance(trajectories, Trajectories):
            trajectories = Trajectories(trajectories, validate=False)
        return trajectories.feature_counts(self.feature_map, self.gamma)

    def _inputs(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        k = self.tensor_keys
        if k.expert_counts in td.keys(include_nested=True):
            expert_counts = td.get(k.expert_counts)
            if isinstance(expert_counts, torch.Tensor) and expert_counts.is_floating_point() and torch.isnan(expert_counts).all():
                raise ValueError(
                    f"{k.expert_counts!r} is all NaN: the mean over zero expert demonstrations? Pass at least one demonstration."
                )
        elif k.expert in td.keys():
            expert = td.get(k.expert)
            if expert.batch_size[0] == 0 and not self.distributed:
                raise ValueError(
                    f"there are no expert demonstrations: {k.expert!r} holds 0 trajectories. RE-IRL matches the "
                    "expert's feature counts; pass at least one demonstration (num_demos >= 1 or a non-empty demos file)."
                )
            expert_counts = self.counts(expert)
            expert_counts = global_mean(expert_counts, self.process_group) if self.distributed else expert_counts.mean(0)
        else:
            raise KeyError(
                f"REIRLLoss needs expert trajectories under {k.expert!r} or their mean counts under "
                f"{k.expert_counts!r}; the input has {sorted(map(str, td.keys()))}."
            )
        if k.sample_counts in td.keys(include_nested=True):
            sample_counts = td.get(k.sample_counts)
            log_weights = td.get(k.log_weights) if k.log_weights in td.keys(include_nested=True) else None
        elif k.sampled in td.keys():
            sampled = td.get(k.sampled)
            traj = sampled if isinstance(sampled, Trajectories) else Trajectories(sampled, validate=False)
            sample_counts = self.counts(traj)
            if k.log_weights in td.keys(include_nested=True):  # e.g. mixture weights of adaptive sampling
                log_weights = td.get(k.log_weights)
            else:
                log_weights = traj.log_importance_weights()
        else:
            raise KeyError(
                f"REIRLLoss needs sampled trajectories under {k.sampled!r} or their counts under "
                f"{k.sample_counts!r}; the input has {sorted(map(str, td.keys()))}."
            )
        return expert_counts, sample_counts, log_weights

    def _l2_term(self, theta: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        # written as before the move from REIRLModule, so fits with l2 > 0 are bitwise unchanged
        return 0.5 * self.l2 * (theta * theta).sum() if self.l2 else torch.zeros((), dtype=dtype)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        expert_counts, sample_counts, log_weights = self._inputs(tensordict)
        theta = self.theta
        if self.distributed:
            loss = sharded_negative_dual(
                theta, expert_counts, sample_counts, log_weights, self.epsilon, group=self.process_group
            )
            diag = sharded_dual_diagnostics(
                theta.detach(), expert_counts.detach(), sample_counts.detach(), log_weights, self.process_group
            )
            n, spread = _global_count_and_spread(sample_counts, log_weights, self.process_group)
            return TensorDict(
                {
                    "loss_dual": loss,
                    "loss_l2": self._l2_term(theta, loss.dtype),
                    **diag,
                    "ess_fraction": diag["ess"] / n,
                    "log_weight_spread": spread.to(diag["ess"].dtype),
                    "num_samples": n.to(torch.get_default_dtype()),
                    "theta_norm": theta.detach().norm(),
                },
                [],
            )
        loss = negative_dual(theta, expert_counts, sample_counts, log_weights, self.epsilon)
        loss_l2 = self._l2_term(theta, loss.dtype)
        with torch.no_grad():
            log_p = normalized_log_weights(theta.detach(), sample_counts.detach(), log_weights)
            p = log_p.exp()
            expected = p @ sample_counts.detach().to(p.dtype)
            gap = (expert_counts.detach().to(p.dtype) - expected).abs().max()
            ess = effective_sample_size(log_p)
            n = sample_counts.shape[0]
            spread = (log_weights.max() - log_weights.min()) if log_weights is not None else torch.zeros(())
        return TensorDict(
            {
                "loss_dual": loss,
                "loss_l2": loss_l2,
                "ess": ess,
                "ess_fraction": ess / n,
                "feature_gap": gap,
                "max_weight": p.max(),
                "log_weight_spread": spread.to(p.dtype),
                "num_samples": torch.tensor(float(n)),
                "theta_norm": theta.detach().norm(),
            },
            [],
        )
