"""Long reproductions of Figures 2 and 4 (run with ``pytest -m slow``): the levels we measured, over 5 seeds
(ball-in-a-cup: the reported run's seed 0).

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
    """The ball-in-a-cup protocol on seed 0 and N = 100 gives exactly the reported run's records
    (docs/ball_in_cup_results.json), and its controls and failed fits behave as reported."""
    import json
    from pathlib import Path

    from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

    recs = reproduce_ball_in_cup(seeds=1, samples=(100,), seed=0, out=tmp_path, verbose=False)
    shipped = json.loads((Path(__file__).resolve().parent.parent / "docs" / "ball_in_cup_results.json").read_text())
    key = lambda r: (r["method"], r["num_samples"], r["seed"], r["regime"])  # noqa: E731
    ref = {key(r): r for r in shipped}
    for r in recs:
        assert r["success_rate"] == ref[key(r)]["success_rate"] and r["status"] == ref[key(r)]["status"], key(r)
        if r["method"] == "reirl":  # 100 samples, 290 features, no l2: the paper's dual is unbounded
            assert r["status"] == "unbounded" and r["success_rate"] is None
    assert (tmp_path / "figure.png").is_file() and (tmp_path / "weights.png").is_file()

