"""Planning on sparse tabular models against dense brute force on small MDPs."""

from __future__ import annotations

import itertools

import pytest
import torch

from reirl_torch.envs import TabularModel, make_gridworld_model, make_racetrack_model
from reirl_torch.planning import (
    backup,
    policy_evaluation,
    soft_value_iteration,
    state_visitation,
    value_iteration,
)


def _random_mdp(S=5, A=3, K=3, seed=0, gamma=0.9) -> TabularModel:
    g = torch.Generator().manual_seed(seed)
    prob = torch.rand(S, A, K, generator=g)
    prob[..., -1] = 0.0  # one padded outcome
    prob = prob / prob.sum(-1, keepdim=True)
    ns = torch.randint(S, (S, A, K), generator=g)
    F = 4
    return TabularModel(
        next_state=ns, prob=prob, feature_index=torch.randint(F, (S, A, K), generator=g),
        feature_table=torch.randn(F, 2, generator=g), true_theta=torch.tensor([1.0, -0.5]),
        initial=torch.softmax(torch.randn(S, generator=g), 0), gamma=gamma,
    )


def _dense(m: TabularModel):
    S, A, K = m.next_state.shape
    P = torch.zeros(S, A, S, dtype=torch.float64)
    P.scatter_add_(2, m.next_state, m.prob.double())
    return P, m.expected_reward().double()


def test_backup_matches_dense():
    m = _random_mdp()
    P, _ = _dense(m)
    v = torch.randn(m.num_states, dtype=torch.float64)
    assert torch.allclose(backup(m, v), P @ v)
    vb = torch.randn(3, m.num_states, dtype=torch.float64)
    assert torch.allclose(backup(m, vb), torch.einsum("sat,bt->bsa", P, vb))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_value_iteration_vs_brute_force(seed):
    m = _random_mdp(seed=seed)
    P, R = _dense(m)
    S, A = R.shape
    best = None
    for acts in itertools.product(range(A), repeat=S):  # all 3^5 deterministic policies
        idx = torch.tensor(acts)
        Ppi, Rpi = P[torch.arange(S), idx], R[torch.arange(S), idx]
        v = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - m.gamma * Ppi, Rpi)
        best = v if best is None else torch.maximum(best, v)
    res = value_iteration(m, tol=1e-12)
    assert torch.allclose(res.v, best, atol=1e-9)
    assert torch.allclose(res.q, R + m.gamma * P @ res.v, atol=1e-9)
    assert torch.equal(res.policy, res.q.argmax(-1)) and res.iterations > 1


def test_value_iteration_reward_forms_agree():
    m = _random_mdp()
    a = value_iteration(m)
    b = value_iteration(m, m.expected_reward())
    c = value_iteration(m, m.outcome_reward())
    assert torch.allclose(a.v, b.v) and torch.allclose(a.v, c.v)
    with pytest.raises(ValueError, match="reward"):
        value_iteration(m, torch.zeros(2, 2))


@pytest.mark.parametrize("stochastic", [False, True])
def test_policy_evaluation_vs_linear_solve(stochastic):
    m = _random_mdp(seed=3)
    P, R = _dense(m)
    S, A = R.shape
    if stochastic:
        pi = torch.softmax(torch.randn(S, A), -1).double()
    else:
        pi = torch.nn.functional.one_hot(torch.randint(A, (S,)), A).double()
    Ppi = torch.einsum("sa,sat->st", pi, P)
    v_ref = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - m.gamma * Ppi, (pi * R).sum(-1))
    arg = pi if stochastic else pi.argmax(-1)
    assert torch.allclose(policy_evaluation(m, arg), v_ref, atol=1e-8)


def test_policy_evaluation_of_optimal_policy_is_optimal_value():
    m = make_gridworld_model(size=8)
    res = value_iteration(m, tol=1e-10)
    assert torch.allclose(policy_evaluation(m, res.policy), res.v, atol=1e-6)


def test_soft_value_iteration_discounted_fixed_point():
    m = _random_mdp(seed=4)
    P, R = _dense(m)
    r = soft_value_iteration(m, R, tol=1e-12)
    assert torch.allclose(r.q, R + m.gamma * P @ r.v, atol=1e-9)
    assert torch.allclose(r.v, torch.logsumexp(r.q, -1))
    assert torch.allclose(r.log_policy.exp().sum(-1), torch.ones(m.num_states, dtype=torch.float64))
    # soft value upper-bounds the hard one, and both agree at low temperature
    assert (r.v >= value_iteration(m, R).v - 1e-9).all()
    cold = soft_value_iteration(m, 1000 * R, tol=1e-9)
    assert torch.allclose(cold.v / 1000, value_iteration(m, R).v, atol=1e-2)


def test_soft_value_iteration_finite_horizon():
    m = _random_mdp(seed=5)
    P, R = _dense(m)
    H = 6
    for gamma in (1.0, 0.9):
        r = soft_value_iteration(m, R, horizon=H, gamma=gamma)
        assert r.q.shape == (H, 5, 3) and r.v.shape == (H + 1, 5)
        assert torch.all(r.v[H] == 0)
        for t in range(H):
            assert torch.allclose(r.q[t], R + gamma * P @ r.v[t + 1])
        assert torch.allclose(r.log_policy.exp().sum(-1), torch.ones(H, 5, dtype=torch.float64))
    # horizon 1: q = R
    assert torch.allclose(soft_value_iteration(m, R, horizon=1).q[0], R)


def test_state_visitation_forward_pass():
    m = _random_mdp(seed=6)
    P, R = _dense(m)
    H = 7
    lp = soft_value_iteration(m, R, horizon=H).log_policy
    D = state_visitation(m, lp, H)
    assert D.shape == (H, 5)
    assert torch.allclose(D.sum(-1), torch.ones(H, dtype=D.dtype))
    d = m.initial.double()
    for t in range(H):
        assert torch.allclose(D[t], d, atol=1e-12)
        d = torch.einsum("s,sa,sat->t", d, lp[t].exp(), P)
    # stationary policy and custom initial state
    D2 = state_visitation(m, torch.full((5, 3), -torch.log(torch.tensor(3.0))), 4, initial=torch.eye(5)[2])
    assert D2[0, 2] == 1 and torch.allclose(D2.sum(-1), torch.ones(4, dtype=D2.dtype))


def test_value_iteration_racetrack_sane():
    # speed is a benchmark (benchmarks/bench_tabular.py, target 0.5 s), not a timed test
    m = make_racetrack_model()
    res = value_iteration(m, tol=1e-8)
    start = m.initial > 0
    assert (res.v[start] > 0).all()  # the finish is reachable with positive discounted value
