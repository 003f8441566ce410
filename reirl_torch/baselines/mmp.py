"""Naive model-free Maximum Margin Planning (Ratliff et al. 2006), the paper's second baseline (section 5).

Subgradient descent on the (optionally loss-augmented) structured margin objective::

    c(theta) = max_pi [theta . mu(pi) + loss_scale * l . d_pi] - theta . mu_E + l2/2 |theta|^2
    theta <- theta - step_size / sqrt(i + 1) * (mu(pi_i) - mu_E + l2 theta)

where ``mu`` are discounted feature counts ``sum_t gamma^t f_t`` (section 2) over ``horizon`` steps,
``mu_E`` the demonstrations' mean counts and ``pi_i`` the near-optimal policy for the current reward.
As in the paper's "naive model-free adaptation", ``pi_i`` comes from SARSA run from scratch on
``num_trials`` fresh trials of the env (the x-axis of Figure 2 for MMP), and ``mu(pi_i)`` is estimated
from ``num_trials`` rollouts of its greedy policy: each subgradient step costs ``2 * num_trials``
trajectories. Nothing here reads the transition model: the env is only reset and stepped; the reward
of a step is ``theta . feature_table[("next", FEATURE_INDEX)]`` (the known feature function).

SARSA is batched over ``num_envs`` envs stepped in parallel: every env updates the one shared ``Q``
table; updates of the same ``(s, a)`` in one step are averaged (``index_add`` of TD errors and counts).

Loss augmentation (Ratliff et al. 2006; on by default, ``loss_scale=1``): ``l(s, a) = 1`` for every
state-action not in the demonstrations, 0 on demonstrated pairs, added to SARSA's reward in the
subgradient steps (the Hamming-style loss on state-action visitation, unscaled: it is the margin the
method asks for, no extra constant). ``loss_scale=0`` turns it off.

Two readings of "MMP's policy" (section 5): :meth:`MMP.fit` returns the reward theta, which the
reproduction plans with the TRUE model (``mmp``: what section 5 says it does for every learned reward);
:meth:`MMP.sarsa_policy` is what a model-free user gets: SARSA on ``num_trials`` fresh trials for the
final theta (no loss augmentation: it is the deployed policy, not a subgradient step), greedy
(``mmp_sarsa``).

Example:
    >>> from reirl_torch.baselines import MMP
    >>> mmp = MMP(model, demos, num_trials=100)    # doctest: +SKIP
    >>> theta = mmp.fit()                          # doctest: +SKIP
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.tabular import TabularEnv

__all__ = ["MMP"]


class MMP:
    """Model-free MMP with SARSA in the inner loop (see the module docstring).

    Args:
        env_or_model: a :class:`TabularEnv` (its model is used only to build batched copies of the same
            simulator) or a :class:`TabularModel` to simulate.
        demonstrations: expert Trajectories with ``("next", FEATURE_INDEX)`` (and MASK).
        num_trials: N, SARSA trials per subgradient step (also the rollouts estimating ``mu(pi)``).
        horizon: trial length (default: the demonstrations' T).
        num_steps: subgradient steps.
        step_size: initial step size (decays as ``1/sqrt(i+1)``).
        l2: regularization weight.
        loss_scale: weight of Ratliff et al.'s loss augmentation (default 1; 0 disables it).
        num_envs: SARSA envs stepped in parallel (B).
        sarsa_lr: SARSA learning rate alpha.
        sarsa_epsilon: epsilon of the epsilon-greedy behaviour policy.
        gamma: discount (default ``model.gamma``).
        seed: seed of the envs and of the behaviour policy.
    """

    def __init__(
        self,
        env_or_model: TabularEnv | TabularModel,
        demonstrations: Any,
        *,
        num_trials: int,
        horizon: int | None = None,
        num_steps: int = 10,
        step_size: float = 1.0,
        l2: float = 0.0,
        loss_scale: float = 1.0,
        num_envs: int = 32,
        sarsa_lr: float = 0.5,
        sarsa_epsilon: float = 0.1,
        gamma: float | None = None,
        seed: int = 0,
    ) -> None:
        if num_trials < 1:
            raise ValueError(f"num_trials must be >= 1, got {num_trials}")
        model = env_or_model.model if hasattr(env_or_model, "model") else env_or_model
        td = getattr(demonstrations, "td", demonstrations)
        if not isinstance(td, TensorDictBase):
            raise TypeError(f"demonstrations must be Trajectories or a TensorDict, got {type(demonstrations).__name__}")
        self.num_trials = int(num_trials)
        self.horizon = int(horizon if horizon is not None else td.batch_size[1])
        self.num_steps = int(num_steps)
        self.step_size = float(step_size)
        self.l2 = float(l2)
        self.loss_scale = float(loss_scale)
        self.num_envs = int(min(num_envs, num_trials))
        self.sarsa_lr = float(sarsa_lr)
        self.sarsa_epsilon = float(sarsa_epsilon)
        self.gamma = float(model.gamma if gamma is None else gamma)
        self.S, self.A = model.num_states, model.num_actions
        self.feature_table = model.feature_table.to(torch.float64)  # the known feature function
        self.seed = int(seed)
        self._rng = torch.Generator().manual_seed(self.seed)
        # the only use of the simulator: two batched copies of the env (SARSA's B envs, N evaluation envs);
        # the learner keeps no reference to the model's dynamics
        self._envs: dict[int, TabularEnv] = {
            b: TabularEnv(model, batch_size=[b], seed=self.seed + b) for b in {self.num_envs, self.num_trials}
        }
        mask = td.get(keys.MASK).bool() if keys.MASK in td.keys() else torch.ones(td.batch_size, dtype=torch.bool)
        fidx = td.get((keys.NEXT, keys.FEATURE_INDEX))
        feats = self.feature_table[fidx.clamp_min(0)] * mask[..., None]
        disc = self.gamma ** torch.arange(feats.shape[1], dtype=torch.float64)
        self.expert_counts = torch.einsum("t,ntk->k", disc, feats) / feats.shape[0]
        demo_sa = td.get(keys.STATE)[mask].long() * self.A + td.get(keys.ACTION)[mask].long().reshape(-1)
        loss = torch.ones(self.S * self.A, dtype=torch.float64)
        loss[demo_sa] = 0.0
        self.loss = loss.view(self.S, self.A)
        self.env_steps = 0
        self.history: list[dict] = []

    # ------------------------------------------------------------------ env access
    def _env(self, batch: int) -> TabularEnv:
        return self._envs[batch]

    def _greedy(self, q: torch.Tensor, s: torch.Tensor, epsilon: float) -> torch.Tensor:
        qs = q[s]
        a = (qs + 1e-9 * torch.rand(qs.shape, generator=self._rng, dtype=qs.dtype)).argmax(-1)  # random ties
        if epsilon > 0:
            explore = torch.rand(s.shape, generator=self._rng) < epsilon
            rand = torch.randint(self.A, s.shape, generator=self._rng)
            a = torch.where(explore, rand, a)
        return a

    # ------------------------------------------------------------------ inner loop
    def sarsa(self, theta: torch.Tensor, *, augment: bool = True) -> torch.Tensor:
        """Batched SARSA(0) on ``num_trials`` fresh trials for reward ``theta . f (+ loss)``; returns Q ``[S, A]``.

        ``augment=False`` drops the loss augmentation (used by :meth:`sarsa_policy`)."""
        S, A, H, B = self.S, self.A, self.horizon, self.num_envs
        row_reward = self.feature_table @ theta.to(torch.float64)
        aug = (self.loss_scale if augment else 0.0) * self.loss.reshape(-1)
        q = torch.zeros(S * A, dtype=torch.float64)
        env = self._env(B)
        remaining = self.num_trials
        while remaining > 0:
            active = (torch.arange(B) < remaining).to(torch.float64)
            remaining -= B
            td = env.reset()
            s = td.get(keys.STATE)
            a = self._greedy(q.view(S, A), s, self.sarsa_epsilon)
            for _ in range(H):
                td.set(keys.ACTION, a)
                nxt = env.step(td).get(keys.NEXT)
                s2, fi = nxt.get(keys.STATE), nxt.get(keys.FEATURE_INDEX)
                a2 = self._greedy(q.view(S, A), s2, self.sarsa_epsilon)
                sa, sa2 = s * A + a, s2 * A + a2
                delta = (row_reward[fi] + aug[sa] + self.gamma * q[sa2] - q[sa]) * active
                total = torch.zeros(S * A, dtype=torch.float64).index_add_(0, sa, delta)
                count = torch.zeros(S * A, dtype=torch.float64).index_add_(0, sa, active)
                q.add_(self.sarsa_lr * total / count.clamp_min(1.0))
                td, s, a = nxt, s2, a2
            self.env_steps += H * int(active.sum().item())
        return q.view(S, A)

    def feature_expectations(self, actions: torch.Tensor) -> torch.Tensor:
        """``mu(pi)``: mean discounted feature counts of ``num_trials`` rollouts of deterministic ``actions [S]``."""
        n = self.num_trials
        env = self._env(n)
        td = env.reset()
        counts = torch.zeros(n, self.feature_table.shape[1], dtype=torch.float64)
        for t in range(self.horizon):
            td.set(keys.ACTION, actions[td.get(keys.STATE)])
            nxt = env.step(td).get(keys.NEXT)
            counts.add_(self.feature_table[nxt.get(keys.FEATURE_INDEX)], alpha=self.gamma**t)
            td = nxt
        self.env_steps += n * self.horizon
        return counts.mean(0)

    def subgradient(self, theta: torch.Tensor) -> torch.Tensor:
        """Subgradient of c(theta) (descent direction is its negative): ``mu(pi_theta) - mu_E + l2 theta``."""
        q = self.sarsa(theta)
        mu = self.feature_expectations(q.argmax(-1))
        return mu - self.expert_counts + self.l2 * theta.to(torch.float64)

    def fit(self, theta0: torch.Tensor | None = None) -> torch.Tensor:
        """Run ``num_steps`` subgradient steps from ``theta0`` (default 0); returns the final ``[k]`` theta."""
        k = self.feature_table.shape[1]
        theta = torch.zeros(k, dtype=torch.float64) if theta0 is None else theta0.detach().to(torch.float64).clone()
        for i in range(self.num_steps):
            g = self.subgradient(theta)
            theta = theta - self.step_size / math.sqrt(i + 1) * g
            self.history.append({"step": i, "theta": theta.tolist(), "subgradient_norm": float(g.norm())})
        self.theta = theta.to(torch.float32)
        return self.theta

    def sarsa_policy(self, theta: torch.Tensor | None = None) -> torch.Tensor:
        """``[S]`` greedy actions of SARSA run on ``num_trials`` fresh trials for reward ``theta . f``
        (default: the fitted theta; no loss augmentation): MMP's own policy, as a model-free user gets it.

        Raises:
            RuntimeError: when called before :meth:`fit` without a theta.
        """
        if theta is None:
            if not hasattr(self, "theta"):
                raise RuntimeError("MMP.sarsa_policy: call fit() first or pass theta")
            theta = self.theta
        q = self.sarsa(torch.as_tensor(theta, dtype=torch.float64), augment=False)
        return q.argmax(-1)
