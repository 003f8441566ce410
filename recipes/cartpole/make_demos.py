"""Regenerate the shipped cartpole expert and demonstrations (reirl_torch/data/cartpole_expert.pt, cartpole_demos.pt).

The expert is PPO on the TRUE reward with the settings of `reirl_torch.ppo.RECOVERY_PRESETS["cartpole"]`
(seed 0); the demonstrations are 20 full episodes of its deterministic policy. Run from the repository root:

    PYTHONPATH=. python recipes/cartpole/make_demos.py [--out DIR]
"""

from __future__ import annotations

import argparse
import json

from reirl_torch.reproduce.control import make_demos

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="output folder (default: the package's reirl_torch/data)")
    p.add_argument("--num", type=int, default=20, help="number of demonstrations")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    print(json.dumps(make_demos("cartpole", num=a.num, seed=a.seed, out=a.out), indent=1))
