"""The long-horizon trap, measured: ln w = sum_t ln U - ln pi spreads as T grows, and the ESS collapses.

pi is a TanhNormal actor on Pendulum's torque box [-2, 2] (state-independent loc 0, scale ``--scale``,
the shape of a fresh PPO actor), U is uniform on the box (ln U = -ln 4 per step). For each horizon T
this script collects N trajectories under pi and reports the spread (max - min, and std) of ln w and
the Kish ESS of the weights w (theta = 0, i.e. the weights of ln Z(0)), over ``--seeds`` seeds.

    PYTHONPATH=$PWD python benchmarks/bench_importance_weights.py [--env gym:Pendulum-v1] [--n 100]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal

from reirl_torch import keys
from reirl_torch.collection import collect_episodes
from reirl_torch.envs import make
from reirl_torch.objectives.functional import effective_sample_size
from reirl_torch.policies import UniformActionPolicy


class _ConstantNormal(nn.Module):
    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = scale

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shape = (*observation.shape[:-1], 1)
        return torch.zeros(shape), torch.full(shape, self.scale)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="gym:Pendulum-v1")
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--horizons", default="10,50,200")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=3)
    a = p.parse_args()
    spec = make(a.env, batch_size=[1]).action_spec
    low, high = spec.space.low.reshape(-1), spec.space.high.reshape(-1)
    actor = ProbabilisticActor(
        TensorDictModule(_ConstantNormal(a.scale), in_keys=[keys.OBSERVATION], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high, "tanh_loc": False},
        return_log_prob=True, log_prob_key=keys.SAMPLING_LOG_PROB, spec=spec,
    )
    U = UniformActionPolicy(spec, batch_dims=1)
    rows = []
    for T in (int(t) for t in a.horizons.split(",")):
        spreads, stds, ess = [], [], []
        for seed in range(a.seeds):
            traj = collect_episodes(lambda: make(a.env, batch_size=[min(a.n, 16)]), actor, a.n, T, baseline=U, seed=seed)
            lw = traj.log_importance_weights().double()
            spreads.append(float(lw.max() - lw.min()))
            stds.append(float(lw.std()))
            ess.append(float(effective_sample_size(lw)))
        rows.append({
            "T": T, "N": a.n,
            "ln_w_spread_mean": statistics.mean(spreads), "ln_w_std_mean": statistics.mean(stds),
            "ess_mean": statistics.mean(ess), "ess_std": statistics.stdev(ess) if len(ess) > 1 else 0.0,
            "ess_fraction_mean": statistics.mean(ess) / a.n,
        })
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in rows[-1].items()}))
    print(f"# ln U per step = {U.log_density:.4f} (= -ln {math.exp(-U.log_density):.3g}); pi = TanhNormal(0, {a.scale})")


if __name__ == "__main__":
    main()
