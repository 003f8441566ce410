"""Regenerate the shipped Hopper expert and demonstrations (reirl_torch/data/hopper_expert.pt, hopper_demos.pt).

The task is gymnasium's ``Hopper-v5`` (``reirl_torch.envs.locomotion``, ``envs.make("hopper")``). The expert is
PPO on the TRUE reward with the settings of ``reirl_torch.ppo.RECOVERY_PRESETS["hopper"]`` (1M frames, seed 0;
about 15-25 min on one loaded core); the demonstrations are 20 full episodes of its deterministic policy.
The saved info (``load_policy(...)[1]``'s extra) holds the expert's and the uniform policy's returns over
100 evaluation episodes and each demonstration's return. Then ``hopper_bc.pt``: behavioural cloning of the
20 demonstrations (seed 0), the warm start of ``recipes/hopper.yaml``'s first PPO round (``--bc-only``
redoes only this step). Run from the repository root:

    PYTHONPATH=. python recipes/hopper/make_demos.py [--out=DIR] [--bc-only]
"""

import json
import sys

from reirl_torch.reproduce.control import make_demos_main
from reirl_torch.reproduce.locomotion import make_bc_policy  # also registers the "hopper" task

if __name__ == "__main__":
    if "--bc-only" not in sys.argv:
        make_demos_main("hopper")
    out = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--out=")), None)
    print(json.dumps(make_bc_policy("hopper", out=out), indent=1))
