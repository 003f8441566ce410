"""Long reproductions of Figures 2 and 4 (run with ``pytest -m slow``): the levels we measured, over 5 seeds
(3 for ball-in-a-cup).

These guard the README's results table against regressions; they assert what this implementation
achieves (see docs/reproduction.md), including where that falls short of the paper.
"""

from __future__ import annotations

import statistics

import pytest

from reirl_torch.reproduce.tabular import reproduce_tabular

pytestmark = pytest.mark.slow


def _ratios(records, method, n, metric="expected_return"):
    """Per-seed learned / expert ``metric`` (default: the exact expected return d0 . V^pi)."""
    expert = {r["seed"]: r[metric] for r in records if r["method"] == "expert"}
    key = "num_demos" if method == "knn" else "num_samples"
    return [r[metric] / expert[r["seed"]] for r in records if r["method"] == method and r[key] == n]


def test_racetrack_figure2(tmp_path):
    recs = reproduce_tabular("racetrack", seeds=5, samples=(10, 100), out=tmp_path, progress=False)
    assert min(_ratios(recs, "reirl", 10)) >= 0.95  # paper: >= 95 % from <= 100 samples (measured 1.000)
    assert min(_ratios(recs, "reirl", 100)) >= 0.95
    assert statistics.mean(_ratios(recs, "maxent", 100)) >= 0.95  # near optimal (measured 1.000)
    assert max(_ratios(recs, "mmp_sarsa", 100)) < 0.5  # MMP's own SARSA policy (measured -0.006 +- 0.007)
    assert statistics.mean(_ratios(recs, "knn", 100)) >= 0.6  # measured 0.79 +- 0.11
    assert (tmp_path / "figure.png").is_file()


def test_gridworld_figure2(tmp_path):
    recs = reproduce_tabular("gridworld", seeds=5, samples=(10, 1000), out=tmp_path, progress=False)
    assert statistics.mean(_ratios(recs, "reirl", 10)) >= 0.9  # paper: >= 90 % from 10 samples (measured 0.946 +- 0.023)
    assert statistics.mean(_ratios(recs, "maxent", 10, "reward_per_step")) <= 0.5  # model-based MaxEnt fails at small N
    assert statistics.mean(_ratios(recs, "reirl", 1000)) >= 0.95


def test_ball_in_cup_figure4(tmp_path):
    """The ball-in-a-cup protocol, seeds 0-2 (records equal the default run's at these N; docs/ball_in_cup.md)."""
    from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

    recs = reproduce_ball_in_cup(seeds=3, samples=(100, 1000), seed=0, out=tmp_path, verbose=False)

    def mean(method, n=None, key="success_rate"):
        return statistics.mean(r[key] for r in recs if r["method"] == method and r["num_samples"] == n)

    assert mean("random_theta") <= 2 / 7  # the control must fail (measured 0.00)
    assert mean("expert_reward") >= 6 / 7  # the test is passable (measured 0.95)
    assert mean("mmp", 1000) >= 0.6  # measured 0.76 (above RE-IRL: disagrees with the paper)
    assert mean("reirl", 1000) >= 0.2  # measured 0.33 (paper: 100 % by 1000)
    assert mean("reirl", 1000, "spearman") > mean("reirl", 100, "spearman")  # measured 0.38 vs 0.18
    for r in recs:
        assert r["rollouts"] == {"reirl": r["num_samples"], "mmp": 5 * 3 * (r["num_samples"] // 3)
                                 + r["num_samples"] // 3}.get(r["method"], r["rollouts"])
        if r["method"] == "reirl":
            assert r["sample_success"] <= 0.05  # only a small share of the samples already catches
    assert (tmp_path / "figure.png").is_file() and (tmp_path / "weights.png").is_file()
