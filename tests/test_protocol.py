"""The paper's protocol: expert vs random, metrics, rollouts, and an end-to-end RE-IRL check."""

from __future__ import annotations

import pytest
import torch

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.envs import make_gridworld_model, make_racetrack_model
from reirl_torch.policies import TabularPolicy, UniformPolicy
from reirl_torch.protocol import (
    PAPER_PROTOCOL,
    evaluate,
    evaluate_reward,
    expert_demonstrations,
    expert_policy,
    rollout_trajectories,
    uniform_samples,
)


@pytest.fixture(scope="module")
def race():
    return make_racetrack_model()


@pytest.fixture(scope="module")
def grid():
    return make_gridworld_model(size=20)


def test_paper_protocol_values():
    assert PAPER_PROTOCOL["racetrack"] == {"num_demos": 10, "demo_horizon": 40, "eval_horizon": 50, "eval_trials": 1000}
    assert PAPER_PROTOCOL["gridworld"] == {"num_demos": 10, "demo_horizon": 100, "eval_horizon": 100, "eval_trials": 1000}


def test_rollout_trajectories_keys_and_reproducibility(race):
    u = UniformPolicy(race.num_actions)
    a = rollout_trajectories(race, u, 6, 9, seed=4, baseline=UniformPolicy(5))
    b = rollout_trajectories(race, u, 6, 9, seed=4, baseline=UniformPolicy(5))
    c = rollout_trajectories(race, u, 6, 9, seed=5, baseline=UniformPolicy(5))
    assert isinstance(a, Trajectories) and a.td.batch_size == (6, 9)
    for k in (keys.ACTION, keys.STATE, keys.OBSERVATION, keys.STEP_COUNT, keys.MASK, keys.SAMPLING_LOG_PROB,
              keys.BASELINE_LOG_PROB, ("next", keys.FEATURE_INDEX), ("next", keys.REWARD)):
        assert k in a.td.keys(True), k
    assert a.mask.all()
    assert torch.equal(a.td[keys.STEP_COUNT][0], torch.arange(9))
    assert torch.equal(a.td[keys.ACTION], b.td[keys.ACTION]) and torch.equal(a.td["next", keys.STATE], b.td["next", keys.STATE])
    assert not torch.equal(a.td[keys.ACTION], c.td[keys.ACTION])
    assert torch.allclose(a.td[keys.SAMPLING_LOG_PROB], torch.full((6, 9), -torch.log(torch.tensor(5.0))))
    assert torch.allclose(a.log_importance_weights(), torch.zeros(6))
    # consecutive steps chain: next state of t is the state of t+1
    assert torch.equal(a.td["next", keys.STATE][:, :-1], a.td[keys.STATE][:, 1:])


def test_stochastic_policy_log_probs(grid):
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(grid.num_states, 4, generator=g), -1)
    pi = TabularPolicy(probs, seed=0)
    tr = rollout_trajectories(grid, pi, 50, 10, seed=0, baseline=UniformPolicy(4))
    s, a = tr.td[keys.STATE], tr.td[keys.ACTION]
    assert torch.allclose(tr.td[keys.SAMPLING_LOG_PROB], probs[s, a].log(), atol=1e-6)
    assert torch.isfinite(tr.td[keys.SAMPLING_LOG_PROB]).all()
    # empirical action frequencies follow the table
    st = torch.full((40000,), 7)
    acts, _ = pi.sample(st)
    assert torch.allclose(torch.bincount(acts, minlength=4).float() / 40000, probs[7], atol=0.015)
    # greedy policy: log-prob 0 for its action
    greedy = TabularPolicy(probs.argmax(-1), num_actions=4)
    assert torch.equal(greedy.log_prob(s, probs.argmax(-1)[s]), torch.zeros_like(s, dtype=torch.float32))


def test_expert_demonstrations_defaults(race):
    d = expert_demonstrations(race, seed=0)
    assert (d.num_trajectories, d.horizon) == (10, 40)
    assert (d.td[keys.SAMPLING_LOG_PROB] == 0).all()  # deterministic expert
    # starts on the start line with zero velocity
    obs0 = d.td[keys.OBSERVATION][:, 0]
    assert (obs0[:, 1] == 0).all() and (obs0[:, 2:] == 0).all()
    u = uniform_samples(race, 7, seed=1)
    assert (u.num_trajectories, u.horizon) == (7, 40)


@pytest.mark.parametrize("which", ["racetrack", "gridworld"])
def test_expert_beats_random(which, race, grid):
    m = race if which == "racetrack" else grid
    h = 50 if which == "racetrack" else 100
    ex = evaluate(m, expert_policy(m), num_trials=300, horizon=h, seed=0)
    rnd = evaluate(m, UniformPolicy(m.num_actions), num_trials=300, horizon=h, seed=0)
    assert ex["reward_per_step"] > rnd["reward_per_step"] + 0.1
    assert ex["steps_to_goal"] < rnd["steps_to_goal"]
    assert 0 < ex["steps_to_goal"] <= h and rnd["steps_to_goal"] <= h
    if which == "racetrack":
        assert ex["offtrack_rate"] < rnd["offtrack_rate"]
        assert 0 <= ex["offtrack_rate"] < 0.1
        assert ex["goal_reached_fraction"] > 0.95  # the expert finishes within 50 steps
        # reward/step is consistent with the events: 5 * finishes - off-tracks
        assert -1 <= rnd["reward_per_step"] <= 5
    else:
        assert ex["offtrack_rate"] is None


def test_evaluate_reward_true_theta_matches_expert(race):
    a = evaluate_reward(race, race.true_theta, num_trials=200, seed=3)
    b = evaluate(race, expert_policy(race), num_trials=200, seed=3)
    assert a["reward_per_step"] == pytest.approx(b["reward_per_step"])
    # a reward that loves crashing does badly
    bad = evaluate_reward(race, torch.tensor([0.0, 1.0, 0.0]), num_trials=200, seed=3)
    assert bad["offtrack_rate"] > 0.5 and bad["reward_per_step"] < 0


def test_evaluate_steps_to_goal_counts_horizon_when_never_reached(grid):
    # a policy that always goes south-west never reaches the upper-right goal from the lower half
    pi = TabularPolicy(torch.full((grid.num_states,), 2), num_actions=4)
    ev = evaluate(grid, pi, num_trials=100, horizon=5, seed=0)
    assert ev["steps_to_goal"] <= 5
    assert ev["goal_reached_fraction"] < 0.05


def _reirl_theta(model, demos, samples, steps=100, lr=0.15):
    from reirl_torch.objectives import discounted_feature_counts, negative_dual

    def counts(tr):
        f = model.feature_table[tr.td.get(("next", keys.FEATURE_INDEX))].double()
        return discounted_feature_counts(f, model.gamma, tr.mask)

    f_hat = counts(demos).mean(0)
    f_s = counts(samples)
    lw = samples.log_importance_weights()
    theta = torch.zeros(model.num_features, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        loss = negative_dual(theta, f_hat, f_s, lw)
        loss.backward()
        opt.step()
    return theta.detach()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reirl_racetrack_reaches_90_percent_of_expert(race, seed):
    """Section 5.1: RE-IRL from 10 demonstrations + 100 uniform samples, evaluated with the true model."""
    demos = expert_demonstrations(race, seed=seed)
    samples = uniform_samples(race, 100, seed=10_000 + seed)
    theta = _reirl_theta(race, demos, samples)
    learned = evaluate_reward(race, theta, seed=seed)
    expert = evaluate(race, expert_policy(race), seed=seed)
    assert learned["reward_per_step"] >= 0.9 * expert["reward_per_step"], (theta, learned, expert)
