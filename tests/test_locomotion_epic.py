"""The locomotion protocol's rewards judged apart from RL: EPIC to the true reward over the declared coverage."""

from __future__ import annotations

import json

import pytest
import torch

from reirl_torch.reproduce import locomotion as loco
from reirl_torch.reproduce import locomotion_epic as le
from reirl_torch.reproduce import locomotion_estimator as est


@pytest.mark.parametrize("env", ["hopper", "halfcheetah"])
def test_true_formula_matches_the_recorded_reward(env):
    """The true reward's formula on (s, a, s') reproduces the env's recorded reward on held demonstrations."""
    tr = le._transitions(est.load_demos(env)[3:5])
    formula = le.true_reward(env)(tr["s"], tr["a"], tr["s2"]).to(torch.float64)
    corr = torch.corrcoef(torch.stack([formula, tr["r"]]))[0, 1]
    assert corr > 0.98
    negated = {**le.TRUE_REWARD[env], "ctrl": -le.TRUE_REWARD[env]["ctrl"], "forward": 0.0}
    le.TRUE_REWARD[env], saved = negated, le.TRUE_REWARD[env]
    try:  # the check can fail: a formula without the forward speed does not match
        wrong = le.true_reward(env)(tr["s"], tr["a"], tr["s2"]).to(torch.float64)
    finally:
        le.TRUE_REWARD[env] = saved
    assert torch.corrcoef(torch.stack([wrong, tr["r"]]))[0, 1] < 0.9


def test_seed_epic_quick_hopper(tmp_path):
    """True at 0 from itself, a positive rescaling (plus a constant) at 0, the negation at 1, every method named."""
    extra = {"scaled": lambda R: (lambda s, a, s2: 2.5 * R(s, a, s2) + 0.3),
             "negated": lambda R: (lambda s, a, s2: -R(s, a, s2))}
    recs = le.seed_epic("hopper", 0, quick=True, extra=extra)
    by = {r["method"]: r for r in recs}
    assert set(by) == {*loco.VARIANTS, *loco.methods_for("hopper", loco.CONTROLS), *extra}
    assert by["true"]["epic"] == pytest.approx(0.0, abs=1e-6)
    assert by["scaled"]["epic"] == pytest.approx(0.0, abs=1e-6)
    assert by["negated"]["epic"] == pytest.approx(1.0, abs=1e-6)
    # +1 on every lived step is constant on D: undefined, written as null, not a distance
    assert by["survival"]["epic"] is None and not by["survival"]["epic_defined"] and by["survival"]["status"] == "ok"
    for m in (*loco.VARIANTS, "no_fit", "progress", "random_theta"):
        r = by[m]
        assert r["status"] != "ok" or (r["epic_defined"] and 0.0 <= r["epic"] <= 1.0), r
    assert by["true"]["gamma"] == loco.ppo_settings("hopper", loco.protocol_settings(True))[0]["gamma"]
    assert by["true"]["coverage"] == {s: le.EPIC_QUICK["per_source"] for s in le.EPIC_COVERAGE["sources"]}
    assert by["true"]["true_formula_corr"] > 0.98
    # a record depends on its own (env, seed) only: the same seed gives the same distances
    again = {r["method"]: r["epic"] for r in le.seed_epic("hopper", 0, quick=True)}
    assert all(again[m] == by[m]["epic"] for m in again)
    rows = le.summarize(recs)
    table = le.format_table(rows)
    assert "undefined (constant on D)" in table and "| hopper | negated | check | 1.000 [1.000, 1.000] | 1/1 |" in table
    json.dumps(recs, allow_nan=False)  # strict JSON: no NaN in a record
    assert "hopper, reirl_linear: mean EPIC below that of every no-fit control" in table


def test_epic_verdict_reads_the_best_defined_control():
    rows = [{"env": "e", "method": "reirl_rbf", "mean": 0.2}, {"env": "e", "method": "no_fit", "mean": 0.4},
            {"env": "e", "method": "survival", "undefined": 3}, {"env": "e", "method": "true", "mean": 0.0}]
    assert le.epic_verdicts(rows) == ["- e, reirl_rbf: mean EPIC below that of every no-fit control holds "
                                      "(0.200; best control no_fit 0.400)."]
    rows.append({"env": "e", "method": "progress", "mean": 0.1})
    assert "does not hold (0.200; best control progress 0.100)" in le.epic_verdicts(rows)[0]


def test_recipe_writes_results_and_resumes(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("locomotion_epic_recipe",
                                                  Path(__file__).resolve().parents[1] / "recipes" / "locomotion_epic.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    with pytest.raises(SystemExit, match="protocol's envs"):
        recipe.main(["--env", "walker2d", "--quick", "--out", str(tmp_path)])
    recs = recipe.main(["--env", "hopper", "--seeds", "1", "--quick", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["records"] == json.loads(json.dumps(recs)) and saved["quick"] is True
    assert "| hopper | reirl_linear | variant |" in (tmp_path / "table.md").read_text()
    again = recipe.main(["--env", "hopper", "--seeds", "1", "--quick", "--out", str(tmp_path)])
    assert [r["wall_time_s"] for r in again] == [r["wall_time_s"] for r in recs]  # resumed, not rerun
