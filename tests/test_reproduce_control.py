"""The control harness's pieces on the shipped CartPole/Pendulum demonstrations (seconds)."""

from __future__ import annotations

import pytest
import torch

from reirl_torch import keys
from reirl_torch.reproduce import control


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_shipped_demos_and_expert(task):
    demos = control.load_demos(task)
    assert len(demos) == 20
    rets = control.trajectory_returns(demos)
    from reirl_torch.ppo import load_policy

    _, config = load_policy(control.DATA / f"{task}_expert.pt")
    assert config.env == task
    # the expert is far better than the uniform policy on its own demonstrations
    samples = control.uniform_samples(task, 20, seed=0)
    assert rets.mean() > control.trajectory_returns(samples).mean() + (100 if task == "cartpole" else 300)
    # a subset drawn by seed is reproducible and differs across seeds
    a, b, c = (control.load_demos(task, 10, seed=s) for s in (1, 1, 2))
    assert torch.equal(a.td[keys.ACTION], b.td[keys.ACTION]) and not torch.equal(a.td[keys.ACTION], c.td[keys.ACTION])


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_reirl_reward_ranks_expert_above_uniform(task):
    demos = control.load_demos(task, 10, seed=0)
    samples = control.uniform_samples(task, control.TASKS[task]["num_samples"], seed=1)
    assert torch.equal(samples.log_importance_weights(), torch.zeros(len(samples)))  # pi = U
    reward, info = control.fit_reward(task, demos, samples)
    held_out = control.uniform_samples(task, 50, seed=2)
    fm = control.feature_map(task)
    g = control.TASKS[task]["gamma_counts"]
    learned = lambda t: t.feature_counts(fm, g).to(torch.float64) @ reward.theta.to(torch.float64)  # noqa: E731
    assert learned(control.load_demos(task, 10, seed=5)).mean() > learned(held_out).mean()
    assert info["converged"] or info["negative_dual"] < 0


def test_summary_and_steps_to():
    curve = [{"env_steps": 10, "normalized": 0.2}, {"env_steps": 20, "normalized": 0.95}]
    assert control.steps_to(curve, 0.9) == 20 and control.steps_to(curve, 0.99) is None
    recs = [{"task": "t", "method": "reirl", "seed": s, "final": f, "curve": curve, "env_steps": 20}
            for s, f in ((0, 0.9), (1, 1.0))]
    (s,) = control.summarize(recs)
    assert s["final_mean"] == pytest.approx(0.95) and s["seeds_reaching_0.9"] == 2


def test_recover_finds_the_shipped_experts_and_checkpoints():
    from pathlib import Path

    from reirl_torch.ppo.recover import _expert_policy_path

    for task in ("cartpole", "pendulum"):
        assert _expert_policy_path(task).is_file()
        assert (Path(__file__).resolve().parent.parent / "checkpoints" / f"{task}.ckpt").is_file()


@pytest.mark.parametrize("task", ["cartpole", "pendulum"])
def test_shipped_checkpoint_rebuilds_the_recipe_reward(task):
    from pathlib import Path

    from reirl_torch.lightning import REIRLModule

    ckpt = Path(__file__).resolve().parent.parent / "checkpoints" / f"{task}.ckpt"
    module = REIRLModule.load_from_checkpoint(ckpt, map_location="cpu")
    assert module.hparams.env == task
    reward = module.reward()
    assert reward.theta.shape == (15,) and torch.isfinite(reward.theta).all()
    # the fitted reward prefers the expert's steps to the uniform policy's (per step, on average)
    demos, samples = control.load_demos(task, 5, seed=0), control.uniform_samples(task, 20, seed=3)
    per_step = lambda t: (reward.reward(t.td) * t.mask).sum() / t.mask.sum()  # noqa: E731
    assert per_step(demos) > per_step(samples)
