"""The any-env pipeline: continuous/discrete gym envs, importance weights from recorded log-probs,
fit/resume/seed determinism, neural features with normalization, diagnostics, unbounded duals and
model-free adaptive rounds."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import lightning.pytorch as L
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

pytest.importorskip("gymnasium")

from torchrl.modules import NormalParamExtractor, ProbabilisticActor, TanhNormal  # noqa: E402

from reirl_torch import keys  # noqa: E402
from reirl_torch.adaptive import register_round_trainer  # noqa: E402
from reirl_torch.collection import collect_episodes, policy_log_prob  # noqa: E402
from reirl_torch.data import Trajectories  # noqa: E402
from reirl_torch.envs import make  # noqa: E402
from reirl_torch.lightning import REIRLDataModule, REIRLModule, UnboundedDualError, load_reirl_checkpoint  # noqa: E402
from reirl_torch.policies import UniformActionPolicy, uniform_log_density  # noqa: E402

PENDULUM = "gym:Pendulum-v1"
H = 20
LINEAR = {  # reward linear in the torque and |observation| entries of the step
    "class_path": "reirl_torch.features.LinearFeatures",
    "init_args": {"in_keys": [["next", "observation"], "action"], "in_dims": [3, 1]},
}
MLP = {
    "class_path": "reirl_torch.features.MLPFeatures",
    "init_args": {"in_keys": [["next", "observation"], "action"], "in_dims": [3, 1], "num_features": 4, "hidden": [8]},
}


def _env_fn(batch=4):
    return lambda: make(PENDULUM, batch_size=[batch])


def _tanh_actor(loc_bias: float = 0.0, seed: int = 0) -> ProbabilisticActor:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 2), NormalParamExtractor())
    with torch.no_grad():
        net[0].bias[0] += loc_bias
    spec = make(PENDULUM, batch_size=[1]).action_spec
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[keys.OBSERVATION], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0},
        return_log_prob=True,
        log_prob_key=keys.SAMPLING_LOG_PROB,
        spec=spec,
    )


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory) -> Path:
    """Demonstrations of a policy that pushes with positive torque (loc bias +1.5)."""
    traj = collect_episodes(_env_fn(), _tanh_actor(1.5, seed=1), 6, H, seed=123)
    return traj.save(tmp_path_factory.mktemp("demos") / "pendulum_demos.pt")


def test_tanh_normal_weights_against_uniform_known_answer():
    """ln w = sum_t ln U - ln pi, with U = 1/4 on [-2, 2] and pi a TanhNormal actor, recomputed by hand."""
    actor = _tanh_actor(0.3)
    env = make(PENDULUM, batch_size=[1])
    U = UniformActionPolicy(env.action_spec, batch_dims=1)
    assert U.log_density == pytest.approx(-math.log(4.0))
    traj = collect_episodes(_env_fn(), actor, 8, H, baseline=U, seed=0)
    td = traj.td
    a = td[keys.ACTION].double()
    assert (a.abs() < 2).all()  # TanhNormal: strictly inside the box, never clipped
    with torch.no_grad():
        loc, scale = actor.module[0].module(td[keys.OBSERVATION])
    z = torch.atanh(a / 2.0)  # a = 2 tanh(z), z ~ N(loc, scale)
    log_pi = torch.distributions.Normal(loc.double(), scale.double()).log_prob(z) - torch.log(2.0 * (1 - torch.tanh(z) ** 2))
    direct = (-math.log(4.0) - log_pi.sum(-1)).sum(-1)
    torch.testing.assert_close(traj.log_importance_weights().double(), direct, rtol=0, atol=5e-3)
    # the recorded log-prob is that of the executed action, and re-evaluating it gives the same number
    torch.testing.assert_close(policy_log_prob(actor, td), td[keys.SAMPLING_LOG_PROB], rtol=0, atol=1e-3)


def test_uniform_density_needs_bounded_actions():
    from torchrl.data import Bounded, Categorical, Unbounded

    assert uniform_log_density(Categorical(3))[2] == pytest.approx(-math.log(3))
    box = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 5.0]), shape=(2,))
    assert uniform_log_density(box)[2] == pytest.approx(-math.log(2.0) - math.log(5.0))
    with pytest.raises(ValueError, match="no uniform baseline U.*log_prob\\(observation, action\\)"):
        uniform_log_density(Unbounded(shape=(2,)))


def _dm(demos_file, **kw):
    base = dict(env=PENDULUM, demos_path=str(demos_file), num_samples=16, sample_horizon=H, num_envs=8, seed=0)
    base.update(kw)
    return REIRLDataModule(**base)


def _trainer(root: Path, epochs: int) -> L.Trainer:
    cb = L.callbacks.ModelCheckpoint(dirpath=root / "ckpt", save_last=True, every_n_epochs=1)
    return L.Trainer(max_epochs=epochs, logger=False, callbacks=[cb], enable_progress_bar=False,
                     enable_model_summary=False, deterministic=True, default_root_dir=root)


def _fit(root, demos_file, epochs, module_kw, dm_kw=None, ckpt_path=None):
    L.seed_everything(0)
    module = REIRLModule(**{"env": PENDULUM, **module_kw})
    dm = _dm(demos_file, **(dm_kw or {}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _trainer(root, epochs).fit(module, datamodule=dm, ckpt_path=ckpt_path)
    return module, dm


def test_pendulum_fit_runs_resumes_and_is_deterministic(tmp_path, demos_file):
    kw = {"features": LINEAR, "gamma": 0.99, "l2": 1.0, "lbfgs_max_iter": 3}
    a, dm = _fit(tmp_path / "a", demos_file, 4, kw)
    b, _ = _fit(tmp_path / "b", demos_file, 4, kw)
    assert torch.equal(a.theta, b.theta) and a.theta.abs().sum() > 0
    # the demonstrator pushes with positive torque: the learned reward rewards it
    assert a.theta[3] > 0
    # uniform pi = uniform U: every weight is exactly 1
    assert torch.equal(dm.mixture_log_weights(), torch.zeros(16, dtype=torch.float64))
    _fit(tmp_path / "part", demos_file, 2, kw)
    resumed, _ = _fit(tmp_path / "part", demos_file, 4, kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert torch.equal(resumed.theta, a.theta)
    loaded = load_reirl_checkpoint(tmp_path / "a" / "ckpt" / "last.ckpt")
    assert torch.equal(loaded.theta, a.theta) and loaded.model is None
    for name in ("ess", "ess_fraction", "feature_gap", "max_weight", "log_weight_spread", "theta_norm"):
        assert math.isfinite(a.diagnostics[name])


def test_proximal_fit_with_hoeffding_eps_is_exact_deterministic_and_resumes(tmp_path, demos_file):
    """optimizer='proximal' (exact L1): the same seed gives the same theta, a resumed fit (the line search's
    step size is in the optimizer state) equals the straight one, and theta meets Eq. (7)'s condition."""
    from reirl_torch.objectives import optimality_residual

    kw = {"features": LINEAR, "gamma": 0.99, "l2": 1.0, "lbfgs_max_iter": 40, "hoeffding_delta": 0.5,
          "optimizer": "proximal"}
    a, dm = _fit(tmp_path / "a", demos_file, 4, kw)
    b, _ = _fit(tmp_path / "b", demos_file, 4, kw)
    assert torch.equal(a.theta, b.theta) and (a.loss.epsilon > 0).all()
    _fit(tmp_path / "part", demos_file, 2, kw)
    resumed, _ = _fit(tmp_path / "part", demos_file, 4, kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert torch.equal(resumed.theta, a.theta)
    fe = a.loss.counts(dm.expert).mean(0)
    fs = a.loss.counts(dm.sampled[0])
    assert optimality_residual(a.theta, fe, fs, dm.mixture_log_weights(), a.loss.epsilon, l2=1.0) < 1e-3 * (1 + float(fe.abs().max()))


def test_mlp_features_normalization_is_fitted_and_checkpointed(tmp_path, demos_file):
    kw = {"features": MLP, "gamma": 0.99, "l2": 1.0, "optimizer": "adam", "lr": 0.05, "weight_decay": 1e-4}
    a, dm = _fit(tmp_path / "a", demos_file, 4, kw)
    fm = a.feature_map
    assert fm.normalization_fitted
    steps = torch.cat([dm.expert.td[("next", keys.OBSERVATION)][dm.expert.mask], dm.sampled[0].td[("next", keys.OBSERVATION)][dm.sampled[0].mask]])
    torch.testing.assert_close(fm.input_loc[:3], steps.mean(0), rtol=0, atol=1e-5)
    torch.testing.assert_close(fm.input_scale[:3], steps.double().std(0, unbiased=False).float(), rtol=1e-4, atol=1e-5)
    _fit(tmp_path / "part", demos_file, 2, kw)
    resumed, _ = _fit(tmp_path / "part", demos_file, 4, kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert torch.equal(resumed.theta, a.theta)
    loaded = load_reirl_checkpoint(tmp_path / "a" / "ckpt" / "last.ckpt")
    assert torch.equal(loaded.feature_map.input_loc, fm.input_loc)
    td = dm.expert.td
    torch.testing.assert_close(loaded.reward().reward(td), a.reward().reward(td))


def test_unbounded_dual_is_detected_and_low_ess_reported(tmp_path, demos_file):
    """Features = the torque only: the demonstrator's total torque lies outside every sampled count's
    range, so without l2 the dual is unbounded."""
    torque = {"class_path": "reirl_torch.features.LinearFeatures", "init_args": {"in_keys": ["action"], "in_dims": [1]}}
    L.seed_everything(0)
    module = REIRLModule(env=PENDULUM, features=torque, gamma=1.0, l2=0.0, max_theta_norm=50.0)
    dm = _dm(demos_file, num_samples=8)
    with pytest.raises(UnboundedDualError, match="unbounded.*add or raise l2.*num_samples.*resample_every"), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _trainer(tmp_path, 20).fit(module, datamodule=dm)
    with pytest.warns(RuntimeWarning, match="effective sample size"):
        L.seed_everything(0)
        ok = REIRLModule(env=PENDULUM, features=torque, gamma=1.0, l2=1e-3, max_theta_norm=None, ess_warn_fraction=0.3)
        _trainer(tmp_path / "l2", 3).fit(ok, datamodule=_dm(demos_file, num_samples=8))
    assert ok.low_ess and ok.min_ess_fraction < 0.3


def test_cartpole_discrete_episodes_are_masked_and_weighted(tmp_path):
    dm = REIRLDataModule(env="gym:CartPole-v1", demo_horizon=30, num_samples=12, num_envs=4, seed=0,
                         samples_path=None, baseline="uniform")
    # no expert registered for gym ids: demonstrations must come from a file
    with pytest.raises(ValueError, match="demos_path"):
        dm.setup("fit")
    pi = UniformActionPolicy(make("gym:CartPole-v1", batch_size=[1]).action_spec, batch_dims=1)
    demos = collect_episodes(lambda: make("gym:CartPole-v1", batch_size=[4]), pi, 5, 30, seed=9)
    path = demos.save(tmp_path / "cp.pt")
    dm = REIRLDataModule(env="gym:CartPole-v1", demos_path=str(path), num_samples=12, num_envs=4, seed=0)
    dm.setup("fit")
    s = dm.sampled[0]
    assert s.horizon == 30 and (s.lengths < 30).any()  # random pushes terminate early
    lu = s.td[keys.BASELINE_LOG_PROB]
    assert torch.equal(lu[s.mask], torch.full_like(lu[s.mask], -math.log(2))) and (lu[~s.mask] == 0).all()
    torch.testing.assert_close(dm.baseline_log_probs, -math.log(2) * s.lengths.double())
    feats = {"class_path": "reirl_torch.features.LinearFeatures",
             "init_args": {"in_keys": [["next", "observation"]], "in_dims": [4], "bias": True}}
    module = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, lbfgs_max_iter=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _trainer(tmp_path, 2).fit(module, datamodule=dm)
    assert torch.isfinite(module.theta).all()
    # Hoeffding's eps (section 4.1) on these padded episodes: ranges over valid steps only, so the bias
    # feature (1 on every real step, 0 on padding) gets eps = 0
    hoef = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, lbfgs_max_iter=3, hoeffding_delta=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _trainer(tmp_path / "hoef", 1).fit(hoef, datamodule=dm)
    f = torch.cat([t.features(hoef.feature_map)[t.mask] for t in (dm.expert, dm.sampled[0])])
    bias = (f == 1).all(0)
    assert bias.sum() == 1
    from reirl_torch.objectives import hoeffding_epsilon

    want = hoeffding_epsilon(len(dm.expert), 0.1, 0.99, dm.expert.horizon, f.min(0).values, f.max(0).values)
    torch.testing.assert_close(hoef.loss.epsilon, want.to(hoef.loss.epsilon.dtype))
    assert hoef.loss.epsilon[bias].item() == 0 and (hoef.loss.epsilon[~bias] > 0).all()
    # thresholds above every feature gap (delta near 1, random demonstrations): theta = 0 is the optimum
    wide = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, lbfgs_max_iter=3, epsilon=1e6)
    with pytest.warns(RuntimeWarning, match="theta = 0 is the optimum"):
        _trainer(tmp_path / "wide", 1).fit(wide, datamodule=dm)
    assert wide.theta.abs().max() < 1e-3
    # thresholds that bind on some features: torch's L-BFGS step (forced here on a fixed feature map)
    # treats the kinks as smooth and says how far it stopped
    kinked = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, lbfgs_max_iter=50, hoeffding_delta=0.9)
    kinked._exact_theta_solve = lambda: False  # the torch L-BFGS step (what learnable feature maps take)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _trainer(tmp_path / "kinked", 1).fit(kinked, datamodule=dm)
    from reirl_torch.fit import optimality_residual

    fe = kinked.loss.counts(dm.expert).mean(0)
    fs = kinked.loss.counts(dm.sampled[0])
    residual = optimality_residual(kinked.theta, fe, fs, dm.sampled[0].log_importance_weights(), kinked.loss.epsilon, l2=1.0)
    warned = [w for w in caught if "optimality condition" in str(w.message) or "theta = 0 is the optimum" in str(w.message)]
    assert residual > 1.0 and len(warned) == 1 and "optimality condition" in str(warned[0].message)
    # the default on one process: fit_reirl's exact solve, whose solver handles the kinks
    solved = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, hoeffding_delta=0.9)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _trainer(tmp_path / "solved", 3).fit(solved, datamodule=dm)
    assert not [w for w in caught if "optimality condition" in str(w.message)]
    assert solved.fit_diagnostics.converged
    # the exact path: optimizer="proximal" meets the condition and matches fit_reirl's FISTA on the same counts
    exact = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=0.99, l2=1.0, lbfgs_max_iter=2000,
                        hoeffding_delta=0.9, optimizer="proximal")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _trainer(tmp_path / "exact", 2).fit(exact, datamodule=dm)
    assert not [w for w in caught if "optimality condition" in str(w.message)]
    lw = dm.sampled[0].log_importance_weights()
    assert optimality_residual(exact.theta, fe, fs, lw, exact.loss.epsilon, l2=1.0) < 1e-3 * (1 + float(fe.abs().max()))
    from reirl_torch.fit import fit_reirl

    ref = fit_reirl(fe, fs, lw, exact.loss.epsilon.double(), l2=1.0, optimizer="proximal", max_iter=5000)
    torch.testing.assert_close(exact.theta.double(), ref.theta, atol=1e-3, rtol=1e-3)
    mlp = {"class_path": "reirl_torch.features.MLPFeatures",
           "init_args": {"in_keys": [["next", "observation"]], "in_dims": [4], "num_features": 2, "hidden": [4]}}
    with pytest.raises(ValueError, match="learnable"):
        REIRLModule(env="gym:CartPole-v1", features=mlp, optimizer="proximal")


# ---------------------------------------------------------------- model-free adaptive rounds
def _constant_actor(loc: float) -> ProbabilisticActor:
    net = nn.Sequential(nn.Linear(3, 2), NormalParamExtractor())
    with torch.no_grad():
        net[0].weight.zero_()
        net[0].bias.copy_(torch.tensor([loc, 0.0]))
    spec = make(PENDULUM, batch_size=[1]).action_spec
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[keys.OBSERVATION], out_keys=["loc", "scale"]), in_keys=["loc", "scale"],
        distribution_class=TanhNormal, distribution_kwargs={"low": -2.0, "high": 2.0}, return_log_prob=True,
        log_prob_key=keys.SAMPLING_LOG_PROB, spec=spec,
    )


def _grid_train(env_fn, reward, *, seed, previous, grid=(-1.0, 0.0, 1.0)):
    """A cheap, deterministic round trainer: the constant-torque TanhNormal actor whose mean torque has
    the highest learned reward on a fixed batch of states."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(64, 3, generator=g)
    scores = []
    for loc in grid:
        a = torch.full((64, 1), 2 * math.tanh(loc))
        td = TensorDict({"next": {keys.OBSERVATION: obs}, keys.ACTION: a}, [64])
        scores.append(float(reward.reward(td).mean()))
    best = grid[max(range(len(grid)), key=scores.__getitem__)]
    actor = _constant_actor(best)
    return actor, {"loc": torch.tensor(best), "weights": actor.state_dict()}


def _grid_rebuild(state, env):
    actor = _constant_actor(float(state["loc"]))
    actor.load_state_dict(state["weights"])
    return actor


register_round_trainer("test_grid", _grid_train, _grid_rebuild)


def test_model_free_rounds_mixture_weights_and_exact_resume(tmp_path, demos_file):
    kw = {"features": LINEAR, "gamma": 0.99, "l2": 1.0, "lbfgs_max_iter": 3}
    dm_kw = {"resample_every": 2, "resample_size": 8, "round_trainer": "test_grid", "sampling_policy": None}
    full, dm = _fit(tmp_path / "full", demos_file, 6, kw, dm_kw)
    assert dm.round_sizes() == [16, 8, 8, 8] and dm.round_log_probs.shape == (4, 40)
    # every entry of the [M, N] table is ln pi_m(tau_j), recomputed here from the round policies
    all_td = torch.cat([t.td for t in dm.sampled], 0)
    mask = all_td[keys.MASK]
    for m, pol in enumerate(dm.round_policies):
        direct = torch.where(mask, policy_log_prob(pol, all_td).double(), 0.0).sum(-1)
        torch.testing.assert_close(dm.round_log_probs[m], direct, rtol=0, atol=5e-3)
    sizes = torch.tensor([16.0, 8, 8, 8], dtype=torch.float64)
    mix = torch.logsumexp(dm.round_log_probs + (sizes / 40).log()[:, None], 0)
    torch.testing.assert_close(dm.mixture_log_weights(), dm.baseline_log_probs - mix)
    torch.testing.assert_close(dm.baseline_log_probs, -math.log(4.0) * mask.sum(-1).double())
    # interrupted after 3 epochs (one round), resumed to 6: same rounds, same theta
    _fit(tmp_path / "part", demos_file, 3, kw, dm_kw)
    resumed, dm2 = _fit(tmp_path / "part", demos_file, 6, kw, dm_kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert dm2.round_sizes() == dm.round_sizes()
    assert torch.equal(dm2.round_log_probs, dm.round_log_probs)
    assert torch.equal(resumed.theta, full.theta)


def test_max_rounds_stops_the_rounds_and_history_keeps_every_epoch(tmp_path, demos_file):
    """max_rounds = 2 with a round after every epoch: epochs 0 and 1 add rounds, epoch 2 only fits, and the fit
    stops there (theta solved exactly, no round pending) although max_epochs is 4."""
    kw = {"features": LINEAR, "gamma": 0.99, "l2": 1.0, "lbfgs_max_iter": 3}
    dm_kw = {"resample_every": 1, "resample_size": 8, "max_rounds": 2, "round_trainer": "test_grid", "sampling_policy": None}
    module, dm = _fit(tmp_path / "r", demos_file, 4, kw, dm_kw)
    assert dm.round_sizes() == [16, 8, 8] and dm.round_log_probs.shape == (3, 32)
    assert [h["epoch"] for h in module.history] == [0, 1, 2]
    assert [h["num_samples"] for h in module.history] == [16, 24, 32]  # each epoch's fit, before its round
    assert module.fit_diagnostics.converged
    assert module.history[-1]["theta"] == module.theta.tolist()
    assert all(0 < h["ess"] <= h["num_samples"] + 1e-9 for h in module.history)
    with pytest.raises(ValueError, match="max_rounds"):
        REIRLDataModule(env=PENDULUM, demos_path=str(demos_file), max_rounds=-1)


def test_demonstrations_from_a_flat_ted_folder(tmp_path):
    """A TED folder of consecutive steps (a replay buffer's layout) is split at ("next", "done")."""
    env = make("gym:CartPole-v1")
    pi = UniformActionPolicy(env.action_spec, seed=0)
    env.set_seed(0)
    rollouts = [env.rollout(40, pi) for _ in range(3)]
    flat = torch.cat(rollouts, 0)
    flat.memmap(tmp_path / "ted")
    demos = Trajectories.load(tmp_path / "ted")
    assert demos.lengths.tolist() == [r.batch_size[0] for r in rollouts]
    assert torch.equal(demos.td[keys.ACTION][1, : rollouts[1].batch_size[0]], rollouts[1][keys.ACTION])
    dm = REIRLDataModule(env="gym:CartPole-v1", demos_path=str(tmp_path / "ted"), num_samples=4, sample_horizon=40, num_envs=2, seed=0)
    dm.setup("fit")
    assert len(dm.expert) == 3 and dm.sample_horizon == 40


def test_ppo_round_trainer_rounds_and_exact_resume(tmp_path, demos_file):
    """The built-in 'ppo' round trainer (reirl_torch.ppo.train_ppo on the current reward), tiny budget."""
    ppo = pytest.importorskip("reirl_torch.ppo")
    from reirl_torch.envs import registered

    if not hasattr(ppo, "train_ppo") or "pendulum" not in registered():
        pytest.skip("reirl_torch.ppo.train_ppo / the batched 'pendulum' port are not on this branch yet")
    # the batched torch port of Pendulum-v1 (same observation layout as the gymnasium demos)
    kw = {"env": "pendulum", "features": LINEAR, "gamma": 0.99, "l2": 1.0, "lbfgs_max_iter": 3}
    rk = {"total_frames": 160, "frames_per_batch": 80, "minibatch_size": 40, "num_epochs": 1, "num_envs": 4}
    dm_kw = {"env": "pendulum", "resample_every": 1, "resample_size": 4, "round_kwargs": rk, "num_samples": 8}
    full, dm = _fit(tmp_path / "full", demos_file, 2, kw, dm_kw)
    assert dm.round_sizes() == [8, 4, 4] and dm.round_states[1]["trainer"] == "ppo"
    new = dm.sampled[1]
    recorded = torch.where(new.mask, new.td[keys.SAMPLING_LOG_PROB].double(), 0.0).sum(-1)
    torch.testing.assert_close(dm.round_log_probs[1, 8:12], recorded)
    torch.testing.assert_close(
        torch.where(new.mask, policy_log_prob(dm.round_policies[1], new.td).double(), 0.0).sum(-1), recorded, rtol=0, atol=1e-3
    )
    _fit(tmp_path / "part", demos_file, 1, kw, dm_kw)
    resumed, dm2 = _fit(tmp_path / "part", demos_file, 2, kw, dm_kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert torch.equal(dm2.round_log_probs, dm.round_log_probs) and torch.equal(resumed.theta, full.theta)

    # `reirl recover --init-policy last_round` starts PPO from the fit's last round actor, read from the checkpoint
    import reirl_torch.ppo.recover as rec

    ckpt = tmp_path / "full" / "ckpt" / "last.ckpt"
    actor = rec.initial_actor(ckpt, "last_round")
    last = dm.round_states[-1]["weights"]
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in last.items())
    seen = {}
    real = rec.train_ppo

    def spy(*args, **kwargs):
        seen["weights"] = {k: v.clone() for k, v in kwargs["actor"].state_dict().items()}  # before PPO trains it
        return real(*args, **kwargs)

    rec.train_ppo = spy
    try:
        rec.recover_from_checkpoint(str(ckpt), init_policy="last_round", total_frames=80, frames_per_batch=80,
                                    minibatch_size=40, num_epochs=1, num_envs=4, eval_episodes=1)
    finally:
        rec.train_ppo = real
    assert all(torch.equal(seen["weights"][k], v) for k, v in last.items())
    # a saved policy file works too; a fit without PPO rounds, a remote path and a missing file are refused
    saved = ppo.save_policy(tmp_path / "p.pt", actor)
    assert all(torch.equal(rec.initial_actor(ckpt, saved).state_dict()[k], v) for k, v in last.items())
    plain, _ = _fit(tmp_path / "plain", demos_file, 1, kw, {"env": "pendulum", "num_samples": 8})
    with pytest.raises(ValueError, match="holds no PPO round"):
        rec.initial_actor(tmp_path / "plain" / "ckpt" / "last.ckpt", "last_round")
    with pytest.raises(ValueError, match="not a local path"):
        rec.initial_actor(ckpt, "https://example.org/bc.pt")
    with pytest.raises(ValueError, match="does not exist"):
        rec.initial_actor(ckpt, tmp_path / "missing.pt")


def test_mixture_baseline_weights_every_round_and_segment_one_and_resumes(tmp_path, demos_file):
    """baseline='mixture': U = the rounds' mixture, so ln w = 0 in every round, which lets rounds be cut into
    segments; the fit is the dual with unit weights on the segments of all rounds, and it resumes exactly."""
    from reirl_torch.fit import fit_reirl

    kw = {"features": LINEAR, "gamma": 1.0, "l2": 1.0, "lbfgs_max_iter": 50}
    dm_kw = {"resample_every": 2, "max_rounds": 2, "resample_size": 8, "round_trainer": "test_grid",
             "sampling_policy": None, "baseline": "mixture", "segment_length": 5}
    module, dm = _fit(tmp_path / "full", demos_file, 6, kw, dm_kw)  # the last 2 epochs fit on all rounds
    assert dm.round_sizes() == [16, 8, 8]
    assert torch.equal(dm.mixture_log_weights(), torch.zeros(32, dtype=torch.float64))
    batch = dm.batch()
    sampled, expert = Trajectories(batch[keys.SAMPLED], validate=False), Trajectories(batch[keys.EXPERT], validate=False)
    assert sampled.horizon == 5 and len(sampled) == 32 * (H // 5)  # every round's trajectories, cut into segments
    assert torch.equal(batch[keys.LOG_WEIGHTS], torch.zeros(len(sampled)))
    with torch.no_grad():
        f_hat = expert.feature_counts(module.feature_map, 1.0).double().mean(0)
        F = sampled.feature_counts(module.feature_map, 1.0).double()
    ref = fit_reirl(f_hat, F, torch.zeros(len(sampled), dtype=torch.float64), l2=1.0, warn=False)
    torch.testing.assert_close(module.theta.detach().double(), ref.theta, atol=1e-3, rtol=1e-3)
    _fit(tmp_path / "part", demos_file, 3, kw, dm_kw)
    resumed, dm2 = _fit(tmp_path / "part", demos_file, 6, kw, dm_kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    assert dm2.round_sizes() == dm.round_sizes() and torch.equal(resumed.theta, module.theta)


def test_segments_with_rounds_need_the_mixture_baseline_and_baselines_are_checked(demos_file):
    with pytest.raises(ValueError, match="baseline='mixture'"):
        REIRLDataModule(env=PENDULUM, demos_path=str(demos_file), resample_every=2, segment_length=5)
    with pytest.raises(ValueError, match=r"one of \['uniform', 'sampling', 'mixture'\]"):
        REIRLDataModule(env=PENDULUM, demos_path=str(demos_file), baseline="mixtur")
