"""The control harness's pieces on the shipped CartPole/Pendulum demonstrations (seconds)."""

from __future__ import annotations

import math

import pytest
import torch

from reirl_torch import keys
from reirl_torch.reproduce import control


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_shipped_demos_and_expert(task):
    demos = control.load_demos(task)
    assert len(demos) == 20
    rets = control.trajectory_returns(demos)
    from reirl_torch.ppo import load_policy

    _, config = load_policy(control.DATA / f"{task}_expert.pt")
    assert config.env == task
    # the expert is far better than the uniform policy on its own demonstrations
    samples = control.uniform_samples(task, 20, seed=0)
    assert rets.mean() > control.trajectory_returns(samples).mean() + (100 if task == "cartpole" else 300)
    # a subset drawn by seed is reproducible and differs across seeds
    a, b, c = (control.load_demos(task, 10, seed=s) for s in (1, 1, 2))
    assert torch.equal(a.td[keys.ACTION], b.td[keys.ACTION]) and not torch.equal(a.td[keys.ACTION], c.td[keys.ACTION])


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_reirl_reward_ranks_expert_above_uniform(task):
    demos = control.load_demos(task, 10, seed=0)
    samples = control.uniform_samples(task, control.TASKS[task]["num_samples"], seed=1)
    assert torch.equal(samples.log_importance_weights(), torch.zeros(len(samples)))  # pi = U
    reward, info = control.fit_reward(task, demos, samples)
    held_out = control.uniform_samples(task, 50, seed=2)
    fm = control.feature_map(task)
    g = control.TASKS[task]["gamma_counts"]
    learned = lambda t: t.feature_counts(fm, g).to(torch.float64) @ reward.theta.to(torch.float64)  # noqa: E731
    assert learned(control.load_demos(task, 10, seed=5)).mean() > learned(held_out).mean()
    assert info["converged"] or info["negative_dual"] < 0


def test_summary_and_steps_to():
    curve = [{"env_steps": 10, "normalized": 0.2}, {"env_steps": 20, "normalized": 0.95}]
    assert control.steps_to(curve, 0.9) == 20 and control.steps_to(curve, 0.99) is None
    dip = [{"env_steps": 10, "normalized": 0.95}, {"env_steps": 20, "normalized": 0.5}, {"env_steps": 30, "normalized": 0.9},
           {"env_steps": 40, "normalized": 1.0}]
    assert control.steps_to(dip, 0.9) == 10 and control.steps_to_stay(dip, 0.9) == 30
    assert control.steps_to_stay(dip[:2], 0.9) is None and control.steps_to_stay(dip, 1.0) == 40
    recs = [{"task": "t", "method": "reirl", "seed": s, "final": f, "curve": curve, "env_steps": 20}
            for s, f in ((0, 0.9), (1, 1.0))]
    (s,) = control.summarize(recs)
    assert s["final_mean"] == pytest.approx(0.95) and s["seeds_reaching_0.9"] == 2
    assert s["seeds_staying_0.9"] == 2 and s["median_steps_to_stay_0.9"] == 20


def test_recover_finds_the_shipped_experts_and_checkpoints():
    from pathlib import Path

    from reirl_torch.ppo.recover import _expert_policy_path

    for task in ("cartpole", "pendulum"):
        assert _expert_policy_path(task).is_file()
        assert (Path(__file__).resolve().parent.parent / "checkpoints" / f"{task}.ckpt").is_file()


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_shipped_checkpoint_rebuilds_the_recipe_reward(task):
    from pathlib import Path

    from reirl_torch.lightning import REIRLModule

    ckpt = Path(__file__).resolve().parent.parent / "checkpoints" / f"{task}.ckpt"
    module = REIRLModule.load_from_checkpoint(ckpt, map_location="cpu")
    assert module.hparams.env == task
    reward = module.reward()
    assert reward.theta.shape == (15,) and torch.isfinite(reward.theta).all()
    # the fitted reward prefers the expert's steps to the uniform policy's (per step, on average)
    demos, samples = control.load_demos(task, 5, seed=0), control.uniform_samples(task, 20, seed=3)
    per_step = lambda t: (reward.reward(t.td) * t.mask).sum() / t.mask.sum()  # noqa: E731
    assert per_step(demos) > per_step(samples)


@pytest.mark.slow  # kept out of the default suite for its time; `pytest -m slow` runs it
def test_adaptive_record_counts_every_env_step():
    """The reirl_adaptive row (Lightning DataModule rounds + final PPO), tiny budget: record shape, finite
    mixture weights, and env steps = uniform samples + every round's PPO frames and samples + final PPO.
    No performance claim."""
    tiny = {"num_samples": 12, "eval_episodes": 2,
            "adaptive": {"rounds": 2, "round_frames": 256, "round_samples": 3, "lbfgs_max_iter": 5},
            "ppo_overrides": {"frames_per_batch": 128, "num_envs": 4, "num_epochs": 1, "minibatch_size": 64}}
    rec = control.run_one("cartpole", "reirl_adaptive", 7, frames=1536, settings=tiny)
    fit = rec["fit"]
    assert rec["method"] == "reirl_adaptive" and fit["round_sizes"] == [12, 3, 3]
    assert fit["log_weights_finite"] and len(fit["per_epoch"]) == 3 and len(fit["rounds"]) == 2
    assert [h["num_samples"] for h in fit["per_epoch"]] == [12, 15, 18]
    uniform = control.uniform_samples("cartpole", 12, seed=control.run_seeds(7)["samples"])  # round 0 = reirl's
    u_steps = int(uniform.mask.sum())
    parts = u_steps + sum(r["ppo_frames"] + r["sample_steps"] for r in fit["rounds"])
    assert rec["sample_steps"] == parts and rec["env_steps"] == parts + rec["ppo_frames"]
    assert all(r["ppo_frames"] == 512 and 3 <= r["sample_steps"] <= 3 * 500 for r in fit["rounds"])  # 1536 // 3 -> 4 batches
    # the final PPO gets what is left of the reirl/GAIL budget (uniform steps + frames), rounded up to a batch
    assert rec["env_steps"] >= u_steps + 1536 and rec["env_steps"] - (u_steps + 1536) < 128
    steps = [c["env_steps"] for c in rec["curve"]]
    assert steps == sorted(steps) and len(steps) >= 3 and rec["final"] == rec["curve"][-1]["normalized"]
    assert rec["curve"][0]["env_steps"] == u_steps + fit["rounds"][0]["ppo_frames"]


@pytest.mark.slow  # kept out of the default suite for its time; `pytest -m slow` runs it
def test_bc_sampler_record_counts_its_samples_and_starts_ppo_fresh():
    """The reirl_bc row: uniform round 0 + one round of BC episodes (mixture weights), no PPO rounds, tiny."""
    tiny = {"num_samples": 12, "eval_episodes": 2, "bc_epochs": 3,
            "bc_sampler": {"rounds": 0, "round_frames": 0, "round_samples": 3, "bc_samples": 3, "lbfgs_max_iter": 5,
                           "final_warm_start": False},
            "ppo_overrides": {"frames_per_batch": 128, "num_envs": 4, "num_epochs": 1, "minibatch_size": 64}}
    rec = control.run_one("cartpole", "reirl_bc", 7, frames=512, settings=tiny)
    fit = rec["fit"]
    assert fit["round_sizes"] == [12, 3] and fit["log_weights_finite"] and len(fit["per_epoch"]) == 1
    (bc_round,) = fit["rounds"]
    assert bc_round["ppo_frames"] == 0 and bc_round["sample_steps"] >= 3
    u_steps = int(control.uniform_samples("cartpole", 12, seed=control.run_seeds(7)["samples"]).mask.sum())
    assert rec["sample_steps"] == u_steps + bc_round["sample_steps"]
    # the BC sampler is not RE-IRL's policy: the curve starts with the final PPO's evaluations
    assert rec["curve"][0]["env_steps"] > rec["sample_steps"]
    assert rec["env_steps"] == rec["sample_steps"] + rec["ppo_frames"] and rec["ppo_frames"] >= 128
    # mixture weights: sum_m (N_m/N) pi_m(tau) >= (N_0/N) U(tau) for every tau, so ln w <= ln(N / N_0) = ln(15/12)
    lo, hi = fit["log_weights_range"]
    assert lo < hi <= math.log(15 / 12) + 1e-9


def test_hoeffding_thresholds_ignore_padding_and_match_section_4_1():
    """CartPole's uniform samples end early (padded): the bias feature is 1 on every valid step, so its
    range, and its eps, are 0; every other eps is section 4.1's formula on the valid-step ranges."""
    demos = control.load_demos("cartpole", 10, seed=0)
    samples = control.uniform_samples("cartpole", 30, seed=1)
    assert not samples.mask.all()  # there is padding to ignore
    eps = control.hoeffding_thresholds("cartpole", demos, samples, 0.1)
    fm = control.feature_map("cartpole")
    f = torch.cat([t.features(fm)[t.mask] for t in (demos, samples)]).to(torch.float64)
    g, H, n = control.TASKS["cartpole"]["gamma_counts"], demos.horizon, len(demos)
    direct = math.sqrt(-math.log(1 - 0.1) / (2 * n)) * (g ** (H + 1) - 1) / (g - 1) * (f.max(0).values - f.min(0).values)
    assert eps[0] == 0 and torch.allclose(eps, direct) and (eps[1:] > 0).all()
    # a larger delta (the "confidence" reading) gives larger thresholds, hence a sparser theta
    _, tight = control.fit_reward("cartpole", demos, samples, hoeffding_delta=0.1)
    _, loose = control.fit_reward("cartpole", demos, samples, hoeffding_delta=0.9)
    assert loose["num_zero_theta"] >= tight["num_zero_theta"] and loose["epsilon"][1] > tight["epsilon"][1]
    with pytest.raises(ValueError, match="delta"):
        control.hoeffding_thresholds("cartpole", demos, samples, 1.5)


def test_feature_range_skips_padding_and_refuses_an_empty_batch():
    samples = control.uniform_samples("cartpole", 8, seed=3)
    fm = control.feature_map("cartpole")
    lo, hi = samples.feature_range(fm)
    assert lo[0] == hi[0] == 1.0  # the bias; features() is 0 on padding
    f = samples.features(fm)[samples.mask]
    assert torch.equal(lo, f.min(0).values) and torch.equal(hi, f.max(0).values)
    empty = type(samples)(samples.td.clone().set(keys.MASK, torch.zeros_like(samples.mask)), validate=False)
    with pytest.raises(ValueError, match="no valid step"):
        empty.feature_range(fm)


def test_ppo_true_control_row_trains_on_the_env_reward():
    tiny = {"eval_episodes": 2, "ppo_overrides": {"frames_per_batch": 128, "num_envs": 4, "num_epochs": 1,
                                                 "minibatch_size": 64}}
    rec = control.run_one("cartpole", "ppo_true", 3, frames=256, settings=tiny)
    assert rec["method"] == "ppo_true" and rec["sample_steps"] == 0 and "fit" not in rec
    assert rec["env_steps"] == rec["ppo_frames"] == 256 and rec["final"] == rec["curve"][-1]["normalized"]


def test_rerun_reuses_records_only_while_their_task_settings_are_unchanged(tmp_path, monkeypatch):
    import copy
    import json

    calls = []

    def fake_run_one(task, method, seed, *, frames=None):
        calls.append((task, method, seed))
        return {"task": task, "method": method, "seed": seed, "final": 0.5, "env_steps": 10,
                "curve": [{"env_steps": 10, "normalized": 0.5}], "wall_time_s": 0.0}

    monkeypatch.setattr(control, "run_one", fake_run_one)
    kw = dict(seeds=1, methods=["reirl"], out=tmp_path, verbose=False)
    control.reproduce_control(["cartpole", "pendulum"], **kw)
    assert calls == [("cartpole", "reirl", 0), ("pendulum", "reirl", 0)]
    control.reproduce_control(["cartpole", "pendulum"], **kw)  # nothing changed: nothing reruns
    assert len(calls) == 2
    changed = copy.deepcopy(control.TASKS)
    changed["cartpole"]["ppo_overrides"] = {"gamma": 0.5}
    monkeypatch.setattr(control, "TASKS", changed)
    with pytest.raises(ValueError, match="tasks: .* there, .* now"):  # other settings: refused, nothing is lost
        control.reproduce_control(["cartpole", "pendulum"], **kw)
    assert len(calls) == 2
    from reirl_torch.reproduce import harness

    with harness.out_choice("fresh"):  # the old records move to replaced_0/, every task reruns
        control.reproduce_control(["cartpole", "pendulum"], **kw)
    assert calls[2:] == [("cartpole", "reirl", 0), ("pendulum", "reirl", 0)]
    assert (tmp_path / "replaced_0" / "results.json").is_file()
    saved = json.loads((tmp_path / "results.json").read_text())
    assert sorted((r["task"], r["method"]) for r in saved["records"]) == [("cartpole", "reirl"), ("pendulum", "reirl")]
    assert saved["tasks"]["cartpole"]["ppo_overrides"] == {"gamma": 0.5}


def test_expert_recipe_keeps_the_settings_that_trained_the_shipped_expert(monkeypatch):
    """make_demos must reproduce the shipped CartPole expert: its PPO is EXPERT_PPO's, not the recalibrated preset."""
    import reirl_torch.ppo as ppo

    seen = {}

    def fake_train_ppo(env, reward, **kw):
        seen.update(kw, batch=tuple(env.batch_size), reward=reward)
        return "result"

    monkeypatch.setattr(ppo, "train_ppo", fake_train_ppo)
    assert control.train_expert("cartpole", seed=0) == "result"
    assert seen["reward"] is None and seen["batch"] == (16,)
    assert (seen["gamma"], seen["lmbda"], seen["lr"], seen["frames_per_batch"]) == (0.99, 0.95, 3e-4, 2048)
    assert ppo.RECOVERY_PRESETS["cartpole"]["gamma"] == 0.98  # users' `reirl recover` gets the calibrated one
    control.train_expert("pendulum", seed=0)  # no override: the preset itself
    assert seen["gamma"] == ppo.RECOVERY_PRESETS["pendulum"]["gamma"] and seen["batch"] == (32,)


def test_lbfgs_stalls_on_the_l1_kinks_and_the_proximal_solver_does_not():
    """Seen on Pendulum seed 9 with delta 0.9: L-BFGS (which treats eps_i |theta_i| as smooth) returned
    theta = 0, a constant reward, though the cos gap exceeds its threshold; it now warns with its optimality
    residual. The control rows' exact solver (FISTA) satisfies Eq. (7)'s condition and keeps the cos term."""
    from reirl_torch.fit import fit_reirl, optimality_residual
    from reirl_torch.objectives import theta_zero_is_optimal

    sd = control.run_seeds(9)
    cfg = control.TASKS["pendulum"]
    demos = control.load_demos("pendulum", cfg["num_demos"], seed=sd["demos"])
    samples = control.uniform_samples("pendulum", cfg["num_samples"], seed=sd["samples"])
    fm = control.feature_map("pendulum")
    fe = demos.feature_counts(fm, cfg["gamma_counts"]).double().mean(0)
    fs = samples.feature_counts(fm, cfg["gamma_counts"]).double()
    eps = control.hoeffding_thresholds("pendulum", demos, samples, 0.9)
    assert not theta_zero_is_optimal(fe, fs, None, eps)  # the cos gap (82) exceeds its eps (59)
    # fit_reirl's L-BFGS no longer stops there: it runs to the residual tolerance, finishing with the exact
    # prox where L-BFGS stalls at the kinks, and reports it converged only when Eq. (7) holds
    lbfgs = fit_reirl(fe, fs, None, eps, l2=cfg["l2"])
    assert lbfgs.converged and lbfgs.diagnostics.optimality_residual <= lbfgs.diagnostics.tolerance
    assert optimality_residual(lbfgs.theta, fe, fs, None, eps, l2=cfg["l2"], relative=True) <= 1e-6
    assert lbfgs.theta[1] > 0  # the cos term is kept
    reward, info = control.fit_reward("pendulum", demos, samples, hoeffding_delta=0.9)
    assert info["solver"]["optimizer"] == "proximal" and not info["theta_zero_optimal"]
    assert info["optimality_residual"] < 1e-2 and reward.theta[1] > 0  # the upright (cos) term survives
    assert int((reward.theta.abs() > 0).sum()) < reward.theta.numel()  # exact zeros: the L1 term is exact


def test_theta_zero_is_optimal_is_the_kkt_condition():
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import theta_zero_is_optimal

    F = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]], dtype=torch.float64)
    fe = torch.tensor([0.6, 0.4], dtype=torch.float64)  # the gap at theta = 0 is (0.1, -0.1)
    assert theta_zero_is_optimal(fe, F, None, 0.1) and not theta_zero_is_optimal(fe, F, None, 0.09)
    with pytest.warns(RuntimeWarning, match="theta = 0 is the optimum"):
        res = fit_reirl(fe, F, None, 0.1, l2=1.0, optimizer="proximal")
    assert torch.equal(res.theta, torch.zeros(2, dtype=torch.float64))
    moved = fit_reirl(fe, F, None, 0.05, l2=1.0, optimizer="proximal")
    assert moved.converged and moved.theta[0] > 0 > moved.theta[1]
