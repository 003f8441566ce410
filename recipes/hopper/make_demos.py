"""Regenerate the shipped Hopper expert and demonstrations (reirl_torch/data/hopper_expert.pt, hopper_demos.pt).

The task is gymnasium's ``Hopper-v5`` (``reirl_torch.envs.locomotion``, ``envs.make("hopper")``). The expert is
PPO on the TRUE reward with the settings of ``reirl_torch.ppo.RECOVERY_PRESETS["hopper"]`` (1M frames, seed 0;
about 15-25 min on one loaded core); the demonstrations are 20 full episodes of its deterministic policy.
The saved info (``load_policy(...)[1]``'s extra) holds the expert's and the uniform policy's returns over
100 evaluation episodes and each demonstration's return. Run from the repository root:

    PYTHONPATH=. python recipes/hopper/make_demos.py [--out DIR]
"""

import reirl_torch.reproduce.locomotion  # noqa: F401  (registers the "hopper" task)
from reirl_torch.reproduce.control import make_demos_main

if __name__ == "__main__":
    make_demos_main("hopper")
