"""The lean MuJoCo rollout returns TorchRL's collector batches, value for value, under the same seed."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from reirl_torch import envs, keys
from reirl_torch.features import LinearFeatures, LinearReward
from reirl_torch.ppo import train_ppo
from reirl_torch.ppo.networks import build_actor_critic
from reirl_torch.ppo.rollout import LeanRollout, lean_rollout_for
from reirl_torch.ppo.transform import LearnedRewardTransform


def _reward() -> LinearReward:
    return LinearReward(LinearFeatures([keys.OBSERVATION], [11]), torch.linspace(-1.0, 1.0, 11))


def _batches(lean: bool, reward, *, name="hopper", B=3, max_steps=40, fpb=120, n=3, seed=7):
    torch.manual_seed(0)
    env = envs.make(name, batch_size=[B], seed=1, max_steps=max_steps)
    tenv = TransformedEnv(env, LearnedRewardTransform(reward, reward_key=env.reward_key))
    actor, _ = build_actor_critic(env)
    torch.manual_seed(11)
    if lean:
        col = lean_rollout_for(tenv, actor, frames_per_batch=fpb, total_frames=n * fpb, seed=seed)
        assert isinstance(col, LeanRollout)
    else:
        col = Collector(tenv, actor, frames_per_batch=fpb, total_frames=n * fpb, auto_register_policy_transforms=False)
        col.set_seed(seed)
    out = list(col)
    col.shutdown()
    return out


@pytest.mark.parametrize("name, reward", [("hopper", None), ("hopper", "linear"), ("halfcheetah", None)])
def test_lean_rollout_equals_the_collector_key_for_key(name, reward):
    r = _reward() if reward == "linear" else None
    if name == "halfcheetah" and r is not None:
        pytest.skip("the linear reward is sized for Hopper's observation")
    ref, lean = _batches(False, r, name=name), _batches(True, r, name=name)
    assert len(ref) == len(lean) == 3
    ends = 0
    for a, b in zip(ref, lean):
        assert a.batch_size == b.batch_size
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for k in a.keys(True, True):
            x, y = a.get(k), b.get(k)
            assert x.dtype == y.dtype and x.shape == y.shape, k
            if k == (keys.NEXT, keys.REWARD) and r is not None:  # one [B, T] product instead of T [B] ones
                torch.testing.assert_close(x, y, atol=1e-6, rtol=1e-6)
            else:
                assert torch.equal(x, y), k
        ends += int(a.get((keys.NEXT, keys.DONE)).sum())
    assert ends > 0  # resets (termination or truncation at 40 steps) happened inside the batches


def test_lean_rollout_is_only_taken_where_it_is_exact():
    env = envs.make("hopper", batch_size=[2], seed=0)
    actor, _ = build_actor_critic(env)
    assert lean_rollout_for(env, None, frames_per_batch=4, total_frames=4, seed=0) is None  # no readable actor
    cart = envs.make("cartpole", batch_size=[2])
    assert lean_rollout_for(cart, build_actor_critic(cart)[0], frames_per_batch=4, total_frames=4, seed=0) is None
    assert isinstance(lean_rollout_for(env, actor, frames_per_batch=4, total_frames=4, seed=0), LeanRollout)
    with pytest.raises(ValueError, match="multiple of the env's batch B=2"):
        lean_rollout_for(env, actor, frames_per_batch=5, total_frames=5, seed=0)


def test_train_ppo_on_hopper_is_the_same_run_with_either_rollout():
    kw = dict(total_frames=192, frames_per_batch=96, minibatch_size=32, num_epochs=1, seed=2)
    runs = [train_ppo(envs.make("hopper", batch_size=[4], seed=0), None, lean=lean, **kw) for lean in (True, False)]
    for h, g in zip(runs[0].history, runs[1].history):
        assert h["true_reward_per_step"] == pytest.approx(g["true_reward_per_step"], abs=1e-5)
        assert h["episodes"] == g["episodes"]
