"""Every seed a user can pass is valid (derived seeds stay in range, one helper derives them), and an
option a command does not use is an error."""

from __future__ import annotations

import pytest

from reirl_torch import cli
from reirl_torch.objectives.distributed import shard_seed
from reirl_torch.reproduce import control
from reirl_torch.seeding import MAX_SEED, check_seed, derive
from reirl_torch.validation import UserError

SEEDS = [0, 1, 4290, 4291, 9001, 123_456_789, MAX_SEED - 5, MAX_SEED]


@pytest.mark.parametrize("seed", SEEDS)
def test_derived_seeds_stay_in_range(seed):
    streams = control.run_seeds(seed)
    assert all(0 <= s <= MAX_SEED for s in streams.values()) and len(set(streams.values())) == len(streams)
    shards = [shard_seed(seed, i) for i in range(64)]
    assert all(0 <= s <= MAX_SEED for s in shards) and len(set(shards)) == 64 and shards[0] == seed


def test_existing_results_keep_their_seeds():
    """Below the limit nothing changes (the stored records of seeds 0-9 stay reproducible)."""
    assert control.run_seeds(3)["ppo"] == 1_000_003 * 3 + 17 + 3
    assert shard_seed(7, 1) == 7 + 1_000_003 and derive(5) == 5


def test_a_large_seed_runs_through_the_lightning_path():
    """seed_everything and the data seeds derived from a seed at the top of the range (cf. control --seed 9001)."""
    import lightning.pytorch as L  # noqa: F401

    from reirl_torch.lightning import REIRLDataModule, REIRLModule, fit_reward

    dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 4}, num_demos=2, num_samples=6, demo_horizon=4,
                         num_envs=6, num_shards=3, seed=MAX_SEED)
    module = fit_reward(REIRLModule(env="gridworld", env_kwargs={"size": 4}, l2=1.0), dm, max_epochs=1, seed=MAX_SEED)
    assert module.theta.isfinite().all()
    fit_reward(REIRLModule(env="gridworld", env_kwargs={"size": 4}, l2=1.0), dm, max_epochs=1, seed=1_000_003 * 9001 + 20)


@pytest.mark.parametrize("bad", [-1, MAX_SEED + 1, 2**64, "x", 1.5, True])
def test_out_of_range_user_seed_is_refused(bad):
    with pytest.raises(UserError):
        check_seed(bad, "--seed")


def test_cli_seed_limits(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit):  # argparse: exit status 2 with the range
        cli.main(["evaluate", "--ckpt", "x.ckpt", "--seed", str(MAX_SEED + 1)])
    with pytest.raises(SystemExit, match=r"--seed_everything must be in \[0, 4294967295\]"):
        cli.main(["fit", "racetrack", "--seed_everything", str(MAX_SEED + 1)])


UNUSED = [
    (["reproduce", "control", "--samples", "10,20"], "--samples"),
    (["reproduce", "control", "--demos", "5"], "--demos"),
    (["reproduce", "control", "--features", "onehot"], "--features"),
    (["reproduce", "ball_in_cup", "--methods", "reirl"], "--methods"),
    (["reproduce", "ball_in_cup", "--reirl-l2", "1"], "--reirl-l2"),
    (["reproduce", "locomotion", "--samples", "10"], "--samples"),
    (["reproduce", "racetrack", "--features", "onehot"], "--features"),
]


@pytest.mark.parametrize("argv,flag", UNUSED, ids=[" ".join(a[1:3]) for a, _ in UNUSED])
def test_an_unused_option_is_an_error(argv, flag, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--quick"])
    assert f"does not use {flag}" in str(e.value.code) and "\n" not in str(e.value.code)
    assert not (tmp_path / "runs").exists()  # refused before anything ran


@pytest.mark.parametrize("benchmark", ["control", "locomotion", "racetrack"])
def test_unknown_methods_are_refused(benchmark, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="unknown method"):
        cli.main(["reproduce", benchmark, "--methods", "reirl,nonsense", "--quick"])


def test_control_methods_are_passed_on(tmp_path, monkeypatch):
    seen = {}

    def fake(**kwargs):
        seen.update(kwargs)
        (tmp_path / "out").mkdir(exist_ok=True)
        (tmp_path / "out" / "results.json").write_text("[]")
        return []

    monkeypatch.setattr(control, "reproduce_control", fake)
    assert cli.main(["reproduce", "control", "--methods", "reirl,gail", "--out", str(tmp_path / "out"), "--quick"]) == 0
    assert tuple(seen["methods"]) == ("reirl", "gail")


@pytest.mark.parametrize("option", ["--data.seed", "--data.env_kwargs"])
def test_config_seeds_out_of_range_are_refused(option, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    value = str(2**40) if option == "--data.seed" else f"{{reward_seed: {2**40}}}"
    with pytest.raises(SystemExit, match=r"seed.* must be an integer in \[0, 4294967295\]"):
        cli.main(["fit", "gridworld", option, value])
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("version_*"))
