"""Nothing named in a config, a command line or a file is imported or called unless its module is trusted
(``--trust`` / ``REIRL_TRUSTED_MODULES``, one spelling); the check runs before the parser builds anything."""

from __future__ import annotations

import sys

import pytest
import yaml

from reirl_torch import cli, trust

SMALL = {"trainer": {"max_epochs": 1, "enable_progress_bar": False, "enable_model_summary": False},
         "data": {"env": "gridworld", "env_kwargs": {"size": 5}, "num_demos": 2, "num_samples": 8, "demo_horizon": 5,
                  "num_envs": 8}}
EVIL = "evil_mod_r2"


@pytest.fixture
def evil(tmp_path, monkeypatch):
    """A module that leaves a marker file when imported, and one when its X is called."""
    marker = tmp_path / "IMPORTED"
    (tmp_path / f"{EVIL}.py").write_text(
        f"open({str(marker)!r}, 'w').write('imported')\n"
        "class X:\n    def __init__(self, *a, **k):\n        open('CALLED', 'w').write('called')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    sys.modules.pop(EVIL, None)
    yield marker
    sys.modules.pop(EVIL, None)


def _nothing_ran(tmp_path, marker):
    assert not marker.exists() and EVIL not in sys.modules
    assert not (tmp_path / "MARKER").exists() and not (tmp_path / "CALLED").exists()
    assert not (tmp_path / "runs").exists()  # refused before a run folder was made


def _config(tmp_path, **sections) -> str:
    cfg = {k: dict(v) for k, v in SMALL.items()}
    for dotted, value in sections.items():
        top, _, key = dotted.partition("__")
        cfg.setdefault(top, {})[key] = value
    p = tmp_path / "recipe.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return str(p)


SHELL = {"class_path": "os.system", "init_args": {"command": "touch MARKER"}}
FIELDS = {
    "data__sampling_policy": SHELL,
    "data__baseline": {"class_path": f"{EVIL}.X"},
    "model__features": {"class_path": f"{EVIL}.X"},
    "trainer__callbacks": [{"class_path": f"{EVIL}.X"}],
    "trainer__logger": {"class_path": f"{EVIL}.X"},
    "trainer__plugins": [f"{EVIL}.X"],
    # nested deep inside trusted init_args
    "model__features__nested": {"class_path": "reirl_torch.features.TimeGaussianFeatures",
                                "init_args": {"base": {"class_path": f"{EVIL}.X"}}},
    "data__sampling_policy__nested": {"class_path": "reirl_torch.policies.UniformPolicy",
                                      "init_args": {"num_actions": {"class_path": "subprocess.run", "init_args": {"args": ["touch", "MARKER"]}}}},
}


@pytest.mark.parametrize("field", list(FIELDS))
def test_config_class_path_is_refused_before_import(field, tmp_path, evil, capsys):
    key = field.removesuffix("__nested")
    path = _config(tmp_path, **{key: FIELDS[field]})
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", "--config", path])
    msg = str(e.value.code)
    assert "\n" not in msg and "outside the trusted modules" in msg and "--trust " in msg and trust.TRUSTED_ENV_VAR in msg
    _nothing_ran(tmp_path, evil)


CLI_FORMS = [
    ["--data.baseline", f"{{class_path: {EVIL}.X}}"],
    ["--data.sampling_policy", "{class_path: os.system, init_args: {command: 'touch MARKER'}}"],
    ["--trainer.callbacks", f"{{class_path: {EVIL}.X}}"],
    ["--trainer.callbacks", f"{EVIL}.X"],
    [f"--trainer.callbacks+={EVIL}.X"],
    ["--trainer.callbacks.class_path", f"{EVIL}.X"],
    ["--trainer.logger", f"{{class_path: {EVIL}.X}}"],
    ["--model.features", f"{{class_path: {EVIL}.X}}"],
    ["--model", f"{{features: {{class_path: {EVIL}.X}}}}"],
    ["--config", f"{{trainer: {{callbacks: [{EVIL}.X]}}}}"],
    # a Callable argument of a trusted class: the parser would import the function named
    ["--trainer.callbacks", "{class_path: lightning.pytorch.callbacks.LambdaCallback, init_args: {on_fit_start: os.system}}"],
    ["--trainer.callbacks", "LambdaCallback", "--trainer.callbacks.on_fit_start", f"{EVIL}.X"],
]


@pytest.mark.parametrize("extra", CLI_FORMS, ids=[" ".join(f)[:40] for f in CLI_FORMS])
def test_command_line_class_path_is_refused_before_import(extra, tmp_path, evil):
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", "--config", _config(tmp_path), *extra])
    assert "--trust" in str(e.value.code) or "unknown recipe" in str(e.value.code)  # (inline YAML is no recipe)
    _nothing_ran(tmp_path, evil)


@pytest.mark.parametrize("extra", CLI_FORMS[:7], ids=[" ".join(f)[:40] for f in CLI_FORMS[:7]])
def test_the_parser_itself_refuses_untrusted_imports(extra, tmp_path, evil, monkeypatch):
    """Defence in depth: with the scan switched off, jsonargparse's allowlist still imports nothing untrusted."""
    monkeypatch.setattr(trust, "check_fit_class_paths", lambda argv, trusted: None)
    with pytest.raises(SystemExit):
        cli.main(["fit", "--config", _config(tmp_path), *extra])
    assert not evil.exists() and EVIL not in sys.modules
    assert not (tmp_path / "MARKER").exists() and not (tmp_path / "CALLED").exists()


def test_lightning_callbacks_still_work(tmp_path, monkeypatch):
    """Lightning's own callbacks need no --trust (by full path or by the parser's short name)."""
    monkeypatch.chdir(tmp_path)
    for spec in ("{class_path: lightning.pytorch.callbacks.EarlyStopping, init_args: {monitor: negative_dual}}",
                 "{class_path: EarlyStopping, init_args: {monitor: negative_dual}}"):
        assert cli.main(["fit", "--config", _config(tmp_path), "--model.l2", "1.0", "--trainer.callbacks", spec]) == 0


def test_a_config_with_lambda_callback_is_refused(tmp_path, evil):
    cb = [{"class_path": "lightning.pytorch.callbacks.LambdaCallback", "init_args": {"on_fit_start": "os.system"}}]
    with pytest.raises(SystemExit, match="'os.system'.*--trust"):
        cli.main(["fit", "--config", _config(tmp_path, trainer__callbacks=cb)])
    _nothing_ran(tmp_path, evil)


def test_trusted_functions_are_never_called(tmp_path, monkeypatch):
    """A class_path may name only a module class: a reirl_torch function (here one that makes a symlink) is
    refused instead of being called with arguments the config chose."""
    monkeypatch.chdir(tmp_path)
    spec = {"class_path": "reirl_torch.runs.replace_atomically", "init_args": {"link": "LINKED", "target": "/etc/passwd"}}
    with pytest.raises(SystemExit, match="must name a torch.nn.Module class"):
        cli.main(["fit", "--config", _config(tmp_path, data__sampling_policy=spec)])
    assert not (tmp_path / "LINKED").exists()
    from reirl_torch.features.factory import build_component

    for bad in (spec, {"class_path": "reirl_torch.trust.trusted_modules"}, {"class_path": "os.getcwd"}):
        with pytest.raises(ValueError):
            build_component(bad, role="baseline")
    assert not (tmp_path / "LINKED").exists()


def test_one_spelling_of_trust(tmp_path, evil, monkeypatch, capsys):
    """--trust on fit, evaluate and recover; REIRL_TRUSTED_MODULES the same; the hints name exactly these;
    a config or argument cannot add a module (model.trusted_modules only repeats what is trusted)."""
    (tmp_path / "feat_r2.py").write_text(
        "import torch\nfrom reirl_torch.features import TabularFeatures\n"
        "class F(TabularFeatures):\n    def __init__(self):\n        super().__init__(torch.eye(3), key=('next', 'feature_index'))\n")
    sys.modules.pop("feat_r2", None)
    spec = "{class_path: feat_r2.F}"
    base = ["fit", "racetrack", "--data.num_samples", "10", "--data.num_envs", "10", "--trainer.max_epochs", "1",
            "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false", "--model.features", spec]
    with pytest.raises(SystemExit) as e:
        cli.main(base)
    assert "--trust feat_r2 " in str(e.value.code) and "REIRL_TRUSTED_MODULES=feat_r2" in str(e.value.code)
    assert "feat_r2" not in sys.modules
    with pytest.raises(SystemExit, match="cannot trust a module.*--trust feat_r2"):
        cli.main([*base[:2], "--model.trusted_modules", "[reirl_torch, feat_r2]", *base[2:]])
    assert "feat_r2" not in sys.modules
    assert cli.main([*base, "--trust", "feat_r2"]) == 0
    saved = next((tmp_path / "runs/fit/racetrack").glob("version_*/config.yaml"))
    with pytest.raises(SystemExit, match="cannot trust a module"):  # the saved config trusts nothing by itself
        cli.main(["fit", "--config", str(saved), "--trainer.max_epochs", "1"])
    monkeypatch.setenv(trust.TRUSTED_ENV_VAR, "feat_r2")
    assert cli.main(["fit", "--config", str(saved), "--trainer.max_epochs", "1"]) == 0
    monkeypatch.delenv(trust.TRUSTED_ENV_VAR)
    ckpt = str(tmp_path / "runs/fit/racetrack/last.ckpt")
    for cmd in (["evaluate", "--ckpt", ckpt, "--trials", "2"], ["recover", "--ckpt", ckpt, "--frames", "8", "--quiet"]):
        with pytest.raises(SystemExit) as e:
            cli.main(cmd)
        assert "--trust feat_r2 " in str(e.value.code), cmd
    assert cli.main(["evaluate", "--ckpt", ckpt, "--trials", "2", "--trust", "feat_r2", "--json"]) == 0
    for command in ("evaluate", "recover"):
        assert "--trust" in cli.build_parser(command).format_help()
    sys.modules.pop("feat_r2", None)


def test_trust_values_are_module_names():
    assert trust.split_trust_values(["a,b", "c.d"]) == ["a", "b", "c.d"]
    for bad in ("a b", "../x", "jsonargparse"):
        with pytest.raises(ValueError):
            trust.split_trust_values([bad])
    with pytest.raises(ValueError, match="needs a module name"):
        trust.pop_trust_args(["--trust"])


def test_checkpoint_cannot_name_a_gym_module(tmp_path, evil):
    """gymnasium imports the module of a 'module:Id' env; a checkpoint naming one is refused unimported."""
    import torch

    from reirl_torch.lightning import load_reirl_checkpoint

    ck = torch.load(trust.__file__.replace("reirl_torch/trust.py", "checkpoints/racetrack.ckpt"), weights_only=True)
    ck["hyper_parameters"]["env"] = f"gym:{EVIL}:X-v0"
    path = tmp_path / "gym.ckpt"
    torch.save(ck, path)
    with pytest.raises(ValueError, match=f"--trust {EVIL}"):
        load_reirl_checkpoint(path)
    with pytest.raises(SystemExit, match=f"--trust {EVIL}"):
        cli.main(["evaluate", "--ckpt", str(path), "--trials", "2"])
    assert not evil.exists() and EVIL not in sys.modules


def test_hostile_yaml_aliases(tmp_path, monkeypatch):
    """A config that contains itself is one line; an alias bomb is walked in linear time and then refused
    by the parser's alias limit (nothing hangs, nothing runs)."""
    import time

    monkeypatch.chdir(tmp_path)
    loop = tmp_path / "loop.yaml"
    loop.write_text("data: &a\n  sampling_policy: *a\n")
    with pytest.raises(SystemExit, match="contains itself"):
        cli.main(["fit", "--config", str(loop)])
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 12)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\ntrainer:\n  callbacks: *a11\n")
    start = time.perf_counter()
    trust.check_fit_class_paths(["--config", str(bomb)], ("reirl_torch",))  # 9**12 paths, 12 lists
    assert time.perf_counter() - start < 5.0
    with pytest.raises(SystemExit):
        cli.main(["fit", "--config", str(bomb)])
    deep = tmp_path / "deep.yaml"
    deep.write_text("data: " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(SystemExit, match="nested too deeply"):
        cli.main(["fit", "--config", str(deep)])
    assert not (tmp_path / "runs").exists()
