"""Ball-in-a-cup: model, env, batched path, demonstrations, features, protocol."""

from __future__ import annotations

import json
import math

import mujoco
import pytest
import torch

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import (
    FEATURE_NAMES,
    HORIZON,
    XML_PATH,
    BallInCupEnv,
    BallInCupFeatures,
    BallInCupSimulator,
    MovementPrimitive,
    trajectory_outcome,
)
from reirl_torch.reproduce.ball_in_cup import (
    REGIMES,
    BallInCupTask,
    ExplorationMixture,
    fit_reirl_theta,
    format_table,
    load_demos,
    perturb_movements,
    reproduce_ball_in_cup,
    spearman,
)


@pytest.fixture(scope="module")
def task():
    return BallInCupTask()


def test_model_loads():
    m = mujoco.MjModel.from_xml_path(str(XML_PATH))
    assert (m.nq, m.nv, m.nu, m.na) == (10, 9, 3, 3)
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert list(m.actuator_dyntype) == [mujoco.mjtDyn.mjDYN_INTEGRATOR] * 3
    assert m.tendon_limited[0] and m.tendon_range[0, 1] == pytest.approx(0.4)


def test_env_specs_seed_and_random_start():
    from torchrl.envs.utils import check_env_specs

    env = BallInCupEnv(seed=3, max_episode_steps=20)
    check_env_specs(env)
    a = torch.full((20, 1, 3), 2.0)

    def run(e):
        td = e.reset()
        obs = [td[keys.OBSERVATION]]
        for t in range(20):
            td[keys.ACTION] = a[t]
            td = e.step(td)["next"]
            obs.append(td[keys.OBSERVATION])
        return torch.stack(obs)

    o1 = run(BallInCupEnv(seed=5, max_episode_steps=20))
    o2 = run(BallInCupEnv(seed=5, max_episode_steps=20))
    o3 = run(BallInCupEnv(seed=6, max_episode_steps=20))
    assert torch.equal(o1, o2)
    assert not torch.equal(o1[0], o3[0])  # the initial ball velocity is randomized under the seed
    td = BallInCupEnv(seed=0, max_episode_steps=7).rollout(100)
    assert td[keys.STEP_COUNT].tolist() == [[0, 1, 2, 3, 4, 5, 6]]
    assert bool(td["next", keys.TRUNCATED][0, -1])


def test_batched_matches_stepwise():
    mp = MovementPrimitive()
    z = torch.randn(1, mp.num_params, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 3
    acts = mp.accelerations(z).to(torch.float32)[:, :60]
    env = BallInCupEnv(seed=11, max_episode_steps=60)

    def policy(td):
        td[keys.ACTION] = acts[:, int(td[keys.STEP_COUNT][0])]
        return td

    ref = env.rollout(60, policy=policy)[0]  # [T]
    sim = BallInCupSimulator()
    s0 = sim.initial_state(1, ball_velocity=ref[keys.OBSERVATION][0, 9:12][None])
    bat = sim.rollout(acts, s0)[0]
    assert set(bat.keys(True, True)) == set(ref.keys(True, True))
    for key in ref.keys(True, True):
        assert torch.equal(bat[key], ref[key].reshape(bat[key].shape)), key


def test_movement_primitive_ends_at_rest(task):
    demos = load_demos()
    td = task.rollout(demos["params"][:3])
    v_cup = td["next", keys.OBSERVATION][:, -1, 3:6]
    assert v_cup.abs().max() < 0.01
    # rotation about the vertical axis keeps the cup speed profile
    z = demos["params"][:1]
    a, ar = task.mp.accelerations(z), task.mp.accelerations(task.mp.rotate(z, 0.7))
    assert torch.allclose(a[..., :2].norm(dim=-1), ar[..., :2].norm(dim=-1), atol=1e-9)


def test_demos_catch_vary_and_held_out_share_no_base(task):
    demos = load_demos()
    n_exp, n_held = len(demos["expert_index"]), len(demos["heldout_index"])
    assert (n_exp, n_held) == (10, 21) and demos["params"].shape[0] == 31
    assert sorted(torch.cat([demos["expert_index"], demos["heldout_index"]]).tolist()) == list(range(31))
    out = task.evaluate(demos["params"])
    assert bool(out["clean"].all()), "every synthesized movement is a clean catch"
    # held-out movements share no base catch with the demonstrations
    assert not set(demos["base"][demos["heldout_index"]].tolist()) & set(demos["base"][demos["expert_index"]].tolist())
    # timing varies: re-timed by 0.85-1.15, entry steps spread over more than 0.1 s
    assert float(demos["warp"].min()) >= 0.85 and float(demos["warp"].max()) <= 1.15
    assert int(demos["entry_step"].max() - demos["entry_step"].min()) > 10
    held = demos["params"][demos["heldout_index"]]
    for norm in REGIMES.values():
        zp, tries = perturb_movements(task, held, torch.Generator().manual_seed(0), norm=norm)
        outp = task.evaluate(zp)
        assert not bool(outp["caught"].any())
        assert bool((outp["rim_distance"] >= 0.03).all())
        assert torch.allclose((zp - held).norm(dim=1), torch.full((n_held,), norm, dtype=torch.float64))
        assert bool((tries >= 1).all())
    with pytest.raises(ValueError, match="norm"):
        perturb_movements(task, held, torch.Generator().manual_seed(0), norm=-1.0)


def test_time_warp_keeps_rest_and_retimes():
    mp = MovementPrimitive()
    z = load_demos()["params"][:2]
    assert torch.allclose(mp.time_warp(z, 1.0), z, atol=1e-8)
    a = mp.accelerations(mp.time_warp(z, 1.1))
    assert float(a.sum(1).abs().max()) < 1e-9  # the cup still ends at rest
    # the slower movement's cup path has its peak speed later
    v, vw = mp.accelerations(z).cumsum(1).norm(dim=-1), a.cumsum(1).norm(dim=-1)
    assert bool((vw.argmax(1) > v.argmax(1)).all())
    with pytest.raises(ValueError, match="factor"):
        mp.time_warp(z, 0.0)


def test_search_check_reaches_the_catch_from_the_catch(task):
    from reirl_torch.reproduce.ball_in_cup import evaluate_reward, true_objective

    held = load_demos()["params"][load_demos()["heldout_index"]][:3]
    small = {"population": 4, "elites": 2, "iterations": 2, "std_floor_fraction": 0.25}
    res = evaluate_reward(task, true_objective(), held, held, 2.0, torch.Generator().manual_seed(0), small)
    # the search's first candidate is its start: starting at the catch, it reaches the catch's own reward
    assert res["search_reaches"] == 1.0 and res["starts"] == 3 and res["test_rollouts"] == 3 * 4 * 2 + 3 + 3  # search, final check, the catches


def test_two_stage_search_refines_without_rescoring_and_spends_its_declared_rollouts():
    from reirl_torch.reproduce.ball_in_cup import SEARCH, cem_search, run_search, search_rollouts

    scored = []

    def score(z):  # a smooth objective with its optimum at 1; counts what is scored
        scored.append(z.shape[0])
        return -(z - 1.0).pow(2).sum(1)

    z0 = torch.zeros(3, 42, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    z1, s1 = cem_search(score, z0, 0.3, population=10, elites=3, iterations=8, std_floor=0.07, generator=g)
    n1 = sum(scored)
    z2, s2 = cem_search(score, z1, 0.07, population=10, elites=3, iterations=8, std_floor=0.015, generator=g,
                        keep_elites=True, incumbent=(z1, s1))
    assert sum(scored) - n1 == 3 * 10 * 8  # the incumbents are not scored again
    assert (s2 >= s1).all() and torch.allclose(score(z2), s2)  # elitist: never worse; the score is the one returned
    scored.clear()
    z, s = run_search(score, z0, 2.0, torch.Generator().manual_seed(1))
    assert sum(scored) == 3 * search_rollouts() == 3 * 160 and z.shape == z0.shape
    # the refinement stage is what the broad stage alone lacks, on the same budget's first half
    zb, sb = run_search(score, z0, 2.0, torch.Generator().manual_seed(1), {k: SEARCH[k] for k in
                                                                          ("population", "elites", "iterations", "std_floor_fraction")})
    assert (s >= sb).all()
    with pytest.raises(ValueError, match="unknown keys"):
        run_search(score, z0, 2.0, g, {**SEARCH, "popsize": 3})


def test_the_hull_lp_that_stalled_the_simplex_is_decided(task, monkeypatch):
    """Run seed 1's N = 300 samples (290 features, the paper's Hoeffding epsilon) stalled HiGHS's dual simplex
    for over 15 minutes; with a 1 s simplex limit the interior point fallback decides it in seconds:
    f_hat's epsilon box misses the samples' hull (the paper's dual is unbounded there)."""
    import time

    from reirl_torch.objectives import diagnostics
    from reirl_torch.reproduce.ball_in_cup import SAMPLE_SCALES, ExplorationMixture, _generator, _samples, hoeffding_epsilon

    demos = load_demos()
    z = demos["params"].to(torch.float64)
    smp = _samples(task, ExplorationMixture(z[demos["expert_index"]], SAMPLE_SCALES), 300, _generator(1, "reirl", 300))
    fhat = ((task.evaluate(z[demos["expert_index"]])["counts"] - smp["mean"]) / smp["std"]).mean(0)
    varied = (smp["F"].max(0).values - smp["F"].min(0).values) > 0
    eps = hoeffding_epsilon(smp["F"], 10)
    monkeypatch.setattr(diagnostics, "HULL_LP_TIME_LIMIT", 1.0)
    t0 = time.perf_counter()
    assert diagnostics.hull_meets_epsilon_box(fhat[varied], smp["F"][:, varied], None, eps[varied]) is False
    assert time.perf_counter() - t0 < 30


def test_features_shape_and_names(task):
    from reirl_torch.features import FeatureMap

    fm = BallInCupFeatures()
    assert isinstance(fm, FeatureMap)
    assert fm.num_features == 29 and len(fm.feature_names) == 29 and fm.feature_names == FEATURE_NAMES
    assert FEATURE_NAMES[-1] == "in_cup" and "distance" in FEATURE_NAMES and "angle" in FEATURE_NAMES
    demos = load_demos()
    td = task.rollout(demos["params"][:2])
    f = fm(td)
    assert f.shape == (2, HORIZON, 29)
    # in-cup feature matches the env reward, and the ball ends in the cup for a catch
    assert torch.equal(f[..., -1], td["next", keys.REWARD][..., 0])
    assert bool((f[:, -1, -1] == 1).all())
    # squares are squares
    assert torch.allclose(f[..., 14:28], f[..., :14] ** 2)
    assert task.feature_map.num_features == 290 and len(task.feature_map.feature_names) == 290
    from reirl_torch.objectives import discounted_feature_counts

    counts = task.counts(td)
    assert counts.shape == (2, 290)
    ref = discounted_feature_counts(task.feature_map(td).double(), gamma=1.0)
    assert torch.allclose(counts, ref, rtol=1e-5, atol=1e-5)


def test_fit_reirl_theta_matches_moments():
    g = torch.Generator().manual_seed(0)
    F = torch.randn(400, 5, generator=g, dtype=torch.float64)
    fhat = torch.tensor([0.5, -0.3, 0.0, 0.2, 0.1], dtype=torch.float64)
    theta = fit_reirl_theta(fhat, F, epsilon=0.0, iterations=3000, tol=0.0)
    p = torch.softmax(F @ theta, 0)
    assert torch.allclose(p @ F, fhat, atol=1e-4)


def test_mmp_prefers_expert_like_sample():
    from reirl_torch.baselines.mmp_continuous import mmp_subgradient

    F = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    theta = mmp_subgradient(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), F, iterations=100)
    assert int((F @ theta).argmax()) == 1


def test_exploration_mixture_log_prob_is_exact():
    g = torch.Generator().manual_seed(0)
    centres = torch.randn(3, 4, generator=g, dtype=torch.float64)
    pi = ExplorationMixture(centres, (0.5, 2.0))
    z = pi.sample(50, g)
    ref = torch.stack(
        [
            torch.distributions.MultivariateNormal(c, s**2 * torch.eye(4, dtype=torch.float64)).log_prob(z)
            for s in (0.5, 2.0)
            for c in centres
        ]
    )
    assert torch.allclose(pi.log_prob(z), torch.logsumexp(ref, 0) - math.log(6))
    with pytest.raises(ValueError, match="scales"):
        ExplorationMixture(centres, (0.0,))


def test_tempered_weights_reach_the_ess_floor():
    from reirl_torch.objectives import effective_sample_size
    from reirl_torch.reproduce.ball_in_cup import _tempered

    log_w = torch.linspace(0, 200, 100, dtype=torch.float64)  # collapsed: ESS ~ 1
    lw, tau = _tempered(log_w, 0.2)
    assert 0 < tau < 1 and float(effective_sample_size(lw)) == pytest.approx(20, rel=1e-3)
    lw, tau = _tempered(torch.zeros(10, dtype=torch.float64), 0.2)
    assert tau == 1.0


def test_spearman():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert spearman(a, a * 10) == pytest.approx(1.0)
    assert spearman(a, -a) == pytest.approx(-1.0)
    assert spearman(torch.tensor([1.0, 1.0, 2.0]), torch.tensor([1.0, 2.0, 3.0])) == pytest.approx(0.866025, abs=1e-5)
    assert spearman(torch.ones(3), a[:3]) == 0.0


def test_mmp_hinge_solve_is_certified_optimal():
    from reirl_torch.baselines.mmp_continuous import mmp_hinge_solve

    g = torch.Generator().manual_seed(0)
    F = torch.randn(60, 5, generator=g, dtype=torch.float64)
    fhat = torch.randn(5, generator=g, dtype=torch.float64) + 1.0
    loss = (F - fhat).abs().mean(1)
    lam = 0.1

    def c(th):
        return 0.5 * lam * th @ th + (F @ th + loss).max() - th @ fhat

    sol = mmp_hinge_solve(fhat, F, loss, regularization=lam, tol=1e-9)
    assert sol.converged and sol.gap <= 1e-9 * max(1.0, abs(sol.objective))
    assert float(c(sol.theta)) == pytest.approx(sol.objective)
    # no perturbation lowers the objective (it is the minimum up to the certified gap)
    for _ in range(50):
        d = 1e-3 * torch.randn(5, generator=g, dtype=torch.float64)
        assert float(c(sol.theta + d)) >= sol.objective - 1e-9
    with pytest.raises(ValueError, match="regularization"):
        mmp_hinge_solve(fhat, F, loss, regularization=0.0)


def test_mmp_hinge_working_set_solve_is_the_full_solve():
    """A pool larger than the working set is solved on a growing working set, certified on the whole pool."""
    from reirl_torch.baselines.mmp_continuous import mmp_hinge_solve

    g = torch.Generator().manual_seed(1)
    F = torch.randn(800, 8, generator=g, dtype=torch.float64)
    fhat = torch.randn(8, generator=g, dtype=torch.float64) * 0.3 + 0.5
    loss = (F - fhat).abs().mean(1)
    full = mmp_hinge_solve(fhat, F, loss, regularization=0.1, tol=1e-8, working_set=10**6)
    small = mmp_hinge_solve(fhat, F, loss, regularization=0.1, tol=1e-8, working_set=16)
    assert full.converged and small.converged
    s = F @ small.theta + loss  # the certificate is over every row, not only the working set
    assert float(s.max() - small.alpha @ s) <= 1e-8 * max(1.0, abs(small.objective))
    assert small.objective == pytest.approx(full.objective, rel=1e-6, abs=1e-7)
    assert torch.allclose(small.theta, full.theta, atol=1e-3)
    with pytest.raises(ValueError, match="working_set"):
        mmp_hinge_solve(fhat, F, loss, working_set=0)


def test_mmp_policy_search_counts_rollouts_converges_and_learns():
    from reirl_torch.baselines.mmp_continuous import mmp_policy_search

    # 1-D movements z; features = closeness to +1 and to -1; the expert sits at +1.
    def counts(z):
        return torch.stack([-(z[:, 0] - 1) ** 2, -(z[:, 0] + 1) ** 2], 1)

    calls = []

    def counts_of(z):
        calls.append(z.shape[0])
        return counts(z)

    explore = lambda m, g: 2 * torch.randn(m, 1, generator=g, dtype=torch.float64)  # noqa: E731
    res = mmp_policy_search(counts(torch.ones(1, 1))[0], counts_of, explore, rollouts_per_step=30, steps=20,
                            generator=torch.Generator().manual_seed(0))
    assert res.rollouts == sum(calls) == 30 * res.rounds and res.converged and res.rounds < 20
    assert len(res.violation) == len(res.gap) == res.rounds  # f_hat in the pool: round 1 checks too
    assert max(res.violation[-1], 0.0) + res.gap[-1] <= 0.01  # the certificate: violation + solve gap
    assert min(res.hinge) >= 0.0  # the expert's own counts (loss 0) bound the hinge below
    grid = torch.linspace(-2, 2, 81, dtype=torch.float64)[:, None]
    assert float(grid[(counts(grid) @ res.theta).argmax()]) > 0.0  # the learned reward prefers the expert side
    one = torch.ones(1, 1, dtype=torch.float64)
    assert float(((counts(one) - counts(-one)) @ res.theta)[0]) > 0
    capped = mmp_policy_search(counts(torch.ones(1, 1))[0], counts, explore, rollouts_per_step=30, steps=1,
                               generator=torch.Generator().manual_seed(0))
    assert not capped.converged and capped.rounds == 1  # theta = 0 is violated: one round is not enough
    bare = mmp_policy_search(counts(torch.ones(1, 1))[0], counts, explore, rollouts_per_step=30, steps=1,
                             expert_in_pool=False, generator=torch.Generator().manual_seed(0))
    assert not bare.converged and bare.violation == []  # without f_hat one round cannot check convergence
    with pytest.raises(ValueError, match="rollouts_per_step"):
        mmp_policy_search(torch.zeros(2), counts_of, explore, rollouts_per_step=2)


def test_quick_reproduce(tmp_path):
    recs = reproduce_ball_in_cup(quick=True, out=tmp_path, verbose=False)
    methods = {r["method"] for r in recs}
    assert methods == {"reirl", "reirl_auto", "mmp", "mean_difference", "true_objective", "random_theta"}
    assert {r["regime"] for r in recs} == set(REGIMES)
    for r in recs:
        # a failed fit (unbounded dual / unconverged fit or hinge) is recorded without a success rate
        if r["status"] == "ok":
            assert 0.0 <= r["success_rate"] <= 1.0 and r["successes"] == round(r["success_rate"] * r["starts"])
            assert 0.0 <= r["search_reaches"] <= 1.0 and r["test_rollouts"] > 0
            # a miss the reward scores at least as high as the catch is one the search reached
            assert 0.0 <= r["reward_misses"] <= min(r["search_reaches"], 1.0 - r["success_rate"]) + 1e-12
        else:
            assert r["success_rate"] is None and r["search_reaches"] is None and r["test_rollouts"] == 0
        assert -1.0 <= r["spearman"] <= 1.0
        assert r["num_samples"] in (30, 60) or (r["num_samples"] is None and r["method"] in ("true_objective", "random_theta"))
        if r["method"] in ("reirl", "reirl_auto"):
            assert r["status"] == r["fit_diagnostics"]["status"]
            assert r["rollouts"] == r["num_samples"] and 0.0 <= r["sample_success"] <= 1.0
        if r["method"] == "reirl_auto" and r["status"] == "ok":
            assert r["selection"]["choice"]["l2"] == r["l2"] > 0
        if r["method"] == "reirl":  # N = 30 / 60 samples of 290 features and no l2: the dual is unbounded
            assert r["status"] == "unbounded"
        if r["method"] == "mmp":  # rounds x N policy-search rollouts + its standardizing batch of N // 3
            assert r["rollouts"] == r["rounds"] * 3 * (r["num_samples"] // 3) + r["num_samples"] // 3
            assert r["status"] == ("ok" if r["converged"] else "unconverged")
        if r["method"] == "true_objective":
            assert r["spearman"] == pytest.approx(1.0)
    table = format_table(recs)
    assert "failed" in table and "random_theta" in table and "mean_difference" in table
    saved = json.loads((tmp_path / "results.json").read_text())
    assert len(saved) == len(recs) and saved[0].keys() >= {"method", "num_samples", "seed", "regime", "success_rate"}
    assert (tmp_path / "figure.png").stat().st_size > 1000 and (tmp_path / "weights.png").stat().st_size > 1000
    assert math.isfinite(recs[0]["elapsed_s"]) and recs[0]["cpu_s"] > 0
    # a record depends only on its own (method, N, seed, regime): the mean difference alone gives the same records
    alone = reproduce_ball_in_cup(quick=True, out=tmp_path / "alone", verbose=False, methods=("mean_difference",))
    pick = lambda rs: [(r["num_samples"], r["regime"], r["success_rate"], r["spearman"]) for r in rs  # noqa: E731
                       if r["method"] == "mean_difference"]
    assert pick(alone) == pick(recs)


def test_interrupted_reproduction_resumes_its_finished_groups(tmp_path):
    """results.json is written after every (seed, N, method) group; a rerun with the same settings keeps the
    groups already there and runs only the rest, to the same records; other settings start afresh."""
    kw = dict(quick=True, out=tmp_path, verbose=False, methods=("mean_difference",))
    full = reproduce_ball_in_cup(**kw)
    assert [r["num_samples"] for r in full] == [30, 30, 60, 60]
    # an interruption after the first group: its records only, marked so that a recomputation would show
    kept = [dict(r, marker=1) for r in full[:2]]
    for r in kept:
        del r["elapsed_s"], r["cpu_s"]  # stamped after the loop: an interrupted run has none
    (tmp_path / "results.json").write_text(json.dumps(kept, indent=1))
    resumed = reproduce_ball_in_cup(**kw)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("elapsed_s", "cpu_s", "marker")} for r in rs]  # noqa: E731
    assert [r.get("marker") for r in resumed] == [1, 1, None, None] and strip(resumed) == strip(full)
    assert json.loads((tmp_path / "results.json").read_text())[0]["marker"] == 1
    assert "elapsed_s" not in resumed[0] and resumed[2]["elapsed_s"] >= 0  # each record: its own process's cost
    # other settings (here the regimes) are another experiment: refused, nothing lost; --fresh moves it aside
    from reirl_torch.reproduce import harness

    with pytest.raises(ValueError, match="regimes: .* there, .* now"):
        reproduce_ball_in_cup(**kw, regimes={"hard": 8.0})
    with harness.out_choice("fresh"):
        other = reproduce_ball_in_cup(**kw, regimes={"hard": 8.0})
    assert all("marker" not in r for r in other) and {r["regime"] for r in other} == {"hard"}
    assert json.loads((tmp_path / "replaced_0" / "results.json").read_text())[0]["marker"] == 1


def _synthetic_samples(n: int, k: int = 12, seed: int = 0) -> tuple[dict, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    counts = torch.randn(n, k, generator=g, dtype=torch.float64) * torch.linspace(0.5, 50.0, k, dtype=torch.float64)
    demos = counts[:10].clone() * 0.3 + 2.0  # 10 "demonstrations" near the samples
    mean, std = counts.mean(0), counts.std(0)
    return {"F": (counts - mean) / std, "mean": mean, "std": std,
            "ev": {"caught": torch.zeros(n, dtype=torch.bool), "counts": counts}}, demos


@pytest.mark.parametrize("rule", ["paper", "auto"])
def test_reirl_rows_are_the_library_fit_and_its_diagnostics(rule):
    """The reproduction's RE-IRL rows are ``reirl_torch.fit.fit_reirl`` on the standardized counts, and their
    status is ``fit_diagnostics``'s verdict on the returned theta."""
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives.diagnostics import fit_diagnostics
    from reirl_torch.reproduce.ball_in_cup import AUTO_GRID, hoeffding_epsilon, learn_reirl

    smp, demos = _synthetic_samples(400)
    rew = learn_reirl(smp, demos, rule=rule, seed=3)
    fd = (demos - smp["mean"]) / smp["std"]
    eps = hoeffding_epsilon(smp["F"], 10)
    auto = {} if rule == "paper" else {"regularization": "auto", "seed": 3, "selection_grid": AUTO_GRID,
                                        "expert_trajectory_counts": fd}
    ref = fit_reirl(fd.mean(0), smp["F"], None, eps, optimizer="proximal" if rule == "paper" else "lbfgs",
                    l2=0.0, warn=False, **auto)
    assert torch.allclose(rew.theta, ref.theta) and rew.status == ref.status == rew.info["fit_diagnostics"]["status"]
    diag = fit_diagnostics(rew.theta, fd.mean(0), smp["F"], None, eps * (rew.info.get("epsilon_scale", 1.0)),
                           l2=rew.info["l2"])
    assert diag.status == rew.status
    # the learned score is theta . standardized counts of whatever is simulated
    assert torch.allclose(rew.score(smp["ev"]), smp["F"] @ rew.theta)


def test_reirl_paper_row_with_fewer_samples_than_features_is_a_failed_fit():
    from reirl_torch.reproduce.ball_in_cup import learn_reirl

    smp, demos = _synthetic_samples(8, k=12)  # 8 samples, 12 features: f_hat's epsilon box misses the hull
    rew = learn_reirl(smp, demos * 5.0, rule="paper")
    assert rew.status == "unbounded" and rew.info["fit_diagnostics"]["bounded"] is False


def test_demonstrations_ship_as_a_trajectories_file(task):
    from reirl_torch.data import load_demonstrations
    from reirl_torch.lightning import REIRLDataModule
    from reirl_torch.reproduce.ball_in_cup import TRAJECTORIES_PATH

    demos = load_demos()
    traj = load_demonstrations(TRAJECTORIES_PATH)
    assert tuple(traj.td.batch_size) == (10, HORIZON)
    # the same movements as the reproduction's demonstrations: equal feature counts
    ref = task.evaluate(demos["params"][demos["expert_index"]])["counts"]
    assert torch.allclose(task.counts(traj.td), ref)
    # the card's data module takes them (the horizon comes from the file)
    dm = REIRLDataModule(env="ball_in_cup", demos_path="package://reirl_torch/data/ball_in_cup_demo_trajectories.pt",
                         num_samples=10)
    assert dm.demos_path.endswith("ball_in_cup_demo_trajectories.pt")
