"""The dual in one pass over the counts: the same ln Z, values and gradients as autograd's two reads."""

from __future__ import annotations

import pytest
import torch

from reirl_torch.objectives import functional
from reirl_torch.objectives.functional import negative_dual
from reirl_torch.objectives.logmeanexp import log_mean_exp_tilt

ROWS = 70_000


@pytest.fixture
def one_pass(monkeypatch):
    """The one-pass ln Z switched on from ROWS trajectories (it is off by default)."""
    monkeypatch.setattr(functional, "ONE_PASS_MIN_ROWS", ROWS)


def _problem(n: int, k: int, dtype: torch.dtype, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    counts = torch.rand(n, k, generator=g, dtype=dtype) * 3.0
    theta = torch.randn(k, generator=g, dtype=torch.float64) * 0.7
    lw = torch.randn(n, generator=g, dtype=torch.float64)
    lw[::11] = float("-inf")  # zero-weight trajectories
    return theta, counts[:50].mean(0).double(), counts, lw


def _value_and_grads(theta, f_hat, counts, lw, eps):
    th, w = theta.clone().requires_grad_(), lw.clone().requires_grad_()
    loss = negative_dual(th, f_hat, counts, w, eps)
    loss.backward()
    return loss.detach(), th.grad, w.grad


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_one_pass_negative_dual_equals_the_two_read_path(monkeypatch, one_pass, dtype):
    """float64 counts: equal to 1e-10. float32 counts: both paths against the same counts in float64; the one
    pass sums its chunks in float64, so it is at least as close as autograd's float32 p @ counts."""
    theta, f_hat, counts, lw = _problem(ROWS + 123, 6, dtype)
    used = []
    real = functional.log_mean_exp_tilt
    monkeypatch.setattr(functional, "log_mean_exp_tilt", lambda *a: used.append(1) or real(*a))
    one = _value_and_grads(theta, f_hat, counts, lw, 0.05)
    assert used  # the one-pass path ran
    monkeypatch.setattr(functional, "ONE_PASS_MIN_ROWS", None)
    two = _value_and_grads(theta, f_hat, counts, lw, 0.05)
    assert len(used) == 1
    if dtype == torch.float64:
        for a, b in zip(one, two):
            torch.testing.assert_close(a, b, atol=1e-10, rtol=1e-10)
        return
    exact = _value_and_grads(theta, f_hat, counts.double(), lw, 0.05)
    for a, b, e in zip(one, two, exact):
        torch.testing.assert_close(a, e, atol=2e-5, rtol=2e-5)
        assert float((a - e).abs().max()) <= float((b - e).abs().max()) + 1e-7


def test_the_running_maximum_rescales_exactly():
    """Chunks of 7 rows whose logits grow: the maximum moves in every chunk, and -inf weights come first."""
    n = 60
    counts = torch.arange(n, dtype=torch.float64)[:, None] * torch.tensor([[0.5, -0.2]], dtype=torch.float64)
    lw = torch.zeros(n, dtype=torch.float64)
    lw[:9] = float("-inf")
    theta = torch.tensor([3.0, 1.0], dtype=torch.float64, requires_grad=True)
    log_z, finite = log_mean_exp_tilt(theta, counts, lw, chunk_rows=7)
    log_z.backward()
    ref_theta = theta.detach().clone().requires_grad_()
    ref = torch.logsumexp(counts @ ref_theta + lw, 0) - torch.log(torch.tensor(float(n), dtype=torch.float64))
    ref.backward()
    assert finite
    torch.testing.assert_close(log_z, ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(theta.grad, ref_theta.grad, atol=1e-12, rtol=0)


def test_a_nan_count_is_named_on_the_one_pass_path_as_before(one_pass):
    theta, f_hat, counts, _ = _problem(ROWS, 3, torch.float32)
    counts[12345, 1] = float("nan")
    with pytest.raises(ValueError, match="sample_counts") as one:
        negative_dual(theta.clone().requires_grad_(), f_hat, counts)
    with pytest.raises(ValueError, match="sample_counts") as plain:
        negative_dual(theta.clone(), f_hat, counts)  # no gradient wanted: the plain path
    assert str(one.value) == str(plain.value)


def test_an_overflowing_theta_gets_the_same_advice_on_both_paths(one_pass):
    _, f_hat, counts, _ = _problem(ROWS, 3, torch.float32)
    theta = torch.full((3,), 1e38, dtype=torch.float64)
    msgs = []
    for th in (theta.clone().requires_grad_(), theta.clone()):
        with pytest.raises(ValueError, match="overflowed") as e:
            negative_dual(th, f_hat, counts)
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1]


def test_a_second_derivative_through_the_one_pass_is_the_plain_one(monkeypatch, one_pass):
    theta, f_hat, counts, lw = _problem(ROWS, 3, torch.float64)

    def hessian() -> torch.Tensor:
        th = theta.clone().requires_grad_()
        (g,) = torch.autograd.grad(negative_dual(th, f_hat, counts, lw), th, create_graph=True)
        return torch.stack([torch.autograd.grad(g[i], th, retain_graph=True)[0] for i in range(3)])

    one = hessian()
    monkeypatch.setattr(functional, "ONE_PASS_MIN_ROWS", None)
    torch.testing.assert_close(one, hessian(), atol=1e-10, rtol=1e-10)
    assert float(one.abs().max()) > 1e-3  # Cov_P[f], not zero


def test_the_dual_checks_its_counts_through_the_logits_not_with_an_extra_read(monkeypatch):
    """Off the one pass (the default), a NaN count is still named, and no sum over the counts runs per call."""
    theta, f_hat, counts, _ = _problem(500, 3, torch.float64)
    sums = []
    real_sum = torch.Tensor.sum
    monkeypatch.setattr(torch.Tensor, "sum", lambda self, *a, **kw: sums.append(tuple(self.shape)) or real_sum(self, *a, **kw))
    negative_dual(theta.clone().requires_grad_(), f_hat, counts).backward()
    assert tuple(counts.shape) not in sums
    counts[7, 2] = float("inf")
    with pytest.raises(ValueError, match="sample_counts"):
        negative_dual(theta.clone().requires_grad_(), f_hat, counts)
