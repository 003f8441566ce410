"""Regenerate the shipped cartpole expert and demonstrations (reirl_torch/data/cartpole_expert.pt, cartpole_demos.pt).

The expert is PPO on the TRUE reward with the settings of `reirl_torch.reproduce.control.EXPERT_PPO["cartpole"]`
(the CartPole PPO preset before its 2026-12-18 calibration)
(seed 0); the demonstrations are 20 full episodes of its deterministic policy. Run from the repository root:

    PYTHONPATH=. python recipes/cartpole/make_demos.py [--out DIR]
"""

from reirl_torch.reproduce.control import make_demos_main

if __name__ == "__main__":
    make_demos_main("cartpole")
