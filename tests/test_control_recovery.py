"""The control benchmarks' recovery rows: EPIC over the declared coverage, the verdict read from records."""

from __future__ import annotations

import math

import pytest
import torch

from reirl_torch.reproduce import control_recovery as cr


def test_epic_row_on_pendulum_is_a_distance_and_opposite_rewards_are_complementary():
    theta = torch.linspace(-1.0, 1.0, 15)
    out = cr.epic_row("pendulum", 0, {"a": theta.tolist(), "neg": (-theta).tolist()})
    assert 0.0 < out["a"] < 1.0
    assert out["a"] ** 2 + out["neg"] ** 2 == pytest.approx(1.0, abs=1e-9)  # rho flips sign with the reward


def test_cartpole_true_reward_is_constant_so_its_epic_is_undefined():
    assert cr.true_reward("cartpole") is None
    assert math.isnan(cr.epic_row("cartpole", 0, {"a": [0.0] * 15})["a"])


def test_verdict_and_table_from_records():
    recs = [{"task": "pendulum", "method": m, "seed": s, "final": f, "status": "ok"}
            for s in range(3) for m, f in (("reirl", 0.9 + 0.01 * s), ("control_no_fit", 1.0 + 0.01 * s),
                                          ("control_random_theta", -0.2), ("ppo_true", 0.95))]
    recs += [{"task": "pendulum", "method": "epic", "seed": s, "reirl": 0.4, "no_fit": 0.3, "random_theta": 0.7}
             for s in range(3)]
    v = cr.verdict_of(recs, "pendulum")
    assert v.outcome == "does not hold" and v.best_control == "no_fit" and v.epic_below_controls is False
    table = cr.recovery_table(recs)
    assert "| no_fit | 1.010 [" in table and "Verdict: **does not hold**" in table and "Verdict rule" in table
