"""A user never ends without a result: every command writes a run folder and says where, `fit` names a next
step that works for the env, `recover` without an expert says what is missing, recipes take LightningCLI
overrides (nested init_args, num_demos with a demos file) and run from any folder, and a failed start
leaves no empty run folder."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lightning.pytorch  # noqa: F401 - imported at collection, so its log handler writes to the real stderr
import pytest
import torch

from reirl_torch import cli

ROOT = Path(__file__).resolve().parent.parent
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]
TINY_GRID = ["--data.env", "gridworld", "--data.env_kwargs", "{size: 5}", "--data.num_demos", "4", "--data.num_samples",
             "16", "--data.demo_horizon", "10", "--data.num_envs", "8", "--model.l2", "1.0", *QUIET]
# the cartpole recipe, made small: 1 epoch on 8 uniform episodes
SMALL_CARTPOLE = ["cartpole", "--trainer.max_epochs", "1", "--data.num_samples", "8", "--data.num_envs", "8", *QUIET]


def _hparams(path) -> dict:
    return torch.load(path, weights_only=True)["hyper_parameters"]


def test_evaluate_writes_a_run_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["evaluate", "--ckpt", str(ROOT / "checkpoints/gridworld.ckpt"), "--trials", "10"]) == 0
    out = capsys.readouterr().out
    written = tmp_path / "runs/evaluate/gridworld/version_0/evaluate.json"
    assert "wrote runs/evaluate/gridworld/version_0/evaluate.json" in out
    rec = json.loads(written.read_text())
    assert rec["env"] == "gridworld" and rec["trials"] == 10 and "learned_expected_return" in rec
    assert (tmp_path / "runs/evaluate/gridworld/last").resolve() == written.parent.resolve()


def test_evaluate_without_a_model_names_recover(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ckpt = str(ROOT / "checkpoints/cartpole.ckpt")
    with pytest.raises(SystemExit) as e:
        cli.main(["evaluate", "--ckpt", ckpt])
    assert f"reirl recover --ckpt {ckpt}" in str(e.value.code)
    assert not (tmp_path / "runs").exists()  # nothing written, no empty folder


def test_recover_saves_policy_config_and_summary_by_default(tmp_path, monkeypatch, capsys):
    from reirl_torch.ppo import load_policy

    monkeypatch.chdir(tmp_path)
    argv = ["recover", "--ckpt", str(ROOT / "checkpoints/cartpole.ckpt"), "--frames", "256", "--episodes", "2", "--quiet"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    folder = tmp_path / "runs/recover/cartpole/version_0"
    assert "wrote runs/recover/cartpole/version_0/ (policy.pt, config.json, recover.json)" in out
    actor, config = load_policy(folder / "policy.pt")
    assert config.env == "cartpole"
    cfg = json.loads((folder / "config.json").read_text())
    assert cfg["env"] == "cartpole" and cfg["policy"]["kind"] == "categorical"
    summary = json.loads((folder / "recover.json").read_text())["summary"]
    assert summary["eval_episodes"] == 2 and math.isfinite(summary["ppo_return_mean"])
    assert cli.main(argv) == 0  # a second run: the next version
    assert (tmp_path / "runs/recover/cartpole/version_1/policy.pt").is_file()


def test_recover_of_a_missing_checkpoint_leaves_no_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="missing.ckpt"):
        cli.main(["recover", "--ckpt", "missing.ckpt", "--quiet"])
    assert not (tmp_path / "runs").exists()


def test_recover_report_without_an_expert_says_what_is_missing():
    from reirl_torch.ppo.networks import PolicyConfig
    from reirl_torch.ppo.recover import RecoveryResult

    rec = {"mean": -900.0, "std": 50.0, "num_episodes": 3}
    res = RecoveryResult(actor=None, policy=None, action_table=None, true_return=rec,
                         random_return={**rec, "mean": -1200.0}, config=PolicyConfig(kind="tanh_normal", obs_dim=3, action_dim=1, action_low=[-2.0],
                                                         action_high=[2.0], env="gym:Pendulum-v1"))
    text = res.report()
    assert "nan" not in text.lower() and "no expert return for env 'gym:Pendulum-v1'" in text
    assert "--expert-return" in text and "reirl_torch/data" not in text  # a flag to give, not a file to ship
    assert res.summary()["normalized_return"] is None
    json.dumps(res.summary(), allow_nan=False)  # valid JSON


def test_fit_names_a_next_step_that_works(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["fit", *TINY_GRID, "--trainer.max_epochs", "1", "--name", "grid"]) == 0
    assert "next: reirl evaluate --ckpt runs/fit/grid/last.ckpt" in capsys.readouterr().out
    # cartpole has no model to plan with; from a folder without the repository's files (package:// demos)
    assert cli.main(["fit", *SMALL_CARTPOLE]) == 0
    out = capsys.readouterr().out
    assert "next: reirl recover --ckpt runs/fit/cartpole/last.ckpt" in out and "reirl evaluate" not in out
    assert (tmp_path / "runs/fit/cartpole/version_0/last.ckpt").is_file()


def test_nested_init_args_override(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["fit", *SMALL_CARTPOLE, "--model.features.init_args.degree", "1", "--name", "deg1"]) == 0
    assert cli.main(["fit", *SMALL_CARTPOLE, "--model.features.init_args.degree=2", "--name", "deg2"]) == 0
    h1, h2 = _hparams(tmp_path / "runs/fit/deg1/last.ckpt"), _hparams(tmp_path / "runs/fit/deg2/last.ckpt")
    assert h1["features"]["init_args"]["degree"] == 1 and h2["features"]["init_args"]["degree"] == 2
    assert h1["features"]["init_args"]["scale"] == [2.4, 3.0, 0.21, 3.0]  # the rest of the recipe's spec is kept
    t1 = torch.load(tmp_path / "runs/fit/deg1/last.ckpt", weights_only=True)["state_dict"]["loss.theta"]
    t2 = torch.load(tmp_path / "runs/fit/deg2/last.ckpt", weights_only=True)["state_dict"]["loss.theta"]
    assert t1.numel() == 5 and t2.numel() == 15  # 4 linear + bias; + 10 quadratic terms
    assert "degree: 1" in (tmp_path / "runs/fit/deg1/version_0/config.yaml").read_text()
    # on a spec that is not a class: one line naming the flag and the fix, no run folder
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", *TINY_GRID, "--model.features.init_args.degree", "1", "--name", "bad"])
    assert "--model.features.init_args.degree" in str(e.value.code) and "class_path" in str(e.value.code)
    assert not (tmp_path / "runs/fit/bad").exists()


def test_num_demos_subsamples_a_demos_file_by_seed():
    from reirl_torch.lightning import REIRLDataModule

    def demos(**kw):
        dm = REIRLDataModule(env="cartpole", demos_path="package://reirl_torch/data/cartpole_demos.pt", num_samples=4,
                             num_envs=4, **kw)
        return dm._demonstrations(dm.seed or 0).td

    every = demos()
    assert every.shape[0] == 20  # no num_demos: the whole file
    five, again, other = demos(num_demos=5, seed=1), demos(num_demos=5, seed=1), demos(num_demos=5, seed=2)
    assert five.shape[0] == 5 and torch.equal(five["observation"], again["observation"])
    assert not torch.equal(five["observation"], other["observation"])
    rows = [next(i for i in range(20) if torch.equal(every["observation"][i], t)) for t in five["observation"]]
    assert len(set(rows)) == 5  # drawn without replacement from the file
    with pytest.raises(ValueError, match=r"num_demos=30 .*holds 20 .*num_demos <= 20"):
        demos(num_demos=30)


def test_num_demos_with_demos_path_on_the_command_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["fit", *SMALL_CARTPOLE, "--data.num_demos", "5", "--name", "five"]) == 0
    assert cli.main(["fit", *SMALL_CARTPOLE, "--name", "all"]) == 0
    t5 = torch.load(tmp_path / "runs/fit/five/last.ckpt", weights_only=True)["state_dict"]["loss.theta"]
    t20 = torch.load(tmp_path / "runs/fit/all/last.ckpt", weights_only=True)["state_dict"]["loss.theta"]
    assert not torch.allclose(t5, t20)  # five demonstrations are not the file's twenty


def test_failed_fit_start_leaves_no_run_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises((SystemExit, FileNotFoundError, ValueError), match="nope.pt"):
        cli.main(["fit", *SMALL_CARTPOLE, "--data.demos_path", str(tmp_path / "nope.pt")])
    assert not (tmp_path / "runs").exists(), sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(SystemExit, match="ships no such file"):
        cli.main(["fit", *SMALL_CARTPOLE, "--data.demos_path", "package://reirl_torch/data/nope.pt"])
    assert not (tmp_path / "runs").exists()


def test_failed_reproduction_leaves_no_run_folder(tmp_path, monkeypatch):
    from reirl_torch.reproduce import tabular

    def broken(env_name, **kw):
        raise ValueError("broken on purpose")

    monkeypatch.setattr(tabular, "reproduce_tabular", broken)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="broken on purpose"):
        cli.main(["reproduce", "gridworld", "--quick"])
    assert not any((tmp_path / "runs/reproduce/gridworld").glob("version_*"))


def test_package_paths_resolve_anywhere_and_refuse_the_rest(tmp_path, monkeypatch):
    from reirl_torch.resources import resolve_path

    monkeypatch.chdir(tmp_path)
    path = Path(resolve_path("package://reirl_torch/data/hopper_bc.pt"))
    assert path.is_file() and path.resolve() == (ROOT / "reirl_torch/data/hopper_bc.pt").resolve()
    with pytest.raises(ValueError, match="only files of reirl_torch"):
        resolve_path("package://os/x.pt", "demos_path")
    with pytest.raises(ValueError, match="inside the package"):
        resolve_path("package://reirl_torch/../../etc/passwd")
    with pytest.raises(ValueError, match="cartpole_demos.pt"):  # lists what is shipped
        resolve_path("package://reirl_torch/data/cartpole.pt")


def test_recipes_name_shipped_files_by_package():
    import yaml

    for recipe in sorted((ROOT / "recipes").glob("*.yaml")):
        data = yaml.safe_load(recipe.read_text())["data"]
        for value in (data.get("demos_path"), (data.get("round_kwargs") or {}).get("init_policy")):
            if value is not None:
                assert value.startswith("package://reirl_torch/"), (recipe.name, value)


def test_tabular_table_prints_shares_of_the_expert():
    from reirl_torch.reproduce.tabular import format_table

    recs = [{"method": m, "seed": s, "num_samples": n, "num_demos": 10, "expected_return": j, "reward_per_step": 0.1,
             "steps_to_goal": 11.0, "offtrack_rate": 0.0}
            for s in (0, 1) for m, n, j in (("expert", None, 40.0 + s), ("random", None, -16.0), ("reirl", 10, 40.0 + s))]
    text = format_table(recs, "racetrack")
    assert "share_of_expert" in text.splitlines()[1]
    reirl = next(ln for ln in text.splitlines() if ln.startswith("reirl"))
    assert "1.0000 +- 0.0000" in reirl


def test_control_reproduction_is_quiet_and_ends_with_a_summary(tmp_path):
    """Fitting many rewards in a row prints no Lightning banner per fit, and the run ends with the table. From a
    shell: Lightning is first imported inside the harness, as in a real run (its import sets its loggers)."""
    import os
    import subprocess
    import sys

    code = f"""
import sys
from pathlib import Path
from reirl_torch.reproduce import control

def fake(*, seeds, seed, out, frames, methods=None):
    import lightning.pytorch as L
    for _ in range(3):  # what each fit of the harness does: a seed, a Trainer
        L.seed_everything(0)
        L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    Path(out, "results.json").write_text("{{}}")
    return [{{"task": "cartpole", "method": m, "seed": s, "final": f, "env_steps": 100,
              "curve": [{{"env_steps": 100, "normalized": f}}]}} for s in range(seeds) for m, f in (("reirl", 0.95), ("gail", 0.5))]

control.reproduce_control = fake
from reirl_torch.cli import main
sys.exit(main(["reproduce", "control", "--quick"]))
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout + proc.stderr
    assert "GPU available" not in text and "Seed set" not in text and "litlogger" not in text, text
    lines = proc.stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("control summary"))
    assert "0 = random, 1 = expert" in lines[head]
    reirl = next(ln for ln in lines[head:] if ln.startswith("cartpole   reirl"))
    assert "0.950 +- 0.000" in reirl and "2 / 2" in reirl
