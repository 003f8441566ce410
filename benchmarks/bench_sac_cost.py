"""Benchmark: what one SAC gradient step costs on this machine's CPU, and so what a SAC recovery stage would cost.

Why it is here: a TorchRL SAC stage is an option the continuous-control protocol welcomes, for sample efficiency.
SAC's usual MuJoCo settings (SB3, CleanRL, rl-baselines3-zoo) do one gradient step per env step with an actor and
two Q-networks of [256, 256] ReLU units on minibatches of 256, so its cost is set by the update, not by the env.
This measures that update with the usual networks for Hopper-v5's sizes (11 observations, 3 actions), one thread:

* **torchrl**: ``torchrl.objectives.SACLoss`` (two Q-nets, learned alpha, target entropy -3) on a TanhNormal actor,
  one Adam step on the sum of its three losses and a ``SoftUpdate`` of the target nets;
* **plain**: the same networks and losses written out in plain torch (the lower bound without TorchRL's overhead).

It prints ms per update and the hours that 1M updates (1M env steps at one update per step) take, and writes
``benchmarks/sac_cost.json``. Numbers move with the machine's load; run it on an idle machine.

Run: ``PYTHONPATH=. python benchmarks/bench_sac_cost.py [--updates 200]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

OBS, ACT, BATCH, WIDTH = 11, 3, 256, 256


def _mlp(i: int, o: int) -> nn.Module:
    return nn.Sequential(nn.Linear(i, WIDTH), nn.ReLU(), nn.Linear(WIDTH, WIDTH), nn.ReLU(), nn.Linear(WIDTH, o))


def _batch(g: torch.Generator) -> dict[str, torch.Tensor]:
    return {"obs": torch.randn(BATCH, OBS, generator=g), "action": torch.rand(BATCH, ACT, generator=g) * 2 - 1,
            "next_obs": torch.randn(BATCH, OBS, generator=g), "reward": torch.randn(BATCH, 1, generator=g)}


def _ms_per_call(step: Any, updates: int) -> float:
    """ms per call of ``step()`` over ``updates`` calls, after 10 warm-up calls."""
    for _ in range(10):
        step()
    t0 = time.perf_counter()
    for _ in range(updates):
        step()
    return (time.perf_counter() - t0) / updates * 1e3


def torchrl_ms_per_update(updates: int) -> float:
    """ms per update of TorchRL's ``SACLoss`` + Adam + ``SoftUpdate``."""
    from tensordict import TensorDict
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import SACLoss, SoftUpdate

    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(_mlp(OBS, 2 * ACT), NormalParamExtractor()), ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -torch.ones(ACT), "high": torch.ones(ACT)})
    qnet = ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[WIDTH, WIDTH], activation_class=nn.ReLU),
                         in_keys=["observation", "action"])  # torchrl's MLP concatenates its inputs
    loss = SACLoss(actor, qnet, num_qvalue_nets=2, target_entropy=-float(ACT))
    loss.make_value_estimator(gamma=0.99)
    target = SoftUpdate(loss, tau=0.005)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    g = torch.Generator().manual_seed(0)

    def td() -> TensorDict:
        b = _batch(g)
        return TensorDict({"observation": b["obs"], "action": b["action"],
                           "next": {"observation": b["next_obs"], "reward": b["reward"],
                                    "done": torch.zeros(BATCH, 1, dtype=torch.bool),
                                    "terminated": torch.zeros(BATCH, 1, dtype=torch.bool)}}, batch_size=[BATCH])

    def step() -> None:
        out = loss(td())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        optim.zero_grad()
        total.backward()
        optim.step()
        target.step()

    return _ms_per_call(step, updates)


def plain_ms_per_update(updates: int) -> float:
    """ms per update of the same actor, two Q-nets and target Q-nets in plain torch."""
    actor, q1, q2 = _mlp(OBS, 2 * ACT), _mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1)
    t1, t2 = _mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1)
    t1.load_state_dict(q1.state_dict())
    t2.load_state_dict(q2.state_dict())
    log_alpha = torch.zeros((), requires_grad=True)
    optim = torch.optim.Adam([*actor.parameters(), *q1.parameters(), *q2.parameters(), log_alpha], lr=3e-4)
    g = torch.Generator().manual_seed(0)

    def sample(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_scale = actor(obs).chunk(2, -1)
        d = torch.distributions.Normal(loc, log_scale.clamp(-5, 2).exp())
        u = d.rsample()
        a = torch.tanh(u)
        return a, d.log_prob(u).sum(-1) - torch.log1p(-a.pow(2) + 1e-6).sum(-1)

    def step() -> None:
        b = _batch(g)
        alpha = log_alpha.exp()
        with torch.no_grad():
            a2, lp2 = sample(b["next_obs"])
            x2 = torch.cat([b["next_obs"], a2], -1)
            y = b["reward"] + 0.99 * (torch.min(t1(x2), t2(x2)) - alpha * lp2.unsqueeze(-1))
        x = torch.cat([b["obs"], b["action"]], -1)
        loss_q = (q1(x) - y).pow(2).mean() + (q2(x) - y).pow(2).mean()
        a, lp = sample(b["obs"])
        xa = torch.cat([b["obs"], a], -1)
        loss_pi = (alpha.detach() * lp - torch.min(q1(xa), q2(xa)).squeeze(-1)).mean()
        loss_alpha = -(log_alpha * (lp.detach() - ACT)).mean()
        optim.zero_grad()
        (loss_q + loss_pi + loss_alpha).backward()
        optim.step()
        with torch.no_grad():
            for t, q in ((t1, q1), (t2, q2)):
                for pt, pq in zip(t.parameters(), q.parameters()):
                    pt.lerp_(pq, 0.005)

    return _ms_per_call(step, updates)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=200)
    args = ap.parse_args(argv)
    if args.updates < 1:
        raise SystemExit(f"bench_sac_cost: --updates must be >= 1, got {args.updates}")
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rec = {"updates": args.updates, "threads": 1, "batch": BATCH, "width": WIDTH, "obs": OBS, "action": ACT,
           "torchrl_ms_per_update": round(torchrl_ms_per_update(args.updates), 2),
           "plain_ms_per_update": round(plain_ms_per_update(args.updates), 2)}
    for k in ("torchrl", "plain"):
        rec[f"{k}_hours_per_1m_updates"] = round(rec[f"{k}_ms_per_update"] * 1e6 / 1e3 / 3600, 2)
    print(json.dumps(rec, indent=1))
    (Path(__file__).resolve().parent / "sac_cost.json").write_text(json.dumps(rec, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
