"""One run layout (runs/<command>/<name>/version_<k>/, a stable last.ckpt), resume, quiet output, one-line
user errors, benchmarks that do not overwrite the committed results."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import lightning.pytorch  # noqa: F401 - imported at collection, so its log handler writes to the real stderr
import pytest
import torch

from reirl_torch import cli, runs

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--data.env", "gridworld", "--data.env_kwargs", "{size: 5}", "--data.num_demos", "4", "--data.num_samples", "16",
    "--data.demo_horizon", "10", "--data.num_envs", "8", "--model.l2", "1.0", "--model.optimizer", "adam",
    "--model.lr", "0.1", "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
]


def _theta(path) -> torch.Tensor:
    return torch.load(path, weights_only=True)["state_dict"]["loss.theta"]


def test_run_dir_versions(tmp_path):
    assert runs.run_dir("fit", "a", root=tmp_path).name == "version_0"
    v0 = runs.run_dir("fit", "a", root=tmp_path, create=True)
    v1 = runs.run_dir("fit", "a", root=tmp_path, create=True)
    assert (v0.name, v1.name) == ("version_0", "version_1")
    assert runs.run_dir("fit", "a", root=tmp_path, version=0) == v0
    (v1 / "last.ckpt").write_text("x")
    runs.link_latest(v1, "last.ckpt")
    assert (tmp_path / "fit/a/last.ckpt").read_text() == "x" and runs.version_of(tmp_path / "fit/a/last.ckpt")[1] == 1
    with pytest.raises(ValueError, match="one path component"):
        runs.run_dir("fit", "../x", root=tmp_path)


def test_fit_layout_resume_and_extend(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["fit", *TINY, "--name", "tiny"]
    assert cli.main([*base, "--trainer.max_epochs", "2"]) == 0
    out = capsys.readouterr().out
    assert "theta = [" in out and "wrote runs/fit/tiny/version_0/" in out
    assert cli.main([*base, "--trainer.max_epochs", "2"]) == 0  # a repeated fit: a new version, no last-v1.ckpt
    root = tmp_path / "runs/fit/tiny"
    assert sorted(p.name for p in root.iterdir()) == ["last", "last.ckpt", "version_0", "version_1"]
    assert sorted(p.name for p in (root / "version_1").glob("*.ckpt")) == ["last.ckpt"]
    assert os.path.realpath(root / "last.ckpt") == str((root / "version_1/last.ckpt").resolve())
    assert (root / "version_1/metrics.csv").is_file() and (root / "version_1/config.yaml").is_file()
    capsys.readouterr()
    # resume at max_epochs: says what to do, trains nothing
    before = (root / "version_1/last.ckpt").read_bytes()
    assert cli.main([*base, "--trainer.max_epochs", "2", "--ckpt_path", "runs/fit/tiny/last.ckpt"]) == 0
    assert "--trainer.max_epochs 4" in capsys.readouterr().out and (root / "version_1/last.ckpt").read_bytes() == before
    # extend: continues in the same version folder and equals an uninterrupted 4-epoch fit
    assert cli.main([*base, "--trainer.max_epochs", "4", "--ckpt_path", "runs/fit/tiny/last.ckpt"]) == 0
    assert not (root / "version_2").exists()
    resumed = _theta(root / "version_1/last.ckpt")
    assert cli.main(["fit", *TINY, "--name", "straight", "--trainer.max_epochs", "4"]) == 0
    assert torch.equal(resumed, _theta(tmp_path / "runs/fit/straight/last.ckpt"))
    assert not torch.equal(resumed, _theta(root / "version_0/last.ckpt"))  # the extension trained
    epochs = [ln.split(",") for ln in (root / "version_1/metrics.csv").read_text().splitlines()[1:]]
    assert len(epochs) == 4


def test_fit_is_quiet(tmp_path):
    """From a shell (a fresh process, sys.argv holding the arguments): none of Lightning's noise we own."""
    import subprocess

    env = {**{k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}, "PYTHONPATH": str(ROOT)}  # a user's defaults
    proc = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "fit", *TINY, "--trainer.max_epochs", "1"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    assert "args parameter is intended" not in text
    assert "litlogger" not in text
    assert "LeafSpec" not in text and "Warning" not in text, text
    assert "theta = [" in proc.stdout


def user_error(argv: list[str]) -> str:
    """The one-line message ``reirl`` exits with (SystemExit, printed on stderr by Python, status 1)."""
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    msg = e.value.code
    assert isinstance(msg, str) and "\n" not in msg and "Traceback" not in msg, msg
    return msg


def test_user_errors_are_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    msg = user_error(["evaluate", "--ckpt", "missing.ckpt"])
    assert msg.startswith("reirl evaluate: ") and "missing.ckpt" in msg
    msg = user_error(["fit", *TINY, "--ckpt_path", "nowhere/last.ckpt"])
    assert msg.startswith("reirl fit: ") and "nowhere/last.ckpt" in msg
    msg = user_error(["fit", *TINY, "--model.optimizer", "sgd"])
    assert msg.startswith("reirl fit: ") and "'sgd'" in msg
    monkeypatch.setenv("REIRL_TRACEBACK", "1")
    with pytest.raises(ValueError, match="missing.ckpt"):
        cli.main(["evaluate", "--ckpt", "missing.ckpt"])


def test_user_error_from_a_shell_is_one_line(tmp_path):
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("REIRL_TRACEBACK", None)
    proc = subprocess.run([sys.executable, "-m", "reirl_torch.cli", "evaluate", "--ckpt", "missing.ckpt"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("reirl evaluate: ") and "missing.ckpt" in lines[0], proc.stderr


def test_ckpt_flags_have_help():
    for cmd in ("evaluate", "recover"):
        action = next(a for a in cli.build_parser(cmd)._actions if "--ckpt" in a.option_strings)
        assert action.help and "last.ckpt" in action.help


def test_reproduce_prints_where_it_wrote(tmp_path, monkeypatch, capsys):
    from reirl_torch.reproduce import tabular

    def fake(env_name, **kw):  # the reproduction itself is tested elsewhere; here: the layout and the report
        Path(kw["out"], "results.json").write_text("[]")
        print("the table")
        return []

    monkeypatch.setattr(tabular, "reproduce_tabular", fake)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["reproduce", "gridworld", "--quick"]) == 0
    assert cli.main(["reproduce", "gridworld", "--quick"]) == 0
    out = capsys.readouterr().out
    assert "wrote runs/reproduce/gridworld/version_1/ (results.json)" in out
    assert os.path.realpath(tmp_path / "runs/reproduce/gridworld/last") == str((tmp_path / "runs/reproduce/gridworld/version_1").resolve())


def _bench_run():
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "benchmarks/run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmarks_write_to_runs_unless_saved(tmp_path, monkeypatch):
    run = _bench_run()
    monkeypatch.chdir(tmp_path)
    committed = (ROOT / "benchmarks/results.json").read_bytes()
    assert run.main(["--quick", "--only", "none_such"]) == 0
    written = tmp_path / "runs/benchmarks/quick/version_0/results.json"
    assert json.loads(written.read_text())["meta"]["quick"] is True
    assert (ROOT / "benchmarks/results.json").read_bytes() == committed
    assert run.output_path(run.build_parser().parse_args(["--save"])) == ROOT / "benchmarks/results.json"
    with pytest.raises(SystemExit):
        run.build_parser().parse_args(["--save", "--out", "x.json"])
