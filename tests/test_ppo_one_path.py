"""The PPO stage has one path for every env: the input encoder comes from the env's observation spec, and an
exact model (``env.model``) changes only the evaluator of the recovered policy; policy files saved with the
old kind ``"tabular"`` still load (seconds)."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

import reirl_torch.ppo.recover as recover_module
from reirl_torch import envs, keys
from reirl_torch.features import LinearFeatures, LinearReward, TabularFeatures
from reirl_torch.ppo import (
    RECOVERY_PRESETS,
    ExactModelEvaluator,
    PolicyConfig,
    ReturnEvaluator,
    build_actor_critic,
    load_policy,
    policy_config_for,
    recover_and_evaluate,
    recover_policy,
    train_ppo,
)

OLD_FILE = Path(__file__).parent / "data" / "policy_v1_tabular_gridworld.pt"
"""A gridworld (size 4) actor written by ``save_policy`` before the input encoder was chosen from the spec,
when its config said ``kind="tabular"``; ``extra["logits"]`` holds its logits on every state as that code
computed them."""


def _all_states(model) -> TensorDict:
    obs = model.observation_table
    obs = torch.arange(model.num_states, dtype=torch.float32)[:, None] if obs is None else obs.float()
    return TensorDict({keys.STATE: torch.arange(model.num_states), keys.OBSERVATION: obs}, [model.num_states])


def test_old_tabular_policy_file_loads_as_the_general_config():
    raw = torch.load(OLD_FILE, weights_only=True)
    assert raw["config"]["kind"] == "tabular" and "input_stats" not in raw["config"]  # the old format
    actor, config = load_policy(OLD_FILE)
    assert config.kind == "categorical" and config.input_stats == "states"
    assert (config.input, config.num_states, config.embed_dim, config.hidden) == ("both", 16, 4, (8,))
    model = envs.make("gridworld", batch_size=[1], size=4).model
    logits = actor.module[0](_all_states(model))["logits"]
    assert torch.equal(logits, torch.tensor(raw["extra"]["logits"], dtype=torch.float32))
    # the old dict also builds directly (adaptive-round states and config.json hold such dicts)
    assert PolicyConfig(**raw["config"]) == config


def test_old_policy_warm_starts_ppo_and_keeps_its_exact_statistics():
    actor, _ = load_policy(OLD_FILE)
    before = {k: v.clone() for k, v in actor.state_dict().items() if k.endswith(("obs_mean", "obs_std"))}
    res = train_ppo(envs.make("gridworld", batch_size=[4], seed=0, size=4, max_steps=10), None, actor=actor,
                    total_frames=80, frames_per_batch=40, minibatch_size=20, num_epochs=1, seed=0)
    after = res.actor.state_dict()
    assert before and all(torch.equal(after[k], v) for k, v in before.items())
    # the fresh critic reads the same inputs, with the statistics exact over the env's states
    table = envs.make("gridworld", batch_size=[1], size=4).model.observation_table.float()
    net = res.critic.module
    assert net.input == "both" and torch.equal(net.obs_mean, table.mean(0))


def test_the_input_encoder_comes_from_the_observation_spec():
    tab = envs.make("gridworld", batch_size=[2], size=5)
    c = policy_config_for(tab)
    assert (c.kind, c.input, c.num_states, c.input_stats) == ("categorical", "both", 25, "states")
    # the same env without its exact model: the spec's state index is still embedded, statistics are measured
    tab.model = None
    c = policy_config_for(tab)
    assert (c.kind, c.input, c.num_states, c.input_stats) == ("categorical", "both", 25, "batch")
    with pytest.raises(ValueError, match="does not enumerate its states"):
        build_actor_critic(tab, input_stats="states")
    res = train_ppo(tab, None, total_frames=40, frames_per_batch=20, minibatch_size=10, num_epochs=1, seed=0)
    net = res.actor.module[0].module
    assert not torch.equal(net.obs_std, torch.ones_like(net.obs_std))  # set from the first batch
    c = policy_config_for(envs.make("cartpole", batch_size=[2]))
    assert (c.kind, c.input, c.num_states, c.input_stats) == ("categorical", "observation", 0, "batch")
    with pytest.raises(ValueError, match="num_states >= 1"):
        policy_config_for(envs.make("cartpole", batch_size=[2]), input="both")


def test_exact_model_and_model_free_envs_take_the_same_recovery_path(monkeypatch):
    calls, evaluators = [], []
    real_recover, real_evaluator_for = recover_module.recover_and_evaluate, recover_module.evaluator_for

    def spy_recover(env, reward, **kw):
        calls.append(env)
        return real_recover(env, reward, **kw)

    def spy_evaluator_for(env, **kw):
        evaluators.append(real_evaluator_for(env, **kw))
        return evaluators[-1]

    monkeypatch.setattr(recover_module, "recover_and_evaluate", spy_recover)
    monkeypatch.setattr(recover_module, "evaluator_for", spy_evaluator_for)
    m = envs.make("racetrack", batch_size=[1]).model
    tab = recover_module.recover_any_env("racetrack", LinearReward(TabularFeatures(m.feature_table), m.true_theta),
                                         num_envs=10, horizon=20, total_frames=200, eval_episodes=3,
                                         protocol_kwargs={"num_trials": 10})
    cartpole_reward = LinearReward(LinearFeatures([("next", keys.OBSERVATION)], [4]), torch.tensor([0.0, 0, -1, 0]))
    free = recover_module.recover_any_env("cartpole", cartpole_reward, num_envs=8, eval_episodes=3, total_frames=256,
                                          frames_per_batch=128, minibatch_size=64, num_epochs=2)
    assert calls == ["racetrack", "cartpole"]
    assert [type(e) for e in evaluators] == [ExactModelEvaluator, ReturnEvaluator]
    assert tab.action_table.shape == (m.num_states,) and math.isfinite(tab.ratio)
    assert tab.true_return["num_episodes"] == 3 and tab.expert_return["mean"] > tab.random_return["mean"]
    assert free.action_table is None and math.isnan(free.ratio) and free.true_return["num_episodes"] == 3
    assert tab.config.kind == free.config.kind == "categorical"
    assert (tab.config.env, free.config.env) == ("racetrack", "cartpole")


def test_the_evaluator_changes_nothing_but_the_evaluation():
    m = envs.make("racetrack", batch_size=[1]).model
    reward = LinearReward(TabularFeatures(m.feature_table), m.true_theta)
    kw = dict(num_envs=10, horizon=20, total_frames=400, gamma=0.99, seed=3)
    exact = recover_and_evaluate("racetrack", reward, eval_episodes=2, protocol_kwargs={"num_trials": 10}, **kw)
    rollouts = recover_and_evaluate("racetrack", reward, evaluator=ReturnEvaluator("racetrack", episodes=2, horizon=20),
                                    **kw)
    for (k, a), (_, b) in zip(exact.actor.state_dict().items(), rollouts.actor.state_dict().items()):
        assert torch.equal(a, b), k
    assert exact.history == rollouts.history
    assert exact.action_table is not None and math.isfinite(exact.ratio)
    assert rollouts.action_table is None and math.isnan(rollouts.ratio) and rollouts.expert_return is None
    # both rolled out the same greedy policy on the same evaluation episodes
    assert exact.true_return["returns"] == rollouts.true_return["returns"]


def test_tabular_presets_are_recover_policys_defaults():
    defaults = {k: p.default for k, p in inspect.signature(recover_policy).parameters.items()
                if p.default is not inspect.Parameter.empty}
    for name in ("racetrack", "racetrack_long", "gridworld"):
        assert RECOVERY_PRESETS[name] == {k: defaults[k] for k in RECOVERY_PRESETS[name]}
        assert {"num_envs", "horizon", "normalize_reward"} <= set(RECOVERY_PRESETS[name])


def test_mujoco_presets_normalize_and_the_reproductions_keep_what_made_their_records():
    from reirl_torch.ppo.recover import MUJOCO_NORMALIZATION
    from reirl_torch.reproduce import control, locomotion  # noqa: F401  (registers the hopper task and its pins)

    for name in ("hopper", "halfcheetah"):
        assert {k: RECOVERY_PRESETS[name][k] for k in MUJOCO_NORMALIZATION} == MUJOCO_NORMALIZATION
    # the locomotion reproduction's records and the shipped expert were made with train_ppo's own defaults
    defaults = {k: p.default for k, p in inspect.signature(train_ppo).parameters.items()}
    pinned = control.PINNED_PPO["hopper"]
    assert set(pinned) == set(MUJOCO_NORMALIZATION) and pinned == {k: defaults[k] for k in pinned}
    assert {k: control.ppo_settings("hopper")[k] for k in pinned} == pinned


def test_a_warm_started_recovery_keeps_its_actors_input_statistics():
    """A preset's running observation statistics belong to a fresh actor: a trained actor (``init_actor``, or the
    BC warm start) keeps the statistics it was trained with instead of being refused."""
    reward = LinearReward(LinearFeatures([("next", keys.OBSERVATION)], [4]), torch.tensor([0.0, 0, -1, 0]))
    small = dict(num_envs=4, eval_episodes=2, total_frames=128, frames_per_batch=64, minibatch_size=32, num_epochs=1)
    with pytest.raises(ValueError, match="obs_norm='running'"):  # train_ppo itself refuses the combination
        actor, _ = build_actor_critic(envs.make("cartpole", batch_size=[4]))
        train_ppo(envs.make("cartpole", batch_size=[4]), reward, actor=actor, obs_norm="running", total_frames=64,
                  frames_per_batch=64, minibatch_size=32, num_epochs=1)
    fresh = recover_and_evaluate("cartpole", reward, obs_norm="running", **small)
    stats = {k: v.clone() for k, v in fresh.actor.state_dict().items()}
    warm = recover_and_evaluate("cartpole", reward, obs_norm="running", init_actor=fresh.actor, **small)
    assert warm.frames >= 128 and warm.true_return["num_episodes"] == 2
    after = warm.actor.state_dict()
    obs_stats = [k for k in stats if k.endswith(("obs_mean", "obs_std"))]
    assert obs_stats and all(torch.equal(after[k], stats[k]) for k in obs_stats)
    means = [k for k in obs_stats if k.endswith("obs_mean")]
    assert means and all(stats[k].abs().sum() > 0 for k in means)  # the fresh run's running statistics
    assert any(not torch.equal(after[k], stats[k]) for k in stats if k not in obs_stats)  # the weights did train


def test_activation_and_initial_action_scale_are_part_of_the_config_and_round_trip(tmp_path):
    """``activation`` and ``init_log_scale`` (SB3's ``log_std_init``) build the networks they name, travel with a
    saved policy, and a file saved without them loads with the defaults (tanh, scale 1)."""
    from torch import nn

    from reirl_torch.ppo import save_policy

    env = envs.make("pendulum", batch_size=[2], seed=0)
    actor, critic = build_actor_critic(env, hidden=(8,), activation="relu", init_log_scale=-2.0)
    acts = {type(m) for m in actor.modules() if isinstance(m, (nn.ReLU, nn.Tanh))}
    assert acts == {nn.ReLU} and {type(m) for m in critic.modules() if isinstance(m, (nn.ReLU, nn.Tanh))} == {nn.ReLU}
    td = actor(env.reset())
    assert torch.allclose(td["scale"], torch.full_like(td["scale"], math.exp(-2.0)), rtol=1e-5)
    default, _ = build_actor_critic(env, hidden=(8,))
    assert torch.allclose(default(env.reset())["scale"], torch.ones(2, 1))
    assert {type(m) for m in default.modules() if isinstance(m, (nn.ReLU, nn.Tanh))} == {nn.Tanh}
    path = save_policy(tmp_path / "relu.pt", actor)
    back, config = load_policy(path)
    assert (config.activation, config.init_log_scale) == ("relu", -2.0)
    obs = env.reset()
    assert torch.equal(back(obs.clone())["loc"], actor(obs.clone())["loc"])
    raw = torch.load(path, weights_only=True)
    for name in ("activation", "init_log_scale"):
        del raw["config"][name]
    assert PolicyConfig(**raw["config"]).activation == "tanh" and PolicyConfig(**raw["config"]).init_log_scale == 0.0
    with pytest.raises(ValueError, match="activation must be one of"):
        build_actor_critic(env, activation="gelu")
    with pytest.raises(ValueError, match="init_log_scale must be a finite number"):
        build_actor_critic(env, init_log_scale=float("nan"))
    # train_ppo's fresh critic follows the actor's activation (policy_config)
    res = train_ppo(env, None, total_frames=64, frames_per_batch=32, minibatch_size=16, num_epochs=1, seed=0,
                    hidden=(8,), policy_config={"activation": "relu", "init_log_scale": -1.0})
    assert res.config.activation == "relu"
    assert {type(m) for m in res.critic.modules() if isinstance(m, (nn.ReLU, nn.Tanh))} == {nn.ReLU}
