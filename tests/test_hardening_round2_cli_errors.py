"""Every user mistake is one line naming the problem and the fix (exit status 1), before any work or
folder; a genuine bug says so in one line and keeps its traceback behind REIRL_TRACEBACK=1."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from reirl_torch import cli
from reirl_torch.validation import UserError

ROOT = Path(__file__).resolve().parent.parent
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]

MISTAKES = {
    "unknown gym id": (["fit", "pendulum", "--data.env", "gym:Pendulum-v99"], "gym:Pendulum-v1"),
    "gym id with no such env": (["fit", "pendulum", "--data.env", "gym:NoSuchThing-v0"], "registered gymnasium env"),
    "gym module form untrusted": (["fit", "pendulum", "--data.env", "gym:some_mod_r2:Foo-v0"], "--trust some_mod_r2"),
    "missing demos file": (["fit", "racetrack", "--data.demos_path", "nothere.pt"], "does not exist"),
    "missing samples file": (["fit", "pendulum", "--data.samples_path", "nothere.pt"], "does not exist"),
    "negative max_epochs": (["fit", "racetrack", "--trainer.max_epochs", "-5"], "--trainer.max_epochs"),
    "unbounded max_epochs": (["fit", "racetrack", "--trainer.max_epochs", "-1"], ">= 0"),
    "negative min_epochs": (["fit", "racetrack", "--trainer.min_epochs", "-2"], "--trainer.min_epochs"),
    "gpu without gpu": (["fit", "racetrack", "--trainer.accelerator", "gpu"], "--trainer.accelerator cpu"),
    "cuda without gpu": (["fit", "racetrack", "--trainer.accelerator", "cuda"], "--trainer.accelerator cpu"),
    "devices 0": (["fit", "racetrack", "--trainer.devices", "0"], "devices"),
    "unknown strategy": (["fit", "racetrack", "--trainer.strategy", "ddpx"], "strategy"),
    "checkpoint of another env": (["fit", "gridworld", "--ckpt_path", str(ROOT / "checkpoints/racetrack.ckpt")], "recipe"),
    "unwritable output folder": (["fit", "racetrack", "--trainer.default_root_dir", "/proc/no_such_dir"], "writable"),
    "missing checkpoint to evaluate": (["evaluate", "--ckpt", "nothere.ckpt"], "does not exist"),
    "missing checkpoint to resume": (["fit", "racetrack", "--ckpt_path", "nothere.ckpt"], "does not exist"),
    "unknown env": (["fit", "racetrack", "--data.env", "no_such_env"], "registered envs"),
    "unwritable reproduce out": (["reproduce", "racetrack", "--out", "/proc/no_such_dir/x", "--quick"], "check the path"),
}


@pytest.mark.parametrize("name", list(MISTAKES))
def test_user_mistake_is_one_line(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv, fix = MISTAKES[name]
    if argv[0] == "fit":
        argv = [*argv, *QUIET]
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    msg = e.value.code
    assert isinstance(msg, str) and msg.startswith(f"reirl {argv[0]}: ") and "\n" not in msg, msg
    assert fix in msg and "internal error" not in msg and "Traceback" not in msg, msg
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("version_*")), "work began"


def test_exit_status_and_stderr(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("REIRL_TRACEBACK", None)
    r = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "fit", "racetrack", "--trainer.max_epochs", "-5"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("reirl ")]
    assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]


def test_full_disk_and_permissions_are_user_errors(monkeypatch):
    for code in (errno.ENOSPC, errno.EACCES, errno.EROFS):
        def boom(argv, code=code):
            raise OSError(code, os.strerror(code), "runs/fit/x/last.ckpt")
        monkeypatch.setitem(cli.COMMANDS, "evaluate", boom)
        with pytest.raises(SystemExit) as e:
            cli.main(["evaluate"])
        assert "runs/fit/x/last.ckpt" in e.value.code and "internal error" not in e.value.code


def test_a_bug_is_one_line_and_its_traceback_is_behind_the_variable(monkeypatch):
    def bug(argv):
        raise KeyError("oops")

    monkeypatch.setitem(cli.COMMANDS, "evaluate", bug)
    monkeypatch.delenv("REIRL_TRACEBACK", raising=False)
    with pytest.raises(SystemExit) as e:
        cli.main(["evaluate"])
    assert "internal error" in e.value.code and "REIRL_TRACEBACK=1" in e.value.code and "\n" not in e.value.code
    monkeypatch.setenv("REIRL_TRACEBACK", "1")
    with pytest.raises(KeyError):
        cli.main(["evaluate"])
    monkeypatch.setitem(cli.COMMANDS, "evaluate", lambda argv: (_ for _ in ()).throw(UserError("bad value; fix it")))
    with pytest.raises(UserError):  # user errors too show their traceback on request
        cli.main(["evaluate"])


def test_user_error_is_a_value_error():
    assert issubclass(UserError, ValueError)
