"""One verdict per fit: a trusted fit whose tilted ESS is below the declared floor reads ``ok, low ESS``, and
an unconverged fit's advice names only changes that can help (no "add l2 > 0" when l2 is already set)."""

from __future__ import annotations

import torch

from reirl_torch.objectives.diagnostics import TILTED_ESS_FLOOR, fit_diagnostics

F = torch.eye(4, dtype=torch.float64)


def _exact(fe: torch.Tensor):
    return fit_diagnostics(torch.log(fe) - torch.log(fe).mean(), fe, F)


def test_concentrated_fit_is_ok_low_ess_and_spread_fit_is_ok():
    peaked = _exact(torch.tensor([0.97, 0.01, 0.01, 0.01], dtype=torch.float64))
    assert peaked.status == "ok" and peaked.tilted_ess < 1.1
    assert peaked.verdict(floor=0.5) == "ok, low ESS" and peaked.low_ess(floor=0.5)
    assert "tilted ESS 1.1 < 50% of N = 4" in peaked.low_ess_advice(floor=0.5)
    flat = _exact(torch.full((4,), 0.25, dtype=torch.float64))
    assert flat.verdict(floor=0.5) == "ok" and not flat.low_ess(floor=0.5)
    assert 0 < TILTED_ESS_FLOOR < 1


def test_failed_fit_keeps_its_status_whatever_the_ess():
    d = fit_diagnostics(torch.zeros(4, dtype=torch.float64), torch.tensor([0.97, 0.01, 0.01, 0.01]), F, l2=1.0,
                        tolerance=1e-12)
    assert d.status == "unconverged" and d.verdict(floor=0.0) == "unconverged"


def test_unconverged_advice_drops_l2_when_l2_is_set():
    fe = torch.tensor([0.4, 0.3, 0.2, 0.1], dtype=torch.float64)
    with_l2 = fit_diagnostics(torch.zeros(4, dtype=torch.float64), fe, F, l2=1.0, tolerance=1e-12)
    assert with_l2.attained is True and with_l2.status == "unconverged"
    assert "l2 > 0" not in with_l2.problem() and "optimizer='bilevel'" in with_l2.problem()
    undecided = fit_diagnostics(torch.zeros(4, dtype=torch.float64), fe, F, l2=0.0, tolerance=1e-12, test_bounded=False)
    assert undecided.attained is None and "add l2 > 0" in undecided.problem()  # not known to be attained: l2 may help
