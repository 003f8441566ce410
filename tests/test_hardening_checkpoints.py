"""Hardening, checkpoints: local only, integrity, hparams checked without imports, atomic writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from reirl_torch.checkpoints import atomic_save, read_checkpoint
from reirl_torch.cli import main as cli_main
from reirl_torch.lightning import AtomicCheckpointIO, REIRLModule, load_reirl_checkpoint

ENV = {"env": "gridworld", "env_kwargs": {"size": 5}}


def _ckpt_dict(**hp_overrides) -> dict:
    module = REIRLModule(**ENV, l2=1.0)
    with torch.no_grad():
        module.loss.theta.copy_(torch.tensor([1.0, -1.0, 0.0]))
    hp = dict(module.hparams)
    hp.update(hp_overrides)
    return {"state_dict": module.state_dict(), "hyper_parameters": hp, "epoch": 0}


@pytest.fixture()
def good_ckpt(tmp_path) -> Path:
    return atomic_save(_ckpt_dict(), tmp_path / "good.ckpt")


def test_good_checkpoint_round_trips(good_ckpt):
    m = load_reirl_checkpoint(good_ckpt)
    torch.testing.assert_close(m.theta.detach(), torch.tensor([1.0, -1.0, 0.0]))


# --------------------------------------------------------------------------- non-local paths
@pytest.mark.parametrize("url", ["http://127.0.0.1:9/evil.ckpt", "https://example.com/x.ckpt", "s3://bucket/x.ckpt", "file:///tmp/x.ckpt"])
def test_remote_checkpoints_are_refused_everywhere(url):
    with pytest.raises(ValueError, match="not a local path"):
        load_reirl_checkpoint(url)
    with pytest.raises(ValueError, match="not a local path"):
        REIRLModule.load_from_checkpoint(url)
    with pytest.raises(SystemExit, match="not a local path"):
        cli_main(["evaluate", "--ckpt", url])
    with pytest.raises(SystemExit, match="not a local path"):
        cli_main(["fit", "--ckpt_path", url])
    with pytest.raises(SystemExit, match="not a local path"):
        cli_main(["fit", f"--ckpt_path={url}"])


def test_recover_refuses_remote_checkpoint():
    from reirl_torch.ppo import recover_from_checkpoint

    with pytest.raises(ValueError, match="not a local path"):
        recover_from_checkpoint("http://127.0.0.1:9/evil.ckpt")


# --------------------------------------------------------------------------- integrity
def test_flipped_bit_in_theta_is_detected(good_ckpt):
    raw = bytearray(good_ckpt.read_bytes())
    i = raw.find(torch.tensor([1.0, -1.0, 0.0]).numpy().tobytes())
    assert i > 0
    raw[i + 3] ^= 0x40  # 1.0 -> ~2e38-ish, the case
    good_ckpt.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="CRC-32"):
        load_reirl_checkpoint(good_ckpt)
    with pytest.raises(SystemExit, match="CRC-32"):
        cli_main(["evaluate", "--ckpt", str(good_ckpt)])


@pytest.mark.parametrize("cut", [0, 10, 0.5, -30])
def test_truncated_checkpoint_is_a_clear_error(good_ckpt, cut):
    raw = good_ckpt.read_bytes()
    n = int(len(raw) * cut) if isinstance(cut, float) else (cut if cut >= 0 else len(raw) + cut)
    good_ckpt.write_bytes(raw[:n])
    with pytest.raises(ValueError, match="empty|corrupt|truncated"):
        load_reirl_checkpoint(good_ckpt)


def test_fit_resume_from_corrupt_checkpoint_is_a_clear_error(good_ckpt, tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(good_ckpt.read_bytes()[:100])
    with pytest.raises(SystemExit, match="reirl fit: --ckpt_path .*corrupt or truncated"):
        cli_main(["fit", "racetrack", "--ckpt_path", str(bad)])
    with pytest.raises(SystemExit, match="does not exist"):
        cli_main(["fit", "racetrack", "--ckpt_path", str(tmp_path / "missing.ckpt")])


def test_nan_theta_checkpoint_is_refused(tmp_path):
    ck = _ckpt_dict()
    ck["state_dict"]["loss.theta"] = torch.tensor([float("nan"), 0.0, 0.0])
    p = atomic_save(ck, tmp_path / "nan.ckpt")  # valid CRC: the content itself is bad
    with pytest.raises(ValueError, match="theta .*must be finite"):
        load_reirl_checkpoint(p)
    with pytest.raises(SystemExit, match="must be finite"):
        cli_main(["evaluate", "--ckpt", str(p)])


@pytest.mark.parametrize(
    "hp, match",
    [
        (dict(gamma=2.0), "gamma"),
        (dict(epsilon=-1.0), "epsilon"),
        (dict(l2=-5.0), "l2"),
        (dict(hoeffding_delta=5.0), "hoeffding_delta"),
        (dict(env_kwargs={"size": 3000}), "size"),
        (dict(env_kwargs={"nope": 1}), "not an argument"),
        (dict(env="nonexistent_env"), "unknown env"),
        (dict(features={"class_path": "reirl_torch.nonexistent.X"}), "does not exist"),
        (dict(features={"class_path": "os.system", "init_args": {"command": "echo pwned"}}), "outside the trusted"),
        (dict(features=5), "features must be"),
        (dict(features={"class_path": "reirl_torch.features.MLPFeatures", "init_args": "x"}), "init_args must be a dict"),
        (dict(surprise=1), "unknown argument"),
    ],
)
def test_crafted_hparams_are_refused_before_any_work(tmp_path, hp, match, monkeypatch):
    p = atomic_save(_ckpt_dict(**hp), tmp_path / "crafted.ckpt")

    def no_work(*args, **kwargs):  # size=3000 used to allocate > 5 GB before failing
        raise AssertionError("an env or model was built before the hparams were validated")

    import reirl_torch.envs.gridworld as gridworld_mod
    import reirl_torch.lightning.datamodule as lightning_mod  # where make_env is called

    with monkeypatch.context() as m:
        m.setattr(gridworld_mod, "make_gridworld_model", no_work)
        m.setattr(lightning_mod, "make_env", no_work)
        with pytest.raises(ValueError, match=match):
            load_reirl_checkpoint(p)
    with pytest.raises(SystemExit, match=match):
        cli_main(["fit", "racetrack", "--ckpt_path", str(p)])


def test_non_dict_hparams_and_state_are_refused(tmp_path):
    ck = _ckpt_dict()
    ck["hyper_parameters"] = ["not", "a", "dict"]
    with pytest.raises(ValueError, match="hyper_parameters must be a dict"):
        load_reirl_checkpoint(atomic_save(ck, tmp_path / "a.ckpt"))
    with pytest.raises(ValueError, match="not a Lightning checkpoint"):
        load_reirl_checkpoint(atomic_save({"weights": torch.ones(2)}, tmp_path / "b.ckpt"))
    with pytest.raises(SystemExit, match="not a Lightning checkpoint of a fit"):  # used to be a raw KeyError
        cli_main(["fit", "racetrack", "--ckpt_path", str(tmp_path / "b.ckpt")])
    with pytest.raises(ValueError, match="not a checkpoint dict"):
        load_reirl_checkpoint(atomic_save(torch.ones(2), tmp_path / "c.ckpt"))


def test_nothing_from_a_checkpoint_is_imported_or_executed(tmp_path, monkeypatch):
    marker = tmp_path / "PWNED"
    pkg = tmp_path / "evilpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(f"open({str(marker)!r}, 'w').write('imported')\n")
    (pkg / "feats.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    p = atomic_save(_ckpt_dict(features={"class_path": "evilpkg.feats.X"}), tmp_path / "evil.ckpt")
    with pytest.raises(ValueError, match="trusted"):
        load_reirl_checkpoint(p)
    assert not marker.exists()

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    q = tmp_path / "pickle.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {}, "x": Payload()}, q)
    with pytest.raises(ValueError, match="weights_only"):
        load_reirl_checkpoint(q)
    assert not marker.exists()


# --------------------------------------------------------------------------- atomic writes
def test_interrupted_write_keeps_the_previous_checkpoint(good_ckpt, monkeypatch):
    before = good_ckpt.read_bytes()

    def boom(obj, f, *a, **k):
        f.write(b"\0" * 100)
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        AtomicCheckpointIO().save_checkpoint(_ckpt_dict(), good_ckpt)
    monkeypatch.undo()
    assert good_ckpt.read_bytes() == before
    assert [p.name for p in good_ckpt.parent.iterdir()] == [good_ckpt.name]


def test_kill_9_during_checkpoint_writes_never_leaves_a_broken_file(tmp_path):
    target = tmp_path / "ckpt" / "last.ckpt"
    script = textwrap.dedent(
        f"""
        import sys, torch
        from reirl_torch.checkpoints import atomic_save
        big = {{"state_dict": {{"w": torch.randn(4_000_000)}}}}
        atomic_save(big, {str(target)!r})
        print("ready", flush=True)
        while True:
            atomic_save(big, {str(target)!r})
        """
    )
    env = {**os.environ, "TMPDIR": "/dev/shm" if os.path.isdir("/dev/shm") else str(tmp_path)}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.7)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert read_checkpoint(target)["state_dict"]["w"].shape == (4_000_000,)


def test_trainer_writes_through_atomic_io(tmp_path):
    import lightning.pytorch as L

    from reirl_torch.lightning import REIRLDataModule

    dm = REIRLDataModule(**ENV, num_demos=2, num_samples=8, demo_horizon=6, num_envs=8)
    module = REIRLModule(**ENV, l2=1.0, lbfgs_max_iter=2)
    trainer = L.Trainer(max_epochs=1, logger=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=tmp_path, accelerator="cpu", devices=1)
    trainer.fit(module, datamodule=dm)
    assert isinstance(trainer.strategy.checkpoint_io, AtomicCheckpointIO)
    ckpts = list(tmp_path.rglob("*.ckpt"))
    assert ckpts and not list(tmp_path.rglob("*.tmp"))
    assert load_reirl_checkpoint(ckpts[0]).theta.shape == (3,)


def test_trust_comes_from_the_caller_not_from_the_file(tmp_path, monkeypatch):
    """A checkpoint listing its own trusted_modules gains nothing; validating a trusted user path imports nothing."""
    from reirl_torch.validation import check_hparams

    marker = tmp_path / "IMPORTED"
    (tmp_path / "userpkg").mkdir()
    (tmp_path / "userpkg" / "__init__.py").write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = {"class_path": "userpkg.feats.F"}
    ck = _ckpt_dict(features=spec)
    ck["hyper_parameters"]["trusted_modules"] = ["userpkg"]
    p = atomic_save(ck, tmp_path / "self_trusting.ckpt")
    import inspect

    accepts = "trusted_modules" in inspect.signature(REIRLModule.__init__).parameters
    with pytest.raises(ValueError, match="outside the trusted modules \\['reirl_torch'\\]" if accepts else "unknown argument"):
        load_reirl_checkpoint(p)
    # a config the user wrote may trust its own package; checking it still imports nothing
    check_hparams({"features": spec, "trusted_modules": ["userpkg"]})
    check_hparams({"features": spec}, trusted=("reirl_torch", "userpkg"))
    assert not marker.exists()


def test_fit_resume_reads_through_the_checked_loader(tmp_path, monkeypatch):
    import lightning.pytorch as L

    from reirl_torch.lightning import REIRLDataModule

    def trainer(epochs):
        return L.Trainer(max_epochs=epochs, logger=False, enable_progress_bar=False, enable_model_summary=False,
                         default_root_dir=tmp_path, accelerator="cpu", devices=1)

    dm_kw = dict(**ENV, num_demos=2, num_samples=8, demo_horizon=6, num_envs=8, seed=0)
    trainer(1).fit(REIRLModule(**ENV, l2=1.0, lbfgs_max_iter=2), datamodule=REIRLDataModule(**dm_kw))
    ckpt = next(tmp_path.rglob("*.ckpt"))
    seen = []
    original = AtomicCheckpointIO.load_checkpoint

    def spy(self, path, *a, **k):
        seen.append(str(path))
        return original(self, path, *a, **k)

    monkeypatch.setattr(AtomicCheckpointIO, "load_checkpoint", spy)
    trainer(2).fit(REIRLModule(**ENV, l2=1.0, lbfgs_max_iter=2), datamodule=REIRLDataModule(**dm_kw), ckpt_path=ckpt)
    assert seen == [str(ckpt)]


def test_remote_ckpt_path_inside_a_config_is_refused_by_the_loader(tmp_path):
    """`ckpt_path:` in the YAML bypasses the argv pre-check; the checked CheckpointIO still refuses it."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        "seed_everything: 0\n"
        f"ckpt_path: http://127.0.0.1:9/evil.ckpt\n"
        f"trainer: {{max_epochs: 1, logger: false, enable_progress_bar: false, default_root_dir: {tmp_path}}}\n"
        "model: {l2: 1.0, lbfgs_max_iter: 2}\n"
        "data: {env: gridworld, env_kwargs: {size: 5}, num_demos: 2, demo_horizon: 6, num_samples: 8, num_envs: 8}\n"
    )
    with pytest.raises((ValueError, SystemExit), match="not a local path"):
        cli_main(["fit", "--config", str(cfg)])
