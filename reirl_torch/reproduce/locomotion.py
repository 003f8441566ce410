"""MuJoCo locomotion against the field (issue 10): Hopper-v5, RE-IRL + PPO next to GAIL and BC.

The task is registered into :data:`reirl_torch.reproduce.control.TASKS` (``"hopper"``), so the expert,
demonstrations, references and records share the control harness's code and record format.

Example:
    >>> from reirl_torch.reproduce.control import TASKS
    >>> TASKS["hopper"]["env"]
    'hopper'
"""

from __future__ import annotations

from typing import Any

from reirl_torch.reproduce import control

__all__ = ["HOPPER"]

HOPPER: dict[str, Any] = {
    "env": "hopper",
}
control.TASKS.setdefault("hopper", HOPPER)
