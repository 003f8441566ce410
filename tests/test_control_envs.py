"""The batched torch CartPole / Pendulum ports match gymnasium step by step (reirl_torch.envs.control)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reirl_torch import envs, keys

gym = pytest.importorskip("gymnasium")


def _gym_state_to_obs(name, state):
    if name == "cartpole":
        return np.asarray(state, dtype=np.float32)
    th, thdot = state
    return np.array([np.cos(th), np.sin(th), thdot], dtype=np.float32)


@pytest.mark.parametrize("name,gym_id", [("cartpole", "CartPole-v1"), ("pendulum", "Pendulum-v1")])
def test_port_matches_gymnasium(name, gym_id):
    B, T = 6, 60
    env = envs.make(name, batch_size=[B], seed=0)
    td = env.reset()
    gyms = []
    for b in range(B):
        g = gym.make(gym_id).unwrapped
        g.reset(seed=b)
        g.state = env._physics[b].numpy().copy()  # same start state
        gyms.append(g)
    rng = torch.Generator().manual_seed(1)
    alive = torch.ones(B, dtype=torch.bool)
    for t in range(T):
        if name == "cartpole":
            a = torch.randint(0, 2, (B,), generator=rng)
        else:
            a = torch.rand(B, 1, generator=rng) * 4 - 2
        td.set(keys.ACTION, a)
        out = env.step(td)["next"]
        for b in range(B):
            if not alive[b]:
                continue
            act = int(a[b]) if name == "cartpole" else a[b].numpy().astype(np.float32)
            obs, r, term, trunc, _ = gyms[b].step(act)
            np.testing.assert_allclose(out[keys.OBSERVATION][b].numpy(), obs, rtol=1e-5, atol=1e-5)
            assert float(out[keys.REWARD][b]) == pytest.approx(float(r), rel=1e-5, abs=1e-5)
            assert bool(out[keys.TERMINATED][b]) == bool(term)
            if term:
                alive[b] = False
        td = out.clone()
        td = td.exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
    assert out[keys.STEP_COUNT].tolist() == [T] * B


def test_truncation_and_partial_reset():
    env = envs.make("pendulum", batch_size=[3], seed=0, max_steps=4)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", keys.TRUNCATED][:, -1].all() and not td["next", keys.TRUNCATED][:, :-1].any()
    env = envs.make("cartpole", batch_size=[3], seed=0)
    td = env.rollout(300, break_when_any_done=False)  # random actions: poles fall, sub-envs auto-reset
    assert td["next", keys.TERMINATED].any()
    assert (td[keys.STEP_COUNT] == 0).sum() > 3


def test_partial_reset_keeps_the_other_envs():
    env = envs.make("cartpole", batch_size=[3], seed=0)
    td = env.reset()
    td.set(keys.ACTION, torch.tensor([1, 1, 1]))
    td = env.step(td)["next"].exclude(keys.REWARD)
    before = env._physics.clone()
    td.set("_reset", torch.tensor([[True], [False], [False]]))
    out = env.reset(td)
    assert torch.equal(env._physics[1:], before[1:]) and not torch.equal(env._physics[0], before[0])
    assert out[keys.STEP_COUNT].tolist() == [0, 1, 1]
    torch.testing.assert_close(out[keys.OBSERVATION][1:], before[1:].float())


def test_random_cartpole_falls_fast():
    from reirl_torch.ppo import random_policy_return

    r = random_policy_return(envs.make("cartpole", batch_size=[50], seed=0), 50, seed=0)
    assert 12 < r["mean"] < 40  # gymnasium's random CartPole-v1 return is ~22


@pytest.mark.parametrize("name,action", [("cartpole", torch.tensor([0, 2])), ("pendulum", torch.tensor([[0.5], [2.5]])),
                                         ("pendulum", torch.tensor([[0.5], [float("nan")]]))])
def test_invalid_action_is_an_error(name, action):
    env = envs.make(name, batch_size=[2], seed=0)
    td = env.reset()
    td.set(keys.ACTION, action)
    with pytest.raises(ValueError, match="action|torque"):
        env.step(td)
