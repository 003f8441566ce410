"""The README and every docs/ page run as written: every ```python block is executed, every ```bash block is
parsed by bash (``bash -n``) and each of its `reirl` / `python benchmarks/...` lines by the real CLI parser (a
wrong flag fails here), every ```yaml / ```toml block parses, and the "Bring your own" flows (a feature map of
your own package from YAML, an env of your own through an entry point, the GPU flag) are run end to end from
the pages' own text."""

from __future__ import annotations

import importlib
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import lightning.pytorch  # noqa: F401 - imported at collection, so its log handler writes to the real stderr
import pytest
import torch

from reirl_torch import cli

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def page_blocks(page: Path, lang: str) -> list[tuple[int, str]]:
    """``(line, code)`` of every fenced block of ``lang`` in ``page``."""
    text = page.read_text()
    out = []
    for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M):
        if m.group(1) == lang:
            out.append((text[: m.start()].count("\n") + 1, m.group(2)))
    return out


def readme_blocks(lang: str) -> list[tuple[int, str]]:
    """``(line, code)`` of every fenced block of ``lang`` in the README."""
    return page_blocks(README, lang)


def doc_blocks(lang: str) -> list[tuple[str, str]]:
    """``("page:line", code)`` of every fenced block of ``lang`` in the README and docs/."""
    return [(f"{page.relative_to(ROOT)}:{n}", code) for page in PAGES for n, code in page_blocks(page, lang)]


def command_lines(code: str) -> list[list[str]]:
    """The commands of a bash block: continuation lines joined, split on ``&&``, comments removed;
    ``[torchrun|python] ... -m reirl_torch.cli CMD ...`` is read as ``reirl CMD ...``."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        for part in re.split(r"\s&&\s", line):
            words = shlex.split(part, comments=True)
            for i in range(len(words) - 1):
                if words[i : i + 2] == ["-m", "reirl_torch.cli"]:
                    words = ["reirl", *words[i + 2 :]]
                    break
            if words:
                out.append(words)
    return out


def block_named(filename: str) -> str:
    """The python block whose first line is ``# <filename>...`` (a file the docs ask you to write)."""
    for _, code in doc_blocks("python"):
        if code.startswith(f"# {filename}"):
            return code
    raise AssertionError(f"no python block of the README or docs/ starts with '# {filename}'")


def bash_line(prefix: str) -> list[str]:
    for _, code in doc_blocks("bash"):
        for words in command_lines(code):
            if " ".join(words).startswith(prefix):
                return words
    raise AssertionError(f"no bash line of the README or docs/ starts with {prefix!r}")


PY_BLOCKS = doc_blocks("python")


def test_pages_have_blocks():
    assert len(readme_blocks("python")) >= 2 and readme_blocks("bash") and len(PY_BLOCKS) >= 6


@pytest.mark.parametrize("where,code", PY_BLOCKS, ids=[w for w, _ in PY_BLOCKS])
def test_python_block_runs(where, code, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(ROOT)  # blocks use repository paths (checkpoints/, runs/)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))  # a block that writes a dataset
    module_name = "doc_block_" + re.sub(r"\W", "_", where)
    exec(compile(code, where, "exec"), {"__name__": module_name})
    if "print(" in code:
        assert capsys.readouterr().out.strip(), "a block that prints printed nothing"


def _check_command(words: list[str]) -> None:
    if words[0] == "reirl":
        cmd, rest = words[1], words[2:]
        assert cmd in cli.COMMANDS, f"unknown command {cmd!r}"
        if cmd == "fit":
            cli.check_fit_args(rest)
        else:
            cli.build_parser(cmd).parse_args(rest)
    elif words[:2] == ["python", "benchmarks/run.py"]:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        try:
            importlib.import_module("run").build_parser().parse_args(words[2:])
        finally:
            sys.path.remove(str(ROOT / "benchmarks"))
    elif words[0] == "python" and len(words) > 1 and words[1].endswith(".py"):  # a script of the repository
        assert (ROOT / words[1]).is_file(), f"{words[1]} does not exist"
        if words[1] == "benchmarks/bench_long_horizon.py":  # its modes are a table: a wrong one fails here
            sys.path.insert(0, str(ROOT / "benchmarks"))
            try:
                importlib.import_module("bench_long_horizon").parse_args(words[2:])
            finally:
                sys.path.remove(str(ROOT / "benchmarks"))
    elif words[:2] == ["python", "-m"] and words[2].startswith("reirl_torch"):
        assert importlib.util.find_spec(words[2]) is not None, f"no module {words[2]}"


BASH_BLOCKS = doc_blocks("bash")
BASH_COMMANDS = [
    (where, words) for where, code in BASH_BLOCKS for words in command_lines(code)
    if words[0] in ("reirl", "python")
]


@pytest.mark.parametrize("where,code", BASH_BLOCKS, ids=[w for w, _ in BASH_BLOCKS])
def test_bash_block_is_valid_bash(where, code):
    proc = subprocess.run(["bash", "-n"], input=code, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, f"{where}: {proc.stderr}"


@pytest.mark.parametrize("where,words", BASH_COMMANDS, ids=[f"{w}:{' '.join(c[:3])}" for w, c in BASH_COMMANDS])
def test_bash_command_parses(where, words, monkeypatch):
    monkeypatch.chdir(ROOT)
    _check_command(words)


@pytest.mark.parametrize("lang", ["yaml", "toml"])
def test_config_blocks_parse(lang):
    import tomllib

    import yaml

    blocks = doc_blocks(lang)
    assert blocks, f"no {lang} block in the README or docs/"
    for where, code in blocks:
        try:
            yaml.safe_load(code) if lang == "yaml" else tomllib.loads(code)
        except Exception as e:  # noqa: BLE001 - reported with the block's place
            raise AssertionError(f"{where}: {e}") from None


def test_bash_checker_rejects_a_wrong_flag():
    with pytest.raises(SystemExit):
        _check_command(["reirl", "fit", "racetrack", "--trainer.max_epochz", "40"])
    with pytest.raises(SystemExit):
        _check_command(["reirl", "evaluate", "--checkpoint", "x.ckpt"])
    with pytest.raises(SystemExit):
        _check_command(["python", "benchmarks/run.py", "--fast"])
    with pytest.raises(SystemExit):  # a nested override of a recipe that has no such class spec
        _check_command(["reirl", "fit", "racetrack", "--model.featurez.init_args.degree", "1"])
    with pytest.raises(AssertionError, match="does not exist"):
        _check_command(["python", "benchmarks/bench_nothing.py"])
    with pytest.raises(SystemExit, match="--iterated-ppo-step"):
        _check_command(["python", "benchmarks/bench_long_horizon.py", "--iterated-ppo-step"])
    assert BASH_COMMANDS and any(w.startswith("docs/") for w, _ in BASH_COMMANDS)  # docs/ lines are checked too


def test_setup_commands_are_first_and_two():
    first = readme_blocks("bash")[0][1]
    cmds = [ln for ln in first.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert len(cmds) == 2 and cmds[0].endswith("reirl reproduce racetrack") and cmds[1].endswith("python -m pytest -q")


# ---------------------------------------------------------------- Bring your own, end to end


def _fit_argv_from_readme(prefix: str, *extra: str) -> list[str]:
    words = bash_line(prefix)
    return [*words[2:], "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false", *extra]


def test_own_feature_map_from_yaml_needs_trust(tmp_path, monkeypatch, capsys):
    (tmp_path / "my_features.py").write_text(block_named("my_features.py"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    sys.modules.pop("my_features", None)
    argv = _fit_argv_from_readme("reirl fit racetrack --name speed", "--trainer.max_epochs", "3")
    # without the trust entry: one line, naming the module and how to trust it; nothing imported
    assert "--trust" in argv, "the README's fit line must trust my_features the one way: --trust my_features"
    i = argv.index("--trust")
    untrusted = argv[:i] + argv[i + 2 :]
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", *untrusted])
    err = str(e.value.code)
    assert "\n" not in err and "--trust my_features" in err and "Traceback" not in err
    assert "my_features" not in sys.modules
    # as the README writes it: fits, prints theta, writes the checkpoint
    assert cli.main(["fit", *argv]) == 0
    out = capsys.readouterr().out
    assert "theta = [speed=" in out and "runs/fit/speed/last.ckpt" in out
    ckpt = tmp_path / "runs/fit/speed/last.ckpt"
    assert ckpt.is_file() and (tmp_path / "runs/fit/speed/version_0/last.ckpt").is_file()
    # loading the checkpoint: refused without --trust (nothing imported), fine with it
    sys.modules.pop("my_features", None)
    eval_words = bash_line("reirl evaluate --ckpt runs/fit/speed/last.ckpt")
    untrusted_eval = [w for w in eval_words[2:] if w not in ("--trust", "my_features")]
    with pytest.raises(SystemExit) as e:
        cli.main(["evaluate", *untrusted_eval, "--trials", "20"])
    err = str(e.value.code)
    assert "\n" not in err and "'my_features'" in err and "--trust my_features" in err
    assert "my_features" not in sys.modules
    assert cli.main(["evaluate", *eval_words[2:], "--trials", "20", "--json"]) == 0
    assert '"learned_reward_per_step"' in capsys.readouterr().out
    sys.modules.pop("my_features", None)


def test_checkpoint_cannot_trust_itself(tmp_path, monkeypatch):
    """A crafted checkpoint that lists its own module in trusted_modules is still refused, unimported."""
    from reirl_torch.lightning import load_reirl_checkpoint

    ckpt = torch.load(ROOT / "checkpoints/racetrack.ckpt", weights_only=True)
    marker = tmp_path / "imported"
    (tmp_path / "evil_feats_xyz.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    ckpt["hyper_parameters"]["features"] = {"class_path": "evil_feats_xyz.F", "init_args": {}}
    ckpt["hyper_parameters"]["trusted_modules"] = ["reirl_torch", "evil_feats_xyz"]
    path = tmp_path / "crafted.ckpt"
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="evil_feats_xyz.*outside the trusted"):
        load_reirl_checkpoint(path)
    # resuming from it: Lightning would merge the file's hparams (its trust list too) into the config
    with pytest.raises(SystemExit, match="evil_feats_xyz.*outside the trusted"):
        cli.main(["fit", "racetrack", "--ckpt_path", str(path), f"--trainer.default_root_dir={tmp_path}"])
    # the recorded class paths are checked too, even when the feature spec looks harmless
    ckpt["hyper_parameters"]["features"] = "model"
    ckpt["reirl_class_paths"] = ["evil_feats_xyz.F"]
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="evil_feats_xyz"):
        load_reirl_checkpoint(path)
    assert not marker.exists() and "evil_feats_xyz" not in sys.modules


def test_own_env_through_entry_point(tmp_path, monkeypatch, capsys):
    """The README's my_envs.py + its entry point (a dist-info on sys.path, as `pip install -e .` makes)."""
    from reirl_torch import envs

    toml = next(code for _, code in doc_blocks("toml") if "reirl_torch.envs" in code)
    name, value = re.search(r'^(\w+)\s*=\s*"([^"]+)"', toml, re.M).groups()
    (tmp_path / "my_envs.py").write_text(block_named("my_envs.py"))
    dist = tmp_path / "my_envs_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-envs-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[reirl_torch.envs]\n{name} = {value}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    sys.modules.pop("my_envs", None)
    monkeypatch.delitem(envs._REGISTRY, name, raising=False)
    assert name in envs.registered() and "my_envs" not in sys.modules  # listed, not imported
    env = envs.make(name, **envs.test_kwargs(name))
    assert env.rollout(5).batch_size == (4, 5)
    fit = bash_line(f"reirl fit --data.env {name}")
    assert cli.main(["fit", *fit[2:], "--trainer.enable_progress_bar", "false", "--trainer.max_epochs", "5"]) == 0
    assert "theta = [goal=" in capsys.readouterr().out
    ev = bash_line(f"reirl evaluate --ckpt runs/fit/{name}/last.ckpt")
    assert cli.main(["evaluate", *ev[2:], "--json"]) == 0
    out = capsys.readouterr().out
    import json

    res = json.loads(out)
    assert res["env"] == name and res["learned_reward_per_step"] > res["random_reward_per_step"]
    monkeypatch.delitem(envs._REGISTRY, name, raising=False)
    sys.modules.pop("my_envs", None)


@pytest.mark.cuda
def test_gpu_fit(tmp_path, monkeypatch, capsys):
    """The README's GPU line fits on the GPU and gives the CPU fit's theta (to float tolerance)."""
    monkeypatch.chdir(tmp_path)
    words = bash_line("reirl fit racetrack --trainer.accelerator gpu")
    quiet = ["--trainer.enable_progress_bar", "false", "--trainer.max_epochs", "5"]
    assert cli.main(["fit", *words[2:], *quiet, "--name", "gpu"]) == 0
    assert cli.main(["fit", "racetrack", *quiet, "--name", "cpu"]) == 0
    from reirl_torch.lightning import load_reirl_checkpoint

    gpu = load_reirl_checkpoint("runs/fit/gpu/last.ckpt").theta.detach()
    cpu = load_reirl_checkpoint("runs/fit/cpu/last.ckpt").theta.detach()
    assert torch.allclose(gpu, cpu, rtol=1e-3, atol=1e-4), (gpu, cpu)


def test_demos_path_feeds_exactly_the_saved_demonstrations(tmp_path):
    from reirl_torch.lightning import REIRLDataModule
    from reirl_torch.protocol import expert_demonstrations

    demos = expert_demonstrations("gridworld", num_demos=3, horizon=7, seed=5)
    demos.save(tmp_path / "d.pt")
    dm = REIRLDataModule(env="gridworld", demos_path=str(tmp_path / "d.pt"), num_samples=4, num_envs=4, demo_horizon=7)
    dm.setup("fit")
    for key in ("state", "action", ("next", "state")):
        assert torch.equal(dm.expert.td.get(key), demos.td.get(key))
    with pytest.raises((ValueError, FileNotFoundError), match="nope.pt"):
        REIRLDataModule(env="gridworld", demos_path=str(tmp_path / "nope.pt"), num_samples=4, demo_horizon=7).setup("fit")


def test_own_policy_samples_carry_exact_importance_weights():
    """The README's custom policy: ln U/pi of every trajectory is sum_t ln(1/A) - ln pi(a_t), with pi's 3:1 odds."""
    ns: dict = {"__name__": "readme_policy"}
    code = next(c for _, c in doc_blocks("python") if "class Accelerating" in c)
    exec(compile(code, "README.md:Accelerating", "exec"), ns)
    samples, A = ns["samples"], ns["model"].num_actions
    a = samples.td.get("action")
    assert int(a.min()) >= 0 and int(a.max()) < A  # only valid actions
    preferred = (a == 1) | (a == 3)
    log_pi = torch.where(preferred, torch.tensor(3.0 / (A + 4)).log(), torch.tensor(1.0 / (A + 4)).log())
    expected = (torch.log(torch.tensor(1.0 / A)) - log_pi).sum(-1)
    lw = samples.log_importance_weights()
    torch.testing.assert_close(lw, expected.to(lw.dtype))
    assert preferred.float().mean() > 0.55  # the samples follow pi (6/9), not U (2/5)
    assert torch.isfinite(ns["fit"].theta).all()
