"""The GPU path: core loss, a Lightning fit and a PPO smoke run; skipped without CUDA.

Everything moves with ``accelerator="gpu"`` and no code change: the feature map's tables and theta move
with the module, Lightning moves the TensorDict batch (trajectories, weights), the counts are computed
on the device. After ``fit`` Lightning returns the module to the CPU, so the learned reward feeds the
CPU PPO stage as it is.
"""

from __future__ import annotations

import math

import pytest
import torch

from reirl_torch.objectives import negative_dual, sharded_negative_dual

pytestmark = pytest.mark.cuda


def test_core_loss_on_gpu_matches_cpu():
    g = torch.Generator().manual_seed(0)
    counts, log_w = torch.rand(5000, 290, generator=g), torch.randn(5000, generator=g) * 0.1
    expert = counts[:10].mean(0)
    grads, values = [], []
    for device in ("cpu", "cuda"):
        theta = (torch.randn(290, generator=torch.Generator().manual_seed(1)) * 0.01).to(device).requires_grad_(True)
        loss = negative_dual(theta, expert.to(device), counts.to(device), log_w.to(device), 0.01)
        loss.backward()
        assert loss.device.type == device and theta.grad.device.type == device
        values.append(loss.item())
        grads.append(theta.grad.cpu())
        theta2 = theta.detach().clone().requires_grad_(True)  # the sharded form without a process group
        sharded_negative_dual(theta2, expert.to(device), counts.to(device), log_w.to(device), 0.01).backward()
        torch.testing.assert_close(theta2.grad.cpu(), grads[-1])
    assert values[0] == pytest.approx(values[1], rel=1e-5, abs=1e-6)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=1e-6)


def _fit(accelerator: str):
    from reirl_torch.lightning import REIRLDataModule, REIRLModule, fit_reward

    dm = REIRLDataModule(env="racetrack", num_demos=10, num_samples=100, num_envs=50)
    module = REIRLModule(env="racetrack", l2=1.0)  # smooth: float32 L-BFGS on CPU and GPU stays close
    return fit_reward(module, dm, max_epochs=3, seed=0, accelerator=accelerator, devices=1)


def test_fit_on_gpu_matches_cpu_and_feeds_ppo():
    cpu, gpu = _fit("cpu"), _fit("gpu")
    assert gpu.theta.device.type == "cpu"  # Lightning hands the module back on the CPU
    torch.testing.assert_close(gpu.theta.detach(), cpu.theta.detach(), rtol=1e-3, atol=1e-4)
    torch.testing.assert_close(gpu.loss.epsilon, cpu.loss.epsilon)

    from reirl_torch.ppo import recover_policy

    res = recover_policy("racetrack", gpu.reward(), total_frames=2_000, num_envs=20, horizon=50, seed=0,
                         minibatch_size=500, protocol_kwargs={"num_trials": 20})
    assert res.frames == 2_000 and math.isfinite(res.ppo_true_reward_per_step)
