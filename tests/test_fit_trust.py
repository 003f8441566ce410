"""A fit that can be trusted: exact boundedness test, convergence to the Eq. (7) residual at any scale of
the counts, the held-out selection of l2, and failed fits marked as failed in records and tables."""

from __future__ import annotations

import dataclasses
import math
import warnings

import pytest
import torch

from reirl_torch.fit import fit_reirl
from reirl_torch.objectives.diagnostics import (
    INTERIOR_TOL,
    RESIDUAL_TOL,
    fit_diagnostics,
    hull_meets_epsilon_box,
    hull_relative_interior_margin,
)
from reirl_torch.objectives.functional import negative_dual, optimality_residual
from reirl_torch.selection import select_regularization

D = torch.float64


def _problem(seed: int, n: int = 400, k: int = 5):
    g = torch.Generator().manual_seed(seed)
    F = torch.rand(n, k, generator=g, dtype=D)
    lw = 0.3 * torch.randn(n, generator=g, dtype=D)
    fe = F[:10].mean(0) + 0.02 * torch.randn(k, generator=g, dtype=D)
    return fe, F, lw


# ------------------------------------------------------------------------------------------- bounded
def test_unbounded_dual_is_detected_exactly_and_said_so():
    """f_hat = (1.5, -0.5) lies outside the segment between the two sampled counts e1, e2: g(theta) grows
    without limit along theta = t (1, -1); the LP says so before any step, and the fit says it is unbounded."""
    F = torch.eye(2, dtype=D)
    fe = torch.tensor([1.5, -0.5], dtype=D)
    d = torch.tensor([1.0, -1.0], dtype=D)
    g = [-float(negative_dual(t * d, fe, F)) for t in (1.0, 10.0, 100.0)]
    assert g[0] < g[1] < g[2] and g[2] > 100  # the certificate: the dual really is unbounded
    assert not hull_meets_epsilon_box(fe, F)
    assert hull_meets_epsilon_box(fe, F, epsilon=0.5)  # the box |f - f_hat| <= 0.5 reaches e1
    with pytest.warns(RuntimeWarning, match="dual is unbounded.*outside the convex hull.*l2 > 0"):
        res = fit_reirl(fe, F, l2=0.0)
    assert res.status == "unbounded" and not res.converged and res.diagnostics.bounded is False
    assert torch.isfinite(res.theta).all()
    # a sample with weight 0 (ln w = -inf) is not in the hull
    F3 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, -1.0]], dtype=D)
    assert hull_meets_epsilon_box(fe, F3) and not hull_meets_epsilon_box(fe, F3, torch.tensor([0.0, 0.0, -math.inf], dtype=D))
    # with l2 > 0 the same data give a bounded, converged fit (the prior bounds it; the data alone do not)
    reg = fit_reirl(fe, F, l2=1.0)
    assert reg.status == "ok" and reg.diagnostics.bounded and reg.diagnostics.hull_feasible is False


# ------------------------------------------------------------------------------------------- attained
def test_f_hat_on_the_hull_boundary_is_bounded_but_unattained_and_said_so():
    """A feature whose expert count is its smallest sampled count (an expert that never dies, samplers that do):
    g(theta) is bounded but rises toward its supremum only as theta runs off along the face's normal, so L-BFGS stops
    wherever its tolerance is met. The relative-interior LP says so; a prior or an interior f_hat makes it a result."""
    F = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]], dtype=D)  # feature 0: "died", 0 or 1
    fe = torch.tensor([0.0, 0.5], dtype=D)  # the expert never dies
    d = torch.tensor([-1.0, 0.0], dtype=D)
    g = [-float(negative_dual(t * d, fe, F)) for t in (1.0, 10.0, 30.0)]
    assert g[0] < g[1] < g[2] < math.log(2) and math.log(2) - g[2] < 1e-12  # rising to its finite sup, ln(4 / 2)
    assert hull_meets_epsilon_box(fe, F) and hull_relative_interior_margin(fe, F) <= INTERIOR_TOL
    with pytest.warns(RuntimeWarning, match="maximum is not attained.*boundary of the convex hull"):
        res = fit_reirl(fe, F, l2=0.0)
    assert res.diagnostics.bounded and res.diagnostics.attained is False and res.status == "unattained"
    assert not res.diagnostics.trusted and float(-res.theta[0]) > 5  # theta_0 is where the tolerance was met
    # the fitted theta_0 follows the tolerance, not the data: the verdict does not
    loose = fit_reirl(fe, F, l2=0.0, tol=1e-3, warn=False)
    assert loose.status == "unattained" and float(-loose.theta[0]) < float(-res.theta[0]) - 3
    assert fit_reirl(fe, F, l2=1.0, warn=False).status == "ok"
    inside = fit_reirl(torch.tensor([0.2, 0.5], dtype=D), F, l2=0.0, warn=False)
    assert inside.status == "ok" and inside.diagnostics.attained is True


@pytest.mark.parametrize("unit", [1e-8, 1.0, 1e8])
def test_relative_interior_margin_is_unit_free_and_ignores_zero_weights_and_duplicates(unit):
    F = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]], dtype=D) * unit
    centroid = torch.tensor([1 / 3, 1 / 3], dtype=D) * unit
    assert hull_relative_interior_margin(centroid, F) == pytest.approx(1.0, abs=1e-6)  # 3 distinct points
    assert hull_relative_interior_margin(torch.tensor([0.5, 0.0], dtype=D) * unit, F) <= INTERIOR_TOL  # an edge
    assert hull_relative_interior_margin(torch.tensor([0.3, 0.3], dtype=D) * unit, F) > 0.5
    lw = torch.tensor([0.0, 0.0, -math.inf, -math.inf], dtype=D)  # only the first edge has weight > 0
    assert hull_relative_interior_margin(torch.tensor([0.5, 0.0], dtype=D) * unit, F, lw) == pytest.approx(1.0, abs=1e-6)
    assert hull_relative_interior_margin(torch.tensor([2.0, 0.0], dtype=D) * unit, F) == -math.inf  # outside


def test_epsilon_box_reaching_inside_the_hull_is_attained_and_a_box_on_its_boundary_is_undecided():
    F = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]], dtype=D)
    fe = torch.tensor([0.0, 0.5], dtype=D)
    d = fit_diagnostics(torch.zeros(2, dtype=D), fe, F, epsilon=0.1)
    assert d.bounded and d.attained is True  # the box reaches x = 0.1, inside
    d = fit_diagnostics(torch.zeros(2, dtype=D), fe, F, epsilon=torch.tensor([0.0, 0.1], dtype=D))
    assert d.bounded and d.attained is None  # the LP is only sufficient with epsilon > 0: not decided, not refused


def test_hull_test_falls_back_to_interior_point_when_the_simplex_does_not_decide(monkeypatch):
    """A HiGHS simplex solve stopped by its time limit (status 1) is re-solved by HiGHS's interior point
    method, whose verdict is returned; every call carries the time limit."""
    import scipy.optimize

    from reirl_torch.objectives import diagnostics

    real, calls = scipy.optimize.linprog, []

    def stalled_simplex(c, **kw):
        calls.append((kw["method"], kw["options"]["time_limit"]))
        if kw["method"] == "highs":
            return scipy.optimize.OptimizeResult(status=1, message="Time limit reached")
        return real(c, **kw)

    monkeypatch.setattr(scipy.optimize, "linprog", stalled_simplex)
    F = torch.eye(2, dtype=D)
    assert hull_meets_epsilon_box(torch.tensor([0.5, 0.5], dtype=D), F)
    assert not hull_meets_epsilon_box(torch.tensor([1.2, 0.0], dtype=D), F)
    limit = diagnostics.HULL_LP_TIME_LIMIT
    assert calls == [("highs", limit), ("highs-ipm", limit)] * 2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_more_features_than_samples_is_unbounded(seed):
    """k >= N: the hull of N points has no interior in R^k, so a generic f_hat is outside it (the
    ball-in-a-cup case, 290 features and N = 100)."""
    g = torch.Generator().manual_seed(seed)
    F = torch.randn(8, 12, generator=g, dtype=D)
    fe = torch.randn(12, generator=g, dtype=D)
    diag = fit_diagnostics(torch.zeros(12, dtype=D), fe, F)
    assert diag.bounded is False and diag.status == "unbounded" and "unbounded" in diag.problem()


# ------------------------------------------------------------------------------------------- converged
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("optimizer,epsilon", [("lbfgs", 0.0), ("lbfgs", 0.02), ("proximal", 0.02)])
def test_converged_fit_meets_the_residual_tolerance(seed, optimizer, epsilon):
    fe, F, lw = _problem(seed)
    res = fit_reirl(fe, F, lw, epsilon, l2=0.1, optimizer=optimizer)
    assert res.converged and res.status == "ok"
    r = optimality_residual(res.theta, fe, F, lw, epsilon, l2=0.1, relative=True)
    assert r <= RESIDUAL_TOL and res.diagnostics.optimality_residual == pytest.approx(r)
    assert 1.0 <= res.diagnostics.tilted_ess <= F.shape[0] and 0 < res.diagnostics.max_weight <= 1
    # a tighter tolerance is honoured too (the fit runs until it holds, not for a number of steps)
    tight = fit_reirl(fe, F, lw, epsilon, l2=0.1, optimizer=optimizer, tol=1e-7, max_iter=500, warn=False)
    assert tight.diagnostics.optimality_residual <= 1e-7 or not tight.converged


def test_a_step_budget_that_runs_out_is_not_converged():
    fe, F, lw = _problem(3)
    with pytest.warns(RuntimeWarning, match="did not converge.*Raise the iteration cap"):
        res = fit_reirl(fe, F, lw, l2=0.01, max_iter=1)
    assert not res.converged and res.status == "unconverged"
    assert res.diagnostics.optimality_residual > RESIDUAL_TOL


@pytest.mark.parametrize("scale", [1e20, 1e8, 1e-8])
@pytest.mark.parametrize("optimizer,epsilon", [("lbfgs", 0.0), ("proximal", 0.02)])
def test_scale_invariance(scale, optimizer, epsilon):
    """Counts x 1e20 / 1e8 / 1e-8 (epsilon alike, l2 = 0): the same verdict, theta scaled by 1 / scale, and
    never theta = 0 with converged = True."""
    fe, F, lw = _problem(4)
    ref = fit_reirl(fe, F, lw, epsilon, l2=0.0, optimizer=optimizer)
    res = fit_reirl(fe * scale, F * scale, lw, epsilon * scale, l2=0.0, optimizer=optimizer)
    assert ref.converged and res.converged and res.status == ref.status == "ok"
    torch.testing.assert_close(res.theta * scale, ref.theta, rtol=1e-4, atol=1e-6)
    assert res.theta.abs().max() > 0
    assert res.diagnostics.optimality_residual <= RESIDUAL_TOL
    # theta = 0 is far from optimal at every scale, and the residual says so in the counts' own unit
    zero = fit_diagnostics(torch.zeros_like(fe), fe * scale, F * scale, lw, epsilon * scale)
    assert not zero.converged
    assert zero.optimality_residual == pytest.approx(fit_diagnostics(torch.zeros_like(fe), fe, F, lw, epsilon).optimality_residual, rel=1e-6)


# ------------------------------------------------------------------------------------------- selection
def _synthetic(seed: int, n: int, signal: float, M: int = 5000, N: int = 1000, k: int = 4):
    """Q uniform on M known trajectories; demonstrations from P*(tau) ∝ exp(theta* . f); N samples from Q.
    The true held-out log-likelihood of a theta is exact here (Z over the whole support)."""
    g = torch.Generator().manual_seed(seed)
    S = torch.randn(M, k, generator=g, dtype=D)
    theta_star = torch.randn(k, generator=g, dtype=D)
    theta_star = theta_star / theta_star.norm() * signal
    p = torch.softmax(S @ theta_star, 0)
    demos = S[torch.multinomial(p, n, replacement=True, generator=g)]
    F = S[torch.randint(0, M, (N,), generator=g)]

    def true_log_likelihood(theta: torch.Tensor) -> float:
        return float(p @ S @ theta - (torch.logsumexp(S @ theta, 0) - math.log(M)))

    return demos, F, true_log_likelihood


GRID = [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_selection_picks_the_largest_l2_when_the_expert_is_q(seed):
    """theta* = 0 (the demonstrations are Q's): every theta != 0 lowers the likelihood, the right l2 is the
    grid's largest."""
    demos, F, _ = _synthetic(seed, n=50, signal=0.0)
    table = select_regularization(demos, F, grid={"l2": GRID}, seed=seed)
    assert table["choice"]["l2"] == max(GRID)
    assert table["best_at_grid_edge"] == {0: None, 1: None, 2: "largest l2"}[seed]  # best: 1, 1, 1000
    assert len(table["grid"]) == len(GRID) and all(r["eligible"] for r in table["grid"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_selection_matches_the_oracle_l2_on_a_known_task(seed):
    """A strong reward and 300 demonstrations: the rule's l2 is small, and its fit is within 0.05 nats of
    the best true log-likelihood over the grid (the oracle, which knows P*)."""
    demos, F, true_ll = _synthetic(seed, n=300, signal=1.5)
    table = select_regularization(demos, F, grid={"l2": GRID}, seed=seed)
    scores = {l2: true_ll(fit_reirl(demos.mean(0), F, l2=l2, warn=False).theta) for l2 in GRID}
    assert table["choice"]["l2"] <= 1.0
    assert max(scores.values()) - scores[table["choice"]["l2"]] < 0.05
    # the same seed gives the same table; fit_reirl(regularization="auto") stores it and fits with its choice
    res = fit_reirl(demos.mean(0), F, regularization="auto", expert_trajectory_counts=demos, seed=seed,
                    selection_grid={"l2": GRID})
    assert res.selection == table and res.l2 == table["choice"]["l2"] and res.converged


def test_held_out_score_is_bounded_when_the_demo_is_outside_the_sample_hull():
    """Held-out samples at e1, e2 and (0.5, 0.5); a held-out demonstration at (1.5, -0.5) lies outside their
    hull. Along theta = t (1, -1) the plain score theta.f_d - ln Z_hat grows like t without bound; with the
    demonstration in its own normalizer it stays below ln(M + 1) and tends to it, for equal weights and
    for importance weights (the demonstration's own, or the samples' mean)."""
    from reirl_torch.selection import held_out_log_likelihood

    F = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]], dtype=D)
    demo = torch.tensor([[1.5, -0.5]], dtype=D)
    assert not hull_meets_epsilon_box(demo[0], F, None, 0.0)
    direction = torch.tensor([1.0, -1.0], dtype=D)
    ts = [1.0, 10.0, 100.0, 1000.0]
    old = [float(held_out_log_likelihood(t * direction, demo, F, demo_in_normalizer=False)) for t in ts]
    new = [float(held_out_log_likelihood(t * direction, demo, F)) for t in ts]
    assert all(b - a > 0.5 * (tb - ta) for a, b, ta, tb in zip(old, old[1:], ts, ts[1:]))  # grows like t
    assert old[-1] > 900
    assert all(math.isfinite(v) and v <= math.log(4) + 1e-12 for v in new)
    assert new[-1] == pytest.approx(math.log(4), abs=1e-9)
    lw = torch.tensor([0.0, -1.0, 0.5], dtype=D)
    mean_w = float(lw.exp().mean())
    for t in ts:
        v = float(held_out_log_likelihood(t * direction, demo, F, lw))  # w_d = mean sample weight
        assert v <= math.log((float(lw.exp().sum()) + mean_w) / mean_w) + 1e-12
        v_d = float(held_out_log_likelihood(t * direction, demo, F, lw, torch.tensor([-2.0], dtype=D)))
        assert v_d <= math.log((float(lw.exp().sum()) + math.exp(-2.0)) / math.exp(-2.0)) + 1e-12
    # a demonstration inside the hull: exp(theta.f_d) <= max_j exp(theta.f_j) <= M Z_old, so the demo's own
    # term moves the score by less than ln 2 at any theta (it changes the estimate, not its boundedness)
    inside = torch.tensor([[0.6, 0.4]], dtype=D)
    for t in ts:
        a = float(held_out_log_likelihood(t * direction, inside, F, demo_in_normalizer=False))
        b = float(held_out_log_likelihood(t * direction, inside, F))
        assert a - math.log(2 * 3 / 4) - 1e-12 <= b <= a + math.log(4 / 3) + 1e-12


def test_selection_no_longer_drifts_to_the_smallest_l2_on_an_outside_hull_task():
    """Demonstrations outside the samples' hull (all samples have f_1 + f_2 <= 1, the demonstrations ~1.4):
    the plain score rises without bound as l2 falls, so the old rule chooses the grid's smallest l2; with the
    demonstration in the normalizer the score is bounded by ln(M + 1) and every held-out fold stays finite."""
    from reirl_torch.selection import held_out_log_likelihood

    g = torch.Generator().manual_seed(0)
    F = torch.rand(200, 2, generator=g, dtype=D)
    F = F[F.sum(1) <= 1.0]
    demos = 0.7 + 0.05 * torch.randn(10, 2, generator=g, dtype=D)
    table = select_regularization(demos, F, grid={"l2": GRID}, seed=0)
    assert table["best"]["l2"] == min(GRID) and table["best_at_grid_edge"] == "smallest l2"  # the data do not bound it
    M = max(len(F) // table["folds"] + 1, 1)
    assert all(s <= math.log(M + 1) + 1e-9 for r in table["grid"] for s in r["fold_scores"])
    thetas = {l2: fit_reirl(demos.mean(0), F, l2=l2, warn=False).theta for l2 in GRID}
    old = [float(held_out_log_likelihood(thetas[l2], demos, F, demo_in_normalizer=False).mean()) for l2 in GRID]
    assert old == sorted(old, reverse=True) and old[0] > 10 * max(abs(old[-1]), 1.0)


def test_selection_refuses_what_it_cannot_hold_out():
    F = torch.rand(20, 3, dtype=D)
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        select_regularization(F[:1], F)
    with pytest.raises(ValueError, match="demo_log_weights must be"):
        select_regularization(F[:4], F, demo_log_weights=torch.zeros(3, dtype=D))
    with pytest.raises(ValueError, match="expert_trajectory_counts"):
        fit_reirl(F[:3].mean(0), F, regularization="auto")


def _segmented_demos(seed: int, n_demos: int = 8, segments: int = 10) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Samples from Q = N(0, I) and demonstrations drawn from Q too (theta* = 0), each cut into ``segments``
    near-copies of itself (the segments of one episode are not independent draws)."""
    g = torch.Generator().manual_seed(seed)
    F = torch.randn(600, 3, generator=g, dtype=D)
    demos = torch.randn(n_demos, 3, generator=g, dtype=D).repeat_interleave(segments, 0)
    demos = demos + 0.05 * torch.randn(demos.shape, generator=g, dtype=D)
    return demos, F, torch.arange(n_demos).repeat_interleave(segments)


def test_grouped_folds_hold_out_whole_groups_and_reduce_to_the_plain_folds():
    from reirl_torch.fit import _folds

    groups = torch.tensor([3, 3, 7, 1, 7, 7, 1, 9, 9, 3])
    folds = _folds(10, 3, torch.Generator().manual_seed(0), groups)
    assert sorted(torch.cat(folds).tolist()) == list(range(10))  # a partition
    for g in groups.unique():
        assert sum(bool(torch.isin(torch.nonzero(groups == g).flatten(), f).any()) for f in folds) == 1
    plain = _folds(10, 3, torch.Generator().manual_seed(0))
    ids = _folds(10, 3, torch.Generator().manual_seed(0), torch.arange(10))
    assert all(torch.equal(a, b) for a, b in zip(plain, ids))
    demos, F, groups = _segmented_demos(0)
    one_each = select_regularization(demos, F, grid={"l2": GRID}, seed=0, demo_groups=torch.arange(len(demos)),
                                     sample_groups=torch.arange(len(F)))
    assert one_each["grid"] == select_regularization(demos, F, grid={"l2": GRID}, seed=0)["grid"]
    # two demonstrations of 10 segments each: at most 2 folds, whatever was asked
    assert select_regularization(demos[:20], F, grid={"l2": [1.0]}, folds=5, demo_groups=groups[:20])["folds"] == 2


def test_grouped_folds_do_not_score_a_fit_on_segments_it_has_seen():
    """theta* = 0, but every demonstration is 10 near-identical segments. Segment folds hold out segments
    whose copies were fitted, so the rule believes the demonstrations' sample mean and picks a small l2 (0.1);
    folds over whole demonstrations score on unseen episodes and pick a larger one on every seed."""
    for seed in range(5):
        demos, F, groups = _segmented_demos(seed)
        plain = select_regularization(demos, F, grid={"l2": GRID}, seed=seed)["choice"]["l2"]
        grouped = select_regularization(demos, F, grid={"l2": GRID}, seed=seed, demo_groups=groups)
        assert grouped["choice"]["l2"] >= plain, seed
        assert grouped["choice"]["l2"] >= 1.0 and "whole groups" in grouped["rule"], seed
    assert plain <= 0.1


def test_selection_refuses_malformed_groups():
    demos, F, groups = _segmented_demos(0)
    with pytest.raises(ValueError, match=r"demo_groups must be an integer tensor of shape \[80\]"):
        select_regularization(demos, F, demo_groups=groups[:-1])
    with pytest.raises(ValueError, match="demo_groups must be an integer tensor"):
        select_regularization(demos, F, demo_groups=groups.double())
    with pytest.raises(ValueError, match=r"sample_groups must be an integer tensor of shape \[600\]"):
        select_regularization(demos, F, sample_groups=torch.zeros(5, dtype=torch.long))
    with pytest.raises(ValueError, match="demo_groups has 1 distinct ids over 10 rows"):
        select_regularization(demos[:10], F, demo_groups=groups[:10])
    with pytest.raises(ValueError, match="sample_groups has 2 distinct ids"):
        select_regularization(demos, F, sample_groups=torch.arange(600) % 2)


# ------------------------------------------------------------------------------------------- records
def test_a_record_of_an_unbounded_fit_is_marked_failed():
    from reirl_torch.reproduce import control
    from reirl_torch.reproduce.tabular import fit_reirl_record, format_table, markdown_tables, summarize

    F = torch.eye(2, dtype=D)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bad = fit_reirl(torch.tensor([1.5, -0.5], dtype=D), F, l2=0.0)
    good = fit_reirl(torch.tensor([0.75, 0.25], dtype=D), F, l2=0.0)
    base = {"method": "reirl", "num_demos": 10, "expected_return": 1.0, "reward_per_step": 0.5,
            "steps_to_goal": None, "offtrack_rate": None}
    recs = [{**base, "num_samples": 10, "seed": 0, **fit_reirl_record(bad)},
            {**base, "num_samples": 20, "seed": 0, **fit_reirl_record(good)}]
    assert recs[0]["status"] == "unbounded" and recs[0]["fit_diagnostics"]["bounded"] is False
    assert recs[1]["status"] == "ok"
    summ = summarize(recs)
    assert ("reirl", 10) not in summ and ("reirl", 20) in summ  # the failed fit is not a result
    row = [line for line in format_table(recs, "gridworld").splitlines() if line.startswith("reirl") and " 10 " in line]
    assert row and "failed" in row[0] and "1/1" in row[0]
    assert "failed" in markdown_tables(recs, "gridworld")
    # the control harness leaves it out of its means as well
    crec = [{"task": "t", "method": "reirl", "seed": s, "final": f, "curve": [{"env_steps": 1, "normalized": f}],
             "env_steps": 1, "status": st} for s, f, st in ((0, 0.9, "ok"), (1, 0.1, "unbounded"))]
    (s,) = control.summarize(crec)
    assert s["final_mean"] == pytest.approx(0.9) and s["failed"] == 1 and s["seeds"] == 1


# ------------------------------------------------------------------------------------------- Lightning
def test_module_stops_on_the_residual_and_stores_diagnostics_and_selection(tmp_path):
    import lightning.pytorch as L

    from reirl_torch.lightning import REIRLDataModule, REIRLModule, load_reirl_checkpoint

    grid = {"size": 5}
    dm = REIRLDataModule(env="gridworld", env_kwargs=grid, num_demos=8, num_samples=64, demo_horizon=10,
                         sample_horizon=10, num_envs=8, seed=0)
    module = REIRLModule(env="gridworld", env_kwargs=grid, regularization="auto")
    trainer = L.Trainer(max_epochs=200, logger=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=str(tmp_path), accelerator="cpu", deterministic=True)
    trainer.fit(module, datamodule=dm)
    assert trainer.current_epoch < 200  # stopped on the residual, not by the epoch cap
    d = module.fit_diagnostics
    assert d is not None and d.converged and d.status == "ok" and d.optimality_residual <= d.tolerance
    assert module.selection is not None and module.loss.l2 == module.selection["choice"]["l2"]
    path = tmp_path / "fit.ckpt"
    trainer.save_checkpoint(path)
    back = load_reirl_checkpoint(path)
    assert back.selection == module.selection and back.loss.l2 == module.loss.l2
    assert back.fit_diagnostics == d and d.attained is True  # l2 > 0: a finite maximizer
    # a checkpoint written before the diagnostics had ``attained`` still restores them (the field stays undecided)
    from reirl_torch.lightning import DIAGNOSTICS_KEY

    ckpt = torch.load(path, weights_only=False)
    del ckpt[DIAGNOSTICS_KEY]["attained"]
    torch.save(ckpt, tmp_path / "old.ckpt")
    old = load_reirl_checkpoint(tmp_path / "old.ckpt")
    assert old.fit_diagnostics == dataclasses.replace(d, attained=None)


def test_bilevel_fit_keeps_theta_exactly_optimal_for_the_learned_features(tmp_path):
    """optimizer='bilevel': theta*(phi) is solved to the tolerance at every step and for the final phi, so
    the fit's Eq. (7) residual meets it, while the feature weights phi move (outer steps)."""
    import lightning.pytorch as L

    from reirl_torch.fit import fit_reirl as exact_fit
    from reirl_torch.lightning import REIRLDataModule, REIRLModule
    from reirl_torch import keys
    from reirl_torch.data import Trajectories

    spec = {"class_path": "reirl_torch.features.MLPFeatures",
            "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 4, "hidden": [16]}}
    L.seed_everything(0)
    dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=8, num_samples=32, demo_horizon=10,
                         sample_horizon=10, num_envs=8, seed=0)
    module = REIRLModule(env="gridworld", env_kwargs={"size": 5}, features=spec, optimizer="bilevel", lr=0.05)
    before = [p.detach().clone() for p in module.feature_map.parameters()]
    L.Trainer(max_epochs=4, logger=False, enable_progress_bar=False, enable_model_summary=False,
              default_root_dir=str(tmp_path), accelerator="cpu").fit(module, datamodule=dm)
    assert any(not torch.equal(b, p) for b, p in zip(before, module.feature_map.parameters()))
    d = module.fit_diagnostics
    assert d is not None and d.converged and d.optimality_residual <= d.tolerance
    batch = dm.batch()
    with torch.no_grad():
        fe = module.loss.counts(batch[keys.EXPERT]).mean(0)
        fs = module.loss.counts(Trajectories(batch[keys.SAMPLED], validate=False))
    ref = exact_fit(fe, fs, l2=module.loss.l2)
    torch.testing.assert_close(module.theta.double(), ref.theta, rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="bilevel.*fixed"):
        REIRLModule(env="gridworld", env_kwargs={"size": 5}, optimizer="bilevel").configure_optimizers()
