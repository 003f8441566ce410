"""Class 3 of the third hardening round: one validation of loaded state, the same on load, resume and
evaluate: theta finite and within the package's |theta| limit (not the file's), every weight finite, and
settings given on resume refused when they differ from the checkpoint's (never silently replaced)."""

from __future__ import annotations

import pytest
import torch

from reirl_torch import cli, validation
from reirl_torch.checkpoints import atomic_save
from reirl_torch.lightning import load_reirl_checkpoint

FIT = ["fit", "gridworld", "--data.env_kwargs", "{size: 5}", "--data.num_demos", "3", "--data.num_samples", "16",
       "--data.demo_horizon", "8", "--data.num_envs", "8", "--model.optimizer", "adam", "--model.lr", "0.05",
       "--model.features", "model", "--trainer.max_epochs", "2", "--trainer.enable_progress_bar", "false",
       "--trainer.enable_model_summary", "false"]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("fit")
    mp = pytest.MonkeyPatch()
    mp.chdir(cwd)
    try:
        assert cli.main([*FIT, "--name", "base"]) in (0, None)
    finally:
        mp.undo()
    return cwd / "runs" / "fit" / "base" / "version_0" / "last.ckpt"


def _crafted(src, dst, theta=None, **hparams):
    ck = torch.load(src, weights_only=True)
    if theta is not None:
        ck["state_dict"]["loss.theta"] = theta
    ck["hyper_parameters"].update(hparams)
    atomic_save(ck, dst)
    return dst


def test_theta_is_checked_against_the_packages_limit_not_the_files(fitted, tmp_path):
    k = torch.load(fitted, weights_only=True)["state_dict"]["loss.theta"].shape[0]
    for name, hp in (("null", {"max_theta_norm": None}), ("huge", {"max_theta_norm": 1e40})):
        path = _crafted(fitted, tmp_path / f"{name}.ckpt", theta=torch.full((k,), 1e30), **hp)
        with pytest.raises(ValueError, match="exceeds the package's limit max_theta_norm = 10000"):
            load_reirl_checkpoint(path)
        with pytest.raises(SystemExit) as e:
            cli.main(["evaluate", "--ckpt", str(path), "--trials", "2"])
        assert "package's limit" in str(e.value.code)
    # the caller (not the file) may raise the limit
    path = _crafted(fitted, tmp_path / "mid.ckpt", theta=torch.full((k,), 7e4 / k ** 0.5))
    assert float(load_reirl_checkpoint(path, max_theta_norm=1e5).theta.norm()) == pytest.approx(7e4, rel=1e-5)


def _resume(tmp_path, monkeypatch, ckpt, *extra):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        cli.main([*FIT, "--name", "again", "--trainer.max_epochs", "3", "--ckpt_path", str(ckpt), *extra])
    return str(e.value.code)


def test_resume_refuses_theta_beyond_the_limit(fitted, tmp_path, monkeypatch):
    k = torch.load(fitted, weights_only=True)["state_dict"]["loss.theta"].shape[0]
    path = _crafted(fitted, tmp_path / "big.ckpt", theta=torch.full((k,), 7e4 / k ** 0.5))
    msg = _resume(tmp_path, monkeypatch, path)
    assert "|theta| = 70000" in msg and "package's limit" in msg
    left = tmp_path / "runs" / "fit" / "again"
    assert not left.exists() and not (tmp_path / "runs").exists(), sorted(map(str, tmp_path.rglob("*")))  # nothing left behind


@pytest.mark.parametrize("option, value", [("--model.l2", "5"), ("--model.features", "onehot")])
def test_resume_refuses_changed_hyperparameters(fitted, tmp_path, monkeypatch, option, value):
    msg = _resume(tmp_path, monkeypatch, fitted, option, value)
    name = option.removeprefix("--model.")
    assert f"{name}:" in msg and "in the checkpoint" in msg and "--ckpt_path" in msg and "\n" not in msg.strip()


def test_loaded_state_check_is_one_function():
    state = {"loss.theta": torch.zeros(3), "feature_map.net.weight": torch.tensor([float("nan")])}
    with pytest.raises(ValueError, match="'feature_map.net.weight' has 1 NaN/inf"):
        validation.check_loaded_state(state, "round_states[0]")
    validation.check_loaded_state({"actor.weight": torch.ones(2)}, "policy")  # state without theta: finite is enough


# ---------------------------------------------------------------------------------------- --init-policy
def test_init_policy_round_with_nan_weights_is_refused(tmp_path):
    from reirl_torch.ppo.recover import initial_actor

    path = atomic_save({"state_dict": {}, "datamodule_state": {"round_states": [
        {"trainer": "ppo", "config": {}, "weights": {"net.0.weight": torch.tensor([[float("nan")]])}}]}},
        tmp_path / "rounds.ckpt")
    with pytest.raises(ValueError, match=r"last PPO round: 'net.0.weight' has 1 NaN/inf"):
        initial_actor(path, "last_round")


def test_init_policy_of_another_env_is_refused_before_training(monkeypatch):
    import os

    from reirl_torch.ppo import recover

    monkeypatch.setattr(recover, "recover_any_env", lambda *a, **k: pytest.fail("PPO started"))
    ckpt = os.path.join(os.path.dirname(__file__), os.pardir, "checkpoints", "racetrack.ckpt")
    with pytest.raises(ValueError, match="tanh_normal actor with 3 actions on 11-wide observations, but env 'racetrack' needs categorical"):
        recover.recover_from_checkpoint(ckpt, init_policy="package://reirl_torch/data/hopper_bc.pt")


def test_pickled_init_policy_is_one_line(tmp_path):
    import pickle

    from reirl_torch.ppo import load_policy

    path = tmp_path / "policy.pt"
    path.write_bytes(pickle.dumps({"format": object()}))
    with pytest.raises(ValueError) as e:
        load_policy(path)
    msg = str(e.value)
    assert "\n" not in msg and "never loaded" in msg and "weights_only" not in msg


def test_every_resume_passes_the_check_also_one_lightning_resolves(fitted, tmp_path):
    """``trainer.fit(ckpt_path=...)`` outside the CLI (as with ``--ckpt_path last`` and a ModelCheckpoint of
    another dirpath) runs the same checks in ``on_load_checkpoint``."""
    import lightning as L

    from reirl_torch.lightning import REIRLDataModule, REIRLModule

    hp = torch.load(fitted, weights_only=True)
    model_hp = {k: v for k, v in hp["hyper_parameters"].items() if not k.startswith("_") and k != "trusted_modules"}
    data_hp = {k: v for k, v in hp["datamodule_hyper_parameters"].items() if not k.startswith("_")}
    trainer = L.Trainer(max_epochs=3, default_root_dir=tmp_path, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    with pytest.raises(ValueError, match=r"l2: 1.0 in the checkpoint, 5.0 now"):
        trainer.fit(REIRLModule(**{**model_hp, "l2": 5.0}), REIRLDataModule(**data_hp), ckpt_path=str(fitted))
    k = hp["state_dict"]["loss.theta"].shape[0]
    big = _crafted(fitted, tmp_path / "big.ckpt", theta=torch.full((k,), 7e4 / k ** 0.5))
    with pytest.raises(ValueError, match="package's limit"):
        trainer.fit(REIRLModule(**model_hp), REIRLDataModule(**data_hp), ckpt_path=str(big))
