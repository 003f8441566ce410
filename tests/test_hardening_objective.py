"""Hardening, objective: numerics and bad inputs of the functional objectives and REIRLLoss."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode

from reirl_torch.objectives import (
    discounted_feature_counts,
    dual_gradient,
    effective_sample_size,
    hoeffding_epsilon,
    log_importance_weights,
    negative_dual,
    normalized_log_weights,
)


# --------------------------------------------------------------------------- low precision / dtypes
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_precision_counts_are_accumulated_in_float32(dtype):
    # bfloat16 rounds 0.999 to 1.0: the counts used to come out 2000 instead of 864.6
    f = torch.ones(1, 2000, 1, dtype=dtype)
    out = discounted_feature_counts(f, gamma=0.999)
    expected = (1 - 0.999**2000) / (1 - 0.999)
    assert out.dtype == torch.float32
    assert abs(out.item() - expected) / expected < 1e-3


def test_gamma_that_rounds_to_one_is_refused():
    with pytest.raises(ValueError, match="rounds to 1.0 in torch.float32"):
        discounted_feature_counts(torch.ones(1, 5, 1), gamma=1 - 1e-9)
    # float64 features hold it
    assert torch.isfinite(discounted_feature_counts(torch.ones(1, 5, 1, dtype=torch.float64), gamma=1 - 1e-9)).all()


@pytest.mark.parametrize("fn", [negative_dual, dual_gradient])
def test_integer_theta_is_refused(fn):
    with pytest.raises(TypeError, match="theta must have a floating dtype"):
        fn(torch.zeros(3, dtype=torch.long), torch.zeros(3), torch.rand(4, 3))


def test_integer_theta_is_refused_by_normalized_log_weights():
    with pytest.raises(TypeError, match="theta must have a floating dtype"):
        normalized_log_weights(torch.ones(3, dtype=torch.int32), torch.rand(4, 3))


def test_integer_features_are_cast_not_truncated():
    out = discounted_feature_counts(torch.ones(1, 3, 1, dtype=torch.long), gamma=0.5)
    assert out.dtype == torch.get_default_dtype()
    assert out.item() == pytest.approx(1.75)


class _CopyLog(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.copies = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in (torch.ops.aten._to_copy.default, torch.ops.aten.copy_.default):
            self.copies.append(tuple(args[0].shape))
        return func(*args, **kwargs)


def test_float64_theta_over_float32_counts_casts_theta_not_the_matrix():
    g = torch.Generator().manual_seed(0)
    counts = torch.rand(512, 7, generator=g)
    fe = counts[:10].mean(0)
    theta = torch.randn(7, dtype=torch.float64, generator=g, requires_grad=True)
    with _CopyLog() as log:
        loss = negative_dual(theta, fe, counts)
        grad = dual_gradient(theta.detach(), fe, counts)
    assert (512, 7) not in log.copies, f"the [N, k] matrix was copied: {log.copies}"
    assert loss.dtype == torch.float64 and grad.dtype == torch.float64
    ref = negative_dual(theta.detach(), fe.double(), counts.double())
    assert abs(loss.item() - ref.item()) < 1e-5


# --------------------------------------------------------------------------- log-probabilities
def test_positive_log_probs_are_refused():
    good = torch.full((2, 3), -1.0)
    with pytest.raises(ValueError, match="positive entries"):
        log_importance_weights(good, torch.full((2, 3), 0.5))
    with pytest.raises(ValueError, match="baseline_log_prob has 1 positive"):
        b = good.clone()
        b[0, 1] = 2.0
        log_importance_weights(b, good)
    # log-densities of continuous actions may be positive
    out = log_importance_weights(torch.full((2, 3), 1.5), torch.full((2, 3), 0.5), densities=True)
    torch.testing.assert_close(out, torch.tensor([3.0, 3.0]))


def test_padding_log_probs_are_ignored():
    lp = torch.tensor([[-1.0, 5.0]])
    mask = torch.tensor([[True, False]])
    assert log_importance_weights(lp, lp, mask).item() == 0.0


# --------------------------------------------------------------------------- NaN inputs
@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(num_demos=float("nan")), TypeError, "num_demos"),
        (dict(num_demos=0), ValueError, "num_demos"),
        (dict(delta=float("nan")), ValueError, "delta"),
        (dict(delta=5.0), ValueError, "delta"),
        (dict(gamma=float("nan")), ValueError, "gamma"),
        (dict(horizon=2.5), TypeError, "horizon"),
        (dict(feature_min=float("nan")), ValueError, "feature_min"),
        (dict(feature_max=torch.tensor([1.0, float("inf")])), ValueError, "feature_max"),
        (dict(feature_max=3e38, feature_min=-3e38), ValueError, "overflowed"),
        (dict(feature_max=1e308), ValueError, "feature_max must be finite"),
    ],
)
def test_hoeffding_epsilon_refuses_bad_input(kwargs, exc, match):
    args = dict(num_demos=10, delta=0.5, gamma=0.99, horizon=40, feature_min=0.0, feature_max=1.0)
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        hoeffding_epsilon(**args)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_effective_sample_size_refuses_nan(bad):
    with pytest.raises(ValueError, match="NaN or \\+inf"):
        effective_sample_size(torch.tensor([0.0, bad, 1.0]))


def test_effective_sample_size_all_zero_weights_and_large_logs():
    with pytest.raises(ValueError, match="all weights are 0"):
        effective_sample_size(torch.full((3,), float("-inf")))
    # 2 * 60 would overflow exp in float32 without the shift
    assert effective_sample_size(torch.full((4,), 60.0)).item() == pytest.approx(4.0)


@pytest.mark.parametrize(
    "theta, counts, lw, match",
    [
        (torch.tensor([float("nan"), 0.0]), torch.eye(2), None, "theta must be finite"),
        (torch.zeros(2), torch.tensor([[0.0, float("nan")], [1.0, 0.0]]), None, "sample_counts must be finite"),
        (torch.zeros(2), torch.eye(2), torch.tensor([0.0, float("nan")]), "log_weights"),
        (torch.zeros(3), torch.eye(2), None, "sample_counts must be"),
        (torch.zeros(2), torch.zeros(0, 2), None, "empty"),
    ],
)
def test_normalized_log_weights_checks_its_inputs(theta, counts, lw, match):
    with pytest.raises(ValueError, match=match):
        normalized_log_weights(theta, counts, lw)


# --------------------------------------------------------------------------- settings
@pytest.mark.parametrize("gamma", [0.0, -0.5, 1.5, 5.0, float("nan"), float("inf")])
def test_discounted_counts_refuse_gamma_outside_unit_interval(gamma):
    with pytest.raises(ValueError, match="gamma must be a number in \\(0, 1\\]"):
        discounted_feature_counts(torch.ones(1, 3, 1), gamma=gamma)


@pytest.mark.parametrize("eps", [-1.0, float("nan"), torch.tensor([0.1, -0.1, 0.0])])
def test_negative_or_nan_epsilon_is_refused(eps):
    with pytest.raises(ValueError, match="epsilon"):
        negative_dual(torch.zeros(3), torch.zeros(3), torch.rand(4, 3), epsilon=eps)


def test_overflow_is_an_error_not_an_inf_result():
    with pytest.raises(ValueError, match="overflowed"):
        discounted_feature_counts(torch.full((1, 4, 1), 3e38), gamma=1.0)
    with pytest.raises(ValueError, match="overflowed"):
        negative_dual(torch.full((2,), 1e30), torch.full((2,), 1e30), torch.zeros(3, 2))


# --------------------------------------------------------------------------- REIRLLoss
def _loss(**kw):
    from reirl_torch.features import TabularFeatures
    from reirl_torch.objectives import REIRLLoss

    return REIRLLoss(TabularFeatures(torch.eye(3), key="state"), **kw)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(gamma=5.0), "gamma"),
        (dict(gamma=0.0), "gamma"),
        (dict(gamma=0.9, epsilon=-1.0), "epsilon"),
        (dict(gamma=0.9, theta_init=torch.tensor([0.0, float("nan"), 0.0])), "theta_init must be finite"),
        (dict(gamma=0.9, theta_init=torch.zeros(4)), "theta_init must have shape"),
    ],
)
def test_reirl_loss_refuses_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        _loss(**kw)


def test_no_demonstrations_is_named():
    loss = _loss(gamma=0.9)
    expert = TensorDict({"state": torch.zeros(0, 4, dtype=torch.long), "action": torch.zeros(0, 4, dtype=torch.long)}, [0, 4])
    sampled = TensorDict({"state": torch.zeros(5, 4, dtype=torch.long), "action": torch.zeros(5, 4, dtype=torch.long)}, [5, 4])
    with pytest.raises(ValueError, match="no expert demonstrations"):
        loss(TensorDict({"expert": expert, "sampled": sampled}, []))
    with pytest.raises(ValueError, match="no trajectories"):
        from reirl_torch.data import Trajectories

        Trajectories(expert)


# --------------------------------------------------------------------------- fuzz
def _garbage(g: torch.Generator, shape_hint: tuple[int, ...]):
    """A random input: a tensor of a random dtype/shape with NaN/inf/huge entries, or a non-tensor."""
    r = torch.randint(0, 12, (1,), generator=g).item()
    if r == 0:
        return [1.0, 2.0]
    if r == 1:
        return None
    if r == 2:
        return float("nan")
    shape = list(shape_hint)
    if r == 3 and shape:
        shape[torch.randint(0, len(shape), (1,), generator=g).item()] += 1
    if r == 4:
        shape = shape + [2]
    if r == 5 and shape:
        shape = shape[:-1]
    if r == 6 and shape:
        shape[0] = 0
    dtypes = [torch.float32, torch.float64, torch.float16, torch.bfloat16, torch.int64, torch.bool, torch.complex64]
    dtype = dtypes[torch.randint(0, len(dtypes), (1,), generator=g).item()]
    t = torch.randn(shape, generator=g) * 10.0 ** torch.randint(0, 40, (1,), generator=g).item()
    if r == 7 and t.numel():
        t.view(-1)[0] = float("nan")
    if r == 8 and t.numel():
        t.view(-1)[-1] = float("inf") * (1 if torch.rand(1, generator=g).item() < 0.5 else -1)
    if dtype == torch.bool:
        return t > 0
    if dtype == torch.int64:
        return t.clamp(-1e6, 1e6).long()
    return t.to(dtype)


def _ok_or_clear_error(fn, *args, **kwargs):
    try:
        out = fn(*args, **kwargs)
    except (ValueError, TypeError) as e:
        assert str(e), f"{fn.__name__} raised {type(e).__name__} without a message"
        return
    outs = out if isinstance(out, tuple) else (out,)
    for o in outs:
        assert isinstance(o, torch.Tensor)
        if fn in (log_importance_weights, normalized_log_weights):  # -inf = weight 0 (U gives tau probability 0)
            assert not torch.isnan(o).any() and not (o == float("inf")).any(), f"{fn.__name__} returned {o}"
        else:
            assert torch.isfinite(o.detach().float()).all(), f"{fn.__name__} returned {o}"


@pytest.mark.parametrize("seed", range(6))
def test_fuzz_public_objective_functions(seed):
    g = torch.Generator().manual_seed(seed)
    N, T, k = 6, 5, 3
    for _ in range(60):
        f = _garbage(g, (N, T, k))
        gamma = [0.9, 1.0, 0.0, 2.0, float("nan"), True, "0.9", torch.tensor(0.5)][torch.randint(0, 8, (1,), generator=g).item()]
        _ok_or_clear_error(discounted_feature_counts, f, gamma)
        _ok_or_clear_error(discounted_feature_counts, torch.rand(N, T, k), 0.9, _garbage(g, (N, T)))
        _ok_or_clear_error(log_importance_weights, _garbage(g, (N, T)), _garbage(g, (N, T)))
        theta, fe, fs, lw = _garbage(g, (k,)), _garbage(g, (k,)), _garbage(g, (N, k)), _garbage(g, (N,))
        eps = [0.0, 0.1, -1.0, float("nan"), _garbage(g, (k,))][torch.randint(0, 5, (1,), generator=g).item()]
        _ok_or_clear_error(negative_dual, theta, fe, fs, lw, eps)
        _ok_or_clear_error(negative_dual, theta, torch.rand(k), torch.rand(N, k))
        _ok_or_clear_error(negative_dual, torch.zeros(k), fe, torch.rand(N, k))
        _ok_or_clear_error(negative_dual, torch.zeros(k), torch.rand(k), fs)
        _ok_or_clear_error(dual_gradient, theta, fe, fs, lw, eps)
        _ok_or_clear_error(normalized_log_weights, theta, fs, lw)
        _ok_or_clear_error(normalized_log_weights, torch.zeros(k), torch.rand(N, k), lw)
        _ok_or_clear_error(effective_sample_size, _garbage(g, (N,)))
        _ok_or_clear_error(
            hoeffding_epsilon,
            [10, 0, -1, 2.5, float("nan")][torch.randint(0, 5, (1,), generator=g).item()],
            [0.5, 0.0, 1.0, float("nan")][torch.randint(0, 4, (1,), generator=g).item()],
            gamma,
            [40, 0, float("inf")][torch.randint(0, 3, (1,), generator=g).item()],
            _garbage(g, (k,)),
            _garbage(g, (k,)),
        )
