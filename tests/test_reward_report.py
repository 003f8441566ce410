"""``reirl evaluate`` reports the fitted reward's own metrics: EPIC to the true reward, behaviour ranking, --against."""

from __future__ import annotations

import json

import lightning.pytorch  # noqa: F401 - imported at collection, so its log handler writes to the real stderr
import pytest
import torch

from reirl_torch import cli

TINY = [
    "--data.env", "gridworld", "--data.num_demos", "4", "--data.num_samples", "16",
    "--data.demo_horizon", "10", "--data.num_envs", "8", "--model.optimizer", "adam",
    "--model.lr", "0.1", "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
    "--trainer.max_epochs", "2",
]


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    root = tmp_path_factory.mktemp("fits")
    out = {}
    for name, size, l2 in (("a", 5, "1.0"), ("b", 5, "100.0"), ("other", 6, "1.0")):
        assert cli.main(["fit", *TINY, "--data.env_kwargs", f"{{size: {size}}}", "--model.l2", l2, "--name", name,
                         "--trainer.default_root_dir", str(root)]) == 0
        out[name] = root / "fit" / name / "last.ckpt"
    return out


def _evaluate_json(capsys, *argv: str) -> dict:
    capsys.readouterr()
    assert cli.main(["evaluate", *argv, "--trials", "10", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_evaluate_prints_epic_and_rank_correlation(fits, capsys, tmp_path, monkeypatch):
    from reirl_torch.lightning import load_reirl_checkpoint
    from reirl_torch.reward_metrics import LinearTabularRewards, epic_distance_tabular, tabular_coverage

    monkeypatch.chdir(tmp_path)
    res = _evaluate_json(capsys, "--ckpt", str(fits["a"]))
    module = load_reirl_checkpoint(fits["a"])
    m = module.model
    rewards = LinearTabularRewards(m)
    expect = epic_distance_tabular(rewards(module.theta.detach()), rewards(m.true_theta), tabular_coverage(m))
    assert res["epic_to_true"] == pytest.approx(expect, abs=1e-9)
    assert 0.0 <= res["epic_to_true"] <= 1.0 and -1.0 <= res["rank_correlation"] <= 1.0
    saved = json.loads(next(tmp_path.rglob("evaluate.json")).read_text())
    lib = saved["behaviour_returns"]
    assert {"expert", "uniform", "greedy_learned"} <= set(lib)
    assert lib["expert"]["true"] == max(v["true"] for v in lib.values())  # the expert is optimal under the truth


def test_evaluate_against_another_fit(fits, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    itself = _evaluate_json(capsys, "--ckpt", str(fits["a"]), "--against", str(fits["a"]))
    assert itself["epic_between"] == pytest.approx(0.0, abs=1e-6)
    other = _evaluate_json(capsys, "--ckpt", str(fits["a"]), "--against", str(fits["b"]))
    assert 0.0 <= other["epic_between"] <= 1.0
    with pytest.raises(SystemExit) as e:  # a user error: one line, exit status 1
        cli.main(["evaluate", "--ckpt", str(fits["a"]), "--against", str(fits["other"]), "--trials", "10"])
    msg = str(e.value.code)
    assert msg.startswith("reirl evaluate: --against") and "compare fits of one env" in msg and "\n" not in msg


def test_policy_return_matches_the_planner():
    from reirl_torch import protocol
    from reirl_torch.envs import make_gridworld_model
    from reirl_torch.reward_report import behaviour_library, policy_return

    m = make_gridworld_model(size=5)
    lib = behaviour_library(m, m.outcome_reward())
    assert policy_return(m, lib["expert"], m.outcome_reward()) == pytest.approx(
        protocol.expected_return(m, protocol.expert_policy(m)), rel=1e-6)
    assert torch.allclose(lib["greedy_learned"].argmax(-1), protocol.expert_policy(m).actions.long())
