"""Invariants of every registered env (via ``registered()`` and its ``test_kwargs``) and of the tabular models."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from reirl_torch import keys
from reirl_torch.envs import (
    GymTabularEnv,
    TabularEnv,
    TabularModel,
    make,
    make_gridworld_model,
    make_racetrack_model,
    register,
    registered,
    test_kwargs,
)
from reirl_torch.envs import racetrack as rt
from reirl_torch.envs.tabular import alias_tables

NAMES = registered()


def _make(name: str, seed: int | None = None):
    env = make(name, **test_kwargs(name))
    if seed is not None:
        env.set_seed(seed)
    return env


def _first_obs(td):
    for k in (keys.STATE, keys.OBSERVATION):
        if k in td.keys():
            return td.get(k)
    return next(iter(td.values()))


def test_builtin_envs_registered():
    assert {"racetrack", "gridworld"} <= set(NAMES)


def test_unknown_name_lists_known():
    with pytest.raises(ValueError, match="racetrack"):
        make("no_such_env")


def test_register_and_make_roundtrip():
    register("_tiny_grid", lambda **kw: TabularEnv(make_gridworld_model(size=3), **kw), test_kwargs={"batch_size": [2]})
    try:
        assert "_tiny_grid" in registered()
        assert make("_tiny_grid", batch_size=[2]).model.num_states == 9
    finally:
        from reirl_torch.envs import _REGISTRY

        _REGISTRY.pop("_tiny_grid")


@pytest.mark.parametrize("name", NAMES)
def test_check_env_specs(name):
    check_env_specs(_make(name, seed=0))


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_trajectory(name):
    a = _make(name, seed=3).rollout(6, break_when_any_done=False)
    b = _make(name, seed=3).rollout(6, break_when_any_done=False)
    # same seed, same (env-seeded) actions: reseed torch for the random action sampling of rollout()
    torch.manual_seed(0)
    a = _make(name, seed=3).rollout(6, break_when_any_done=False)
    torch.manual_seed(0)
    b = _make(name, seed=3).rollout(6, break_when_any_done=False)
    assert torch.equal(_first_obs(a.get("next")), _first_obs(b.get("next")))


@pytest.mark.parametrize("name", NAMES)
def test_initial_state_randomized(name):
    firsts = [_first_obs(_make(name, seed=s).reset()).float() for s in range(6)]
    assert any(not torch.equal(firsts[0], f) for f in firsts[1:]), "different seeds gave the same initial states"


TABULAR = [n for n in NAMES if isinstance(getattr(_make(n), "model", None), TabularModel)]


@pytest.mark.parametrize("name", TABULAR)
def test_model_rows_are_distributions(name):
    m = _make(name).model
    assert torch.allclose(m.prob.sum(-1).double(), torch.ones(m.num_states, m.num_actions, dtype=torch.float64), atol=1e-6)
    assert (m.prob >= 0).all()
    assert m.next_state.min() >= 0 and m.next_state.max() < m.num_states
    assert torch.isclose(m.initial.sum(), torch.tensor(1.0))
    m.check()


@pytest.mark.parametrize("name", TABULAR)
def test_empirical_transitions_match_model(name):
    """One step from many copies of each (s, a) reproduces P(s'|s, a) of the model."""
    m = _make(name).model
    g = torch.Generator().manual_seed(0)
    S, A = m.num_states, m.num_actions
    pairs = torch.randint(S * A, (20,), generator=g)
    n = 4000
    env = TabularEnv(m, batch_size=[n * len(pairs)], seed=1)
    s = (pairs // A).repeat_interleave(n)
    a = (pairs % A).repeat_interleave(n)
    td = env.reset()
    td.set(keys.STATE, s)
    td.set(keys.ACTION, a)
    nxt = env.step(td).get(("next", keys.STATE)).view(len(pairs), n)
    P = m.transition_matrix().to_dense()
    for i, sa in enumerate(pairs.tolist()):
        emp = torch.bincount(nxt[i], minlength=S).double() / n
        assert (emp - P[sa]).abs().max() < 0.04, (name, sa)


def test_alias_tables_reproduce_probabilities():
    p = torch.tensor([[0.1, 0.6, 0.3, 0.0], [0.25, 0.25, 0.25, 0.25], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.2, 0.8]])
    thr, alias = alias_tables(p)
    K = p.shape[1]
    rec = torch.zeros_like(thr)
    rec.scatter_add_(1, torch.arange(K).expand_as(alias), thr / K)
    rec.scatter_add_(1, alias, (1 - thr) / K)
    assert torch.allclose(rec, p.double(), atol=1e-12)


# ---------------------------------------------------------------- racetrack (section 5.1)
@pytest.fixture(scope="module")
def race():
    """The original L-shaped track, now ``racetrack_long`` (the geometry tests below use its cells)."""
    return make_racetrack_model(track="racetrack_long")


@pytest.fixture(scope="module")
def short():
    return make_racetrack_model()


def test_racetrack_sizes(race, short):
    assert len(rt.track_cells("racetrack_long")) == 204 and len(rt.track_cells()) == 204
    for m, n_start in ((race, 4), (short, 10)):
        assert (m.num_states, m.num_actions, m.num_features) == (5100, 5, 3)
        assert m.true_theta.tolist() == [5.0, -1.0, 0.0]
        assert m.gamma == 0.99
        assert m.initial.nonzero().numel() == n_start  # uniform on the start-line cells, zero velocity
        obs = m.observation_table[m.initial > 0]
        assert (obs[:, 1] == 0).all() and (obs[:, 2:] == 0).all()
    assert (race.name, short.name) == ("racetrack_long", "racetrack")
    assert make("racetrack", batch_size=[1]).model.name == "racetrack"
    assert make("racetrack_long", batch_size=[1]).model.name == "racetrack_long"
    # the default track: start row y = 0 (x 0..9), finish column x = 21 (y 5..11)
    finish = {(x, y) for x, y in rt.track_cells() if rt.TRACKS["racetrack"].split("\n")[11 - y][x] == "F"}
    assert finish == {(21, y) for y in range(5, 12)}


def test_short_racetrack_finish_and_uniform_share(short):
    """The default track's purpose: the expert finishes several times per 50-step trial, and a real
    share of uniform 40-step trajectories from the start line reaches the finish."""
    from reirl_torch import protocol

    ev = protocol.evaluate(short, protocol.expert_policy(short), num_trials=300, horizon=50, seed=0)
    assert 9 <= ev["steps_to_goal"] <= 15 and ev["reward_per_step"] > 0.3
    u = protocol.uniform_samples(short, 400, 40, seed=1)
    fin = (short.feature_table[:, 0] > 0)[u.td.get(("next", keys.FEATURE_INDEX))]
    assert 0.05 < fin.any(-1).double().mean() < 0.4
    # crossing the finish line from x = 20 at speed 1: +5, restart on the 10 start cells
    c = rt.track_cells().index((20, 8))
    s = c * 25 + 3 * 5 + 2
    d = _dist(short, s, 0)
    assert len(d) == 10 and all(p == pytest.approx(0.1) for p in d.values())


def _sid(x, y, vx, vy):
    c = rt.track_cells("racetrack_long").index((x, y))
    return c * 25 + (vx + 2) * 5 + (vy + 2)


def _dist(model, s, a):
    P = model.transition_matrix()[s * model.num_actions + a].to_dense()
    return {int(i): float(P[i]) for i in P.nonzero().flatten()}


def test_racetrack_success_probabilities(race):
    # low speed: +y succeeds w.p. 0.9 (from rest at the start line)
    s = _sid(1, 0, 0, 0)
    d = _dist(race, s, 3)
    assert d[_sid(1, 1, 0, 1)] == pytest.approx(0.9, abs=1e-6)
    assert d[_sid(1, 0, 0, 0)] == pytest.approx(0.1, abs=1e-6)
    # high speed: decelerating from vy=2 succeeds w.p. 0.2
    s = _sid(1, 5, 0, 2)
    d = _dist(race, s, 4)
    assert d[_sid(1, 6, 0, 1)] == pytest.approx(0.2, abs=1e-6)
    assert d[_sid(1, 7, 0, 2)] == pytest.approx(0.8, abs=1e-6)
    # accelerating beyond |2| keeps the velocity
    assert _dist(race, s, 3) == {_sid(1, 7, 0, 2): pytest.approx(1.0)}
    # measured empirically on the env
    env = TabularEnv(race, batch_size=[20000], seed=0)
    td = env.reset()
    td.set(keys.STATE, torch.full((20000,), _sid(1, 5, 0, 2)))
    td.set(keys.ACTION, torch.full((20000,), 4))
    frac = (env.step(td).get(("next", keys.STATE)) == _sid(1, 6, 0, 1)).double().mean()
    assert frac == pytest.approx(0.2, abs=0.015)


def test_racetrack_offtrack_and_finish(race):
    ft = race.feature_table
    # moving left from x=0 leaves the track: stay, zero velocity, off-track feature, reward -1
    s = _sid(0, 3, -1, 0)
    d = _dist(race, s, 0)
    assert d == {_sid(0, 3, 0, 0): pytest.approx(1.0)}
    fi = race.feature_index[s, 0, 0]
    assert ft[fi].tolist() == [0.0, 1.0, 1.0] and race.outcome_reward()[s, 0, 0] == -1
    # corner cutting: from (3, 21) with v = (2, 1) the end (5, 22) is on track, but the midpoint
    # (4, 21.5) checks (4, 21), which is off-track: crash
    assert _dist(race, _sid(3, 21, 2, 1), 0) == {_sid(3, 21, 0, 0): pytest.approx(1.0)}
    # a pure diagonal unit move only checks its end cell
    assert _dist(race, _sid(3, 21, 1, 1), 0) == {_sid(4, 22, 1, 1): pytest.approx(1.0)}
    # crossing the finish line at speed 2 from x=27: +5 and restart on the 4 start cells
    s = _sid(27, 23, 2, 0)
    d = _dist(race, s, 0)
    assert set(d) == set(race.initial.nonzero().flatten().tolist())
    assert all(p == pytest.approx(0.25) for p in d.values())
    assert (race.outcome_reward()[s, 0][race.prob[s, 0] > 0] == 5).all()


# ---------------------------------------------------------------- gridworld (section 5.2)
def test_gridworld_structure():
    m = make_gridworld_model(size=50, reward_seed=0)
    assert (m.num_states, m.num_actions) == (2500, 4)
    r = m.feature_table @ m.true_theta
    assert r[-1] == 1 and m.goal_states[-1] and m.goal_states.sum() == 1
    frac = (r[:-1] == -1).double().mean().item()
    assert abs(frac - 1 / 3) < 0.04
    assert set(r[:-1].tolist()) <= {0.0, -1.0}
    assert torch.equal(m.feature_index, m.next_state)
    assert torch.allclose(m.initial, torch.full((2500,), 1 / 2500))
    assert not torch.equal(make_gridworld_model(size=10, reward_seed=1).feature_table,
                           make_gridworld_model(size=10, reward_seed=2).feature_table)
    oh = make_gridworld_model(size=6, features="onehot")
    assert torch.equal(oh.feature_table, torch.eye(36)) and oh.num_features == 36


def test_gridworld_success_probability():
    N = 7
    m = make_gridworld_model(size=N)
    s = 3 * N + 3  # interior cell (3, 3)
    north = 4 * N + 3
    d = _dist(m, s, 0)
    assert d[north] == pytest.approx(0.7 + 0.3 / 4)
    assert sorted(d.values()) == pytest.approx(sorted([0.075, 0.075, 0.075, 0.775]))
    # corner (0, 0) going south stays put w.p. 0.7 + 2 * 0.075
    assert _dist(m, 0, 2)[0] == pytest.approx(0.85)
    env = TabularEnv(m, batch_size=[20000], seed=2)
    td = env.reset()
    td.set(keys.STATE, torch.full((20000,), s))
    td.set(keys.ACTION, torch.zeros(20000, dtype=torch.long))
    frac = (env.step(td).get(("next", keys.STATE)) == north).double().mean()
    assert frac == pytest.approx(0.775, abs=0.015)


def test_step_count_reward_and_truncation():
    env = TabularEnv(make_racetrack_model(), batch_size=[5], max_steps=3, seed=0)  # default track
    td = env.rollout(6, break_when_any_done=False)
    assert td.get(keys.STEP_COUNT)[0].tolist() == [0, 1, 2, 0, 1, 2]
    assert td.get(("next", keys.TRUNCATED))[0, :, 0].tolist() == [False, False, True] * 2
    assert not td.get(("next", keys.TERMINATED)).any()
    m = env.model
    r = (m.feature_table @ m.true_theta)[td.get(("next", keys.FEATURE_INDEX))]
    assert torch.equal(r, td.get(("next", keys.REWARD)).squeeze(-1))
    obs = m.observation_table[td.get(("next", keys.STATE))]
    assert torch.equal(obs, td.get(("next", keys.OBSERVATION)))


def test_gym_baseline_env_matches_model():
    m = make_gridworld_model(size=5)
    g = GymTabularEnv(m)
    s, _ = g.reset(seed=0)
    counts = torch.zeros(m.num_states)
    for _ in range(3000):
        g._s = 12
        s2, r, term, trunc, _ = g.step(0)
        counts[s2] += 1
    assert counts[17] / 3000 == pytest.approx(0.775, abs=0.03)
