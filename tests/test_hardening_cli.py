"""Hardening, CLI: argument errors before any work (argparse exit code 2, one message)."""

from __future__ import annotations

import pytest

from reirl_torch.cli import main as cli_main


@pytest.mark.parametrize(
    "args, match",
    [
        (["--seeds", "0"], "--seeds must be an integer >= 1"),
        (["--seeds", "-3"], "--seeds must be an integer >= 1"),
        (["--seeds", "two"], "--seeds must be an integer"),
        (["--samples", ""], "comma-separated list of positive integers"),
        (["--samples", "abc"], "'abc' is not an integer"),
        (["--samples", "10,-5"], "must be >= 1, got -5"),
        (["--samples", "10,,20"], "comma-separated list"),
        (["--demos", "0"], "--demos must be an integer >= 1"),
        (["--seed", "-1"], "--seed must be an integer >= 0"),
    ],
)
@pytest.mark.parametrize("bench", ["racetrack", "ball_in_cup"])
def test_reproduce_refuses_bad_arguments(tmp_path, capsys, bench, args, match):
    with pytest.raises(SystemExit) as e:
        cli_main(["reproduce", bench, "--out", str(tmp_path / "out"), *args])
    assert isinstance(e.value.code, str) and "\n" not in e.value.code  # one line, exit status 1
    assert match in e.value.code
    assert not (tmp_path / "out").exists()  # nothing was run or written


@pytest.mark.parametrize("kw, match", [(dict(seeds=0), "seeds"), (dict(samples=()), "samples is empty"),
                                       (dict(samples=(10, -5)), "samples entry"), (dict(demos=0), "demos")])
def test_reproduce_tabular_api_refuses_empty_runs(tmp_path, kw, match):
    from reirl_torch.reproduce.tabular import reproduce_tabular

    with pytest.raises(ValueError, match=match):
        reproduce_tabular("racetrack", out=tmp_path / "out", **kw)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kw, match", [(dict(seeds=0), "seeds"), (dict(samples=(0,)), "samples entry")])
def test_reproduce_ball_in_cup_api_refuses_empty_runs(tmp_path, kw, match):
    from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

    with pytest.raises(ValueError, match=match):
        reproduce_ball_in_cup(out=tmp_path / "out", **kw)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("cmd, flag", [("evaluate", "--trials"), ("recover", "--frames")])
def test_evaluate_and_recover_refuse_non_positive_budgets(tmp_path, capsys, cmd, flag):
    with pytest.raises(SystemExit) as e:
        cli_main([cmd, "--ckpt", str(tmp_path / "x.ckpt"), flag, "0"])
    assert isinstance(e.value.code, str) and "\n" not in e.value.code  # one line, exit status 1
    assert f"{flag} must be an integer >= 1" in e.value.code


@pytest.mark.parametrize(
    "override, match",
    [
        ("--data.num_envs=0", "num_envs must be an integer >= 1"),
        ("--data.num_workers=0", "num_workers must be an integer >= 1"),
        ("--data.num_demos=0", "num_demos must be an integer >= 1"),
        ("--model.l2=-5", "l2 must be a finite number in \\[0.0, inf\\]"),
        ("--model.epsilon=-1", "epsilon"),
        ("--model.gamma=5", "gamma must be a number in \\(0, 1\\]"),
        ("--model.hoeffding_delta=5", "hoeffding_delta"),
        ("--data.env=gridworld --data.env_kwargs={size: 3000}", "size'\\] of env 'gridworld' must be an integer in \\[2, 1000\\]"),
    ],
)
def test_fit_refuses_settings_that_train_garbage(tmp_path, override, match):
    with pytest.raises((ValueError, SystemExit), match=match):
        cli_main(["fit", "racetrack", *override.split(" ", 1), f"--trainer.default_root_dir={tmp_path}", "--trainer.max_epochs=1"])
    assert not list(tmp_path.rglob("*.ckpt"))


@pytest.mark.parametrize("cmd", ["evaluate", "recover"])
def test_negative_seed_is_refused(tmp_path, capsys, cmd):
    with pytest.raises(SystemExit) as e:
        cli_main([cmd, "--ckpt", str(tmp_path / "x.ckpt"), "--seed", "-1"])
    assert isinstance(e.value.code, str) and "\n" not in e.value.code  # one line, exit status 1
    assert "--seed must be an integer >= 0" in e.value.code


@pytest.mark.parametrize("kw, exc", [(dict(num_demos=0), ValueError), (dict(num_demos=2.5), TypeError)])
def test_no_demonstrations_from_the_protocol_is_named(kw, exc):
    from reirl_torch.envs import make_gridworld_model
    from reirl_torch.protocol import expert_demonstrations

    with pytest.raises(exc, match="num_demos"):
        expert_demonstrations(make_gridworld_model(size=5), horizon=5, **kw)
