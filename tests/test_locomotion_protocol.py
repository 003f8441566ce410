"""The locomotion protocol (``reirl reproduce locomotion``): its declaration, its refusals, its records, and the
archived records read through it. Smoke budgets: no performance claim."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from reirl_torch.reproduce import locomotion
from reirl_torch.reproduce import locomotion_estimator as est

pytest.importorskip("mujoco")
ROOT = Path(__file__).resolve().parents[1]


def test_unknown_methods_envs_and_settings_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match=r"unknown methods \['airl'\].*reirl_linear"):
        locomotion.reproduce_locomotion(methods=("reirl_linear", "airl"), out=tmp_path / "a")
    with pytest.raises(ValueError, match=r"envs \['walker2d'\] are not in the protocol"):
        locomotion.reproduce_locomotion(env_names=("walker2d",), out=tmp_path / "b")
    with pytest.raises(ValueError, match="unknown setting 'budgett'"):
        locomotion.protocol_settings(overrides={"budgett": 1})
    with pytest.raises(ValueError, match="unknown reward class 'mlp'"):
        est.feature_map("mlp", "hopper", {}, locomotion.PROTOCOL["estimator"], 0)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_cli_refuses_an_unknown_variant_and_the_old_options(tmp_path):
    from reirl_torch.cli import main as cli_main

    with pytest.raises(BaseException, match="airl"):
        cli_main(["reproduce", "locomotion", "--methods", "reirl_linear,airl", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit):  # the pre-protocol BC-start option is gone: argparse refuses it by name
        cli_main(["reproduce", "locomotion", "--from-scratch", "--out", str(tmp_path / "y")])
    assert not (tmp_path / "y").exists()


def test_cli_hands_the_protocol_its_methods_seeds_and_quick(monkeypatch, tmp_path):
    from reirl_torch.cli import main as cli_main

    seen = {}
    monkeypatch.setattr(locomotion, "reproduce_locomotion", lambda **kw: seen.update(kw) or [])
    assert cli_main(["reproduce", "locomotion", "--quick", "--methods", "reirl_rbf,no_fit", "--seeds", "2",
                     "--out", str(tmp_path)]) == 0
    assert seen["methods"] == ("reirl_rbf", "no_fit") and seen["seeds"] == 2 and seen["quick"] is True


def test_the_protocol_declares_every_part_and_quick_shrinks_only_budgets():
    p, q = locomotion.PROTOCOL, locomotion.protocol_settings(quick=True)
    assert p["envs"] == ["hopper", "halfcheetah"] and p["seeds"] >= 3 and p["budget"] == 1_000_000
    assert set(locomotion.METHODS) == {*locomotion.VARIANTS, *locomotion.CONTROLS, *locomotion.BASELINES}
    assert q["estimator"]["segment_length"] == p["estimator"]["segment_length"] and q["estimator"]["l2"] == p["estimator"]["l2"]
    assert q["data"]["num_demos_fit"] == p["data"]["num_demos_fit"] and q["budget"] < p["budget"]
    # survival is a constant on HalfCheetah (it never ends early): the grid leaves it out there, not on Hopper
    assert "survival" not in locomotion.methods_for("halfcheetah", locomotion.METHODS)
    assert "survival" in locomotion.methods_for("hopper", locomotion.METHODS)


def test_ppo_reward_is_the_learned_reward_relative_to_the_absorbing_state():
    from tensordict import TensorDict

    from reirl_torch import keys
    from reirl_torch.features import AbsorbingFeatures, PolynomialFeatures

    fm = AbsorbingFeatures(PolynomialFeatures([(keys.NEXT, keys.OBSERVATION)], [2], degree=1, bias=True))
    theta = torch.tensor([1.0, 2.0, -1.0, 0.5], dtype=torch.float64)
    td = TensorDict({(keys.NEXT, keys.OBSERVATION): torch.tensor([[3.0, 1.0]])}, [1])
    r = locomotion.est.ppo_reward(fm, theta)(td).get(keys.LEARNED_REWARD)
    assert r.flatten().tolist() == [pytest.approx(1.0 + 2.0 * 3.0 - 1.0 - 0.5)]
    with pytest.raises(ValueError, match="3 \\+ 1"):
        locomotion.est.ppo_reward(fm, theta[:3])


def test_the_seeds_of_a_record_depend_on_its_own_key_only():
    assert locomotion.run_seeds("hopper", 1) == locomotion.run_seeds("hopper", 1)
    assert locomotion.run_seeds("hopper", 1) != locomotion.run_seeds("hopper", 2)
    assert locomotion.run_seeds("hopper", 1) != locomotion.run_seeds("halfcheetah", 1)


def _tiny() -> dict:
    return locomotion.protocol_settings(quick=True, overrides={"budget": 4096, "eval_episodes": 1})


def test_a_variant_record_counts_its_samplers_and_carries_a_trusted_fit():
    rec = locomotion.run_one("hopper", "reirl_linear", 0, _tiny())
    assert rec["kind"] == "variant" and rec["status"] == "ok" and rec["fit"]["status"] == "ok"
    assert len(rec["fit"]["theta"]) == 13  # 11 scaled observations, the constant, the absorbing indicator
    assert 0 < rec["fit_env_steps"] < rec["budget"] and rec["curve"][0]["env_steps"] > rec["fit_env_steps"]
    assert rec["env_steps"] == rec["curve"][-1]["env_steps"] <= rec["budget"] + 1024  # whole PPO batches
    assert len(rec["demo_fit_index"]) == 10 and math.isfinite(rec["final_normalized"])
    summary = locomotion.summarize([rec, {**rec, "seed": 1, "final_normalized": 0.5},
                                    {**rec, "seed": 2, "status": "unattained", "final_normalized": None}])
    assert summary[0]["runs"] == 3 and summary[0]["failed"] == 1 and summary[0]["low"] <= summary[0]["iqm"] <= summary[0]["high"]
    assert "2/3" in locomotion.format_table(summary)


@pytest.mark.slow  # about 5 min on 2 cores: every (env, method) of the protocol at its quick budget
def test_reproduce_locomotion_quick_writes_every_record_table_and_figure(tmp_path):
    from reirl_torch.cli import main as cli_main

    assert cli_main(["reproduce", "locomotion", "--quick", "--out", str(tmp_path)]) == 0
    records = json.loads((tmp_path / "results.json").read_text())["records"]
    got = {(r["env"], r["method"]) for r in records}
    want = {(e, m) for e in locomotion.PROTOCOL["envs"] for m in locomotion.methods_for(e, locomotion.METHODS)}
    assert got == want and all(r["status"] == "ok" for r in records)
    assert (tmp_path / "table.md").is_file() and (tmp_path / "locomotion.png").is_file()


def test_archived_records_are_read_as_protocol_records():
    from reirl_torch.reproduce.locomotion_archive import archive_summary, archived_records

    recs = archived_records("hopper")
    frozen = [r for r in recs if r["source"].endswith("recover_hopper_l2_1_1m.json")]
    raw = json.loads((ROOT / "benchmarks/records/long_horizon/recover_hopper_l2_1_1m.json").read_text())["records"]
    assert [r["final_normalized"] for r in frozen] == [r["final_normalized"] for r in raw] and len(frozen) == 3
    true = [r for r in recs if r["method"] == "true"]
    assert len(true) == 3 and all(r["kind"] == "control" and r["budget"] == 1_000_000 for r in true)
    table = archive_summary(envs=("hopper",))
    assert "recover_hopper_l2_1_1m.json" in table and "| hopper | bc | baseline | 3/3 |" in table


def test_the_long_horizon_script_only_reads_the_archive():
    import importlib
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        bench = importlib.import_module("bench_long_horizon")
        assert bench.parse_args(["--archive"]) == (True, None)
        with pytest.raises(SystemExit, match="--iterated-ppo-step"):
            bench.parse_args(["--iterated-ppo-step"])
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
        sys.modules.pop("bench_long_horizon", None)
