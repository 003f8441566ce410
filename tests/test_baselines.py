"""Baselines of section 5 (MaxEnt, MMP, k-NN) on small hand-built MDPs."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from _baseline_helpers import greedy_policy, onehot_policy, policy_value, sample, small_gridworld
from reirl_torch.baselines import MMP, KNNPolicy, MaxEntIRL, learn_model
from reirl_torch.baselines.knn import knn_votes
from reirl_torch.baselines.maxent import learn_count_model, learn_success_model
from reirl_torch.envs.model import TabularModel


def tiny_mdp(deterministic: bool) -> TabularModel:
    """3 states, 2 actions, 2 outcomes; features on transitions (4 feature rows, k = 2)."""
    g = torch.Generator().manual_seed(3)
    S, A, K = 3, 2, 2
    next_state = torch.randint(0, S, (S, A, K), generator=g)
    if deterministic:
        prob = torch.tensor([1.0, 0.0]).expand(S, A, K).clone().double()
    else:
        p = torch.rand(S, A, 1, generator=g, dtype=torch.float64) * 0.8 + 0.1
        prob = torch.cat([p, 1 - p], -1)
    feature_index = torch.randint(0, 4, (S, A, K), generator=g)
    feature_table = torch.rand(4, 2, generator=g, dtype=torch.float64)
    return TabularModel(next_state=next_state, prob=prob, feature_index=feature_index,
                        feature_table=feature_table, true_theta=torch.tensor([1.0, -1.0], dtype=torch.float64),
                        initial=torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64), gamma=0.9)


def _demos_for(model: TabularModel, H: int, n: int = 6, seed: int = 0):
    return sample(model, torch.full((model.num_states, model.num_actions), 0.5, dtype=torch.float64), n, H, seed)


def _enumerate(model: TabularModel, H: int, log_policy=None, theta=None):
    """All trajectories (s_0, a_0, k_0, ..., a_{H-1}, k_{H-1}): yields (states, actions, outcomes, prob)."""
    S, A, K = model.next_state.shape
    for s0 in range(S):
        for choice in itertools.product(range(A), range(K), repeat=H):
            acts, outs = choice[0::2], choice[1::2]
            s, p, states, fsum = s0, float(model.initial[s0]), [], torch.zeros(model.num_features, dtype=torch.float64)
            for t in range(H):
                a, k = acts[t], outs[t]
                states.append(s)
                p *= float(model.prob[s, a, k])
                if log_policy is not None:
                    p *= math.exp(float(log_policy[t, s, a]))
                fsum = fsum + model.feature_table[model.feature_index[s, a, k]]
                s = int(model.next_state[s, a, k])
            if theta is not None:
                p *= math.exp(float(fsum @ theta))
            if p > 0:
                yield states, acts, p, fsum


def test_maxent_matches_trajectory_distribution_on_deterministic_mdp():
    """Deterministic dynamics: the soft-VI policy reproduces P(tau) ~ d0 exp(theta . f^tau) of section 3.2."""
    m, H = tiny_mdp(deterministic=True), 3
    irl = MaxEntIRL(m, _demos_for(m, H), horizon=H, initial=m.initial)
    theta = torch.tensor([0.7, -1.3], dtype=torch.float64)
    res = irl.forward_backward(theta)
    trajs = list(_enumerate(m, H, theta=theta))
    # the global distribution is normalised per start state: P(tau) = d0(s0) exp(theta f) / Z(s0)
    z = torch.zeros(m.num_states, dtype=torch.float64)
    for states, _, p, _ in trajs:
        z[states[0]] += p / float(m.initial[states[0]])
    D = torch.zeros(H, m.num_states, dtype=torch.float64)
    counts = torch.zeros(2, dtype=torch.float64)
    pol_num = torch.zeros(m.num_states, m.num_actions, dtype=torch.float64)
    for states, acts, p, fsum in trajs:
        q = p / float(z[states[0]])
        for t, s in enumerate(states):
            D[t, s] += q
        pol_num[states[0], acts[0]] += q
        counts += q * fsum
    assert torch.allclose(res.v0, z.log(), atol=1e-10)  # V_0 = ln Z(s0)
    assert torch.allclose(res.visitation, D, atol=1e-10)
    assert torch.allclose(res.expected_counts, counts, atol=1e-10)
    assert torch.allclose(res.log_policy[0].exp(), pol_num / pol_num.sum(-1, keepdim=True), atol=1e-10)


def test_maxent_occupancy_and_gradient_match_enumeration_on_stochastic_mdp():
    m, H = tiny_mdp(deterministic=False), 3
    irl = MaxEntIRL(m, _demos_for(m, H), horizon=H, initial=m.initial)
    theta = torch.tensor([1.1, -0.4], dtype=torch.float64)
    res = irl.forward_backward(theta)
    assert torch.allclose(res.log_policy.exp().sum(-1), torch.ones(H, 3, dtype=torch.float64))
    D = torch.zeros(H, 3, dtype=torch.float64)
    counts = torch.zeros(2, dtype=torch.float64)
    total = 0.0
    for states, _, p, fsum in _enumerate(m, H, log_policy=res.log_policy):
        total += p
        for t, s in enumerate(states):
            D[t, s] += p
        counts += p * fsum
    assert abs(total - 1) < 1e-10
    assert torch.allclose(res.visitation, D, atol=1e-10)
    assert torch.allclose(res.expected_counts, counts, atol=1e-10)
    # exact gradient of the (concave) log-likelihood: compare with central finite differences
    g = irl.gradient(theta)
    for i in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[i] = 1e-5
        fd = (irl.log_likelihood(theta + e) - irl.log_likelihood(theta - e)) / 2e-5
        assert abs(float(fd) - float(g[i])) < 1e-6
    # on deterministic dynamics the objective is the mean demo log-likelihood sum_t ln pi_t(a_t|s_t)
    md = tiny_mdp(deterministic=True)
    demos = _demos_for(md, H)
    irl_d = MaxEntIRL(md, demos, horizon=H)  # d0 = empirical demo starts
    assert torch.allclose(irl_d.log_likelihood(theta), irl_d.demo_log_likelihood(theta), atol=1e-10)


def _score(model, actions, expert, rand):
    return (policy_value(model, actions) - rand) / (expert - rand)


@pytest.fixture(scope="module")
def grid():
    m = small_gridworld(5, seed=0)
    pi = greedy_policy(m)
    expert = policy_value(m, pi)
    rand = policy_value(m, torch.zeros(m.num_states, dtype=torch.long))  # "always north"
    demos = sample(m, onehot_policy(pi, 4), 10, 20, seed=1)
    return m, pi, expert, rand, demos


def test_maxent_on_learned_model_recovers_expert(grid):
    m, pi, expert, rand, demos = grid
    uni = sample(m, torch.full((25, 4), 0.25, dtype=torch.float64), 200, 20, seed=2)
    learned = learn_model(uni, m)
    assert torch.allclose(learned.prob.sum(-1), torch.ones(25, 4, dtype=learned.prob.dtype))
    irl = MaxEntIRL(learned, demos, horizon=20)
    theta = irl.fit(max_iter=50)
    assert irl.log_likelihood(theta) > irl.log_likelihood(torch.zeros(3))
    assert _score(m, greedy_policy(m, theta), expert, rand) > 0.9


def test_count_model_rule_and_consistency(grid):
    m = grid[0]
    uni = sample(m, torch.full((25, 4), 0.25, dtype=torch.float64), 3, 4, seed=5)  # few transitions
    learned = learn_count_model(uni, m)
    seen = torch.zeros(25, 4, dtype=torch.bool)
    td = uni
    seen[td["state"].reshape(-1), td["action"].reshape(-1)] = True
    unseen = ~seen
    # unseen state-actions self-loop with probability 1, with the feature row of entering s
    s_idx = torch.arange(25)[:, None].expand(25, 4)
    assert torch.equal(learned.next_state[..., 0][unseen], s_idx[unseen])
    assert torch.all(learned.prob[..., 0][unseen] == 1)
    assert torch.equal(learned.feature_index[..., 0][unseen], s_idx[unseen])  # gridworld: feature row = state
    # lots of data: the counts model converges to the true one
    big = sample(m, torch.full((25, 4), 0.25, dtype=torch.float64), 2000, 20, seed=6)
    learned = learn_count_model(big, m)
    true_p = torch.zeros(25, 4, 25, dtype=torch.float64)
    true_p.scatter_add_(-1, m.next_state, m.prob.double())
    est = torch.zeros(25, 4, 25, dtype=torch.float64)
    est.scatter_add_(-1, learned.next_state, learned.prob.double())
    assert (est - true_p).abs().max() < 0.1


def test_mmp_is_model_free_and_recovers_expert(grid, monkeypatch):
    m, pi, expert, rand, demos = grid
    mmp = MMP(m, demos, num_trials=100, horizon=20, num_steps=5, seed=0)
    # model-free: apart from its envs, the learner holds no reference to the model / its dynamics
    assert not any(isinstance(v, TabularModel) for k, v in vars(mmp).items() if k != "_envs")
    assert not any(torch.equal(v, m.prob) for v in vars(mmp).values() if isinstance(v, torch.Tensor)
                   and v.shape == m.prob.shape)
    theta = mmp.fit()
    assert mmp.env_steps == 5 * 2 * 100 * 20
    assert theta[0] > 0 and theta[1] < 0
    assert _score(m, greedy_policy(m, theta), expert, rand) > 0.9


def test_knn_bfs_distances_and_votes():
    # chain 0 -> 1 -> 2 -> 3 -> 4 (action 0 forward, action 1 stay)
    S = 5
    nxt = torch.stack([torch.clamp(torch.arange(S) + 1, max=S - 1), torch.arange(S)], -1)[..., None]
    m = TabularModel(next_state=nxt, prob=torch.ones(S, 2, 1), feature_index=torch.zeros(S, 2, 1, dtype=torch.long),
                     feature_table=torch.zeros(1, 1), true_theta=torch.zeros(1), initial=torch.ones(S) / S, gamma=0.9)
    votes, dist = knn_votes(m, torch.tensor([3, 3, 3]), torch.tensor([1, 1, 0]))
    assert dist.tolist() == [3, 2, 1, 0, -1]  # state 4 cannot reach state 3
    assert votes[0].tolist() == [1.0, 2.0] and votes[4].tolist() == [0.0, 0.0]
    votes, dist = knn_votes(m, torch.tensor([1, 2, 2]), torch.tensor([0, 1, 1]))
    assert dist[0] == 1 and votes[0].tolist() == [1.0, 0.0]  # only the nearest (state 1) votes


def test_knn_policy_recovers_expert(grid):
    m, pi, expert, rand, _ = grid
    demos = sample(m, onehot_policy(pi, 4), 20, 20, seed=3)
    knn = KNNPolicy(m, demos)
    assert (knn.distance >= 0).all()
    assert knn.probs.shape == (25, 4)
    assert _score(m, knn.actions, expert, rand) > 0.9
    pol = knn.policy
    assert torch.allclose(pol.action_probs().float(), knn.probs)


def test_racetrack_success_model_estimates_success_probabilities():
    from reirl_torch import protocol

    m = protocol.resolve_model("racetrack")
    uni = protocol.uniform_samples(m, 50, 40, seed=3)
    learned = learn_success_model(uni, m)
    p = learned._cache["success_prob"]  # per |v| of the acted-on axis: 0, 1, 2
    assert abs(p[0] - 0.9) < 0.05 and abs(p[1] - 0.9) < 0.1
    assert torch.allclose(learned.prob.double().sum(-1), torch.ones(m.num_states, m.num_actions, dtype=torch.float64))
    # same outcome lists as the true model; only the probabilities are learned
    assert torch.equal(learned.next_state, m.next_state) and torch.equal((learned.prob > 0), (m.prob > 0))
    # a group never observed keeps the Beta(1, 1) prior mean: one step from the start line (v = 0)
    from reirl_torch.data import Trajectories

    one = learn_success_model(Trajectories(uni.td[:1, :1]), m)._cache["success_prob"]
    assert torch.allclose(one[1:], torch.full((2,), 0.5, dtype=torch.float64))


def test_support_model_learns_probabilities_on_given_outcome_lists(grid):
    from reirl_torch.baselines.maxent import learn_support_model

    m = grid[0]
    big = sample(m, torch.full((25, 4), 0.25, dtype=torch.float64), 2000, 20, seed=7)
    learned = learn_support_model(big, m)
    assert torch.equal(learned.next_state, m.next_state)
    true_p = torch.zeros(25, 4, 25, dtype=torch.float64).scatter_add_(-1, m.next_state, m.prob.double())
    est = torch.zeros(25, 4, 25, dtype=torch.float64).scatter_add_(-1, learned.next_state, learned.prob.double())
    assert (est - true_p).abs().max() < 0.1
    # no data for a state-action: uniform over its distinct listed outcomes
    none = learn_support_model(sample(m, torch.full((25, 4), 0.25, dtype=torch.float64), 1, 1, seed=8), m)
    row = torch.zeros(25, dtype=torch.float64).scatter_add_(0, m.next_state[12, 0], none.prob[12, 0].double())
    assert torch.allclose(row[row > 0], torch.full((int((row > 0).sum()),), 1.0 / int((row > 0).sum()), dtype=torch.float64))
