"""Training stack: TorchRL collection, Lightning fit/resume/checkpoints, CLI, adaptive sampling."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import lightning.pytorch as L
import pytest
import torch

from reirl_torch import keys
from reirl_torch.cli import main as cli_main
from reirl_torch.collection import collect_trajectories
from reirl_torch.envs import make
from reirl_torch.lightning import REIRLDataModule, REIRLModule, load_reirl_checkpoint
from reirl_torch.policies import TabularPolicy, UniformPolicy

GRID = {"size": 6, "reward_seed": 1}


def _env_fn(batch=8):
    return functools.partial(make, "gridworld", batch_size=[batch], **GRID)


def test_collector_gives_fixed_horizon_trajectories_with_importance_weights():
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(36, 4, generator=g), -1)
    pi = TabularPolicy(probs)
    traj = collect_trajectories(_env_fn(), pi, 20, 12, baseline=UniformPolicy(4), seed=3)
    assert (traj.num_trajectories, traj.horizon) == (20, 12)
    td = traj.td
    assert td[keys.STEP_COUNT][:, 0].eq(0).all() and td[keys.STEP_COUNT][:, -1].eq(11).all()
    s, a = td[keys.STATE], td[keys.ACTION]
    torch.testing.assert_close(td[keys.SAMPLING_LOG_PROB], probs[s, a].log().to(td[keys.SAMPLING_LOG_PROB].dtype))
    expected = (math.log(0.25) - probs[s, a].log()).sum(-1)
    torch.testing.assert_close(traj.log_importance_weights(), expected.to(torch.float32), rtol=1e-5, atol=1e-4)
    # consecutive steps are consistent: the next state of step t is the state of step t+1
    assert torch.equal(td["next", keys.STATE][:, :-1], td[keys.STATE][:, 1:])
    # same seed -> same trajectories
    again = collect_trajectories(_env_fn(), pi, 20, 12, baseline=UniformPolicy(4), seed=3)
    assert torch.equal(again.td[keys.ACTION], td[keys.ACTION]) and torch.equal(again.td[keys.STATE], s)


def test_multiprocess_collector_two_workers():
    traj = collect_trajectories(_env_fn(4), UniformPolicy(4), 16, 10, seed=0, num_workers=2)
    assert (traj.num_trajectories, traj.horizon) == (16, 10)
    assert traj.td[keys.STEP_COUNT][:, 0].eq(0).all()


def _dm(**kw):
    base = dict(env="gridworld", env_kwargs=GRID, num_demos=4, demo_horizon=15, num_samples=32, num_envs=16, seed=0)
    base.update(kw)
    return REIRLDataModule(**base)


def _trainer(tmp_path: Path, epochs: int, **kw):
    cb = L.callbacks.ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True, every_n_epochs=1)
    return L.Trainer(
        max_epochs=epochs, logger=False, callbacks=[cb], enable_progress_bar=False, enable_model_summary=False,
        deterministic=True, default_root_dir=tmp_path, **kw,
    )


def _fit(tmp_path, epochs, module_kw=None, dm_kw=None, ckpt_path=None):
    L.seed_everything(0)
    module = REIRLModule(env="gridworld", env_kwargs=GRID, **(module_kw or {"l2": 1.0, "lbfgs_max_iter": 3}))
    trainer = _trainer(tmp_path, epochs)
    trainer.fit(module, datamodule=_dm(**(dm_kw or {})), ckpt_path=ckpt_path)
    return module, trainer


def test_same_seed_same_theta_and_checkpoint_roundtrip(tmp_path):
    m1, _ = _fit(tmp_path / "a", 4)
    m2, _ = _fit(tmp_path / "b", 4)
    assert torch.equal(m1.theta, m2.theta)
    assert m1.theta.abs().sum() > 0
    loaded = REIRLModule.load_from_checkpoint(tmp_path / "a" / "ckpt" / "last.ckpt")
    assert torch.equal(loaded.theta, m1.theta)
    assert loaded.feature_map.num_features == 3


def test_resumed_fit_ends_at_same_theta(tmp_path):
    # a fit that takes several epochs (Adam steps; the default lbfgs solves theta exactly in its first epoch)
    kw = {"optimizer": "adam", "lr": 0.05, "l2": 1.0}
    full, full_trainer = _fit(tmp_path / "full", 6, module_kw=kw)
    _fit(tmp_path / "part", 3, module_kw=kw)  # "interrupted" after 3 epochs
    resumed, trainer = _fit(tmp_path / "part", 6, module_kw=kw, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt")
    # the resumed fit runs past the interruption and stops where the uninterrupted one did (the epoch cap, or
    # the first epoch whose Eq. (7) residual meets the tolerance)
    assert trainer.current_epoch == full_trainer.current_epoch > 3
    torch.testing.assert_close(resumed.theta, full.theta, rtol=0, atol=0)


def test_corrupt_truncated_and_foreign_checkpoints_are_refused(tmp_path):
    _fit(tmp_path, 1)
    good = tmp_path / "ckpt" / "last.ckpt"
    trunc = tmp_path / "trunc.ckpt"
    trunc.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ValueError, match="trunc.ckpt"):
        load_reirl_checkpoint(trunc)
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "hyper_parameters": {}}, foreign)
    with pytest.raises(ValueError, match="foreign.ckpt.*not a REIRLModule"):
        load_reirl_checkpoint(foreign)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    evil = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"x": Evil()}}, evil)
    with pytest.raises(ValueError, match="evil.ckpt.*weights_only"):
        load_reirl_checkpoint(evil)
    with pytest.raises(ValueError, match="does not exist"):
        load_reirl_checkpoint(tmp_path / "missing.ckpt")


def test_learned_mlp_features_train_jointly(tmp_path):
    spec = {
        "class_path": "reirl_torch.features.MLPFeatures",
        "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 4, "hidden": [16]},
    }
    L.seed_everything(0)
    module = REIRLModule(env="gridworld", env_kwargs=GRID, features=spec, optimizer="adam", lr=0.05, l2=0.1)
    before = [p.detach().clone() for p in module.feature_map.parameters()]
    _trainer(tmp_path, 5).fit(module, datamodule=_dm())
    assert module.theta.abs().sum() > 0
    assert any(not torch.equal(b, p) for b, p in zip(before, module.feature_map.parameters()))
    loaded = REIRLModule.load_from_checkpoint(tmp_path / "ckpt" / "last.ckpt")
    for p, q in zip(loaded.feature_map.parameters(), module.feature_map.parameters()):
        assert torch.equal(p, q)


def test_adaptive_sampling_keeps_batches_and_weights_the_mixture(tmp_path):
    dm = _dm(resample_every=1, resample_size=16)
    L.seed_everything(0)
    module = REIRLModule(env="gridworld", env_kwargs=GRID, l2=1.0, lbfgs_max_iter=3)
    _trainer(tmp_path, 3).fit(module, datamodule=dm)
    assert [len(t) for t in dm.sampled] == [32, 16, 16, 16]
    lw = dm.mixture_log_weights()
    assert lw.shape == (80,) and torch.isfinite(lw).all()
    # with a single (uniform) batch the mixture weight is U/U = 1
    dm.sampled, dm.sampling_log_tables = dm.sampled[:1], dm.sampling_log_tables[:1]
    torch.testing.assert_close(dm.mixture_log_weights(), torch.zeros(32, dtype=torch.float64))


def test_cli_fit_then_evaluate(tmp_path, capsys):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        f"""
seed_everything: 0
trainer:
  max_epochs: 2
  default_root_dir: {tmp_path}
  logger: false
  enable_progress_bar: false
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {{dirpath: {tmp_path}/ckpt, save_last: true}}
model: {{l2: 1.0, lbfgs_max_iter: 3}}
data: {{env: gridworld, env_kwargs: {{size: 6, reward_seed: 1}}, num_demos: 3, demo_horizon: 10, num_samples: 16, num_envs: 8}}
"""
    )
    assert cli_main(["fit", "--config", str(cfg)]) == 0
    ckpt = tmp_path / "ckpt" / "last.ckpt"
    assert ckpt.is_file()
    capsys.readouterr()
    assert cli_main(["evaluate", "--ckpt", str(ckpt), "--trials", "20", "--json"]) == 0
    assert "learned_reward_per_step" in capsys.readouterr().out


def test_cli_rejects_unknown_names():
    with pytest.raises(SystemExit, match="unknown recipe 'nope'.*racetrack"):
        cli_main(["fit", "nope"])
    with pytest.raises(SystemExit, match="unknown benchmark"):
        cli_main(["reproduce", "mountaincar"])
    with pytest.raises(SystemExit, match="unknown command"):
        cli_main(["frobnicate"])


def test_resumed_adaptive_fit_ends_at_same_theta(tmp_path):
    kw = dict(dm_kw={"resample_every": 2, "resample_size": 16}, module_kw={"l2": 1.0, "lbfgs_max_iter": 3})
    full, _ = _fit(tmp_path / "full", 6, **kw)
    _fit(tmp_path / "part", 3, **kw)
    resumed, _ = _fit(tmp_path / "part", 6, ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt", **kw)
    torch.testing.assert_close(resumed.theta, full.theta, rtol=0, atol=0)


@pytest.mark.parametrize("name, floor", [("racetrack", 0.9), ("gridworld", 0.8)])
def test_shipped_checkpoints_load_and_evaluate(name, floor):
    from reirl_torch.evaluation import evaluate_checkpoint

    ckpt = Path(__file__).resolve().parent.parent / "checkpoints" / f"{name}.ckpt"
    res = evaluate_checkpoint(ckpt, num_trials=300, seed=1)
    assert res["env"] == name
    assert res["learned_over_expert_reward"] >= floor
    assert res["learned_over_expert_expected_return"] >= floor  # exact d0 . V^pi, not only the sampled metric


def test_hoeffding_epsilon_is_set_from_the_data(tmp_path):
    from reirl_torch.objectives import hoeffding_epsilon

    L.seed_everything(0)
    dm = _dm()
    module = REIRLModule(env="gridworld", env_kwargs=GRID, hoeffding_delta=0.1, l2=1.0, lbfgs_max_iter=3)
    _trainer(tmp_path, 1).fit(module, datamodule=dm)
    # class indicators: every feature ranges over [0, 1]
    expected = hoeffding_epsilon(4, 0.1, 0.99, 15, torch.zeros(3), torch.ones(3))
    torch.testing.assert_close(module.loss.epsilon, expected.to(module.loss.epsilon.dtype))
    # the threshold is saved with the weights
    loaded = REIRLModule.load_from_checkpoint(tmp_path / "ckpt" / "last.ckpt")
    torch.testing.assert_close(loaded.loss.epsilon, module.loss.epsilon)


def test_subgradient_module_matches_fit_reirl_eq8_ascent(tmp_path):
    """optimizer="subgradient": Eq. (8) ascent from theta = 0 with a fixed step, alpha = +1 at 0,
    Hoeffding epsilon; the Lightning fit takes the same steps as fit_reirl on the same counts."""
    from reirl_torch.fit import fit_reirl

    L.seed_everything(0)
    dm = _dm()
    module = REIRLModule(env="gridworld", env_kwargs=GRID, optimizer="subgradient", lr=0.01, subgradient_steps=5,
                         hoeffding_delta=0.05)
    _trainer(tmp_path, 2).fit(module, datamodule=dm)
    batch = dm.batch()
    with torch.no_grad():
        expert = module.loss.counts(batch[keys.EXPERT]).mean(0).double()
        from reirl_torch.data import Trajectories

        sampled = Trajectories(batch[keys.SAMPLED], validate=False)
        counts = module.loss.counts(sampled).double()
    eps = module.loss.epsilon.double()
    assert (eps > 0).all()
    ref = fit_reirl(expert, counts, None, eps, optimizer="subgradient", steps=10, step_size=0.01)
    torch.testing.assert_close(module.theta.double(), ref.theta, rtol=1e-4, atol=1e-5)
    assert ref.iterations == 10 and module.theta.abs().sum() > 0
    with pytest.raises(ValueError, match="optimizer"):
        REIRLModule(env="gridworld", env_kwargs=GRID, optimizer="sgd")


def test_gridworld_cell_class_observation_and_an_mlp_over_it_represents_the_reward():
    """observation="cell_classes" gives each cell's goal / -1 / 0 indicators (whatever ``features`` is); an
    MLPFeatures over them, fitted by regression to the true reward (the capacity oracle of the MLP recipe),
    plans the expert's exact return. Bad values are refused, naming the choices."""
    from torch import nn

    from reirl_torch.envs import make_gridworld_model
    from reirl_torch.features import MLPFeatures
    from reirl_torch.protocol import expected_return, expert_policy, greedy_policy

    m = make_gridworld_model(size=12, reward_seed=3, observation="cell_classes")
    assert torch.equal(m.observation_table, m.feature_table)
    onehot = make_gridworld_model(size=12, reward_seed=3, features="onehot", observation="cell_classes")
    assert torch.equal(onehot.observation_table, m.feature_table)
    assert make_gridworld_model(size=12, reward_seed=3).observation_table.shape == (144, 2)
    with pytest.raises(ValueError, match="'xy' or 'cell_classes'"):
        make_gridworld_model(size=4, observation="pixels")
    torch.manual_seed(0)
    fm = MLPFeatures([("next", keys.OBSERVATION)], [3], num_features=4, hidden=[16])
    theta = nn.Parameter(torch.zeros(4))
    x, y = torch.eye(3), m.true_theta  # the three distinct inputs (goal, -1 cell, 0 cell), weighted equally
    opt = torch.optim.Adam(list(fm.net.parameters()) + [theta], lr=0.03)
    for _ in range(1500):
        opt.zero_grad()
        loss = ((fm.net(x) @ theta - y) ** 2).mean()
        loss.backward()
        opt.step()
    share = expected_return(m, greedy_policy(m, theta.detach(), fm)) / expected_return(m, expert_policy(m))
    assert float(loss.detach()) < 1e-2 and float(share) > 0.99


def test_lbfgs_fit_of_a_fixed_feature_map_is_exact_whatever_the_epoch_cap(tmp_path):
    """optimizer='lbfgs' on fixed features (one process) solves theta with fit_reirl at every epoch: one epoch
    already meets the residual tolerance, and theta equals fit_reirl's on the same counts."""
    from reirl_torch.fit import fit_reirl

    module, trainer = _fit(tmp_path, 1)
    d = module.fit_diagnostics
    assert d is not None and d.converged and d.optimality_residual <= module.hparams.residual_tol
    fe, fs, lw = module._batch_counts(trainer.datamodule.batch())
    ref = fit_reirl(fe, fs, lw, 0.0, l2=1.0, tol=module.hparams.residual_tol, warn=False)
    torch.testing.assert_close(module.theta.to(torch.float64), ref.theta, rtol=1e-4, atol=1e-5)
