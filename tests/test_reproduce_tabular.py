"""End-to-end Figure 2 reproduction in quick mode (tiny seeds / samples)."""

from __future__ import annotations

import json

import pytest
import torch

from reirl_torch.reproduce.tabular import METRICS, format_table, reproduce_tabular, run_seeds, summarize


def test_run_seeds_distinct_and_deterministic():
    a, b = run_seeds(0, 0, 10), run_seeds(0, 1, 10)
    assert a == run_seeds(0, 0, 10)
    assert len(set(a.values()) | set(b.values())) == len(a) + len(b)
    assert run_seeds(1, 0, 10) != a
    c = run_seeds(0, 0, 20)  # per-N streams differ, per-run streams do not
    assert (c["demos"], c["eval"]) == (a["demos"], a["eval"])
    assert all(c[k] != a[k] for k in ("samples", "mmp", "knn"))


@pytest.fixture
def small_gridworld(monkeypatch):
    """The reproduction on a 10x10 gridworld (same code path, seconds instead of minutes)."""
    from reirl_torch import protocol
    from reirl_torch.envs import make_gridworld_model

    small = make_gridworld_model(size=10, reward_seed=3)
    real = protocol.resolve_model
    monkeypatch.setattr(protocol, "resolve_model", lambda x: small if x == "gridworld" else real(x))
    return small


def test_records_do_not_depend_on_the_samples_list(tmp_path, small_gridworld):
    """A record depends only on (method, N, seed): two different --samples lists give bitwise equal
    shared records (every method, expected_return included)."""
    kw = dict(env_name="gridworld", seeds=2, quick=True, progress=False, eval_trials=20)
    a = reproduce_tabular(samples=(5, 12), out=tmp_path / "a", **kw)
    b = reproduce_tabular(samples=(12, 30), out=tmp_path / "b", **kw)

    def shared(recs):
        return {(r["method"], r["num_samples"], r["num_demos"], r["seed"]): r for r in recs
                if r["method"] in ("expert", "random") or 12 in (r["num_samples"], r["num_demos"])}

    sa, sb = shared(a), shared(b)
    assert set(sa) == set(sb) and len(sa) == 2 * (2 + 8)
    for k in sa:
        assert json.dumps(sa[k]) == json.dumps(sb[k]), k


@pytest.mark.parametrize("env_name", ["gridworld"])
def test_reproduce_quick_writes_results_and_figure(tmp_path, env_name, small_gridworld):
    records = reproduce_tabular(env_name, seeds=1, samples=(10,), quick=True, out=tmp_path, progress=False,
                                eval_trials=50)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(records))
    assert (tmp_path / "figure.png").stat().st_size > 10_000
    methods = {r["method"] for r in on_disk}
    assert methods == {"reirl", "reirl_auto", "maxent", "mmp", "mmp_sarsa", "knn", "no_fit", "random_theta", "expert",
                       "random"}
    for r in on_disk:
        assert {"method", "num_samples", "num_demos", "seed", *METRICS} <= set(r)
        assert isinstance(r["reward_per_step"], float) and isinstance(r["expected_return"], float)
        assert r["offtrack_rate"] is None  # gridworld has no off-track feature
        if r["method"] in ("reirl", "reirl_auto", "maxent", "mmp", "mmp_sarsa", "no_fit", "random_theta"):
            assert -1.0 <= r["reward_correlation"] <= 1.0
            assert 0.0 <= r["epic_to_true"] <= 1.0  # the exact EPIC distance of the record's reward
        if r["method"] in ("reirl", "reirl_auto"):  # every RE-IRL record says whether it is a result
            assert r["status"] in ("ok", "unbounded", "unconverged") and r["fit_diagnostics"]["status"] == r["status"]
    auto = [r for r in on_disk if r["method"] == "reirl_auto"]
    assert auto and all(r["selection"]["choice"]["l2"] == r["l2"] for r in auto)
    knn = [r for r in on_disk if r["method"] == "knn"]
    assert knn and all(r["num_samples"] is None and r["num_demos"] == 10 for r in knn)
    summ = summarize(on_disk)
    # the expert beats the uniform policy, and the table lists every method
    assert summ[("expert", None)][0] > summ[("random", None)][0]
    exact = summarize(on_disk, "expected_return")
    # the expert is optimal: no evaluated policy has a larger exact expected return
    assert all(v[0] <= exact[("expert", None)][0] + 1e-6 for v in exact.values())
    table = format_table(on_disk, env_name)
    for m in methods:
        assert m in table
    assert "Verdict rule (declared before the runs)" in table and "Task verdict (at the largest N = 10)" in table


def test_an_interrupted_reproduction_resumes_to_the_same_bytes(tmp_path, small_gridworld, monkeypatch):
    """The harness writes results.json after every group (run, N); a rerun with the same settings keeps
    the finished groups, runs only the rest, and ends with the bytes of an uninterrupted run."""
    from reirl_torch.reproduce import tabular

    kw = dict(env_name="gridworld", seeds=2, samples=(5, 12), quick=True, progress=False, eval_trials=20,
              methods=("reirl", "knn"))
    reproduce_tabular(out=tmp_path / "whole", **kw)
    whole = (tmp_path / "whole" / "results.json").read_bytes()
    assert "| method | 5 | 12 |" in (tmp_path / "whole" / "table.md").read_text()
    calls = []
    real = tabular.protocol.uniform_samples

    def interrupted(model, n, horizon, seed):
        calls.append(n)
        if len(calls) == 3:  # the third group of samples: (run 1, N=5)
            raise KeyboardInterrupt
        return real(model, n, horizon, seed=seed)

    monkeypatch.setattr(tabular.protocol, "uniform_samples", interrupted)
    with pytest.raises(KeyboardInterrupt):
        reproduce_tabular(out=tmp_path / "cut", **kw)
    kept = json.loads((tmp_path / "cut" / "results.json").read_text())
    assert {(r["seed"], r["num_samples"] or r["num_demos"]) for r in kept if r["method"] not in ("expert", "random")} \
        == {(0, 5), (0, 12)}  # run 0 done, and run 1's references
    assert sorted((r["seed"], r["method"]) for r in kept if r["method"] in ("expert", "random")) == [
        (0, "expert"), (0, "random"), (1, "expert"), (1, "random")]
    calls.clear()
    monkeypatch.setattr(tabular.protocol, "uniform_samples", lambda *a, **k: (calls.append(a[1]), real(*a, **k))[1])
    reproduce_tabular(out=tmp_path / "cut", **kw)
    assert calls == [5, 12]  # only run 1's groups were run again
    assert (tmp_path / "cut" / "results.json").read_bytes() == whole
    calls.clear()
    with pytest.raises(ValueError, match="eval_trials: 20 there, 21 now"):  # other settings: refused, nothing lost
        reproduce_tabular(out=tmp_path / "cut", **{**kw, "eval_trials": 21})
    from reirl_torch.reproduce import harness

    with harness.out_choice("fresh"):  # the old run moves to replaced_0/, the new one runs whole
        reproduce_tabular(out=tmp_path / "cut", **{**kw, "eval_trials": 21})
    assert calls == [5, 12, 5, 12]
    assert (tmp_path / "cut" / "replaced_0" / "results.json").read_bytes() == whole


def test_reproduce_rejects_unknown_env(tmp_path):
    with pytest.raises(ValueError, match="env_name"):
        reproduce_tabular("mountaincar", out=tmp_path, progress=False)


def test_expected_return_is_exact_policy_value():
    """expected_return = d0 . V^pi, checked against a long Monte-Carlo discounted return."""
    from reirl_torch import protocol
    from reirl_torch.envs import make_gridworld_model

    m = make_gridworld_model(size=6, reward_seed=2, gamma=0.9)
    pi = protocol.expert_policy(m)
    j = protocol.expected_return(m, pi)
    ev = protocol.evaluate(m, pi, num_trials=4000, horizon=200, seed=0)  # 0.9^200: truncation negligible
    assert abs(ev["discounted_return"] - j) < 0.02 * abs(j) + 0.05
    assert protocol.expected_return(m, protocol.UniformPolicy(4)) < j


def test_gridworld_feature_bases_and_reward_correlation():
    from reirl_torch.envs import make_gridworld_model
    from reirl_torch.reproduce.tabular import _reward_correlation, gridworld_feature_table, learner_view

    m = make_gridworld_model(size=10, reward_seed=0)
    sp = gridworld_feature_table(m, "spatial")
    assert sp.shape == (100, 4) and torch.equal(sp.sum(1), torch.ones(100, dtype=sp.dtype))
    assert sp[0].argmax() == 0 and sp[99].argmax() == 3 and sp[5].argmax() == 1  # (5, 0): block (1, 0)
    oh = learner_view(m, gridworld_feature_table(m, "onehot"))
    true = m.feature_table @ m.true_theta
    assert _reward_correlation(m, oh, true) == pytest.approx(1.0)
    assert _reward_correlation(m, oh, -true) == pytest.approx(-1.0)
    assert _reward_correlation(m, m, m.true_theta) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="features"):
        reproduce_tabular("racetrack", features="onehot", progress=False)
