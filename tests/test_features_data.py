"""Feature maps, the REIRLLoss module and the Trajectories container."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.data import Trajectories, load_demonstrations, save_demonstrations
from reirl_torch.features import (
    LinearFeatures,
    LinearReward,
    MLPFeatures,
    TabularFeatures,
    TimeGaussianFeatures,
)
from reirl_torch.objectives import REIRLLoss, discounted_feature_counts, negative_dual


def _traj(N=4, T=6, seed=0, obs_dim=2, num_states=5):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            keys.STATE: torch.randint(num_states, (N, T), generator=g),
            keys.OBSERVATION: torch.rand(N, T, obs_dim, generator=g),
            keys.ACTION: torch.randint(3, (N, T), generator=g),
            keys.STEP_COUNT: torch.arange(T).expand(N, T).clone(),
            keys.SAMPLING_LOG_PROB: torch.full((N, T), -1.0986),
            "next": TensorDict({keys.FEATURE_INDEX: torch.randint(num_states, (N, T), generator=g)}, [N, T]),
        },
        [N, T],
    )


def test_time_gaussian_features_shape_names_and_values():
    base = TabularFeatures(torch.eye(29), key=keys.STATE)
    fm = TimeGaussianFeatures(base, num_bases=10, horizon=200)
    assert fm.num_features == 290 and len(fm.feature_names) == 290
    td = _traj(N=2, T=200, num_states=29)
    f = fm(td)
    assert f.shape == (2, 200, 290)
    # feature (i, j) = f_i(s_t) * phi_j(t): the base value times a Gaussian peaking at its centre
    phi = fm.basis(torch.arange(200))
    assert phi.argmax(0).tolist() == [round(c) for c in fm.centers.tolist()]
    s = td[keys.STATE]
    torch.testing.assert_close(f[0, 50].view(29, 10)[s[0, 50]], phi[50])
    normed = TimeGaussianFeatures(base, num_bases=10, horizon=200, normalize=True)
    torch.testing.assert_close(normed.basis(torch.arange(200)).sum(-1), torch.ones(200))


def test_linear_and_tabular_features_and_wrong_shapes():
    td = _traj()
    lin = LinearFeatures([keys.OBSERVATION, keys.ACTION], [2, 3], one_hot=[keys.ACTION], bias=True)
    assert lin(td).shape == (4, 6, 6)
    bad = LinearFeatures([keys.OBSERVATION], [3])
    with pytest.raises(ValueError, match="observation"):
        bad(td)
    with pytest.raises(KeyError, match="missing_key"):
        TabularFeatures(torch.eye(5), key="missing_key")(td)
    with pytest.raises(ValueError, match="outside"):
        TabularFeatures(torch.eye(3), key=keys.STATE)(td)


def test_linear_reward_writes_theta_dot_f():
    td = _traj()
    fm = TabularFeatures(torch.eye(5), key=("next", keys.FEATURE_INDEX))
    theta = torch.arange(5.0)
    out = LinearReward(fm, theta, out_key=("next", "reward"), unsqueeze=True)(td.clone())
    torch.testing.assert_close(out["next", "reward"].squeeze(-1), td["next", keys.FEATURE_INDEX].float())
    with pytest.raises(ValueError, match="theta must have shape"):
        LinearReward(fm, torch.zeros(4))


def test_reirl_loss_on_trajectories_matches_functional_and_reaches_mlp_params():
    expert, sampled = _traj(N=3, seed=1), _traj(N=20, seed=2)
    fm = MLPFeatures([keys.OBSERVATION], [2], num_features=4)
    loss_mod = REIRLLoss(fm, gamma=0.9, epsilon=0.01, theta_init=torch.full((4,), 0.3))
    out = loss_mod(TensorDict({keys.EXPERT: expert, keys.SAMPLED: sampled}, []))
    out["loss_dual"].backward()
    assert loss_mod.theta.grad is not None and loss_mod.theta.grad.abs().sum() > 0
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in fm.parameters())
    with torch.no_grad():
        fe = discounted_feature_counts(fm(expert), 0.9).mean(0)
        fs = discounted_feature_counts(fm(sampled), 0.9)
        ref = negative_dual(loss_mod.theta, fe, fs, None, 0.01)
    assert out["loss_dual"].item() == pytest.approx(ref.item(), rel=1e-5)
    for name in ("ess", "feature_gap", "max_weight"):
        assert not out[name].requires_grad


def test_reirl_loss_uses_importance_weights_when_baseline_given():
    expert, sampled = _traj(N=3, seed=1), _traj(N=20, seed=2)
    sampled[keys.BASELINE_LOG_PROB] = torch.full((20, 6), -0.5)
    fm = TabularFeatures(torch.eye(5), key=keys.STATE)
    loss_mod = REIRLLoss(fm, gamma=0.9, theta_init=torch.randn(5))
    out = loss_mod(TensorDict({keys.EXPERT: expert, keys.SAMPLED: sampled}, []))
    lw = Trajectories(sampled).log_importance_weights()
    fe = discounted_feature_counts(fm(expert), 0.9).mean(0)
    fs = discounted_feature_counts(fm(sampled), 0.9)
    ref = negative_dual(loss_mod.theta, fe, fs, lw)
    assert out["loss_dual"].item() == pytest.approx(ref.item(), rel=1e-5)


def test_trajectories_validation_messages():
    td = _traj()
    td[keys.OBSERVATION][1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"observation.*trajectory 1, step 2"):
        Trajectories(td)
    td = _traj()
    td[keys.SAMPLING_LOG_PROB][0, 3] = float("-inf")
    with pytest.raises(ValueError, match="probability 0"):
        Trajectories(td)
    td = _traj()
    td[keys.MASK] = torch.tensor([[True, False, True, True, True, True]] * 4)
    with pytest.raises(ValueError, match="real steps must come first"):
        Trajectories(td)
    with pytest.raises(ValueError, match=r"batch size \[N, T\]"):
        Trajectories(_traj()[0])


def test_variable_lengths_need_pad_and_are_masked():
    a, b = _traj(N=1, T=6)[0], _traj(N=1, T=4, seed=3)[0]
    with pytest.raises(ValueError, match="different lengths.*pad=True"):
        Trajectories.from_sequence([a, b])
    traj = Trajectories.from_sequence([a, b], pad=True)
    assert traj.lengths.tolist() == [6, 4]
    fm = TabularFeatures(torch.eye(5), key=keys.STATE)
    counts = traj.feature_counts(fm, 0.9)
    torch.testing.assert_close(counts[1], discounted_feature_counts(fm(b.unsqueeze(0)), 0.9)[0])


def test_save_load_roundtrip_and_corrupt_files(tmp_path):
    traj = Trajectories(_traj())
    path = save_demonstrations(traj, tmp_path / "demos.pt")
    back = load_demonstrations(path)
    assert (back.td == traj.td).all()
    mm = traj.memmap(tmp_path / "mm")
    assert (Trajectories.load(mm).td == traj.td).all()
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="trunc.pt"):
        load_demonstrations(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="not a reirl_torch trajectory file"):
        load_demonstrations(foreign)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    evil = tmp_path / "evil.pt"
    torch.save({"format": "x", "obj": Evil()}, evil)
    with pytest.raises(ValueError, match="weights_only"):
        load_demonstrations(evil)
