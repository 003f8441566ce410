"""Ball-in-a-cup made discriminating: common random numbers, the search-free AUC, the swing condition, the table."""

from __future__ import annotations

import math

import pytest
import torch

from reirl_torch.reproduce.ball_in_cup import cem_search, load_demos
from reirl_torch.reproduce.ball_in_cup_crn import (
    STRONG_SEARCH,
    SWING,
    SwingTask,
    cem_with_noise,
    crn_noise,
    crn_search,
    crn_search_rollouts,
    stream_generator,
    swing_starts,
)
from reirl_torch.reproduce.ball_in_cup_scores import catch_auc, near_misses, search_check, trajectory_epic

SMALL = {"population": 8, "elites": 2, "iterations": 3, "std_floor_fraction": 0.25, "refine_stages": 2,
         "refine_population": 5, "refine_elites": 2, "refine_iterations": 2, "refine_std_fraction": 0.25,
         "refine_decay": 0.7, "refine_floor_fraction": 0.2}


def _recording(f):
    seen = []

    def score(z):
        seen.append(z.clone())
        return f(z)

    return score, seen


def test_a_starts_noise_depends_on_seed_condition_start_and_stream_only():
    both = crn_noise(3, "slight", [0, 5], (2, 4, 6))
    alone = crn_noise(3, "slight", [5], (2, 4, 6))
    assert torch.equal(both[1], alone[0])  # the other starts searched with it do not change a start's noise
    assert not torch.equal(both[0], both[1])  # starts differ
    assert not torch.equal(alone, crn_noise(3, "slight", [5], (2, 4, 6), stream=1))  # a replicate stream differs
    assert not torch.equal(alone, crn_noise(3, "hard", [5], (2, 4, 6)))
    assert not torch.equal(alone, crn_noise(3, "slight", [5], (2, 4, 6), stage=1))  # stages are independent blocks
    assert not torch.equal(crn_noise(3, "slight", [5], (2, 4, 6)), crn_noise(4, "slight", [5], (2, 4, 6)))


def test_two_rewards_from_the_same_seed_and_start_share_every_draw():
    """Rewards that rank movements alike (a positive rescaling, a shift) make the same search, candidate for
    candidate; a reward that ranks differently sees the same first candidates (the same noise) and then diverges."""
    z0 = torch.zeros(3, 6, dtype=torch.float64)
    f = lambda z: -(z - 1.0).pow(2).sum(1)  # noqa: E731
    s1, seen1 = _recording(f)
    s2, seen2 = _recording(lambda z: 5.0 * f(z) + 2.0)
    s3, seen3 = _recording(lambda z: -(z + 1.0).pow(2).sum(1))
    za, _ = crn_search(s1, z0, 2.0, 7, "slight", search=SMALL)
    zb, _ = crn_search(s2, z0, 2.0, 7, "slight", search=SMALL)
    crn_search(s3, z0, 2.0, 7, "slight", search=SMALL)
    assert len(seen1) == len(seen2) and all(torch.equal(a, b) for a, b in zip(seen1, seen2)) and torch.equal(za, zb)
    assert torch.equal(seen1[0], seen3[0]) and not torch.equal(seen1[-1], seen3[-1])
    # another stream of the same reward is another search (the noise floor is measured with it)
    s4, seen4 = _recording(f)
    crn_search(s4, z0, 2.0, 7, "slight", search=SMALL, stream=1)
    assert not torch.equal(seen1[0], seen4[0])
    # one start searched alone sees what it saw among the others
    s5, seen5 = _recording(f)
    crn_search(s5, z0[1:2], 2.0, 7, "slight", start_ids=[1], search=SMALL)
    assert torch.equal(seen5[0], seen1[0].reshape(3, 8, 6)[1])
    assert sum(x.shape[0] for x in seen1) == 3 * crn_search_rollouts(SMALL) == 3 * (8 * 3 + 2 * 5 * 2)


def test_the_method_name_enters_no_stream():
    import inspect

    for fn in (stream_generator, crn_noise, crn_search):
        assert not {"method", "name", "reward"} & set(inspect.signature(fn).parameters)


def test_cem_with_noise_is_the_reproductions_cem_given_the_same_draws():
    f = lambda z: -(z - 0.5).pow(2).sum(1) + torch.sin(3 * z).sum(1)  # noqa: E731
    z0 = torch.zeros(4, 5, dtype=torch.float64)
    za, sa = cem_search(f, z0, 0.7, population=9, elites=3, iterations=5, std_floor=0.1,
                        generator=torch.Generator().manual_seed(11), keep_elites=True)
    g = torch.Generator().manual_seed(11)
    noise = torch.stack([torch.randn(4, 9, 5, generator=g, dtype=torch.float64) for _ in range(5)], 1)
    zb, sb = cem_with_noise(f, z0, 0.7, noise, elites=3, std_floor=0.1, keep_elites=True)
    assert torch.equal(za, zb) and torch.equal(sa, sb)
    with pytest.raises(ValueError, match="noise must be"):
        cem_with_noise(f, z0, 0.7, noise[:2], elites=3)


def test_search_settings_are_checked_and_the_declared_search_costs_what_it_says():
    assert crn_search_rollouts() == 30 * 10 + 2 * 10 * 8 == 460
    with pytest.raises(ValueError, match="missing keys"):
        crn_search(lambda z: z.sum(1), torch.zeros(1, 3), 1.0, 0, "slight", search={"population": 3})
    with pytest.raises(ValueError, match="refine_elites"):
        crn_search(lambda z: z.sum(1), torch.zeros(1, 3), 1.0, 0, "slight",
                   search={**STRONG_SEARCH, "refine_elites": 20})


def test_catch_auc_hand_case():
    # the catch scores 1: above 0 and 0.5, tied with 1, below 2 -> (2 + 0.5) / 4
    auc = catch_auc(torch.tensor([1.0, 3.0, 0.0]),
                    [torch.tensor([0.0, 1.0, 2.0, 0.5]), torch.tensor([1.0, 2.0]), torch.tensor([])])
    assert auc[:2].tolist() == [0.625, 1.0] and math.isnan(float(auc[2]))
    with pytest.raises(ValueError, match="one set per start"):
        catch_auc(torch.tensor([1.0]), [])
    sets = near_misses({"caught": torch.tensor([False, True, False, False])}, torch.tensor([0, 0, 1, 1]), 3)
    assert [s.tolist() for s in sets] == [[0], [2, 3], []]


def test_search_check_compares_in_float64_and_counts_only_starts_with_a_positive():
    x = 0.1 + 1e-12  # not a float32 number: a tie must stay a tie (the reference row reaches its own catch)
    best = torch.tensor([x, x, 5.0], dtype=torch.float64)
    pos = [torch.tensor([x], dtype=torch.float64), torch.tensor([x + 1e-12], dtype=torch.float64), torch.tensor([])]
    assert search_check(best, pos, torch.tensor([True, True, False])) == (0.5, 0.0)
    assert search_check(best, pos, torch.tensor([False, True, False])) == (0.5, 0.5)
    assert search_check(best, [torch.tensor([])] * 3, torch.tensor([True, True, True])) == (None, None)


def test_trajectory_epic_is_invariant_to_scale_and_shift_and_one_for_the_negation():
    x = torch.randn(50, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert trajectory_epic(x, 3 * x - 7) == pytest.approx(0.0, abs=1e-6)
    assert trajectory_epic(x, -x) == pytest.approx(1.0)
    assert 0.3 < trajectory_epic(x, x + 2 * torch.randn(50, generator=torch.Generator().manual_seed(1))) < 0.9


def test_swing_condition_is_built_as_declared():
    """The declared swing: the ball starts at SWING's velocity (outside pi's support, where it starts at rest);
    the held-out catches still catch from rest, and the starts are those of them that miss under the swing."""
    d = load_demos()
    held = d["params"][d["heldout_index"]][:4].to(torch.float64)
    assert SWING["ball_velocity"] == (0.3, 0.0, 0.0) and SWING["search_norm"] == 8.0
    swing = SwingTask()
    td = swing.rollout(held[:1])
    assert td["observation"][0, 0, 9:12].tolist() == pytest.approx([0.3, 0.0, 0.0], abs=1e-6)
    at_rest = SwingTask((0.0, 0.0, 0.0))
    assert at_rest.rollout(held[:1])["observation"][0, 0, 9:12].abs().max() == 0.0
    assert bool(at_rest.evaluate(held)["caught"].all())  # the held-out catches catch with the ball at rest
    out = swing_starts(swing, held)
    ev = swing.evaluate(held)
    assert out["start_ids"].tolist() == torch.nonzero(~ev["caught"]).flatten().tolist()
    assert out["still_catch"].tolist() == torch.nonzero(ev["caught"]).flatten().tolist()
    assert len(out["start_ids"]) >= 3 and torch.equal(out["starts"], held[out["start_ids"]])
    with pytest.raises(ValueError, match="ball_velocity"):
        SwingTask((0.3, 0.0))


def test_quick_verdict_run_records_every_row_and_a_row_does_not_depend_on_the_others(tmp_path):
    from reirl_torch.reproduce.ball_in_cup_verdict import reproduce_ball_in_cup_verdict

    kw = dict(quick=True, verbose=False, conditions=("slight",), num_starts=2)
    recs = reproduce_ball_in_cup_verdict(out=tmp_path / "all", **kw)
    rows = {(r["method"], r["stream"]) for r in recs}
    assert rows == {("reirl_auto", 0), ("mean_difference", 0), ("mean_difference", 1), ("random_theta", 0),
                    ("true_objective", 0)}
    for r in recs:
        assert 0.0 <= r["auc"] <= 1.0 and 0.0 <= r["epic"] <= 1.0 and r["starts"] == 2
        if r["status"] == "ok":
            assert r["successes"] == round(r["success_rate"] * 2) and r["test_rollouts"] > 0
            assert 0.0 <= r["reward_misses"] <= r["search_reaches"] + 1e-12
    assert next(r for r in recs if r["method"] == "true_objective")["epic"] == 0.0
    table = (tmp_path / "all" / "table.md").read_text()
    assert "verdict (success)" in table and "no_fit" in table
    alone = reproduce_ball_in_cup_verdict(out=tmp_path / "alone", methods=("true_objective", "mean_difference"), **kw)
    pick = lambda rs: [{k: v for k, v in r.items()} for r in rs if r["method"] == "mean_difference"]  # noqa: E731
    assert pick(alone) == pick(recs)
