"""The reward-recovery metrics: EPIC (Monte Carlo and exact tabular), rank correlation, bootstrap verdicts."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.errors import UserError
from reirl_torch.reward_metrics import (
    TabularReward,
    canonicalize,
    canonicalize_tabular,
    epic_distance,
    epic_distance_tabular,
    linear_tabular_reward,
    module_reward,
    pearson,
    state_reward,
    tabular_coverage,
)
from reirl_torch.reward_verdict import (
    DOES_NOT_HOLD,
    HOLDS,
    VERDICT_RULE,
    bootstrap_interval,
    policy_ranking_correlation,
    spearman,
    verdict,
)

GAMMA = 0.9


def _continuous(n: int = 200, m: int = 300, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    s, a, s2 = torch.randn(n, 3, generator=g), torch.randn(n, 1, generator=g), torch.randn(n, 3, generator=g)
    return (s, a, s2), torch.randn(m, 3, generator=g), torch.randn(m, 1, generator=g)


def _R(s, a, s2):
    return torch.sin(s2[:, 0]) + s[:, 1] * a[:, 0] - 0.5 * s2[:, 2] ** 2


def _phi(x):
    return (x ** 2).sum(-1) + torch.cos(x[:, 0])


def test_mc_shaped_and_rescaled_reward_is_at_distance_zero():
    cov, states, actions = _continuous()
    shaped = lambda s, a, s2: 2.5 * _R(s, a, s2) + GAMMA * _phi(s2) - _phi(s) + 7.0
    assert epic_distance(_R, shaped, cov, states, actions, GAMMA) < 1e-3
    # the same shaping with the wrong discount is not removed: the distance is then clearly positive
    wrong = lambda s, a, s2: _R(s, a, s2) + 0.5 * _phi(s2) - _phi(s)
    assert epic_distance(_R, wrong, cov, states, actions, GAMMA) > 0.05


def test_mc_negated_reward_is_at_distance_one():
    cov, states, actions = _continuous()
    d = epic_distance(_R, lambda s, a, s2: -_R(s, a, s2), cov, states, actions, GAMMA)
    assert d == pytest.approx(1.0, abs=1e-9)


def test_mc_state_reward_and_module_reward_agree_with_the_callable():
    from reirl_torch.features import LinearFeatures, LinearReward

    cov, states, actions = _continuous(n=50, m=60)
    lr = LinearReward(LinearFeatures([(keys.NEXT, keys.OBSERVATION)], [3]), torch.tensor([1.0, -2.0, 0.5]))
    as_td = lambda x: TensorDict({keys.OBSERVATION: x}, [x.shape[0]])
    cov_td = (as_td(cov[0]), cov[1], as_td(cov[2]))
    c_module = canonicalize(module_reward(lr), cov_td, as_td(states), actions, GAMMA)
    c_state = canonicalize(state_reward(lambda x: x @ torch.tensor([1.0, -2.0, 0.5])), cov, states, actions, GAMMA)
    assert torch.allclose(c_module, c_state, atol=1e-5)
    # a state reward on s' canonicalizes to r(s') - mean over D_S (the expectation terms are means over D_S)
    r = lambda x: x[:, 0]
    expect = cov[2][:, 0].double() - states[:, 0].double().mean()
    assert torch.allclose(canonicalize(state_reward(r), cov, states, actions, GAMMA), expect, atol=1e-9)


# ------------------------------------------------------------------------------------------ exact tabular
def _small_model(seed: int = 0, S: int = 5, A: int = 2, K: int = 2) -> TabularModel:
    g = torch.Generator().manual_seed(seed)
    nxt = torch.randint(0, S, (S, A, K), generator=g)
    prob = torch.rand(S, A, K, generator=g) + 0.1
    prob = prob / prob.sum(-1, keepdim=True)
    rows = torch.randint(0, 3, (S, A, K), generator=g)
    return TabularModel(next_state=nxt, prob=prob, feature_index=rows, feature_table=torch.eye(3),
                        true_theta=torch.tensor([1.0, -1.0, 0.0]), initial=torch.full((S,), 1.0 / S), gamma=GAMMA)


def _brute_canonical(R: torch.Tensor, triples, d_s: torch.Tensor, d_a: torch.Tensor, g: float) -> torch.Tensor:
    """C(R)(s, a, s') by the definition, with loops over every (A, S') and (S, A, S')."""
    S, A, _ = R.shape

    def m(x):
        return sum(float(d_a[b] * d_s[y] * R[x, b, y]) for b in range(A) for y in range(S))

    const = sum(float(d_s[x] * d_a[b] * d_s[y] * R[x, b, y]) for x in range(S) for b in range(A) for y in range(S))
    return torch.tensor([float(R[s, a, y]) + g * m(y) - m(s) - g * const for s, a, y in triples], dtype=torch.float64)


def _brute_pearson(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> float:
    mx, my = float((w * x).sum()), float((w * y).sum())
    cov = sum(float(wi) * (float(xi) - mx) * (float(yi) - my) for wi, xi, yi in zip(w, x, y))
    vx = sum(float(wi) * (float(xi) - mx) ** 2 for wi, xi in zip(w, x))
    vy = sum(float(wi) * (float(yi) - my) ** 2 for wi, yi in zip(w, y))
    return cov / math.sqrt(vx * vy)


def test_tabular_matches_brute_force_canonicalization_and_pearson():
    model = _small_model()
    S, A = model.num_states, model.num_actions
    g = torch.Generator().manual_seed(1)
    cov = tabular_coverage(model, sa_dist=torch.rand(S, A, generator=g), state_dist=torch.rand(S, generator=g),
                           action_dist=torch.rand(A, generator=g))
    Ra, Rb = torch.randn(S, A, S, generator=g, dtype=torch.float64), torch.randn(S, A, S, generator=g, dtype=torch.float64)
    triples = list(zip(cov.s.tolist(), cov.a.tolist(), cov.s_next.tolist()))
    ca = canonicalize_tabular(TabularReward.dense(Ra), cov)
    assert torch.allclose(ca, _brute_canonical(Ra, triples, cov.state_dist, cov.action_dist, GAMMA), atol=1e-10)
    cb = _brute_canonical(Rb, triples, cov.state_dist, cov.action_dist, GAMMA)
    rho = _brute_pearson(ca, cb, cov.weight)
    expect = math.sqrt((1 - rho) / 2)
    assert epic_distance_tabular(TabularReward.dense(Ra), TabularReward.dense(Rb), cov) == pytest.approx(expect, abs=1e-10)


def test_sparse_outcome_reward_with_its_extension_matches_its_dense_table():
    model = _small_model(seed=3)
    S, A = model.num_states, model.num_actions
    R = linear_tabular_reward(model, torch.tensor([2.0, -1.0, 0.3]))
    s, a, y = zip(*itertools.product(range(S), range(A), range(S)))
    dense = R(torch.tensor(s), torch.tensor(a), torch.tensor(y)).view(S, A, S)
    cov = tabular_coverage(model)
    assert torch.allclose(canonicalize_tabular(R, cov), canonicalize_tabular(TabularReward.dense(dense), cov), atol=1e-12)
    # on the support the reward is the outcome's theta . f (probability-weighted over duplicate outcomes)
    k0 = (model.next_state[..., 0] != model.next_state[..., 1])
    s0, a0 = k0.nonzero()[0].tolist()
    row = int(model.feature_index[s0, a0, 0])
    assert float(dense[s0, a0, model.next_state[s0, a0, 0]]) == pytest.approx([2.0, -1.0, 0.3][row])


def test_tabular_shaped_rescaled_is_zero_and_negated_is_one():
    model = _small_model(seed=5)
    S, A = model.num_states, model.num_actions
    g = torch.Generator().manual_seed(2)
    R = torch.randn(S, A, S, generator=g, dtype=torch.float64)
    phi = torch.randn(S, generator=g, dtype=torch.float64)
    shaped = 0.3 * R + GAMMA * phi.view(1, 1, S) - phi.view(S, 1, 1) - 4.0
    cov = tabular_coverage(model)
    assert epic_distance_tabular(TabularReward.dense(R), TabularReward.dense(shaped), cov) < 1e-6
    assert epic_distance_tabular(TabularReward.dense(R), TabularReward.dense(-R), cov) == pytest.approx(1.0, abs=1e-12)


def test_gridworld_true_reward_and_a_constant_shift_are_at_distance_zero():
    from reirl_torch.envs import make_gridworld_model

    m = make_gridworld_model(size=5)
    cov = tabular_coverage(m)
    true = linear_tabular_reward(m, m.true_theta)
    # the third class (0-cells) is the complement of the other two: +c on every class is a constant shift
    shifted = linear_tabular_reward(m, 3.0 * m.true_theta + 1.5)
    assert epic_distance_tabular(true, shifted, cov) < 1e-6
    assert epic_distance_tabular(true, linear_tabular_reward(m, -m.true_theta), cov) == pytest.approx(1.0)
    assert math.isnan(epic_distance_tabular(true, linear_tabular_reward(m, torch.ones(3)), cov))  # a constant reward


# ---------------------------------------------------------------------------------------------- bad input
def test_invalid_inputs_get_one_clear_error():
    cov, states, actions = _continuous(n=10, m=10)
    empty = (cov[0][:0], cov[1][:0], cov[2][:0])
    with pytest.raises(UserError, match="coverage is empty"):
        epic_distance(_R, _R, empty, states, actions, GAMMA)
    with pytest.raises(UserError, match=r"lengths \[10, 9, 10\]"):
        epic_distance(_R, _R, (cov[0], cov[1][:9], cov[2]), states, actions, GAMMA)
    with pytest.raises(UserError, match="states has 10 samples and actions 4"):
        epic_distance(_R, _R, cov, states, actions[:4], GAMMA)
    with pytest.raises(UserError, match="reward reward_b is not finite"):
        epic_distance(_R, lambda s, a, s2: _R(s, a, s2) / 0.0 * 0.0, cov, states, actions, GAMMA)
    with pytest.raises(UserError, match=r"reward reward_a returned shape \(10, 3\)"):
        epic_distance(lambda s, a, s2: s2, _R, cov, states, actions, GAMMA)
    with pytest.raises(UserError, match="gamma must be a number in"):
        epic_distance(_R, _R, cov, states, actions, 1.5)
    model = _small_model()
    with pytest.raises(UserError, match="theta has non-finite"):
        linear_tabular_reward(model, torch.tensor([float("nan"), 0.0, 0.0]))
    with pytest.raises(UserError, match="sa_dist must be 10 non-negative"):
        tabular_coverage(model, sa_dist=torch.ones(3))
    with pytest.raises(UserError, match="with a positive sum"):
        tabular_coverage(model, sa_dist=torch.zeros(5, 2))  # an empty coverage
    with pytest.raises(UserError, match="the coverage's D_S"):
        canonicalize_tabular(TabularReward.dense(torch.zeros(3, 2, 3)), tabular_coverage(model))


def test_pearson_is_nan_for_a_constant_and_matches_torch():
    x, y = torch.randn(50, dtype=torch.float64), torch.randn(50, dtype=torch.float64)
    assert pearson(x, y) == pytest.approx(float(torch.corrcoef(torch.stack([x, y]))[0, 1]), abs=1e-12)
    assert math.isnan(pearson(x, torch.full_like(x, 2.0)))


# ------------------------------------------------------------------------------------- ranks and verdicts
def test_spearman_with_ties_matches_a_hand_computation():
    # x ranks: 1, 2.5, 2.5, 4 ; y ranks: 2, 1, 3, 4. Centred: (-1.5, 0, 0, 1.5) and (-0.5, -1.5, 0.5, 1.5)
    # sum of products = 0.75 + 0 + 0 + 2.25 = 3; norms: sqrt(4.5) and sqrt(5); rho = 3 / sqrt(22.5)
    assert spearman([1.0, 2.0, 2.0, 5.0], [0.2, 0.1, 0.3, 0.9]) == pytest.approx(3 / math.sqrt(22.5), abs=1e-12)
    assert spearman([3, 1, 2], [30, 10, 20]) == pytest.approx(1.0)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    with pytest.raises(UserError, match="x has 3 scores and y 2"):
        spearman([1, 2, 3], [1, 2])
    lib_true = {"expert": 10.0, "zero": 2.0, "random": -1.0, "mid": 5.0}
    lib_learned = {"expert": 0.9, "zero": 0.5, "random": 0.6, "mid": 0.7}   # random and zero swapped
    assert policy_ranking_correlation(lib_learned, lib_true) == pytest.approx(0.8)
    with pytest.raises(UserError, match=r"behaviours \['mid'\]"):
        policy_ranking_correlation({"expert": 1.0}, {"expert": 1.0, "mid": 0.0})


def test_bootstrap_interval_covers_the_mean_and_is_seeded():
    v = [0.1, 0.5, 0.3, 0.9, 0.4]
    mean, lo, hi = bootstrap_interval(v)
    assert lo <= mean <= hi and lo >= min(v) and hi <= max(v) and hi - lo > 0
    assert bootstrap_interval(v) == bootstrap_interval(v)
    assert bootstrap_interval([2.0]) == (2.0, 2.0, 2.0)
    with pytest.raises(UserError, match="non-finite"):
        bootstrap_interval([1.0, float("nan")])


def test_verdict_follows_the_declared_rule():
    far = verdict([0.95, 0.97, 0.99], {"no_fit": [0.5, 0.6, 0.55], "random_theta": [0.1, 0.2, 0.0], "true": [1, 1, 1]})
    assert far.outcome == HOLDS and far.best_control == "no_fit" and far.intervals_separate and far.rule == VERDICT_RULE
    overlap = verdict([0.7, 0.9, 0.8], {"no_fit": [0.75, 0.85, 0.8]})
    assert overlap.outcome == DOES_NOT_HOLD and not overlap.intervals_separate
    # the true reward is the ceiling, not a control to beat
    assert verdict([0.9, 0.91], {"true": [1.0, 1.0], "no_fit": [0.1, 0.2]}).best_control == "no_fit"
    # a higher EPIC than a control's overturns separated returns
    epic = verdict([0.95, 0.97], {"no_fit": [0.5, 0.6]}, method_epic=[0.4, 0.5], control_epic={"no_fit": [0.2, 0.3]})
    assert epic.intervals_separate and epic.epic_below_controls is False and epic.outcome == DOES_NOT_HOLD
    lower = verdict([1.0, 1.1], {"no_fit": [5.0, 6.0]}, higher_is_better=False)
    assert lower.outcome == HOLDS
    # two rows of one policy (the planner's expert under both rewards) tie, whatever the last bits say
    tie = verdict([41.64091797553577] * 5, {"no_fit": [41.640917922050456] * 5})
    assert tie.outcome == DOES_NOT_HOLD and not tie.intervals_separate
    assert verdict([0.9], {"no_fit": [0.1]}).outcome == DOES_NOT_HOLD  # one seed is no interval
