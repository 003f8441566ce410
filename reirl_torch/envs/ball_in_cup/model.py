"""Ball-in-a-cup model constants, the MuJoCo model file and the in-cup test (paper section 5.3)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import torch

__all__ = [
    "XML_PATH",
    "TIMESTEP",
    "FRAME_SKIP",
    "CONTROL_DT",
    "HORIZON",
    "CUP_INNER_RADIUS",
    "CUP_DEPTH",
    "BALL_RADIUS",
    "SUCCESS_STEPS",
    "OBSERVATION_NAMES",
    "CONTACT",
    "in_cup",
    "load_model",
]

XML_PATH = Path(__file__).resolve().parent.parent / "assets" / "ball_in_cup.xml"
TIMESTEP = 0.002
"""Physics step [s]."""
FRAME_SKIP = 5
"""Physics steps per env step (action held constant)."""
CONTROL_DT = TIMESTEP * FRAME_SKIP
"""Env step [s] = 10 ms (100 Hz)."""
HORIZON = 200
"""Env steps of an episode (2 s)."""
CUP_INNER_RADIUS = 0.04
CUP_DEPTH = 0.08
"""Rim height above the cup body origin (the centre of the inner bottom surface)."""
BALL_RADIUS = 0.02
SUCCESS_STEPS = 20
"""A catch = ball in the cup on every one of the last 20 env steps (0.2 s)."""
OBSERVATION_NAMES = [
    "cup_x", "cup_y", "cup_z", "cup_vx", "cup_vy", "cup_vz",
    "ball_x", "ball_y", "ball_z", "ball_vx", "ball_vy", "ball_vz",
]  # fmt: skip
"""Layout of ``keys.OBSERVATION`` (world frame; the cup starts at the origin)."""
CONTACT = "contact"
"""Per-step bool ``[..., 1]`` under ``"next"``: a ball-cup contact on any physics substep of the step."""


def in_cup(observation: torch.Tensor) -> torch.Tensor:
    """Ball centre inside the cup: within the inner radius of the cup axis, between bottom and rim.

    Args:
        observation: ``[..., 12]`` (layout :data:`OBSERVATION_NAMES`).

    Returns:
        Bool ``[...]``.
    """
    r = observation[..., 6:9] - observation[..., 0:3]
    rxy = torch.linalg.vector_norm(r[..., :2], dim=-1)
    return (rxy < CUP_INNER_RADIUS) & (r[..., 2] > 0.0) & (r[..., 2] < CUP_DEPTH)


def load_model() -> mujoco.MjModel:
    """The compiled MuJoCo model of :data:`XML_PATH`."""
    return mujoco.MjModel.from_xml_path(str(XML_PATH))
