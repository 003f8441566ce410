"""PPO's running observation / return normalization and its device argument (``reirl_torch.ppo.loop``)."""

from __future__ import annotations

import math

import pytest
import torch

from reirl_torch import envs, keys
from reirl_torch.ppo import build_actor_critic, train_ppo
from reirl_torch.ppo.loop import _ReturnScale, _RunningMoments, resolve_device

SMALL = dict(total_frames=192, frames_per_batch=64, minibatch_size=32, num_epochs=1)


def test_running_moments_equal_the_moments_of_everything_seen():
    g = torch.Generator().manual_seed(0)
    parts = [torch.randn(n, 3, generator=g) * 2 + 1 for n in (5, 1, 17)]
    m = _RunningMoments()
    for p in parts:
        m.update(p)
    mean, std = m.mean_std()
    allx = torch.cat(parts)
    torch.testing.assert_close(mean, allx.mean(0))
    torch.testing.assert_close(std, allx.std(0))


def test_return_scale_divides_by_the_std_of_per_env_discounted_returns_across_batches():
    gamma = 0.9
    r1 = torch.tensor([[1.0, 2.0, 0.5], [0.0, -1.0, 3.0]]).unsqueeze(-1)  # [B=2, T=3, 1]
    d1 = torch.tensor([[False, True, False], [False, False, False]]).unsqueeze(-1)
    r2 = torch.tensor([[4.0, 1.0, 1.0], [2.0, 0.0, 1.0]]).unsqueeze(-1)
    d2 = torch.zeros_like(d1)
    scale = _ReturnScale(gamma)
    scale(r1, d1)
    out2 = scale(r2, d2)
    # by hand: G restarts after env 0's step 1 and carries into the second batch
    G, seen = [0.0, 0.0], []
    for r, d in ((r1, d1), (r2, d2)):
        for t in range(3):
            for b in range(2):
                G[b] = gamma * G[b] + float(r[b, t])
                seen.append(G[b])
                if bool(d[b, t]):
                    G[b] = 0.0
    std = torch.tensor(seen, dtype=torch.float64).std().item()
    torch.testing.assert_close(out2, r2 / math.sqrt(std**2 + 1e-8))


def test_running_obs_norm_ends_at_the_statistics_of_every_collected_observation():
    seen = []
    res = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, obs_norm="running", seed=0,
                    batch_hook=lambda b, it: seen.append(b.get(keys.OBSERVATION).reshape(-1, 3).clone()), **SMALL)
    allx = torch.cat(seen)
    net = next(m for m in res.actor.modules() if hasattr(m, "obs_mean"))
    torch.testing.assert_close(net.obs_mean, allx.mean(0))
    torch.testing.assert_close(net.obs_std, allx.std(0))
    first = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, seed=0, **SMALL)
    fnet = next(m for m in first.actor.modules() if hasattr(m, "obs_mean"))
    torch.testing.assert_close(fnet.obs_mean, seen[0].mean(0))  # the default keeps the first batch's


def test_return_normalized_reward_is_what_ppo_trains_on():
    raw = []
    res = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, reward_norm="return", seed=0,
                    batch_hook=lambda b, it: raw.append((b.get((keys.NEXT, keys.REWARD)).clone(),
                                                         b.get((keys.NEXT, keys.DONE)).clone())), **SMALL)
    check = _ReturnScale(0.99)
    for (r, d), h in zip(raw, res.history):
        expected = check(r, d)
        assert h["learned_reward_per_step"] == pytest.approx(float(expected.mean()), rel=1e-5)
        assert h["true_reward_per_step"] == pytest.approx(float(r.mean()), rel=1e-5)  # the env's own, unscaled


@pytest.mark.parametrize("bad,match", [({"obs_norm": "always"}, "obs_norm"), ({"reward_norm": "rms"}, "reward_norm"),
                                       ({"device": "nonsense"}, "device"), ({"device": "cuda"}, "CUDA")])
def test_bad_normalization_or_device_is_refused_before_any_work(bad, match):
    if bad.get("device") == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match=match):
        train_ppo(envs.make("pendulum", batch_size=[2], seed=0), None, **bad, **SMALL)


def test_running_obs_norm_refuses_a_warm_started_actor():
    actor, _ = build_actor_critic(envs.make("pendulum", batch_size=[2]))
    with pytest.raises(ValueError, match="warm-started"):
        train_ppo(envs.make("pendulum", batch_size=[2], seed=0), None, obs_norm="running", actor=actor, **SMALL)


def test_explicit_cpu_device_gives_the_same_policy_as_the_default():
    a = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, seed=3, **SMALL)
    b = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, seed=3, device="cpu", **SMALL)
    for (ka, va), (kb, vb) in zip(a.actor.state_dict().items(), b.actor.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
    assert resolve_device(None) is None and resolve_device("cpu") == torch.device("cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_ppo_runs_its_networks_on_cuda():
    res = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, seed=0, device="cuda", **SMALL)
    assert next(res.actor.parameters()).is_cuda and res.frames == SMALL["total_frames"]


def test_recover_cli_refuses_an_unusable_device_before_making_a_run_folder(tmp_path, monkeypatch, capsys):
    from reirl_torch import cli

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="--device"):
        cli.main(["recover", "--ckpt", str(_shipped("racetrack.ckpt")), "--device", "cuda", "--frames", "64"])
    assert not (tmp_path / "runs").exists()


def test_recover_cli_passes_the_device_to_ppo(monkeypatch, tmp_path):
    from reirl_torch import cli, ppo

    seen = {}

    def fake(ckpt, **kw):
        seen.update(kw)
        raise ValueError("stop here")

    monkeypatch.setattr(ppo, "recover_from_checkpoint", fake)
    with pytest.raises(SystemExit):
        cli.main(["recover", "--ckpt", str(_shipped("racetrack.ckpt")), "--device", "cpu", "--out", str(tmp_path / "o")])
    assert seen["device"] == torch.device("cpu")


def _shipped(name):
    from pathlib import Path

    return Path(__file__).resolve().parent.parent / "checkpoints" / name


def test_iteration_hook_sees_the_trained_actor_and_a_reward_changed_in_place_pays_the_next_batches():
    from reirl_torch.features import LinearReward, PolynomialFeatures

    fm = PolynomialFeatures([(keys.NEXT, keys.OBSERVATION)], [3], degree=1, bias=True)
    reward = LinearReward(fm, torch.tensor([1.0, 0.5, -0.3, 0.2]))
    calls = []

    def hook(actor, it, frames):
        calls.append((actor, it, frames))
        if it == 0:
            reward.theta.copy_(torch.tensor([2.0, 0.0, 0.0, 0.0]))  # a constant 2 per step from now on

    res = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), reward, standardize="none", seed=0,
                    iteration_hook=hook, **SMALL)
    assert [c[1:] for c in calls] == [(0, 64), (1, 128), (2, 192)]
    assert all(c[0] is res.actor for c in calls)
    first, *later = [h["learned_reward_per_step"] for h in res.history]
    assert first != pytest.approx(2.0)
    assert later == pytest.approx([2.0, 2.0])
