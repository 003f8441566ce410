"""No-fit controls: resolvable per env, consumed by the tabular planner and by PPO; expert-start stability."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.controls import (
    CONTROLS,
    EnvReward,
    ProgressReward,
    SurvivalReward,
    check_control,
    control_reward,
    control_theta,
    controls_for,
    no_fit_theta,
    random_theta,
)
from reirl_torch.errors import UserError


def test_controls_apply_by_env():
    assert controls_for("gridworld") == ("no_fit", "random_theta", "true")
    assert controls_for("cartpole") == ("no_fit", "survival", "random_theta", "true")
    assert controls_for("pendulum") == ("no_fit", "random_theta", "true")
    assert controls_for("halfcheetah") == ("no_fit", "progress", "random_theta", "true")
    assert set(controls_for("hopper")) == set(CONTROLS)


def test_a_control_that_does_not_apply_names_the_env_and_the_ones_that_do():
    with pytest.raises(UserError, match=r"'survival' does not apply to env 'racetrack' .*no_fit, random_theta, true"):
        check_control("survival", "racetrack")
    with pytest.raises(UserError, match=r"'progress' does not apply to env 'cartpole'.*no_fit, survival, random_theta"):
        control_reward("progress", "cartpole")
    with pytest.raises(UserError, match="unknown control 'mean'"):
        check_control("mean", "cartpole")
    with pytest.raises(UserError, match="env 'nowhere' declares no control traits"):
        controls_for("nowhere")


def test_no_fit_is_the_weighted_mean_difference():
    f_hat = torch.tensor([[1.0, 2.0], [3.0, 2.0]])
    samples = torch.tensor([[0.0, 0.0], [4.0, 8.0]])
    assert no_fit_theta(f_hat, samples).tolist() == [0.0, -2.0]
    lw = torch.tensor([0.0, -1e9])  # all the weight on the first sample
    assert no_fit_theta(f_hat, samples, lw).tolist() == [2.0, 2.0]
    with pytest.raises(UserError, match=r"expert counts \(3,\) and sample counts \(2, 2\)"):
        no_fit_theta(torch.zeros(3), samples)


def test_random_theta_is_seeded_and_differs_between_seeds():
    assert torch.equal(random_theta(5, 3), random_theta(5, 3))
    assert not torch.equal(random_theta(5, 3), random_theta(5, 4))


def test_linear_controls_go_through_the_exact_planner():
    from reirl_torch import protocol
    from reirl_torch.envs import make_gridworld_model

    m = make_gridworld_model(size=6)
    true = control_theta("true", "gridworld", true_theta=m.true_theta)
    actions = protocol.plan_reward(m, true)
    assert protocol.expected_return(m, actions) == pytest.approx(protocol.expected_return(m, protocol.expert_policy(m).actions))
    demos = protocol.expert_demonstrations(m, 5, 30, seed=0)
    samples = protocol.uniform_samples(m, 20, 30, seed=1)
    from reirl_torch.features import TabularFeatures

    fm = TabularFeatures(m.feature_table.to(torch.float64))
    theta = control_theta("no_fit", "gridworld", expert_counts=demos.feature_counts(fm, m.gamma),
                          sample_counts=samples.feature_counts(fm, m.gamma))
    assert theta.shape == (m.num_features,) and theta[0] > 0  # the demonstrations reach the goal, uniform rarely
    assert protocol.plan_reward(m, theta).shape == (m.num_states,)
    with pytest.raises(UserError, match="needs expert_counts and sample_counts"):
        control_theta("no_fit", "gridworld")


def test_control_rewards_are_reward_modules_for_a_step():
    td = TensorDict({keys.ACTION: torch.zeros(2, 1),
                     keys.NEXT: TensorDict({keys.OBSERVATION: torch.arange(22.0).view(2, 11),
                                            keys.REWARD: torch.tensor([[1.5], [2.5]])}, [2])}, [2])
    assert SurvivalReward().reward(td).tolist() == [1.0, 1.0]
    progress = control_reward("progress", "hopper")
    assert isinstance(progress, ProgressReward) and progress.reward(td).tolist() == [5.0, 16.0]
    assert isinstance(control_reward("true", "hopper"), EnvReward)
    assert control_reward("true", "hopper").reward(td).tolist() == [1.5, 2.5]
    from reirl_torch.features import LinearFeatures

    fm = LinearFeatures([(keys.NEXT, keys.OBSERVATION)], [11])
    r = control_reward("random_theta", "hopper", feature_map=fm, seed=0)
    assert torch.allclose(r.theta.double(), random_theta(11, 0), atol=1e-6)
    with pytest.raises(UserError, match="pass feature_map="):
        control_reward("random_theta", "hopper")


def test_ppo_trains_on_a_control():
    from reirl_torch import envs
    from reirl_torch.ppo import train_ppo

    res = train_ppo(envs.make("cartpole", batch_size=[4], seed=0), control_reward("survival", "cartpole"),
                    total_frames=64, frames_per_batch=64, minibatch_size=32, num_epochs=1)
    assert res.frames == 64 and res.history[0]["learned_reward_per_step"] == pytest.approx(1.0)


def test_expert_start_stability_keeps_the_expert_under_its_own_reward_and_leaves_it_under_the_opposite():
    from reirl_torch.reward_stability import expert_start_stability

    kept = expert_start_stability("cartpole", control_reward("true", "cartpole"), total_frames=256,
                                  frames_per_batch=256, lr=1e-7, eval_episodes=2)
    assert kept["passes"] and kept["kept"] >= 0.9 and kept["expert_return"] > kept["random_return"]

    class PaidToFall(SurvivalReward):
        def reward(self, td):
            return -super().reward(td)

    left = expert_start_stability("cartpole", PaidToFall(), total_frames=1024, frames_per_batch=256, num_epochs=10,
                                  minibatch_size=64, lr=1e-2, eval_episodes=2)
    assert not left["passes"] and left["final_return"] < left["expert_return"]
    with pytest.raises(UserError, match="total_frames .* must be >= 1"):
        expert_start_stability("cartpole", SurvivalReward(), total_frames=0)
    with pytest.raises(UserError, match="needs the expert's policy file"):
        expert_start_stability("cartpole", SurvivalReward(), total_frames=8, expert_policy="missing_expert.pt")
