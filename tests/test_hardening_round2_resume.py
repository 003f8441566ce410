"""An interrupted fit resumes exactly: last.ckpt after every epoch (atomically), SIGTERM / SIGINT exit
non-zero with the last completed epoch saved, kill -9 leaves it too; max_epochs 0 claims no checkpoint."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
# Adam with a small step: theta moves at every epoch, so a resume that lost or repeated any state differs
FIT = ["fit", "gridworld", "--data.env_kwargs", "{size: 5}", "--data.num_demos", "3", "--data.num_samples", "16",
       "--data.demo_horizon", "8", "--data.num_envs", "8", "--model.optimizer", "adam", "--model.lr", "0.05",
       "--model.features", "model", "--trainer.max_epochs", "6", "--trainer.enable_progress_bar", "false",
       "--trainer.enable_model_summary", "false"]


def _reirl(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    # the child gets the default SIGINT disposition: a test run launched as a background job of a non-interactive
    # shell inherits SIGINT ignored (POSIX), and Python then never turns SIGINT into KeyboardInterrupt
    return subprocess.run([sys.executable, "-m", "reirl_torch.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _theta_and_epochs(path: Path) -> tuple[torch.Tensor, int]:
    ck = torch.load(path, weights_only=True)
    return ck["state_dict"]["loss.theta"], int(ck["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("full")
    r = _reirl(cwd, *FIT, "--name", "full")
    assert r.returncode == 0, r.stderr
    theta, done = _theta_and_epochs(cwd / "runs/fit/full/last.ckpt")
    assert done == 6
    return theta


@pytest.mark.parametrize("signum,status,saved", [(signal.SIGTERM, 143, 3), pytest.param(signal.SIGINT, 130, 2, marks=pytest.mark.slow), (signal.SIGKILL, -9, 2)],
                         ids=["SIGTERM", "SIGINT", "kill-9"])
def test_interrupted_fit_resumes_exactly(signum, status, saved, tmp_path, uninterrupted):
    stop = f"{{class_path: _interrupt_helpers.SignalAt, init_args: {{epoch: 2, signum: {int(signum)}}}}}"
    r = _reirl(tmp_path, *FIT, "--name", "cut", "--trust", "_interrupt_helpers", "--trainer.callbacks", stop)
    assert r.returncode == status, (r.returncode, r.stderr[-2000:])
    ckpt = tmp_path / "runs/fit/cut/version_0/last.ckpt"
    theta, done = _theta_and_epochs(ckpt)  # a whole, loadable checkpoint of a completed epoch
    assert done == saved
    assert not list(ckpt.parent.glob(".*.tmp"))  # no temporary file left behind
    if signum != signal.SIGKILL:
        last = r.stderr.strip().splitlines()[-1]
        assert "interrupted by" in last and "--ckpt_path" in last and f"({saved})" in last
    assert not torch.equal(theta, uninterrupted)  # stopped midway
    r = _reirl(tmp_path, *FIT, "--name", "cut", "--ckpt_path", str(ckpt))
    assert r.returncode == 0, r.stderr[-2000:]
    theta, done = _theta_and_epochs(ckpt)
    assert done == 6 and torch.equal(theta, uninterrupted)


def test_every_epoch_writes_last_ckpt(tmp_path):
    """Each completed epoch is on disk before the next starts (a kill at any later moment finds it)."""
    probe = "{class_path: _interrupt_helpers.RecordCheckpoint}"
    r = _reirl(tmp_path, *FIT, "--trainer.max_epochs", "3", "--name", "probe", "--trust", "_interrupt_helpers",
               "--trainer.callbacks", probe)
    assert r.returncode == 0, r.stderr[-2000:]
    seen = (tmp_path / "runs/fit/probe/version_0/seen.txt").read_text().split()
    assert seen == ["missing", "1", "2"]  # at the start of epochs 0, 1, 2: the checkpoint of the previous one


def test_zero_epochs_claims_no_checkpoint(tmp_path):
    r = _reirl(tmp_path, *FIT, "--trainer.max_epochs", "0", "--name", "zero")
    assert r.returncode == 0, r.stderr[-2000:]
    assert not (tmp_path / "runs/fit/zero/version_0/last.ckpt").exists()
    assert "last.ckpt" not in r.stdout.replace("no checkpoint", "") and "no checkpoint was written" in r.stdout
    assert "next: reirl evaluate" not in r.stdout
