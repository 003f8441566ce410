"""Hardening, ball-in-a-cup: simulator and env guards run before MuJoCo sees the input."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("mujoco")

from reirl_torch import keys  # noqa: E402
from reirl_torch.envs.ball_in_cup import BallInCupEnv, BallInCupSimulator  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    s = BallInCupSimulator()
    yield s
    s.close()


@pytest.mark.parametrize(
    "actions, exc, match",
    [
        (torch.zeros(0, 200, 3), ValueError, "empty batch \\(B = 0\\)"),  # used to segfault
        (torch.zeros(2, 0, 3), ValueError, "T = 0"),
        (torch.full((2, 5, 3), float("nan")), ValueError, "NaN/inf"),
        (torch.tensor([[[0.0, float("inf"), 0.0]]]), ValueError, "NaN/inf"),
        (torch.zeros(2, 5, 2), ValueError, "\\[B, T, 3\\]"),
        (torch.zeros(2, 5, 3, dtype=torch.long), TypeError, "floating dtype"),
        ([[0.0, 0.0, 0.0]], TypeError, "torch.Tensor"),
    ],
)
def test_simulator_refuses_bad_actions(sim, actions, exc, match):
    with pytest.raises(exc, match=match):
        sim.rollout(actions)


def test_simulator_still_rolls_out_valid_actions(sim):
    td = sim.rollout(torch.zeros(2, 5, 3))
    assert td["next", "reward"].shape == (2, 5, 1)
    assert torch.isfinite(td["next", "observation"]).all()


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_env_step_refuses_non_finite_actions(bad):
    env = BallInCupEnv(seed=0)
    td = env.reset()
    td.set(keys.ACTION, torch.tensor([[bad, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN/inf"):
        env.step(td)


def test_reirl_module_on_ball_in_cup_says_what_to_do():
    from reirl_torch.lightning import REIRLModule

    with pytest.raises(ValueError, match="reirl reproduce ball_in_cup"):
        REIRLModule(env="ball_in_cup")
