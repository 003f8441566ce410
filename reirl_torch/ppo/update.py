"""PPO's clipped-surrogate update on plain tensors: TorchRL's ``ClipPPOLoss`` without a tensordict per minibatch.

:func:`clip_ppo_loss` is the loss ``ClipPPOLoss(normalize_advantage=True)`` computes (``tests/test_ppo_update.py``
checks values and gradients against it on the same minibatch): advantages standardized over the minibatch
(mean, unbiased std clamped at float32's resolution), the surrogate ``min(r A, clip(r, 1 - eps, 1 + eps) A)``
with the ratio's log clamped at ``log1p(-eps), log1p(eps)``, the critic's distance to the GAE target times
``critic_coeff``, and ``-entropy_coeff`` times the entropy (analytic where the distribution has one, else
one reparameterized draw, as TorchRL does). What it leaves out is the cost around it: the functional swap
of every parameter into the networks on each call, a ``TensorDict`` per minibatch, and the diagnostics
(KL, clip fraction, ESS) on every minibatch; :class:`LeanPPOUpdate` computes those once per epoch on the
whole batch, with the policy as the epoch left it.

Example:
    >>> import torch
    >>> lp = torch.zeros(4, requires_grad=True)
    >>> out = clip_ppo_loss(lp, torch.zeros(4), torch.tensor([[1.0], [2.0], [3.0], [4.0]]), torch.zeros(4, 1),
    ...                     torch.zeros(4, 1), clip_epsilon=0.2, critic_coeff=0.5)
    >>> abs(out["loss_objective"].item()) < 1e-7, out["loss_critic"].item()
    (True, 0.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["clip_ppo_loss", "entropy_of", "LeanPPOUpdate", "epoch_diagnostics"]

_CRITIC_LOSSES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


def entropy_of(dist: torch.distributions.Distribution) -> torch.Tensor:
    """``[m, 1]`` entropy of each row, as ``ClipPPOLoss`` takes it (analytic, else one reparameterized draw).

    Example:
        >>> entropy_of(torch.distributions.Categorical(logits=torch.zeros(2, 4))).squeeze(-1).tolist()
        [1.3862943649291992, 1.3862943649291992]
    """
    from torchrl.modules.distributions.utils import has_analytic_entropy, sample_and_log_prob

    entropy = dist.entropy() if has_analytic_entropy(dist) else None
    if entropy is None or not bool(entropy.isfinite().all()):
        _, log_prob = sample_and_log_prob(dist, (1,), reparameterize=dist.has_rsample)
        entropy = -log_prob.mean(0)
    return entropy.unsqueeze(-1)


def clip_ppo_loss(
    log_prob: torch.Tensor,
    prev_log_prob: torch.Tensor,
    advantage: torch.Tensor,
    value: torch.Tensor | None,
    value_target: torch.Tensor | None,
    *,
    clip_epsilon: float,
    critic_coeff: float,
    loss_critic_type: str = "smooth_l1",
    entropy: torch.Tensor | None = None,
    entropy_coeff: float = 0.0,
) -> dict[str, torch.Tensor]:
    """The three terms of PPO's clipped loss on one minibatch (each a scalar to be summed and minimized).

    Args:
        log_prob: ``[m]`` ln pi_theta(a|s) of the recorded actions under the current policy (with gradients).
        prev_log_prob: ``[m]`` ln pi_old(a|s), recorded when the actions were sampled.
        advantage: ``[m, 1]`` GAE advantages (standardized here over the minibatch).
        value, value_target: ``[m, 1]`` critic's prediction and GAE's target (None: no critic term).
        clip_epsilon: the ratio's clip ``eps``.
        critic_coeff: weight of the critic's loss.
        loss_critic_type: ``"smooth_l1"``, ``"l2"`` or ``"l1"``.
        entropy: ``[m, 1]`` entropy of each row (:func:`entropy_of`); used when ``entropy_coeff > 0``.
        entropy_coeff: weight of the entropy bonus.

    Returns:
        ``{"loss_objective", "loss_critic", "loss_entropy"}`` (the last two only when they apply).

    Raises:
        ValueError: an unknown ``loss_critic_type`` (naming the known ones).
    """
    if loss_critic_type not in _CRITIC_LOSSES:
        raise ValueError(f"loss_critic_type must be one of {sorted(_CRITIC_LOSSES)}, got {loss_critic_type!r}.")
    if advantage.numel() > 1:
        eps = torch.finfo(torch.float).resolution
        advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(eps)
    log_weight = (log_prob - prev_log_prob).unsqueeze(-1)
    eps_t = torch.as_tensor(clip_epsilon, dtype=log_weight.dtype, device=log_weight.device)
    clipped = log_weight.clamp((-eps_t).log1p(), eps_t.log1p())
    gain = torch.minimum(log_weight.exp() * advantage, clipped.exp() * advantage)
    out = {"loss_objective": -gain.mean()}
    if value is not None and value_target is not None:
        out["loss_critic"] = (critic_coeff * _CRITIC_LOSSES[loss_critic_type](value_target, value, reduction="none")).mean()
    if entropy_coeff > 0 and entropy is not None:
        out["loss_entropy"] = (-entropy_coeff * entropy).mean()
    return out


def epoch_diagnostics(log_prob: torch.Tensor, prev_log_prob: torch.Tensor, clip_epsilon: float) -> dict[str, float]:
    """KL estimate, clip fraction and ESS of the whole batch under the current policy (ClipPPOLoss's formulas).

    ``kl_approx`` = mean of ln pi_old - ln pi_theta; ``clip_fraction`` = share of rows whose log-ratio lies
    outside ``[log1p(-eps), log1p(eps)]``; ``ESS`` = ``(sum w)^2 / sum w^2 / n`` of the ratios ``w``.

    Example:
        >>> epoch_diagnostics(torch.zeros(3), torch.zeros(3), 0.2)
        {'kl_approx': 0.0, 'clip_fraction': 0.0, 'ESS': 1.0}
    """
    with torch.no_grad():
        lw = log_prob - prev_log_prob
        eps_t = torch.as_tensor(clip_epsilon, dtype=lw.dtype, device=lw.device)
        outside = (lw.clamp((-eps_t).log1p(), eps_t.log1p()) != lw).to(lw.dtype).mean()
        ess = (2 * lw.logsumexp(0) - (2 * lw).logsumexp(0)).exp() / lw.numel()
        vals = torch.stack([(-lw).mean(), outside, ess]).tolist()
    return dict(zip(("kl_approx", "clip_fraction", "ESS"), vals))


class LeanPPOUpdate:
    """PPO's epochs over one batch of plain tensors: shuffled minibatches, :func:`clip_ppo_loss`, backward,
    gradient-norm clipping and Adam, with the diagnostics once per epoch.

    Args:
        policy: ``(*inputs) -> Distribution`` for rows of the inputs (its entropy is taken when
            ``entropy_coeff > 0``; and its ``log_prob`` unless ``log_prob`` is given).
        value_net: ``(*inputs) -> [m, 1]`` state value.
        params: every trained parameter (actor's and critic's), in the order the optimizer holds them.
        optim: the optimizer.
        clip_epsilon, critic_coeff, entropy_coeff, loss_critic_type, max_grad_norm: PPO's settings.
        log_prob: ``(inputs, action) -> [m]`` ln pi(a|s), differentiable (e.g.
            :meth:`~reirl_torch.ppo.networks.PlainActor.log_prob`); default ``policy(*inputs).log_prob(action)``.

    Example:
        >>> net, v = nn.Linear(2, 3), nn.Linear(2, 1)
        >>> params = [*net.parameters(), *v.parameters()]
        >>> upd = LeanPPOUpdate(lambda x: torch.distributions.Categorical(logits=net(x)), v, params,
        ...                     torch.optim.Adam(params), clip_epsilon=0.2, critic_coeff=0.5)
        >>> x, a = torch.randn(8, 2), torch.randint(3, (8,))
        >>> stats = upd.run((x,), a, torch.full((8,), -1.1), torch.randn(8, 1), torch.randn(8, 1), num_epochs=2,
        ...                 minibatch_size=4, generator=torch.Generator().manual_seed(0))
        >>> sorted(stats)
        ['ESS', 'clip_fraction', 'kl_approx', 'kl_approx_max', 'loss_critic', 'loss_objective']
    """

    def __init__(self, policy: Callable[..., torch.distributions.Distribution], value_net: Callable[..., torch.Tensor],
                 params: Sequence[nn.Parameter], optim: torch.optim.Optimizer, *, clip_epsilon: float,
                 critic_coeff: float, entropy_coeff: float = 0.0, loss_critic_type: str = "smooth_l1",
                 max_grad_norm: float = 0.5,
                 log_prob: Callable[[Sequence[torch.Tensor], torch.Tensor], torch.Tensor] | None = None) -> None:
        self.policy, self.value_net = policy, value_net
        self.log_prob = log_prob or (lambda inputs, action: policy(*inputs).log_prob(action))
        self.params, self.optim = list(params), optim
        self.clip_epsilon, self.critic_coeff = float(clip_epsilon), float(critic_coeff)
        self.entropy_coeff, self.loss_critic_type = float(entropy_coeff), loss_critic_type
        self.max_grad_norm = float(max_grad_norm)
        self._foreach = all(p.device.type in ("cpu", "cuda") for p in self.params)

    def losses(self, inputs: Sequence[torch.Tensor], action: torch.Tensor, prev_log_prob: torch.Tensor,
               advantage: torch.Tensor, value_target: torch.Tensor) -> dict[str, torch.Tensor]:
        """:func:`clip_ppo_loss` of one minibatch under the current networks."""
        if self.entropy_coeff > 0:
            dist = self.policy(*inputs)
            log_prob, entropy = dist.log_prob(action), entropy_of(dist)
        else:
            log_prob, entropy = self.log_prob(inputs, action), None
        return clip_ppo_loss(log_prob, prev_log_prob, advantage, self.value_net(*inputs), value_target,
                             clip_epsilon=self.clip_epsilon, critic_coeff=self.critic_coeff,
                             loss_critic_type=self.loss_critic_type, entropy=entropy, entropy_coeff=self.entropy_coeff)

    def run(self, inputs: Sequence[torch.Tensor], action: torch.Tensor, prev_log_prob: torch.Tensor,
            advantage: torch.Tensor, value_target: torch.Tensor, *, num_epochs: int, minibatch_size: int,
            generator: torch.Generator) -> dict[str, float]:
        """``num_epochs`` passes over the ``n`` rows in shuffled minibatches (a fresh ``randperm`` per epoch).

        Returns:
            the minibatch means of the loss terms, the last epoch's ``kl_approx`` / ``clip_fraction`` /
            ``ESS`` (each measured on the whole batch after every epoch) and the largest epoch's KL
            (``kl_approx_max``), all floats.
        """
        n = int(action.shape[0])
        sums: dict[str, torch.Tensor] = {}
        epochs: dict[str, list[float]] = {"kl_approx": [], "clip_fraction": [], "ESS": []}
        count = 0
        for _ in range(num_epochs):
            perm = torch.randperm(n, generator=generator).to(action.device)
            cols = [t[perm] for t in (*inputs, action, prev_log_prob, advantage, value_target)]
            for lo in range(0, n, minibatch_size):
                mb = [c[lo : lo + minibatch_size] for c in cols]
                out = self.losses(mb[: len(inputs)], *mb[len(inputs) :])
                total = sum(out.values())
                self.optim.zero_grad(set_to_none=True)
                total.backward()
                nn.utils.clip_grad_norm_(self.params, self.max_grad_norm, foreach=self._foreach)
                self.optim.step()
                for k, v in out.items():
                    sums[k] = sums[k] + v.detach() if k in sums else v.detach()
                count += 1
            with torch.no_grad():
                diag = epoch_diagnostics(self.log_prob(inputs, action), prev_log_prob, self.clip_epsilon)
            for k, v in diag.items():
                epochs[k].append(v)
        stats: dict[str, float] = {k: float(v) / max(count, 1) for k, v in sums.items()}
        stats.update({k: v[-1] if v else math.nan for k, v in epochs.items()})
        stats["kl_approx_max"] = max(epochs["kl_approx"]) if epochs["kl_approx"] else math.nan
        return stats
