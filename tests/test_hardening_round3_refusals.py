"""Class 5 of the third hardening round: a stopped command exits 130 (Ctrl-C) / 143 (SIGTERM) in one line and
leaves nothing behind; refusals are one line, exit 1, with no empty run folder."""

from __future__ import annotations

import os
import signal

import pytest

from reirl_torch import cli

CKPT = os.path.join(os.path.dirname(__file__), os.pardir, "checkpoints", "racetrack.ckpt")


def _stop_recover(monkeypatch, how):
    import reirl_torch.ppo as ppo

    def stopped(*args, **kwargs):
        if how == "SIGINT":
            raise KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGTERM)  # delivered to the main thread before the next bytecode
        pytest.fail("SIGTERM did not stop the command")

    monkeypatch.setattr(ppo, "recover_from_checkpoint", stopped)


@pytest.mark.parametrize("how, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stopped_recover_exits_with_the_signals_status(how, status, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _stop_recover(monkeypatch, how)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as e:
        cli.main(["recover", "--ckpt", CKPT, "--quiet"])
    assert e.value.code == status
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and how in err and "Traceback" not in err
    assert not (tmp_path / "runs").exists()  # nothing left behind
    assert signal.getsignal(signal.SIGTERM) is before  # the command's handler does not outlive it


def test_a_stopped_reproduce_leaves_no_empty_run_folder(tmp_path, monkeypatch, capsys):
    from reirl_torch.reproduce import tabular

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tabular, "reproduce_tabular", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(SystemExit) as e:
        cli.main(["reproduce", "racetrack", "--quick"])
    assert e.value.code == 130
    assert not any((tmp_path / "runs").rglob("*")) if (tmp_path / "runs").exists() else True


def test_full_disk_during_a_checkpoint_save_keeps_the_previous_one(tmp_path, monkeypatch):
    import errno

    import torch

    from reirl_torch import checkpoints

    path = tmp_path / "last.ckpt"
    checkpoints.atomic_save({"state_dict": {"w": torch.ones(3)}}, path)
    before = path.read_bytes()

    class Full(checkpoints._WriteErrors):
        written = 0

        def write(self, data):
            Full.written += len(data)
            if Full.written > 64:
                try:
                    raise OSError(errno.ENOSPC, "No space left on device")
                except OSError as e:
                    self.error = OSError(e.errno, e.strerror, self.name)
                    raise
            return self.f.write(data)

    monkeypatch.setattr(checkpoints, "_WriteErrors", Full)
    with pytest.raises(OSError) as e:
        checkpoints.atomic_save({"state_dict": {"w": torch.zeros(10_000)}}, path)
    assert e.value.errno == errno.ENOSPC  # not torch's RuntimeError: the CLI says "the disk is full"
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_segment_length_that_does_not_divide_the_horizon_is_refused_before_collection():
    from reirl_torch.lightning import REIRLDataModule

    with pytest.raises(ValueError, match=r"segment_length=7 does not divide sample_horizon = 20; .* \(e.g. 5\)"):
        REIRLDataModule(env="gym:CartPole-v1", demo_horizon=20, num_samples=4, segment_length=7)
    REIRLDataModule(env="gym:CartPole-v1", demo_horizon=20, num_samples=4, segment_length=5)
