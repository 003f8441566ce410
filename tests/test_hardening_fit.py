"""Hardening, fit: settings that would train garbage are refused by the constructors."""

from __future__ import annotations

import pytest
import torch

from reirl_torch.fit import fit_reirl, fit_reirl_proximal
from reirl_torch.lightning import REIRLModule

ENV = {"env": "gridworld", "env_kwargs": {"size": 5}}


@pytest.mark.parametrize(
    "kw, exc, match",
    [
        (dict(l2=-5.0), ValueError, "l2 must be a finite number in \\[0.0, inf\\]"),
        (dict(l2=float("nan")), ValueError, "l2"),
        (dict(gamma=5.0), ValueError, "gamma must be a number in \\(0, 1\\]"),
        (dict(gamma=0.0), ValueError, "gamma"),
        (dict(epsilon=-1.0), ValueError, "epsilon"),
        (dict(hoeffding_delta=5.0), ValueError, "hoeffding_delta"),
        (dict(hoeffding_delta=0.0), ValueError, "hoeffding_delta"),
        (dict(lr=0.0), ValueError, "lr"),
        (dict(lbfgs_max_iter=0), ValueError, "lbfgs_max_iter"),
        (dict(optimizer="sgd"), ValueError, "optimizer"),
        (dict(features="nope"), ValueError, "unknown feature spec"),
        (dict(gamma="0.9"), TypeError, "gamma"),
    ],
)
def test_reirl_module_refuses_bad_settings(kw, exc, match):
    with pytest.raises(exc, match=match):
        REIRLModule(**ENV, **kw)


def test_fit_reirl_proximal_refuses_negative_epsilon():
    g = torch.Generator().manual_seed(0)
    F = torch.rand(50, 3, generator=g, dtype=torch.float64)
    with pytest.raises(ValueError, match="epsilon"):
        fit_reirl_proximal(F[:5].mean(0), F, epsilon=-1.0)
    with pytest.raises(ValueError, match="iterations"):
        fit_reirl_proximal(F[:5].mean(0), F, iterations=0)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(l2=-5.0), "l2"),
        (dict(epsilon=-0.1), "epsilon"),
        (dict(theta_init=torch.tensor([float("nan"), 0.0, 0.0])), "theta_init must be finite"),
        (dict(max_iter=0), "max_iter"),
    ],
)
def test_fit_reirl_refuses_bad_settings(kw, match):
    g = torch.Generator().manual_seed(0)
    F = torch.rand(50, 3, generator=g)
    with pytest.raises(ValueError, match=match):
        fit_reirl(F[:5].mean(0), F, **kw)


def test_fit_reirl_refuses_bad_counts_before_work():
    with pytest.raises(ValueError, match="sample_counts must be finite"):
        fit_reirl(torch.zeros(2), torch.tensor([[0.0, float("nan")], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="expert_counts must be a \\[k\\] vector"):
        fit_reirl(torch.zeros(2, 2), torch.rand(3, 2))


@pytest.mark.parametrize("kw, match", [(dict(max_theta_norm=-1.0), "max_theta_norm"), (dict(ess_warn_fraction=2.0), "ess_warn_fraction")])
def test_reirl_module_refuses_bad_diagnostic_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        REIRLModule(**ENV, **kw)
