"""RE-IRL objective: Eq. (7)/(8) exactness, importance sampling, numerics and input validation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from reirl_torch.objectives import (
    REIRLLoss,
    discounted_feature_counts,
    dual_gradient,
    effective_sample_size,
    hoeffding_epsilon,
    log_importance_weights,
    negative_dual,
)


def _reference_dual_and_grad(theta, f_hat, counts, log_w, eps):
    """Independent float64 numpy computation of g(theta) and Eq. (8)."""
    theta = np.asarray(theta, np.float64)
    counts = np.asarray(counts, np.float64)
    logits = counts @ theta + np.asarray(log_w, np.float64)
    m = logits.max()
    w = np.exp(logits - m)
    log_z = m + math.log(w.sum()) - math.log(len(counts))
    g = theta @ f_hat - log_z - np.abs(theta) @ eps
    p = w / w.sum()
    alpha = np.where(theta >= 0, 1.0, -1.0)
    grad = f_hat - p @ counts - alpha * eps
    return g, grad


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_negative_dual_and_gradient_match_float64_reference(seed):
    g = torch.Generator().manual_seed(seed)
    N, k = 57, 6
    counts = torch.randn(N, k, generator=g, dtype=torch.float64) * 3
    f_hat = torch.randn(k, generator=g, dtype=torch.float64)
    log_w = torch.randn(N, generator=g, dtype=torch.float64)
    eps = torch.rand(k, generator=g, dtype=torch.float64) * 0.1
    theta = torch.randn(k, generator=g, dtype=torch.float64)  # no exact zeros: the subgradient is unique
    theta.requires_grad_(True)
    loss = negative_dual(theta, f_hat, counts, log_w, eps)
    loss.backward()
    ref_g, ref_grad = _reference_dual_and_grad(theta.detach().numpy(), f_hat.numpy(), counts.numpy(), log_w.numpy(), eps.numpy())
    assert loss.item() == pytest.approx(-ref_g, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(theta.grad.numpy(), -ref_grad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dual_gradient(theta.detach(), f_hat, counts, log_w, eps).numpy(), ref_grad, rtol=1e-10, atol=1e-12)


# --------------------------------------------------------------------------- tiny enumerable MDP
S, A, H, GAMMA = 2, 2, 3, 0.9
D0 = torch.tensor([0.6, 0.4], dtype=torch.float64)
T_MODEL = torch.tensor(  # T[s, a, s']
    [[[0.8, 0.2], [0.1, 0.9]], [[0.5, 0.5], [0.3, 0.7]]], dtype=torch.float64
)
U = torch.tensor([[0.5, 0.5], [0.5, 0.5]], dtype=torch.float64)  # baseline policy
PI = torch.tensor([[0.8, 0.2], [0.3, 0.7]], dtype=torch.float64)  # sampling policy != U
FEAT = torch.tensor(  # f(s, a), k = 3
    [[[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0], [1.0, 1.0, -0.5]]], dtype=torch.float64
)


def _enumerate():
    trajs, log_q, counts = [], [], []
    for states in itertools.product(range(S), repeat=H):
        for actions in itertools.product(range(A), repeat=H):
            lq = math.log(D0[states[0]])
            for t in range(H):
                lq += math.log(U[states[t], actions[t]])
                if t + 1 < H:
                    lq += math.log(T_MODEL[states[t], actions[t], states[t + 1]])
            f = torch.stack([FEAT[states[t], actions[t]] for t in range(H)])
            trajs.append((states, actions))
            log_q.append(lq)
            counts.append(discounted_feature_counts(f, GAMMA))
    return trajs, torch.tensor(log_q, dtype=torch.float64), torch.stack(counts)


def _exact_eq7_gradient(theta, f_hat, log_q, counts):
    logits = log_q + counts @ theta
    p = torch.softmax(logits, 0)  # P(tau | theta), Eq. (6)
    return f_hat - p @ counts


def _sample(num, policy, seed):
    g = torch.Generator().manual_seed(seed)
    s = torch.multinomial(D0, num, replacement=True, generator=g)
    states, actions = [], []
    for t in range(H):
        a = torch.multinomial(policy[s], 1, generator=g).squeeze(-1)
        states.append(s)
        actions.append(a)
        s = torch.multinomial(T_MODEL[s, a], 1, generator=g).squeeze(-1)
    return torch.stack(states, 1), torch.stack(actions, 1)


def test_all_trajectories_with_log_q_weights_give_exact_eq7_gradient():
    _, log_q, counts = _enumerate()
    theta = torch.tensor([0.7, -1.2, 0.4], dtype=torch.float64, requires_grad=True)
    f_hat = torch.tensor([1.5, 0.3, 0.9], dtype=torch.float64)
    negative_dual(theta, f_hat, counts, log_q).backward()
    exact = _exact_eq7_gradient(theta.detach(), f_hat, log_q, counts)
    torch.testing.assert_close(-theta.grad, exact, rtol=1e-12, atol=1e-12)


def test_importance_sampled_gradient_under_other_policy_is_within_1e_2():
    _, log_q, counts = _enumerate()
    theta = torch.tensor([0.7, -1.2, 0.4], dtype=torch.float64, requires_grad=True)
    f_hat = torch.tensor([1.5, 0.3, 0.9], dtype=torch.float64)
    exact = _exact_eq7_gradient(theta.detach(), f_hat, log_q, counts)
    states, actions = _sample(100_000, PI, seed=0)
    sample_counts = discounted_feature_counts(FEAT[states, actions], GAMMA)
    lw = log_importance_weights(U[states, actions].log(), PI[states, actions].log())
    negative_dual(theta, f_hat, sample_counts, lw).backward()
    assert (-theta.grad - exact).abs().max() < 1e-2
    # and the weighting matters: ignoring it (treating pi as U) is visibly wrong
    theta.grad = None
    negative_dual(theta, f_hat, sample_counts, None).backward()
    assert (-theta.grad - exact).abs().max() > 5e-2


# --------------------------------------------------------------------------- numerics
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_extreme_theta_gives_finite_loss_and_gradient(dtype):
    counts = torch.randn(100, 4, dtype=dtype) * 100
    theta = torch.tensor([100.0, -80.0, 50.0, 30.0], dtype=dtype, requires_grad=True)
    assert (counts @ theta.detach()).abs().max() > 1e4
    loss = negative_dual(theta, counts[:3].mean(0), counts, epsilon=0.1)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(theta.grad).all()


def test_theta_zero_gives_uniform_weights_and_full_ess():
    counts = torch.randn(37, 5)
    loss = REIRLLoss(_identity_map(5), gamma=0.9)
    from tensordict import TensorDict

    out = loss(TensorDict({"expert_counts": counts[:4].mean(0), "sample_counts": counts}, []))
    assert out["ess"].item() == pytest.approx(37.0, rel=1e-5)
    assert out["max_weight"].item() == pytest.approx(1 / 37, rel=1e-5)
    assert effective_sample_size(torch.zeros(37)).item() == pytest.approx(37.0)
    # theta = 0: -g(0) = ln((1/N) sum_j 1) = 0
    assert out["loss_dual"].item() == pytest.approx(0.0, abs=1e-6)


def _identity_map(k):
    from reirl_torch.features import TabularFeatures

    return TabularFeatures(torch.eye(k), key="state")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtypes(dtype):
    counts = torch.rand(20, 3, dtype=dtype)
    theta = torch.zeros(3, dtype=dtype, requires_grad=True)
    loss = negative_dual(theta, counts.mean(0), counts)
    loss.backward()
    assert loss.dtype == dtype and theta.grad.dtype == dtype


@pytest.mark.cuda
def test_runs_on_cuda():
    counts = torch.rand(20, 3, device="cuda")
    theta = torch.zeros(3, device="cuda", requires_grad=True)
    negative_dual(theta, counts.mean(0), counts, torch.zeros(20, device="cuda"), 0.01).backward()
    assert theta.grad.device.type == "cuda"


def test_discounted_feature_counts_and_mask():
    f = torch.ones(2, 4, 1)
    mask = torch.tensor([[True, True, True, True], [True, True, False, False]])
    c = discounted_feature_counts(f, 0.5, mask)
    torch.testing.assert_close(c, torch.tensor([[1.875], [1.5]]))


def test_hoeffding_epsilon_as_written():
    eps = hoeffding_epsilon(10, 0.9, 0.99, 40, torch.zeros(3), torch.tensor([1.0, 2.0, 0.0]))
    expected = math.sqrt(-math.log(0.1) / 20) * (0.99**41 - 1) / (0.99 - 1)
    torch.testing.assert_close(eps, torch.tensor([expected, 2 * expected, 0.0]))


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(theta=torch.zeros(4)), "theta"),
        (dict(expert_counts=torch.zeros(2)), "expert_counts"),
        (dict(sample_counts=torch.zeros(5, 2)), "sample_counts"),
        (dict(sample_counts=torch.zeros(0, 3)), "empty"),
        (dict(log_weights=torch.zeros(4)), "log_weights"),
        (dict(expert_counts=torch.tensor([0.0, float("nan"), 0.0])), "expert_counts must be finite"),
        (dict(sample_counts=torch.tensor([[0.0, float("inf"), 0.0]] * 5)), "sample_counts must be finite"),
        (dict(log_weights=torch.tensor([0.0, float("nan"), 0.0, 0.0, 0.0])), "log_weights"),
        (dict(epsilon=-1.0), "epsilon"),
    ],
)
def test_negative_dual_rejects_bad_input(kwargs, match):
    args = dict(theta=torch.zeros(3), expert_counts=torch.zeros(3), sample_counts=torch.zeros(5, 3), log_weights=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        negative_dual(args["theta"], args["expert_counts"], args["sample_counts"], args["log_weights"], args.get("epsilon", 0.0))


def test_nan_in_sample_counts_is_caught_even_where_theta_is_zero():
    counts = torch.zeros(5, 3)
    counts[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"sample_counts must be finite.*index \(2, 1\)"):
        negative_dual(torch.zeros(3), torch.zeros(3), counts)


def test_zero_probability_sampled_action_is_rejected():
    lp = torch.zeros(2, 3)
    lp[1, 2] = float("-inf")
    with pytest.raises(ValueError, match=r"sampling_log_prob is -inf at index \(1, 2\)"):
        log_importance_weights(torch.zeros(2, 3), lp)


def test_log_importance_weights_shape_mismatch_and_mask():
    with pytest.raises(ValueError, match="same"):
        log_importance_weights(torch.zeros(2, 3), torch.zeros(2, 4))
    mask = torch.tensor([[True, False]])
    lp = torch.tensor([[-1.0, float("-inf")]])  # padding may hold anything
    assert log_importance_weights(torch.zeros(1, 2), lp, mask).item() == pytest.approx(1.0)


def test_discounted_feature_counts_rejects_nan_and_bad_mask():
    f = torch.zeros(2, 3, 1)
    f[0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="features must be finite"):
        discounted_feature_counts(f, 0.9)
    with pytest.raises(ValueError, match="mask"):
        discounted_feature_counts(torch.zeros(2, 3, 1), 0.9, torch.ones(2, 4, dtype=torch.bool))


def test_fit_reirl_subgradient_is_the_papers_eq8_ascent():
    """Fixed-step ascent along Eq. (8) from theta = 0 with alpha_i = +1 at theta_i = 0."""
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives.functional import dual_gradient

    g = torch.Generator().manual_seed(3)
    F = torch.rand(40, 3, generator=g, dtype=torch.float64)
    fe = F[:4].mean(0) + torch.tensor([0.2, -0.1, 0.0], dtype=torch.float64)
    eps = torch.tensor([0.05, 0.3, 0.0], dtype=torch.float64)
    theta = torch.zeros(3, dtype=torch.float64)
    for _ in range(25):
        theta = theta + 0.05 * dual_gradient(theta, fe, F, None, eps)
    res = fit_reirl(fe, F, epsilon=eps, optimizer="subgradient", steps=25, step_size=0.05)
    torch.testing.assert_close(res.theta, theta, rtol=0, atol=1e-12)
    # the first step from 0 subtracts +epsilon on every coordinate (alpha = +1 at the kink)
    one = fit_reirl(fe, F, epsilon=eps, optimizer="subgradient", steps=1, step_size=1.0)
    torch.testing.assert_close(one.theta, fe - F.mean(0) - eps)
    assert fit_reirl(fe, F, optimizer="subgradient", steps=0).theta.abs().sum() == 0
    with pytest.raises(ValueError, match="optimizer"):
        fit_reirl(fe, F, optimizer="adam")
