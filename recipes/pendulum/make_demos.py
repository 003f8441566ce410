"""Regenerate the shipped pendulum expert and demonstrations (reirl_torch/data/pendulum_expert.pt, pendulum_demos.pt).

The expert is PPO on the TRUE reward with the settings of `reirl_torch.ppo.RECOVERY_PRESETS["pendulum"]`
(seed 0); the demonstrations are 20 full episodes of its deterministic policy. Run from the repository root:

    PYTHONPATH=. python recipes/pendulum/make_demos.py [--out DIR]
"""

from reirl_torch.reproduce.control import make_demos_main

if __name__ == "__main__":
    make_demos_main("pendulum")
