"""Class 6 of the third hardening round: the second probe's remaining cases. Values the constructors refuse
are refused everywhere (not accepted, and not a raw torch / torchrl / MuJoCo error); a crafted movements
file is one line."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from reirl_torch import envs, keys
from reirl_torch.data import Trajectories


def test_loss_refuses_a_bool_l2():
    from reirl_torch.features import TabularFeatures
    from reirl_torch.objectives.reirl_loss import REIRLLoss

    features = TabularFeatures(torch.eye(3), key=(keys.NEXT, keys.STATE))
    with pytest.raises(TypeError, match="l2 must be a real number, got bool True"):
        REIRLLoss(features, gamma=0.9, l2=True)
    assert REIRLLoss(features, gamma=0.9, l2=0.5).l2 == 0.5


@pytest.mark.parametrize("name, kwargs, match", [
    ("racetrack", {"max_steps": 1.5}, r"env_kwargs\['max_steps'\] of env 'racetrack' must be an integer"),
    ("gridworld", {"size": 2.5}, r"env_kwargs\['size'\] of env 'gridworld' must be an integer"),
    ("racetrack", {"batch_size": [-1]}, r"batch_size \[-1\] must be an integer >= 1"),
    ("racetrack", {"batch_size": [0]}, r"batch_size \[0\] must be an integer >= 1"),
    ("gridworld", {"batch_size": [2.0]}, r"batch_size must be a list of integers"),
])
def test_env_arguments_are_refused_before_the_constructor(name, kwargs, match):
    with pytest.raises((TypeError, ValueError), match=match):
        envs.make(name, **{"batch_size": [1], **kwargs})


def test_empty_ted_batch_is_refused():
    empty = TensorDict({keys.ACTION: torch.zeros(0, dtype=torch.long),
                        keys.NEXT: TensorDict({keys.DONE: torch.zeros(0, 1, dtype=torch.bool)}, [0])}, [0])
    with pytest.raises(ValueError, match="TED batch is empty"):
        Trajectories.from_ted(empty)


def test_ball_in_cup_initial_state_must_be_finite():
    from reirl_torch.envs.ball_in_cup.simulator import BallInCupSimulator

    sim = BallInCupSimulator(nthread=1)
    s0 = sim.initial_state(2)
    s0[1, 0] = np.nan
    with pytest.raises(ValueError, match="initial_state row 1 has NaN/inf"):
        sim.rollout(torch.zeros(2, 5, 3), initial_state=s0)
    with pytest.raises(ValueError, match="ball_velocity has NaN/inf"):
        sim.initial_state(2, ball_velocity=torch.tensor([float("nan"), 0.0, 0.0]))


def test_ball_in_cup_action_of_the_wrong_shape_is_one_error():
    env = envs.make("ball_in_cup", batch_size=[1])
    td = env.reset()
    with pytest.raises(ValueError, match=r"has shape \(1, 2\), expected \(1, 3\)"):
        env.step(td.set(keys.ACTION, torch.zeros(1, 2)))


@pytest.mark.parametrize("content, match", [
    (pickle.dumps({"params": object()}), "a pickled object is never loaded"),
    ({"params": torch.zeros(3, 42), "expert_index": torch.tensor([5])}, r"expert_index \[5\] is outside the 3"),
    ({"params": torch.full((3, 42), float("nan")), "expert_index": torch.tensor([1])}, "NaN/inf"),
    ({"params": [1, 2], "expert_index": torch.tensor([0])}, r"'params' \[M, 42\]"),
])
def test_crafted_movements_file_is_one_line(tmp_path, content, match):
    from reirl_torch.envs.ball_in_cup.sampling import MovementPrimitivePolicy

    path = tmp_path / "movements.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(ValueError, match=match) as e:
        MovementPrimitivePolicy(demos_path=str(path))
    assert "\n" not in str(e.value) and "weights_only" not in str(e.value)
