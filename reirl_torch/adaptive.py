"""Adaptive sampling (beyond the paper): sample closer to the RE-IRL distribution P(tau | theta).

Two kinds of rounds, both kept and weighted as a mixture of every sampling policy used (as guided cost
learning does), ``ln w(tau) = ln U(tau) - ln sum_m (N_m / N) pi_m(tau)``:

* **tabular** (below): the policy with the action conditionals of P(tau | theta), exactly, from the model;
* **model-free** (:func:`model_free_round`, any env): a policy trained on the current learned reward
  theta . f by a registered *round trainer* (PPO by default, ``reirl_torch.ppo``). The DataModule keeps
  ln pi_m(tau_j) of every stored trajectory under every round's policy (an ``[M, N]`` table, extended
  by one row and one column block per round), and each round policy's plain state (config + weights) so
  that a resumed fit rebuilds it and restores the rounds exactly.

The best proposal for the importance-sampled ln Z(theta) of section 4.3 is P(tau | theta) of Eq. (6):
its weights ``U(tau) exp(theta . f^tau) / pi(tau)`` are then constant. A policy cannot reproduce P
exactly (P also tilts d_0 and the outcome probabilities of the dynamics), but on a tabular model the
policy whose action conditionals are P's, ``pi_t(a | s) = P(a_t = a | s_t = s)`` (the M-projection of P
onto policies, mass-covering, for a fixed horizon H and discounted counts) is time-indexed:

    V_H(s) = 0
    pi_t(a | s) ∝ U(a | s) sum_k p(s'_k | s, a) exp(gamma^t r(s, a, s'_k) + V_{t+1}(s'_k))
    V_t(s) = ln sum_a U(a | s) sum_k p(s'_k | s, a) exp(gamma^t r(s, a, s'_k) + V_{t+1}(s'_k))

(a backward logsumexp recursion; note ``gamma^t`` multiplies the reward, not V, because f^tau is a
discounted sum). Sampling it needs the model, so this is an option for tabular tasks only. All past
batches are kept and weighted as a mixture of every sampling policy used (as guided cost learning does):
``w(tau) = U(tau) / sum_m (N_m / N) pi_m(tau)``.

Example:
    >>> import torch
    >>> from reirl_torch.envs import make_gridworld_model
    >>> m = make_gridworld_model(size=4)
    >>> log_pi = reirl_trajectory_policy(m, m.outcome_reward(), horizon=6)
    >>> log_pi.shape, bool(torch.allclose(log_pi.exp().sum(-1), torch.ones(6, 16, dtype=torch.float64)))
    (torch.Size([6, 16, 4]), True)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.rounds import _ROUND_TRAINERS, RoundTrainer, _trainer, register_round_trainer, round_trainers  # noqa: F401  (re-exported)

__all__ = [
    "reirl_trajectory_policy",
    "TimeIndexedPolicy",
    "mixture_log_weights",
    "mixture_of_rounds",
    "RoundTrainer",
    "register_round_trainer",
    "round_trainers",
    "exact_model_round",
    "model_free_round",
    "rebuild_round_policy",
    "ppo_round_actor",
]


def reirl_trajectory_policy(
    model: TabularModel,
    outcome_reward: torch.Tensor,
    horizon: int,
    gamma: float | None = None,
    baseline_log_probs: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[H, S, A]`` log-policy with the action conditionals of P(tau | theta), Eq. (6).

    Args:
        model: the tabular model (dynamics D).
        outcome_reward: ``[S, A, K]`` per-outcome learned reward theta . f(s, a, s'_k).
        horizon: H, the length of the trajectories whose discounted counts define P.
        gamma: discount of the counts (default ``model.gamma``).
        baseline_log_probs: ``[S, A]`` ln U(a | s) (default uniform).
    """
    gamma = model.gamma if gamma is None else float(gamma)
    S, A, K = model.next_state.shape
    if outcome_reward.shape != (S, A, K):
        raise ValueError(f"outcome_reward must be [S, A, K] = {(S, A, K)}, got {tuple(outcome_reward.shape)}.")
    r = outcome_reward.to(torch.float64)
    log_p = model.prob.to(torch.float64).log()  # -inf on padded outcomes
    log_u = torch.full((S, A), -math.log(A), dtype=torch.float64) if baseline_log_probs is None else baseline_log_probs.to(torch.float64)
    v = torch.zeros(S, dtype=torch.float64)
    out = torch.empty(horizon, S, A, dtype=torch.float64)
    for t in range(horizon - 1, -1, -1):
        q = torch.logsumexp(log_p + (gamma**t) * r + v[model.next_state], -1) + log_u  # [S, A]
        v = torch.logsumexp(q, -1)
        out[t] = q - v[:, None]
    return out


class TimeIndexedPolicy(TensorDictModuleBase):
    """Samples ``a ~ pi_t(. | s)`` from a ``[H, S, A]`` log-policy, reading ``keys.STATE`` and ``keys.STEP_COUNT``.

    Writes ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``. Steps at or past H use the last table.
    """

    def __init__(self, log_policy: torch.Tensor, seed: int | None = None) -> None:
        super().__init__()
        if log_policy.ndim != 3:
            raise ValueError(f"log_policy must be [H, S, A], got {tuple(log_policy.shape)}.")
        self.in_keys = [keys.STATE, keys.STEP_COUNT]
        self.out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]
        self.register_buffer("log_policy", log_policy.to(torch.float64))
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(int(seed))

    def _t(self, step: torch.Tensor) -> torch.Tensor:
        return step.clamp(0, self.log_policy.shape[0] - 1)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        s, t = td.get(keys.STATE), self._t(td.get(keys.STEP_COUNT))
        logits = self.log_policy[t.reshape(-1), s.reshape(-1)]
        a = torch.multinomial(logits.exp(), 1, generator=self.generator).squeeze(-1)
        td.set(keys.ACTION, a.view(s.shape))
        td.set(keys.SAMPLING_LOG_PROB, logits.gather(-1, a[:, None]).squeeze(-1).view(s.shape).to(torch.float32))
        return td

    def log_prob_td(self, td: TensorDictBase) -> torch.Tensor:
        """ln pi_t(a_t | s_t) of the recorded actions."""
        return self.log_policy[self._t(td.get(keys.STEP_COUNT)), td.get(keys.STATE), td.get(keys.ACTION)]


def mixture_log_weights(
    state: torch.Tensor,
    action: torch.Tensor,
    step: torch.Tensor,
    mask: torch.Tensor,
    log_policies: list[torch.Tensor],
    batch_sizes: list[int],
    baseline_log_probs: torch.Tensor,
) -> torch.Tensor:
    """``[N]`` ln U(tau) - ln sum_m (N_m / N) pi_m(tau) for trajectories ``[N, T]``.

    Args:
        state, action, step, mask: ``[N, T]`` recorded trajectories.
        log_policies: per sampling round, an ``[H, S, A]`` (time-indexed) or ``[S, A]`` log-policy.
        batch_sizes: N_m, trajectories drawn from each.
        baseline_log_probs: ``[S, A]`` ln U(a | s).
    """
    m = mask.to(torch.float64)
    log_u = (baseline_log_probs.to(torch.float64)[state, action] * m).sum(-1)
    terms = []
    for lp in log_policies:
        lp = lp.to(torch.float64)
        per_step = lp[step.clamp(max=lp.shape[0] - 1), state, action] if lp.ndim == 3 else lp[state, action]
        terms.append(torch.where(mask, per_step, torch.zeros((), dtype=torch.float64)).sum(-1))
    sizes = torch.tensor(batch_sizes, dtype=torch.float64)
    log_mix = torch.logsumexp(torch.stack(terms) + (sizes / sizes.sum()).log().unsqueeze(-1), 0)
    return log_u - log_mix


def mixture_of_rounds(baseline_log_probs: torch.Tensor, round_log_probs: torch.Tensor, round_sizes: list[int]) -> torch.Tensor:
    """``[N]`` ``ln U(tau_j) - ln sum_m (N_m / N) pi_m(tau_j)`` from per-trajectory log-probabilities.

    Args:
        baseline_log_probs: ``[N]`` ln U(tau_j) = sum_t ln U(a_t|s_t).
        round_log_probs: ``[M, N]`` ln pi_m(tau_j) = sum_t ln pi_m(a_t|s_t) under every round's policy.
        round_sizes: N_m (sum N).

    Example:
        >>> lw = mixture_of_rounds(torch.zeros(3), torch.zeros(2, 3), [1, 2])  # pi_m = U
        >>> lw.abs().max().item() < 1e-12
        True
    """
    M, N = round_log_probs.shape
    if len(round_sizes) != M or sum(round_sizes) != N or baseline_log_probs.shape != (N,):
        raise ValueError(
            f"mixture_of_rounds: round_log_probs {tuple(round_log_probs.shape)}, round_sizes {round_sizes} and "
            f"baseline_log_probs {tuple(baseline_log_probs.shape)} disagree (need [M, N], M sizes summing to N, [N])."
        )
    sizes = torch.tensor(round_sizes, dtype=torch.float64)
    log_mix = torch.logsumexp(round_log_probs.to(torch.float64) + (sizes / sizes.sum()).log().unsqueeze(-1), 0)
    return baseline_log_probs.to(torch.float64) - log_mix


def exact_model_round(module: Any, dm: Any) -> Any:
    """One adaptive round on an env with an exact model (the paper's tabular setting): the policy with the
    action conditionals of P(tau | theta) for the module's current reward (:func:`reirl_trajectory_policy`),
    ``dm.resample_size`` trajectories under it added to ``dm`` with their ``[H, S, A]`` log-policy table;
    round m is seeded with ``seed + 1000 m``."""
    from reirl_torch.rewards import outcome_reward_table
    from reirl_torch.seeding import global_seed as _global_seed

    model = dm.model
    reward = outcome_reward_table(model, module.feature_map, module.theta)
    log_pi = reirl_trajectory_policy(model, reward, dm.sample_horizon, gamma=module.loss.gamma)  # [H, S, A]
    seed = _global_seed(dm.seed) + 1000 * (len(dm.sampled) + 1)
    return dm.add_samples(TimeIndexedPolicy(log_pi), log_pi, dm.resample_size, seed=seed)


def model_free_round(module: Any, dm: Any) -> Any:
    """One adaptive round on any env: train a policy on the module's current reward, collect
    ``dm.resample_size`` trajectories under it and add them to ``dm`` (mixture weights updated).

    The trainer is ``dm.round_trainer`` (a registered name), with ``dm.round_kwargs``; round m is seeded
    with ``seed + 1000 m`` (as the tabular rounds).
    """
    from reirl_torch.seeding import global_seed as _global_seed

    name = dm.round_trainer
    trainer = _trainer(name)
    m = len(dm.sampled)
    seed = _global_seed(dm.seed) + 1000 * m
    reward = module.reward()
    previous = dm.round_states[-1] if m > 1 else None
    policy, state = trainer.train(dm.env_fn, reward, seed=seed, previous=previous, **dict(dm.round_kwargs or {}))
    state = {"trainer": name, "round_seed": seed, **state}
    return dm.add_round(policy, dm.resample_size, seed=seed + 1, state=state)


def rebuild_round_policy(dm: Any, state: dict) -> Any:
    """The policy of a stored round, rebuilt from its plain state (resume)."""
    name = state.get("trainer")
    if name is None:
        raise ValueError(f"a stored adaptive round has no 'trainer' in its state (keys {sorted(state)}); the checkpoint is not from model_free_round.")
    return _trainer(name).rebuild(state, dm.probe_env())


# ---------------------------------------------------------------- the default model-free round trainer: PPO
def _ppo_config_dict(config: Any) -> dict:
    from dataclasses import asdict

    d = asdict(config)
    d["hidden"] = list(d["hidden"])
    return d


def _ppo_actor(config: dict, log_prob_key: str) -> Any:
    from reirl_torch.ppo.networks import PolicyConfig, build_actor_critic

    cfg = dict(config)
    cfg["hidden"] = tuple(cfg["hidden"])
    cfg["log_prob_key"] = log_prob_key
    actor, _ = build_actor_critic(PolicyConfig(**cfg))
    return actor


def ppo_round_train(
    env_fn: Callable[[int], Any],
    reward: Any,
    *,
    seed: int,
    previous: dict | None,
    total_frames: int = 20_000,
    num_envs: int = 8,
    warm_start: bool = True,
    init_policy: str | None = None,
    **ppo_kwargs: Any,
) -> tuple[Any, dict]:
    """PPO (``reirl_torch.ppo.train_ppo``) on the current learned reward; the "ppo" round trainer.

    Warm-started from the previous round's actor when ``warm_start`` (the critic is fresh); the first
    round starts from ``init_policy`` (a :func:`reirl_torch.ppo.save_policy` file, e.g. a behaviour-cloned
    actor) when given, else from a fresh actor. The returned sampling policy is the trained actor writing
    ``keys.SAMPLING_LOG_PROB``; its state is the actor's :class:`reirl_torch.ppo.PolicyConfig` (plain
    dict), weights and the env steps PPO used (``frames``: an adaptive fit's env-step budget counts them).
    """
    try:
        from reirl_torch.ppo.evaluate import load_policy
        from reirl_torch.ppo.loop import train_ppo
        from reirl_torch.resources import resolve_path
    except ImportError as e:  # pragma: no cover - reirl_torch.ppo provides it
        raise ImportError(f"the 'ppo' round trainer needs reirl_torch.ppo.train_ppo: {e}") from e
    actor0 = None
    if previous is not None and warm_start:
        actor0 = ppo_round_actor(previous)
    elif previous is None and init_policy is not None:
        actor0, _ = load_policy(resolve_path(init_policy, "init_policy"), log_prob_key=keys.PPO_LOG_PROB)
    result = train_ppo(env_fn(int(num_envs))(), reward, total_frames=int(total_frames), seed=int(seed), actor=actor0, **ppo_kwargs)
    config = _ppo_config_dict(result.actor.policy_config)
    weights = {k: v.detach().clone() for k, v in result.actor.state_dict().items()}
    state = {"config": config, "weights": weights, "frames": int(result.frames)}
    return ppo_round_rebuild(state, None), state


def ppo_round_actor(state: dict) -> Any:
    """A trainable PPO actor (writing ``keys.PPO_LOG_PROB``) with a stored "ppo" round's weights: the warm
    start of the next round, or of a final ``reirl_torch.ppo.train_ppo(actor=...)`` after the rounds."""
    actor = _ppo_actor(state["config"], keys.PPO_LOG_PROB)
    actor.load_state_dict(state["weights"])
    return actor


def ppo_round_rebuild(state: dict, env: Any) -> Any:
    """The sampling actor of a stored "ppo" round (its config and weights)."""
    actor = _ppo_actor(state["config"], keys.SAMPLING_LOG_PROB)
    actor.load_state_dict(state["weights"])
    return actor


register_round_trainer("ppo", ppo_round_train, ppo_round_rebuild)
