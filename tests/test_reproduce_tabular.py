"""End-to-end Figure 2 reproduction in quick mode (tiny seeds / samples)."""

from __future__ import annotations

import json
import time

import pytest

from reirl_torch.reproduce.tabular import METRICS, format_table, reproduce_tabular, run_seeds, summarize


def test_run_seeds_distinct_and_deterministic():
    a, b = run_seeds(0, 0), run_seeds(0, 1)
    assert a == run_seeds(0, 0)
    assert len(set(a.values()) | set(b.values())) == len(a) + len(b)
    assert run_seeds(1, 0) != a


@pytest.mark.parametrize("env_name", ["gridworld"])
def test_reproduce_quick_writes_results_and_figure(tmp_path, env_name):
    t0 = time.perf_counter()
    records = reproduce_tabular(env_name, seeds=1, samples=(10,), quick=True, out=tmp_path, progress=False,
                                eval_trials=50)
    assert time.perf_counter() - t0 < 60
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(records))
    assert (tmp_path / "figure.png").stat().st_size > 10_000
    methods = {r["method"] for r in on_disk}
    assert methods == {"reirl", "maxent", "mmp", "knn", "expert", "random"}
    for r in on_disk:
        assert {"method", "num_samples", "num_demos", "seed", *METRICS} <= set(r)
        assert isinstance(r["reward_per_step"], float)
        assert r["offtrack_rate"] is None  # gridworld has no off-track feature
    knn = [r for r in on_disk if r["method"] == "knn"]
    assert knn and all(r["num_samples"] is None and r["num_demos"] == 10 for r in knn)
    summ = summarize(on_disk)
    # the expert beats the uniform policy, and the table lists every method
    assert summ[("expert", None)][0] > summ[("random", None)][0]
    table = format_table(on_disk, env_name)
    for m in methods:
        assert m in table


def test_reproduce_rejects_unknown_env(tmp_path):
    with pytest.raises(ValueError, match="env_name"):
        reproduce_tabular("mountaincar", out=tmp_path, progress=False)
