"""The lean PPO update is TorchRL's ClipPPOLoss: the same loss terms and gradients on the same minibatch."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from reirl_torch import envs, keys
from reirl_torch.ppo import train_ppo
from reirl_torch.ppo.networks import build_actor_critic, plain_actor, plain_critic, set_obs_stats
from reirl_torch.ppo.update import LeanPPOUpdate, clip_ppo_loss, entropy_of, epoch_diagnostics


def _batch(name: str, seed: int = 0):
    """A collected batch with GAE, an actor moved away from the sampling one (so that ratios get clipped)."""
    torch.manual_seed(seed)
    env = envs.make(name, batch_size=[4], seed=seed)
    actor, critic = build_actor_critic(env)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(16, actor, break_when_any_done=False)
    obs = td.get(keys.OBSERVATION).reshape(-1, td.get(keys.OBSERVATION).shape[-1]).float()
    set_obs_stats([actor, critic], obs.mean(0), obs.std(0))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(16, actor, break_when_any_done=False)
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    gae.set_keys(advantage=keys.ADVANTAGE, value_target=keys.VALUE_TARGET, value=keys.STATE_VALUE,
                 reward=keys.REWARD, done=keys.DONE, terminated=keys.TERMINATED)
    with torch.no_grad():
        gae(td)
        for p in actor.parameters():  # a policy that differs from the one that sampled
            p.add_(0.3 * torch.randn_like(p))
    return actor, critic, td.reshape(-1)[:48]


@pytest.mark.parametrize("name, entropy_coeff, loss_critic_type", [
    ("pendulum", 0.0, "smooth_l1"), ("cartpole", 0.01, "l2"), ("cartpole", 0.0, "smooth_l1"),
    ("pendulum", 0.02, "l2"), ("hopper", 0.0, "smooth_l1"), ("hopper", 0.01, "l2"),
])
def test_lean_loss_equals_clip_ppo_loss_in_value_and_gradient(name, entropy_coeff, loss_critic_type):
    actor, critic, mb = _batch(name)
    config = actor.policy_config
    ref = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff,
                      critic_coeff=0.5, loss_critic_type=loss_critic_type, normalize_advantage=True)
    ref.set_keys(sample_log_prob=config.log_prob_key, action=keys.ACTION, advantage=keys.ADVANTAGE,
                 value_target=keys.VALUE_TARGET, value=keys.STATE_VALUE, reward=keys.REWARD, done=keys.DONE,
                 terminated=keys.TERMINATED)
    params = list(dict.fromkeys([*actor.parameters(), *critic.parameters()]))
    torch.manual_seed(5)  # the entropy of a TanhNormal is one reparameterized draw in both
    out = ref(mb.clone())
    total = out["loss_objective"] + out["loss_critic"] + (out["loss_entropy"] if entropy_coeff > 0 else 0.0)
    ref_grads = torch.autograd.grad(total, params, allow_unused=True)
    assert float(out["clip_fraction"]) > 0  # the clip is exercised

    pa, vnet = plain_actor(actor), plain_critic(critic)
    upd = LeanPPOUpdate(lambda *x: pa.dist(pa.params(*x)), vnet, params, torch.optim.Adam(params),
                        clip_epsilon=0.2, critic_coeff=0.5, entropy_coeff=entropy_coeff,
                        loss_critic_type=loss_critic_type, log_prob=pa.log_prob)
    torch.manual_seed(5)
    lean = upd.losses([mb.get(k) for k in pa.in_keys], mb.get(keys.ACTION), mb.get(config.log_prob_key),
                      mb.get(keys.ADVANTAGE), mb.get(keys.VALUE_TARGET))
    for k in lean:
        torch.testing.assert_close(lean[k], out[k], atol=1e-6, rtol=1e-6)
    assert set(lean) == {"loss_objective", "loss_critic"} | ({"loss_entropy"} if entropy_coeff > 0 else set())
    grads = torch.autograd.grad(sum(lean.values()), params, allow_unused=True)
    for g, r in zip(grads, ref_grads):
        if r is None:
            assert g is None or float(g.abs().max()) == 0.0
        else:
            torch.testing.assert_close(g, r, atol=1e-6, rtol=1e-5)


def test_epoch_diagnostics_are_clip_ppo_loss_s_on_the_same_rows():
    actor, critic, mb = _batch("pendulum", seed=1)
    config = actor.policy_config
    ref = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_bonus=False, critic_coeff=0.5, normalize_advantage=True)
    ref.set_keys(sample_log_prob=config.log_prob_key, action=keys.ACTION, advantage=keys.ADVANTAGE,
                 value_target=keys.VALUE_TARGET, value=keys.STATE_VALUE)
    out = ref(mb.clone())
    pa = plain_actor(actor)
    with torch.no_grad():
        lp = pa.dist(pa.params(mb.get(keys.OBSERVATION))).log_prob(mb.get(keys.ACTION))
    diag = epoch_diagnostics(lp, mb.get(config.log_prob_key), 0.2)
    for k in ("kl_approx", "clip_fraction", "ESS"):
        assert diag[k] == pytest.approx(float(out[k]), abs=1e-6)


def test_clip_ppo_loss_refuses_an_unknown_critic_loss_by_name():
    z = torch.zeros(2)
    with pytest.raises(ValueError, match="'huber'"):
        clip_ppo_loss(z, z, z[:, None], z[:, None], z[:, None], clip_epsilon=0.2, critic_coeff=1.0,
                      loss_critic_type="huber")


def test_entropy_of_a_categorical_is_analytic():
    d = torch.distributions.Categorical(probs=torch.tensor([[0.5, 0.5], [1.0, 0.0]]))
    torch.testing.assert_close(entropy_of(d).squeeze(-1), torch.tensor([0.6931472, 0.0]))


@pytest.mark.parametrize("name", ["pendulum", "cartpole"])
def test_lean_and_torchrl_paths_train_the_same_policy(name):
    """Same seed, same batches, same minibatches: the two paths' policies agree up to float rounding."""
    kw = dict(total_frames=256, frames_per_batch=128, minibatch_size=32, num_epochs=2, seed=3)
    runs = [train_ppo(envs.make(name, batch_size=[4], seed=0), None, lean=lean, **kw) for lean in (True, False)]
    for p, q in zip(runs[0].actor.parameters(), runs[1].actor.parameters()):
        torch.testing.assert_close(p, q, atol=1e-4, rtol=1e-4)
    h = runs[0].history[-1]
    assert {"kl_approx", "clip_fraction", "ESS", "kl_approx_max"} <= set(h)
    assert h["kl_approx_max"] >= h["kl_approx"] and 0 < h["ESS"] <= 1
    assert h["true_reward_per_step"] == pytest.approx(runs[1].history[-1]["true_reward_per_step"], abs=1e-5)


def test_the_plain_tanh_normal_is_torchrl_s_bit_for_bit():
    """PlainActor's own TanhNormal (Hopper's box [-1, 1]) against torchrl's distribution object."""
    actor, _, mb = _batch("hopper", seed=2)
    pa, ref = plain_actor(actor), plain_actor(actor)
    ref.unit_tanh_normal = False
    assert pa.unit_tanh_normal
    obs, action = mb.get(keys.OBSERVATION), mb.get(keys.ACTION)
    for seed in range(3):
        torch.manual_seed(seed)
        _, a1, lp1 = pa.sample(obs)
        torch.manual_seed(seed)
        _, a2, lp2 = ref.sample(obs)
        assert torch.equal(a1, a2) and torch.equal(lp1, lp2)
    torch.testing.assert_close(pa.log_prob([obs], action), ref.log_prob([obs], action), atol=1e-6, rtol=0)
    assert not plain_actor(build_actor_critic(envs.make("pendulum", batch_size=[2]))[0]).unit_tanh_normal  # box [-2, 2]
