"""The reproduction harness's shared pieces: resumable grids, seeds, table statistics, tables, figures."""

from __future__ import annotations

import json

import pytest

from reirl_torch.reproduce import harness


def test_run_grid_takes_groups_of_records_and_a_domain_writer(tmp_path):
    path = tmp_path / "results.json"
    ran = []

    def run_one(key):
        ran.append(key)
        return [{"seed": key, "method": m} for m in ("a", "b")]

    write = lambda rs: harness.write_json(path, rs)
    recs = harness.run_grid([0, 1], run_one, path, key_of=lambda r: r["seed"], summarize=lambda rs: None, write=write)
    assert [(r["seed"], r["method"]) for r in recs] == [(0, "a"), (0, "b"), (1, "a"), (1, "b")]
    assert json.loads(path.read_text()) == recs  # the domain's format (a plain list), not the header form
    again = harness.run_grid([0, 1, 2], run_one, path, key_of=lambda r: r["seed"], summarize=lambda rs: None,
                             write=write, records=json.loads(path.read_text()))
    assert ran == [0, 1, 2] and len(again) == 6


def test_run_grid_resumes_only_with_the_same_settings(tmp_path):
    path = tmp_path / "results.json"
    ran = []
    run_one = lambda k: (ran.append(k), {"k": k, "v": float(k)})[1]
    summ = lambda rs: {"n": len(rs)}
    harness.run_grid([1, 2], run_one, path, key_of=lambda r: r["k"], summarize=summ, header={"budget": 1})
    assert json.loads(path.read_text())["summary"] == {"n": 2}
    harness.run_grid([1, 2, 3], run_one, path, key_of=lambda r: r["k"], summarize=summ, header={"budget": 1})
    assert ran == [1, 2, 3]
    harness.run_grid([1], run_one, path, key_of=lambda r: r["k"], summarize=summ, header={"budget": 2})
    assert ran == [1, 2, 3, 1]


def test_shared_writer_keeps_the_records_of_a_process_that_wrote_meanwhile(tmp_path):
    """Two runs of one grid file, one per seed: the second writes while the first is still running."""
    path = tmp_path / "results.json"
    key_of, summ = (lambda r: r["seed"]), (lambda rs: {"n": len(rs)})
    writer = lambda: harness.shared_writer(path, key_of=key_of, summarize=summ, budget=1)  # noqa: E731

    def other_process(seed):
        return harness.run_grid([seed], lambda k: {"seed": k, "by": "B"}, path, key_of=key_of, summarize=summ,
                                header={"budget": 1}, write=writer())

    def run_one(k):
        if k == 2:
            other_process(1)  # B finishes seed 1 between A's two records
        return {"seed": k, "by": "A"}

    harness.run_grid([0, 2], run_one, path, key_of=key_of, summarize=summ, header={"budget": 1}, write=writer())
    out = json.loads(path.read_text())
    assert [(r["seed"], r["by"]) for r in out["records"]] == [(0, "A"), (1, "B"), (2, "A")]
    assert out["summary"] == {"n": 3} and out["budget"] == 1
    # the plain writer would have lost B's record: A's last write holds only what A knew
    harness.write_records(path, [{"seed": 0}, {"seed": 2}], None, budget=1)
    assert [r["seed"] for r in harness.finished_records(path, budget=1)] == [0, 2]
    # records written with other settings are neither carried over nor dropped: the write is refused
    with pytest.raises(ValueError, match="another header"):
        harness.shared_writer(path, key_of=key_of, summarize=summ, budget=2)([{"seed": 5}])
    assert [r["seed"] for r in harness.finished_records(path, budget=1)] == [0, 2]


def test_seeds_depend_on_the_key_only():
    a = harness.derive_seed("x", 0, 1, "samples", 10)
    assert a == harness.derive_seed("x", 0, 1, "samples", 10)
    others = {harness.derive_seed(*k) for k in [("y", 0, 1, "samples", 10), ("x", 1, 1, "samples", 10),
                                                 ("x", 0, 2, "samples", 10), ("x", 0, 1, "demos", 10),
                                                 ("x", 0, 1, "samples", 20)]}
    assert a not in others and len(others) == 5 and 0 <= a < 2 ** 48


def test_group_stats_leave_failed_fits_and_missing_values_out():
    recs = [{"m": "a", "v": 1.0}, {"m": "a", "v": 2.0, "status": "ok"}, {"m": "a", "v": 100.0, "status": "unconverged"},
            {"m": "b", "v": None}, {"m": "b", "v": 4.0}]
    stats = harness.group_stats(recs, lambda r: r["m"], lambda r: r["v"])
    assert stats["a"][0] == pytest.approx(1.5) and stats["a"][1] == pytest.approx(0.5 ** 0.5) and stats["a"][2] == 2
    assert stats["b"] == (4.0, 0.0, 1)
    assert harness.markdown_table(["m", 1], [["a", "x"]]) == ["| m | 1 |", "|---|---|", "| a | x |"]


def test_figure_is_saved_and_closed(tmp_path):
    import matplotlib.pyplot as plt

    before = len(plt.get_fignums())
    with harness.figure(tmp_path / "f.png", 3, panel_size=(2, 2), dpi=50) as (fig, axes):
        assert len(axes) == 3
        for ax in axes:
            ax.plot([0, 1], [1, 0])
    assert (tmp_path / "f.png").stat().st_size > 1000 and len(plt.get_fignums()) == before
    with pytest.raises(RuntimeError), harness.figure(tmp_path / "g.png", 1, panel_size=(2, 2), dpi=50):
        raise RuntimeError("a failed panel")
    assert not (tmp_path / "g.png").exists() and len(plt.get_fignums()) == before


def test_iqm_cuts_a_quarter_from_each_end_and_is_the_mean_of_three():
    assert harness.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)
    assert harness.iqm([0.1, 0.5, 0.9]) == pytest.approx(0.5)  # int(0.75) = 0 cut: 3 seeds give the mean
    with pytest.raises(ValueError, match="no values"):
        harness.iqm([])


def test_iqm_interval_resamples_within_tasks_and_is_seeded():
    # stratified: task a always 0, task b always 1 -> every resample pools the same scores, a zero-width interval
    assert harness.iqm_interval({"a": [0.0, 0.0], "b": [1.0, 1.0]}) == (0.5, 0.5, 0.5)
    scores = {"hopper": [0.2, 0.9, 0.4], "halfcheetah": [1.1, 0.7, 1.3]}
    point, low, high = harness.iqm_interval(scores, reps=500, seed=3)
    assert low <= point <= high and low < high
    assert point == pytest.approx(harness.iqm([0.2, 0.9, 0.4, 1.1, 0.7, 1.3]))
    assert (point, low, high) == harness.iqm_interval(scores, reps=500, seed=3)  # the same seed, the same interval
    # the interval lies within the range a resample can reach
    assert 0.2 <= low and high <= 1.3
    with pytest.raises(ValueError, match="at least one score"):
        harness.iqm_interval({"a": [0.1], "b": []})
    with pytest.raises(ValueError, match="confidence"):
        harness.iqm_interval(scores, confidence=1.0)
