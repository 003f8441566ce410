"""Red-team pass over the round-2 hardening classes: hostile or careless inputs that still failed, one
test per fix (each failed before its fix: a traceback / allocation error, a run that never ended, a
two-line argparse usage error with exit status 2, or a bad value accepted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from reirl_torch import cli
from reirl_torch.lightning import REIRLDataModule
from reirl_torch.validation import BYTES_PER_STEP, _memory_bytes, check_trajectory_budget

ROOT = Path(__file__).resolve().parent.parent
CKPT = str(ROOT / "checkpoints" / "gridworld.ckpt")
HUGE = str(10**14)  # 10**14 steps x 8 bytes = 800 TB: more than any machine this runs on


def _one_line_exit_1(argv: list[str], capsys, *needles: str) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    message = e.value.code
    assert isinstance(message, str), f"{argv}: exit status {message!r}, expected a one-line message (status 1)"
    assert "\n" not in message and message.startswith("reirl "), message
    assert "internal error" not in message, message
    for n in needles:
        assert n in message, (n, message)
    assert "usage:" not in capsys.readouterr().err
    return message


# ------------------------------------------------------------------------------------------ huge counts
@pytest.mark.parametrize("argv, needle", [
    (["fit", "gridworld", "--data.num_demos", HUGE], "num_demos"),
    (["fit", "gridworld", "--data.num_samples", HUGE], "num_samples"),
    (["fit", "gridworld", "--data.demo_horizon", HUGE], "demo_horizon"),
    (["fit", "gridworld", "--data.sample_horizon", HUGE], "sample_horizon"),
    (["evaluate", "--ckpt", CKPT, "--trials", HUGE], "--trials"),
    (["evaluate", "--ckpt", CKPT, "--horizon", HUGE], "--horizon"),
    (["evaluate", "--ckpt", CKPT, "--trials", "1000000", "--horizon", "100000000"], "--trials x --horizon"),
    (["recover", "--ckpt", CKPT, "--frames", HUGE], "--frames"),
    (["reproduce", "gridworld", "--samples", f"10,{HUGE}"], "--samples"),
    (["reproduce", "gridworld", "--demos", HUGE], "--demos"),
])
def test_huge_counts_are_one_line_before_any_work(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_line_exit_1(argv, capsys, needle, "memory", "smaller number")
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*.ckpt"))


def test_huge_counts_refused_by_the_constructor_too():
    with pytest.raises(ValueError, match="num_samples"):
        REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_samples=10**15)
    with pytest.raises(ValueError, match="demo_horizon"):
        REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=10, demo_horizon=10**13)
    REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=10, demo_horizon=100, num_samples=1000)


def test_budget_is_the_machine_memory():
    have = _memory_bytes()
    fits = have // BYTES_PER_STEP
    check_trajectory_budget(fits, None, "n")  # exactly at the limit: accepted
    with pytest.raises(ValueError, match="bytes of memory"):
        check_trajectory_budget(fits + 1, None, "n")
    with pytest.raises(ValueError, match="horizon 2"):
        check_trajectory_budget(fits // 2 + 1, 2, "n")


# ------------------------------------------------------------------ reproduce options that were unchecked
@pytest.mark.parametrize("option, value", [
    ("--reirl-steps", "0"), ("--reirl-steps", "-3"), ("--reirl-steps", "2.5"),
    ("--reirl-step-size", "0"), ("--reirl-step-size", "-1"), ("--reirl-step-size", "nan"), ("--reirl-step-size", "inf"),
    ("--reirl-step-size", "abc"),
    ("--reirl-optimizer", "adam"), ("--features", "bogus"),
])
def test_reproduce_tabular_options_are_checked_up_front(option, value, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_line_exit_1(["reproduce", "gridworld", option, value, "--quick"], capsys, option)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*"))


# ------------------------------------------------- a bad value of a known option: one line, exit status 1
@pytest.mark.parametrize("argv, needle", [
    (["evaluate", "--ckpt", CKPT, "--seed", "-1"], "--seed"),
    (["evaluate", "--ckpt", CKPT, "--seed", str(2**64)], "--seed"),
    (["evaluate", "--ckpt", CKPT, "--seed", "x"], "--seed"),
    (["evaluate", "--ckpt", CKPT, "--trials", "0"], "--trials"),
    (["recover", "--ckpt", CKPT, "--seed", "-5"], "--seed"),
    (["recover", "--ckpt", CKPT, "--episodes", "0"], "--episodes"),
    (["reproduce", "gridworld", "--seeds", "0"], "--seeds"),
    (["reproduce", "gridworld", "--samples", "10,-5"], "--samples"),
    (["reproduce", "gridworld", "--seed", str(2**32)], "--seed"),
])
def test_bad_option_value_is_one_line_exit_1(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_line_exit_1(argv, capsys, needle)


def test_misspelt_option_keeps_usage_and_status_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["evaluate", "--ckpt", CKPT, "--samplez", "5"])
    assert e.value.code == 2
    assert "usage:" in capsys.readouterr().err


# ----------------------------------------------------- trust scan: forms it did not read before
GRID = "{env: gridworld, env_kwargs: {size: 5}, num_demos: 2, num_samples: 2, num_envs: 2}"


@pytest.fixture()
def marker_module(tmp_path, monkeypatch):
    """A module that writes a marker file when imported and another when its class is built."""
    name = "rt_marker_mod"
    (tmp_path / f"{name}.py").write_text(
        "import pathlib\n"
        f"pathlib.Path({str(tmp_path / 'IMPORTED')!r}).write_text('x')\n"
        "class X:\n"
        "    def __init__(self, *a, **k):\n"
        f"        pathlib.Path({str(tmp_path / 'CALLED')!r}).write_text('x')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    yield name
    import sys

    assert name not in sys.modules, "the untrusted module was imported"
    assert not (tmp_path / "IMPORTED").exists() and not (tmp_path / "CALLED").exists()


@pytest.mark.parametrize("form", ["-c {f}", "-c={f}", "-c{f}"])
def test_short_config_flag_is_scanned(form, marker_module, tmp_path, capsys):
    f = tmp_path / "atk.yaml"
    f.write_text(f"trainer: {{max_epochs: 1, callbacks: [{{class_path: {marker_module}.X}}]}}\ndata: {GRID}\n")
    _one_line_exit_1(["fit", *form.format(f=f).split(" ")], capsys, f"--trust {marker_module}", "nothing was imported")


@pytest.mark.parametrize("target", ["{m}.X", "os.system"])
def test_callables_in_dict_kwargs_are_scanned(target, marker_module, capsys):
    spec = ("{class_path: lightning.pytorch.callbacks.LambdaCallback, dict_kwargs: {on_fit_start: "
            + target.format(m=marker_module) + "}}")
    top = target.format(m=marker_module).split(".")[0]
    _one_line_exit_1(["fit", "gridworld", "--trainer.callbacks", spec], capsys, f"--trust {top}")


# ------------------------------------------------------------- --out that cannot be a folder
@pytest.mark.parametrize("cmd", [["evaluate", "--ckpt", CKPT], ["recover", "--ckpt", CKPT], ["reproduce", "gridworld", "--quick"]])
@pytest.mark.parametrize("out, needle", [("afile", "existing file"), ("afile/sub", "is a file"), ("", "--out is empty")])
def test_out_that_is_not_a_folder_is_one_line_before_any_work(cmd, out, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("mine")
    _one_line_exit_1([*cmd, "--out", out], capsys, needle)
    assert (tmp_path / "afile").read_text() == "mine"
    assert not (tmp_path / "runs").exists()


def test_name_too_long_and_eexist_are_user_errors():
    import errno

    assert {errno.EEXIST, errno.ENAMETOOLONG, errno.ELOOP} <= set(cli._USER_OS_ERRORS)


# --------------------------------------------------- constructor numbers / names (same rules as the CLI)
@pytest.mark.parametrize("value", ["foo", 3, None])
def test_unknown_round_trainer_is_refused_at_construction(value):
    """Was accepted and failed only when the first adaptive round started (after the first fit)."""
    with pytest.raises(ValueError, match="registered round trainer"):
        REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, resample_every=1, round_trainer=value)
    REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, resample_every=1, round_trainer="ppo")


def test_unknown_round_trainer_from_the_cli_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_line_exit_1(["fit", "gridworld", "--data.resample_every", "1", "--data.round_trainer", "foo"], capsys,
                     "round_trainer", "register_round_trainer")


@pytest.mark.parametrize("args, key", [
    (["--data.num_demos", "abc"], "data.num_demos"),
    (["--model.lr", "nan"], "model.lr"),
    (["--trainer.max_epochs", "abc"], "trainer.max_epochs"),
])
def test_fit_value_of_the_wrong_type_is_one_line_exit_1(tmp_path, args, key):
    proc = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "fit", "racetrack", *args], cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("reirl fit: ") and key in lines[0] and "--help" in lines[0], lines
    assert not (tmp_path / "runs").exists()


def test_fit_misspelt_option_keeps_exit_2_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "fit", "racetrack", "--model.lrr", "1"], cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--model.lrr" in lines[0] and "spelling" in lines[0], lines


def test_iteration_counts_that_would_never_finish_are_refused_everywhere():
    import torch

    from reirl_torch.fit import fit_reirl
    from reirl_torch.lightning import REIRLModule
    from reirl_torch.validation import MAX_ITERATIONS

    with pytest.raises(ValueError, match=r"lbfgs_max_iter .*residual tolerance"):
        REIRLModule(features={"class_path": "reirl_torch.features.TabularFeatures", "init_args": {"table": [[1.0]]}},
                    lbfgs_max_iter=10**30)
    with pytest.raises(ValueError, match="max_iter"):
        fit_reirl(torch.zeros(2), torch.eye(2), max_iter=MAX_ITERATIONS + 1)
    assert fit_reirl(torch.tensor([0.5, 0.5]), torch.eye(2), max_iter=MAX_ITERATIONS).converged


@pytest.mark.parametrize("args, needle", [
    (["--reirl-steps", str(10**30)], "--reirl-steps"),
    (["--seeds", str(10**6)], "seeds"),
])
def test_reproduce_counts_that_would_never_finish_are_one_line(tmp_path, args, needle):
    proc = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "reproduce", "racetrack", *args], cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and not (tmp_path / "runs").exists(), lines
