"""Fixed horizons done right: the absorbing state, segments, mixture weights and demonstrations among the samples."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.collection import mixture_components
from reirl_torch.data import Trajectories
from reirl_torch.features import AbsorbingFeatures, LinearFeatures, TimeGaussianFeatures
from reirl_torch.fit import fit_reirl
from reirl_torch.objectives import mixture_log_importance_weights, negative_dual
from reirl_torch.objectives.diagnostics import INTERIOR_TOL, hull_meets_epsilon_box, hull_relative_interior_margin

OBS = (keys.NEXT, keys.OBSERVATION)


def episode(obs: list[float], terminated: bool = True, log_prob: float = -1.0, baseline: float = -2.0) -> TensorDict:
    """One episode ``[n]`` with a scalar observation per step; its last step terminates (or not)."""
    n = len(obs)
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[-1] = terminated
    return TensorDict({
        keys.ACTION: torch.zeros(n, 1),
        OBS: torch.tensor(obs).unsqueeze(-1),
        (keys.NEXT, keys.TERMINATED): term,
        keys.SAMPLING_LOG_PROB: torch.full((n,), log_prob),
        keys.BASELINE_LOG_PROB: torch.full((n,), baseline),
    }, [n])


def base_map() -> LinearFeatures:
    return LinearFeatures([OBS], [1], bias=True)  # [x, 1]: features of the entered state and a constant


# ------------------------------------------------------------------ absorbing state
def test_fall_time_changes_counts_only_through_lived_steps_and_absorbing_feature():
    x = [0.5, 1.5, -2.0, 3.0, 0.25, 4.0]
    early = episode(x[:3])        # falls after 3 steps
    late = episode(x)             # falls after 6 steps
    H = 10
    traj = Trajectories.from_sequence([early, late], pad=True, horizon_handling="absorbing", horizon=H)
    fm = AbsorbingFeatures(base_map())
    counts = traj.feature_counts(fm, gamma=1.0)
    assert traj.horizon == H and traj.mask.all()
    assert traj.lived_lengths.tolist() == [3, 6]
    # features: [x, 1, absorbing]; early: lived sum + 7 absorbing steps, late: lived sum + 4 absorbing steps
    assert counts[0].tolist() == pytest.approx([sum(x[:3]), 3.0, 7.0])
    assert counts[1].tolist() == pytest.approx([sum(x), 6.0, 4.0])
    diff = counts[1] - counts[0]
    assert diff.tolist() == pytest.approx([sum(x[3:]), 3.0, -3.0])
    # no action in the absorbing state: ln U/pi sums the lived steps only, (-2 - -1) per step
    assert traj.log_importance_weights().tolist() == pytest.approx([-3.0, -6.0])


def test_zero_padding_rewards_survival_by_construction_but_absorbing_learns_it():
    """Padding: a constant feature >= 0 gives the longer episode the larger count whatever theta says about
    dying; absorbing: the sign of the absorbing weight is fitted from the data, in both directions."""
    short, long = episode([1.0, 1.0]), episode([1.0] * 6)
    pad = Trajectories.from_sequence([short, long], pad=True)
    pad_counts = pad.feature_counts(base_map(), gamma=1.0)
    assert pad_counts[0, 1] < pad_counts[1, 1]  # the dead steps count 0: surviving is "more of every feature"

    fm = AbsorbingFeatures(base_map())
    H = 8
    samples = Trajectories.from_sequence([short, long, episode([1.0] * 4)], pad=True, horizon_handling="absorbing",
                                         horizon=H)
    F = samples.feature_counts(fm, 1.0).double()
    # an expert that dies early: the absorbing weight is learned positive; one that lives long: negative
    f_short = F[:1].mean(0) * 0.7 + F[2:3].mean(0) * 0.3
    f_long = F[1:2].mean(0) * 0.7 + F[2:3].mean(0) * 0.3
    theta_short = fit_reirl(f_short, F, l2=0.0, warn=False)
    theta_long = fit_reirl(f_long, F, l2=0.0, warn=False)
    assert theta_short.status == "ok" and theta_long.status == "ok"
    # the reward of a lived step (theta_x + theta_1) against that of the absorbing state (theta_abs)
    live_minus_abs = lambda th: float(th[0] + th[1] - th[2])  # noqa: E731
    assert live_minus_abs(theta_short.theta) < 0 < live_minus_abs(theta_long.theta)


def test_to_absorbing_zeroes_absorbing_steps_and_keeps_counting_time():
    td = Trajectories.from_sequence([episode([1.0, 2.0]), episode([1.0, 2.0, 3.0])], pad=True).td
    td[0, 2].set(OBS, torch.tensor([99.0]))  # garbage on a padding step
    td.get(keys.SAMPLING_LOG_PROB)[0, 2] = 5.0
    traj = Trajectories(td).to_absorbing(horizon=5)
    assert traj.td[keys.ABSORBING].int().tolist() == [[0, 0, 1, 1, 1], [0, 0, 0, 1, 1]]
    assert traj.td[keys.STEP_COUNT].tolist() == [[0, 1, 2, 3, 4], [0, 1, 2, 3, 4]]
    assert traj.td.get(OBS)[0, 2:].abs().sum() == 0
    assert traj.td.get(keys.SAMPLING_LOG_PROB)[0, 2:].abs().sum() == 0
    assert traj.log_importance_weights().tolist() == pytest.approx([-2.0, -3.0])
    again = traj.to_absorbing()  # idempotent
    assert torch.equal(again.td[keys.ABSORBING], traj.td[keys.ABSORBING])
    assert torch.equal(again.feature_counts(AbsorbingFeatures(base_map()), 1.0), traj.feature_counts(AbsorbingFeatures(base_map()), 1.0))


def test_cut_episode_has_no_absorbing_future():
    with pytest.raises(ValueError, match="cut"):
        Trajectories.from_sequence([episode([1.0], terminated=False), episode([1.0, 2.0])], pad=True,
                                   horizon_handling="absorbing")


def test_absorbing_needs_an_absorbing_aware_feature_map():
    traj = Trajectories.from_sequence([episode([1.0]), episode([1.0, 2.0])], pad=True, horizon_handling="absorbing")
    with pytest.raises(ValueError, match="AbsorbingFeatures"):
        traj.feature_counts(base_map(), 1.0)
    # wrappers that keep zeros zero pass the awareness on
    tg = TimeGaussianFeatures(AbsorbingFeatures(base_map()), num_bases=2, horizon=2)
    assert traj.feature_counts(tg, 1.0).shape == (2, 6)


def test_validate_refuses_log_probs_on_absorbing_steps():
    traj = Trajectories.from_sequence([episode([1.0]), episode([1.0, 2.0])], pad=True, horizon_handling="absorbing")
    td = traj.td.clone()
    td.get(keys.BASELINE_LOG_PROB)[0, 1] = -0.5
    with pytest.raises(ValueError, match="absorbing steps"):
        Trajectories(td)
    td = traj.td.clone()
    td.get(keys.ABSORBING)[1, 0] = True  # absorbed, then alive again
    with pytest.raises(ValueError, match="after"):
        Trajectories(td)


def test_absorbing_features_on_a_live_step_without_the_key():
    fm = AbsorbingFeatures(base_map())
    td = TensorDict({OBS: torch.tensor([[2.0]])}, [1])
    assert fm(td).tolist() == [[2.0, 1.0, 0.0]]


def test_learned_reward_is_relative_to_the_absorbing_state():
    """On a live step PPO is paid theta . f - theta_abs, on an absorbing step 0; shifting theta_1 and theta_abs
    together (the unidentified direction on a fixed horizon) leaves every reward unchanged."""
    from reirl_torch.features import LinearReward

    fm = AbsorbingFeatures(base_map())
    live = TensorDict({OBS: torch.tensor([[2.0], [-1.0]])}, [2])
    theta = torch.tensor([0.5, 3.0, -4.0])
    assert LinearReward(fm, theta)(live)[keys.LEARNED_REWARD].tolist() == [0.5 * 2 + 3 + 4, -0.5 + 3 + 4]
    shifted = LinearReward(fm, theta + torch.tensor([0.0, 10.0, 10.0]))(live)[keys.LEARNED_REWARD]
    assert torch.allclose(shifted, LinearReward(fm, theta)(live)[keys.LEARNED_REWARD])
    dead = TensorDict({OBS: torch.tensor([[0.0]]), keys.ABSORBING: torch.tensor([True])}, [1])
    assert LinearReward(fm, theta)(dead)[keys.LEARNED_REWARD].tolist() == [0.0]
    # a map without the absorbing state is unchanged: theta . f
    assert LinearReward(base_map(), theta[:2])(live)[keys.LEARNED_REWARD].tolist() == [4.0, 2.5]


def test_collect_episodes_absorbing_on_an_env_that_terminates():
    from reirl_torch.collection import collect_episodes
    from reirl_torch.envs import make
    from reirl_torch.policies import UniformActionPolicy

    env_fn = lambda: make("gym:CartPole-v1", batch_size=[2])  # noqa: E731
    pi = UniformActionPolicy(env_fn().action_spec, batch_dims=1)
    pad = collect_episodes(env_fn, pi, 4, 40, baseline=pi, seed=0)
    absorbing = collect_episodes(env_fn, pi, 4, 40, baseline=pi, seed=0, horizon_handling="absorbing")
    assert (pad.lengths < 40).any()  # some uniform CartPole episode ends early
    assert torch.equal(absorbing.lived_lengths, pad.lengths) and absorbing.mask.all()
    assert torch.allclose(absorbing.log_importance_weights(), pad.log_importance_weights())
    assert torch.equal(absorbing.td[keys.ABSORBING], ~pad.mask)


# ------------------------------------------------------------------ segments
def segmented_batch() -> Trajectories:
    g = torch.Generator().manual_seed(0)
    n, T = 3, 12
    td = TensorDict({
        keys.ACTION: torch.zeros(n, T, 1),
        OBS: torch.randn(n, T, 1, generator=g),
        keys.SAMPLING_LOG_PROB: -torch.rand(n, T, generator=g),
        keys.BASELINE_LOG_PROB: -torch.rand(n, T, generator=g),
        (keys.NEXT, keys.TERMINATED): torch.zeros(n, T, 1, dtype=torch.bool),
    }, [n, T])
    return Trajectories(td)


def test_segments_split_counts_and_log_weights_exactly():
    traj = segmented_batch()
    seg, source = traj.segments(4, return_source=True)
    assert tuple(seg.td.batch_size) == (9, 4) and source.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert seg.td[keys.STEP_COUNT][1].tolist() == [0, 1, 2, 3]
    assert seg.td[keys.EPISODE_STEP][1].tolist() == [4, 5, 6, 7]
    # gamma = 1: a trajectory's counts and ln U/pi are the sums of its segments' (each over its own L steps)
    fm = base_map()
    total = torch.zeros(3, 2).index_add_(0, source, seg.feature_counts(fm, 1.0))
    assert torch.allclose(total, traj.feature_counts(fm, 1.0), atol=1e-5)
    lw = torch.zeros(3).index_add_(0, source, seg.log_importance_weights())
    assert torch.allclose(lw, traj.log_importance_weights(), atol=1e-5)
    # each segment's log-weight is its own 4 steps' sum, not the trajectory's
    assert seg.log_importance_weights()[1].item() == pytest.approx(
        float((traj.td[keys.BASELINE_LOG_PROB][0, 4:8] - traj.td[keys.SAMPLING_LOG_PROB][0, 4:8]).sum()), abs=1e-5)


def test_segments_need_a_divisor_and_drop_padding_only_segments():
    traj = segmented_batch()
    with pytest.raises(ValueError, match="does not divide"):
        traj.segments(5)
    pad = Trajectories.from_sequence([episode([1.0] * 3), episode([1.0] * 8)], pad=True)
    assert len(pad.segments(2)) == 2 + 4  # the short episode's 3rd and 4th segments are all padding
    absorbing = Trajectories.from_sequence([episode([1.0] * 3), episode([1.0] * 8)], pad=True, horizon_handling="absorbing")
    assert len(absorbing.segments(2)) == 8  # absorbing segments are real


def test_time_localized_features_within_segments():
    seg = segmented_batch().segments(4)
    fm = TimeGaussianFeatures(base_map(), num_bases=2, horizon=4)
    f = seg.features(fm)
    # the time bases see the step within the segment: every segment's first step weighs basis 0 alike
    phi = fm.basis(torch.tensor([0, 3]))
    # features [x@b0, x@b1, 1@b0, 1@b1]: the constant feature's time profile is the same in every segment
    assert torch.allclose(f[:, 0, 2:], phi[0].expand(len(seg), 2), atol=1e-6)
    assert torch.allclose(f[:, 3, 2:], phi[1].expand(len(seg), 2), atol=1e-6)


def test_reirl_loss_consumes_segments_as_trajectories():
    from reirl_torch.objectives import REIRLLoss

    traj = segmented_batch()
    expert, sampled = traj[:1].segments(4), traj[1:].segments(4)
    fm = base_map()
    loss = REIRLLoss(fm, gamma=1.0)
    with torch.no_grad():
        loss.theta.copy_(torch.tensor([0.3, -0.2]))
    out = loss(TensorDict({keys.EXPERT: expert.td, keys.SAMPLED: sampled.td}, []))
    f_hat = expert.feature_counts(fm, 1.0).mean(0)
    ref = negative_dual(loss.theta.detach(), f_hat, sampled.feature_counts(fm, 1.0), sampled.log_importance_weights())
    assert out["loss_dual"].item() == pytest.approx(ref.item(), rel=1e-5)


# ------------------------------------------------------------------ mixtures and demonstrations among the samples
class ConstantPolicy(torch.nn.Module):
    """ln pi(a|s) = c on every step (a density, for the mixture bookkeeping)."""

    def __init__(self, c: float) -> None:
        super().__init__()
        self.c = c

    def log_prob_td(self, td):
        return torch.full(td.batch_size, self.c)


def test_mixture_log_importance_weights_by_hand():
    lu = torch.tensor([[-1.0, -1.0]])
    lp = torch.tensor([[[-0.5, -3.0], [-0.5, -3.0]]])  # two components; pi_1(tau) = e^-1, pi_2(tau) = e^-6
    got = mixture_log_importance_weights(lu, lp, [3, 1])
    want = -2.0 - math.log(0.75 * math.exp(-1.0) + 0.25 * math.exp(-6.0))
    assert got.item() == pytest.approx(want)
    with pytest.raises(ValueError, match="component_sizes"):
        mixture_log_importance_weights(lu, lp, [3, 0])
    with pytest.raises(ValueError, match="component_log_probs"):
        mixture_log_importance_weights(lu, lp[..., 0], [1])


def test_mixture_components_zero_on_absorbing_steps_and_segment_weights():
    a = Trajectories.from_sequence([episode([1.0, 2.0]), episode([1.0] * 4)], pad=True, horizon_handling="absorbing")
    b = Trajectories.from_sequence([episode([0.5] * 4)], pad=True, horizon_handling="absorbing")
    pooled, sizes = mixture_components([a, b], [ConstantPolicy(-1.0), ConstantPolicy(-3.0)], ConstantPolicy(-2.0))
    assert sizes == [2, 1]
    comp = pooled.td[keys.COMPONENT_LOG_PROBS]
    assert comp.shape == (3, 4, 2) and comp[0, 2:].abs().sum() == 0  # absorbing: no action
    assert pooled.td[keys.SAMPLING_LOG_PROB][2].tolist() == [-3.0] * 4  # its own component's
    lw = pooled.mixture_log_importance_weights(sizes)
    n = pooled.lived_lengths.double()
    want = -2.0 * n - torch.logsumexp(torch.stack([-1.0 * n + math.log(2 / 3), -3.0 * n + math.log(1 / 3)]), 0)
    assert torch.allclose(lw, want)
    seg = pooled.segments(2)
    n_seg = seg.lived_lengths.double()
    want_seg = -2.0 * n_seg - torch.logsumexp(torch.stack([-1.0 * n_seg + math.log(2 / 3), -3.0 * n_seg + math.log(1 / 3)]), 0)
    assert torch.allclose(seg.mixture_log_importance_weights(sizes), want_seg)


def test_demonstrations_among_the_samples_put_f_hat_inside_the_hull():
    """Samples that never reach the expert's states leave f_hat outside their hull (unbounded dual); the
    demonstrations as one more component, with a known proposal density, bound it without l2. The maximum is
    still not attained: only the demonstrations live all 4 steps, so f_hat's absorbing count (0) is the sampled
    minimum, on the hull's boundary, and theta_abs runs off to -infinity; a prior (l2 > 0) makes it a result."""
    samples = Trajectories.from_sequence([episode([0.0, 0.1]), episode([0.2, -0.1, 0.0])], pad=True,
                                         horizon_handling="absorbing", horizon=4)
    demos = Trajectories.from_sequence([episode([2.0, 2.5, 2.0, 2.2]), episode([2.1, 2.4, 1.9, 2.3])], pad=True,
                                       horizon_handling="absorbing", horizon=4)
    fm = AbsorbingFeatures(base_map())
    f_hat = demos.feature_counts(fm, 1.0).double().mean(0)
    alone, sizes = mixture_components([samples], [ConstantPolicy(-1.0)], ConstantPolicy(-2.0))
    F = alone.feature_counts(fm, 1.0).double()
    lw = alone.mixture_log_importance_weights(sizes)
    assert not hull_meets_epsilon_box(f_hat, F, lw)
    assert fit_reirl(f_hat, F, lw, l2=0.0, warn=False).status == "unbounded"
    pooled, sizes = mixture_components([samples, demos], [ConstantPolicy(-1.0), ConstantPolicy(0.5)], ConstantPolicy(-2.0))
    F = pooled.feature_counts(fm, 1.0).double()
    lw = pooled.mixture_log_importance_weights(sizes)
    assert hull_meets_epsilon_box(f_hat, F, lw)
    res = fit_reirl(f_hat, F, lw, l2=0.0, warn=False)
    assert res.diagnostics.bounded and res.diagnostics.attained is False and res.status == "unattained"
    assert hull_relative_interior_margin(f_hat, F, lw) <= INTERIOR_TOL
    prior = fit_reirl(f_hat, F, lw, l2=1.0, warn=False)
    assert prior.status == "ok" and prior.diagnostics.attained is True


# ------------------------------------------------------------------ the DataModule option
def test_datamodule_absorbing_and_segments():
    pytest.importorskip("lightning")
    from reirl_torch.lightning import REIRLDataModule

    with pytest.raises(ValueError, match="horizon_handling"):
        REIRLDataModule(env="gym:CartPole-v1", demo_horizon=20, horizon_handling="zero")
    with pytest.raises(ValueError, match="resample_every=0"):
        REIRLDataModule(env="gym:CartPole-v1", demo_horizon=20, segment_length=5, resample_every=3)
    dm = REIRLDataModule(env="gym:CartPole-v1", num_samples=4, num_envs=2, demo_horizon=20, seed=0,
                         horizon_handling="absorbing", segment_length=5)
    dm.expert = Trajectories.from_sequence([episode([0.0] * 20, terminated=False)], pad=True)
    dm.expert.td.set(keys.OBSERVATION, torch.zeros(1, 20, 4))
    dm.expert.td.set((keys.NEXT, keys.OBSERVATION), torch.zeros(1, 20, 4))
    dm.weights.first_round(dm, 0)
    batch = dm.batch()
    assert tuple(batch[keys.EXPERT].batch_size) == (4, 5)
    assert tuple(batch[keys.SAMPLED].batch_size) == (16, 5)
    assert keys.LOG_WEIGHTS not in batch.keys()  # each segment's weight comes from its own steps
    assert batch[keys.SAMPLED][keys.ABSORBING].any()  # uniform CartPole falls within 20 steps


# ------------------------------------------------------------------ trust region of iterated RE-IRL
def test_trust_region_scale_bounds_the_step():
    from reirl_torch.objectives import effective_sample_size, tilt_kl, trust_region_scale

    g = torch.Generator().manual_seed(1)
    F = torch.randn(200, 3, generator=g, dtype=torch.float64)
    theta = torch.tensor([4.0, -2.0, 1.0], dtype=torch.float64)
    assert tilt_kl(theta, F).item() > 1.0  # the full step leaves the region
    a = trust_region_scale(theta, F, max_kl=0.5)
    assert 0 < a < 1
    assert tilt_kl(a * theta, F).item() == pytest.approx(0.5, abs=1e-6)  # on the boundary: the largest step inside
    b = trust_region_scale(theta, F, min_ess=100)
    assert effective_sample_size(F @ (b * theta)).item() == pytest.approx(100, rel=1e-4)
    assert trust_region_scale(0.01 * theta, F, max_kl=0.5) == 1.0  # already inside: the step is kept whole
    with pytest.raises(ValueError, match="max_kl"):
        trust_region_scale(theta, F)
    # the KL is measured from the weighted sampler p0 ∝ w: no tilt, no distance, whatever the weights
    lw = F @ theta
    assert tilt_kl(torch.zeros(3, dtype=torch.float64), F, lw).item() == pytest.approx(0.0, abs=1e-12)


def _fit_cartpole_segments(tmp_path, **module_kwargs):
    """A Lightning fit on CartPole's absorbing 10-step segments (6 uniform-policy demonstrations of up to 30 steps,
    12 samples): ``(data module, module)``."""
    import warnings

    import lightning.pytorch as L

    from reirl_torch.collection import collect_episodes
    from reirl_torch.envs import make
    from reirl_torch.lightning import REIRLDataModule, REIRLModule
    from reirl_torch.policies import UniformActionPolicy

    pi = UniformActionPolicy(make("gym:CartPole-v1", batch_size=[1]).action_spec, batch_dims=1)
    demos = collect_episodes(lambda: make("gym:CartPole-v1", batch_size=[4]), pi, 6, 30, seed=9)
    path = demos.save(tmp_path / "cp.pt")
    dm = REIRLDataModule(env="gym:CartPole-v1", demos_path=str(path), num_samples=12, num_envs=4, seed=0,
                         horizon_handling="absorbing", segment_length=10)
    feats = {"class_path": "reirl_torch.features.AbsorbingFeatures", "init_args": {"base": {
        "class_path": "reirl_torch.features.LinearFeatures",
        "init_args": {"in_keys": [["next", "observation"]], "in_dims": [4], "bias": True}}}}
    module = REIRLModule(env="gym:CartPole-v1", features=feats, gamma=1.0, lbfgs_max_iter=200, **module_kwargs)
    L.seed_everything(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        L.Trainer(max_epochs=5, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                  enable_model_summary=False, default_root_dir=tmp_path).fit(module, datamodule=dm)
    return dm, module


def test_lightning_fit_with_absorbing_segments_matches_the_plain_fit(tmp_path):
    """The Lightning module fits the same dual on the data module's absorbing segments as fit_reirl does on them."""
    dm, module = _fit_cartpole_segments(tmp_path, l2=1.0)
    batch = dm.batch()
    expert, sampled = Trajectories(batch[keys.EXPERT]), Trajectories(batch[keys.SAMPLED])
    assert sampled.horizon == 10 and sampled.td[keys.ABSORBING].any()
    with torch.no_grad():
        f_hat = expert.feature_counts(module.feature_map, 1.0).double().mean(0)
        F = sampled.feature_counts(module.feature_map, 1.0).double()
    ref = fit_reirl(f_hat, F, sampled.log_importance_weights(), l2=1.0, warn=False)
    assert ref.status == "ok"
    torch.testing.assert_close(module.theta.detach().double(), ref.theta, atol=1e-3, rtol=1e-3)


def test_lightning_auto_regularization_holds_out_whole_episodes_of_segments(tmp_path):
    """regularization="auto" on segments: each fold holds out whole demonstrations and whole sampled episodes
    (the segments of one episode are not independent), the table is the plain rule's with those groups."""
    from reirl_torch.selection import select_regularization

    dm, module = _fit_cartpole_segments(tmp_path, regularization="auto")
    expert_view, demo_groups = dm.dual_view(dm.expert, return_source=True)
    sampled_view, sample_groups = dm.dual_view(Trajectories.cat(dm.sampled), return_source=True)
    assert len(expert_view) == 6 * 3 and demo_groups.tolist() == [i for i in range(6) for _ in range(3)]
    assert len(sampled_view) == 12 * 3 and sample_groups.unique().numel() == 12
    table = module.selection
    assert "whole groups" in table["rule"] and table["folds"] == 5
    with torch.no_grad():
        D = expert_view.feature_counts(module.feature_map, 1.0).double()
        F = sampled_view.feature_counts(module.feature_map, 1.0).double()
    ref = select_regularization(D, F, sampled_view.log_importance_weights(), 0.0, seed=table["seed"],
                                demo_groups=demo_groups, sample_groups=sample_groups)
    assert [r["l2"] for r in ref["grid"]] == [r["l2"] for r in table["grid"]]
    assert ref["choice"]["l2"] == table["choice"]["l2"] == module.loss.l2
    for a, b in zip(ref["grid"], table["grid"]):
        assert a["fold_scores"] == pytest.approx(b["fold_scores"], rel=1e-6, abs=1e-9)
