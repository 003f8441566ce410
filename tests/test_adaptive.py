"""Adaptive sampling: the time-indexed sampler generates P(tau | theta) of Eq. (6) exactly."""

from __future__ import annotations

import itertools
import math

import torch

from reirl_torch.adaptive import TimeIndexedPolicy, mixture_log_weights, reirl_trajectory_policy
from reirl_torch.envs.model import TabularModel


def _tiny_model(seed=0):
    g = torch.Generator().manual_seed(seed)
    S, A, K = 3, 2, 2
    prob = torch.softmax(torch.randn(S, A, K, generator=g, dtype=torch.float64), -1)
    return TabularModel(
        next_state=torch.randint(S, (S, A, K), generator=g),
        prob=prob,
        feature_index=torch.arange(S * A * K).view(S, A, K),
        feature_table=torch.randn(S * A * K, 2, generator=g, dtype=torch.float64),
        true_theta=torch.tensor([1.0, -0.5], dtype=torch.float64),
        initial=torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64),
        gamma=0.8,
    )


def test_sampler_matches_the_action_conditionals_of_eq6():
    """pi_t(a | s) = P(a_t = a | s_t = s, any history) under P(tau | theta) of Eq. (6), by enumeration.

    (A policy cannot reproduce P's tilt of d_0 and of the outcome probabilities, so this M-projection
    onto policies is the best a sampler can do.)
    """
    m = _tiny_model()
    H, S, A, K = 3, 3, 2, 2
    r = m.outcome_reward(torch.tensor([1.3, -0.7], dtype=torch.float64))
    log_pi = reirl_trajectory_policy(m, r, H)
    weight = {}  # (s0, a0, k0, a1, k1, a2, k2) -> unnormalized P
    for s0 in range(S):
        for acts in itertools.product(range(A), repeat=H):
            for outs in itertools.product(range(K), repeat=H):
                s, lq = s0, math.log(m.initial[s0])
                for t in range(H):
                    a, k = acts[t], outs[t]
                    lq += math.log(0.5) + math.log(m.prob[s, a, k]) + m.gamma**t * r[s, a, k].item()
                    s = m.next_state[s, a, k].item()
                weight[(s0, acts, outs)] = math.exp(lq)
    checked = 0
    for t in range(2):
        prefixes = {}
        for (s0, acts, outs), w in weight.items():
            s = s0
            for u in range(t):
                s = m.next_state[s, acts[u], outs[u]].item()
            key = (s0, acts[:t], outs[:t])
            prefixes.setdefault(key, [s, torch.zeros(A, dtype=torch.float64)])[1][acts[t]] += w
        for s_t, mass in prefixes.values():
            torch.testing.assert_close(mass / mass.sum(), log_pi[t, s_t].exp(), rtol=1e-10, atol=1e-12)
            checked += 1
    assert checked == S + S * A * K


def test_time_indexed_policy_log_probs_and_mixture_weights():
    m = _tiny_model(1)
    log_pi = reirl_trajectory_policy(m, m.outcome_reward(), 4)
    from tensordict import TensorDict

    pol = TimeIndexedPolicy(log_pi, seed=0)
    td = TensorDict({"state": torch.tensor([0, 1, 2, 1]), "step_count": torch.tensor([0, 1, 3, 9])}, [4])
    pol(td)
    torch.testing.assert_close(td["sampling_log_prob"].double(), pol.log_prob_td(td).double(), rtol=1e-6, atol=1e-6)
    # one batch from U only: weights are U/U = 1
    state = torch.randint(3, (5, 4))
    action = torch.randint(2, (5, 4))
    step = torch.arange(4).expand(5, 4)
    mask = torch.ones(5, 4, dtype=torch.bool)
    log_u = torch.full((3, 2), math.log(0.5))
    torch.testing.assert_close(mixture_log_weights(state, action, step, mask, [log_u], [5], log_u), torch.zeros(5, dtype=torch.float64))
    # two policies: w = U / (0.5 U + 0.5 pi)
    lw = mixture_log_weights(state, action, step, mask, [log_u, log_pi], [5, 5], log_u)
    lpi = log_pi[step, state, action].sum(-1)
    expected = 4 * math.log(0.5) - torch.log(0.5 * 0.5**4 + 0.5 * lpi.exp())
    torch.testing.assert_close(lw, expected)
