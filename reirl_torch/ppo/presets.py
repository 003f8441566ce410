"""The PPO settings of ``reirl recover`` per built-in env (:data:`RECOVERY_PRESETS`), with the reasons and the
dates they were declared.

Example:
    >>> RECOVERY_PRESETS["hopper"]["obs_norm"]
    'running'
"""

from __future__ import annotations

from typing import Any

__all__ = ["RECOVERY_PRESETS", "MUJOCO_NORMALIZATION"]

_PLANNER_COMPARISON = dict(total_frames=2_000_000, num_envs=500, horizon=50, num_epochs=4, minibatch_size=4096,
                           lr=1e-3, entropy_coeff=0.01, standardize="none", normalize_reward=True)

MUJOCO_NORMALIZATION: dict[str, Any] = dict(obs_norm="running", reward_norm="return", loss_critic_type="l2")
"""What the MuJoCo presets add to the usual MuJoCo PPO settings: running observation statistics, the reward divided
by the running std of the discounted return, an MSE value loss (as CleanRL's and SB3's MuJoCo PPO). Chosen on
2026-12-23 from ``benchmarks/bench_ppo_mujoco.py`` (PPO on the true reward from scratch, 250k steps: Hopper 1159 +- 262
against 596 +- 67 without it on 3 of 3 seeds, HalfCheetah 1643 against 1296 on seed 0), declared before its 1M-step
validation; the reproductions that ran before it keep their settings (``reirl_torch.reproduce.control.PINNED_PPO``).
A warm-started actor keeps the input statistics it was trained with (``obs_norm`` falls back to ``"first_batch"``)."""

_MUJOCO_PPO = dict(total_frames=1_000_000, num_envs=16, frames_per_batch=2048, num_epochs=10, minibatch_size=128,
                   lr=3e-4, gamma=0.99, lmbda=0.95, entropy_coeff=0.0, standardize="scale", **MUJOCO_NORMALIZATION)

RECOVERY_PRESETS: dict[str, dict[str, Any]] = {
    "cartpole": dict(total_frames=100_000, num_envs=8, frames_per_batch=256, num_epochs=20, minibatch_size=256,
                     lr=1e-3, gamma=0.98, lmbda=0.8, entropy_coeff=0.0, standardize="scale"),
    "pendulum": dict(total_frames=400_000, num_envs=32, frames_per_batch=4096, num_epochs=5, minibatch_size=512,
                     lr=1e-3, gamma=0.95, lmbda=0.95, entropy_coeff=0.0, standardize="center"),
    "hopper": dict(_MUJOCO_PPO),
    "halfcheetah": dict(_MUJOCO_PPO),
    **{name: dict(_PLANNER_COMPARISON) for name in ("racetrack", "racetrack_long", "gridworld")},
}
"""PPO settings of ``reirl recover`` per built-in env (:func:`recover_and_evaluate` arguments: ``num_envs``,
``horizon``, ``normalize_reward`` and any :func:`train_ppo` argument).
The tabular tasks (racetrack, racetrack_long, gridworld) share :func:`recover_policy`'s defaults, the
settings of ``benchmarks/bench_ppo.py`` (declared there before its runs: 500 envs x 50 steps per batch, 4
epochs of 4096, lr 1e-3, entropy 0.01, the reward scaled to unit largest weight, gamma the model's);
the gridworld runs them as they are, not retuned. The continuous envs' settings were declared before the
control benchmarks;
the same settings train the experts on the true reward in ``recipes/<task>/make_demos.py``). Pendulum:
gamma 0.95 (a 20-step effective horizon; the swing-up is short) and a higher lr are the usual PPO
settings for it. CartPole: rl-baselines3-zoo's tuned PPO for CartPole-v1 (8 envs x 32 steps, 20 epochs,
gamma 0.98, lambda 0.8, lr 1e-3 annealed), chosen on 2026-12-18 by a rule declared before the runs, on
the true reward and seeds 100-104 (``benchmarks/bench_control_ppo_calibration.py``): the earlier
standard defaults (16 envs, 2048 frames per batch, 10 epochs of 256, gamma 0.99, lambda 0.95, lr 3e-4)
ended at 0.44 / 0.47 / 0.38 of the expert on 3 of 5 evaluation seeds on the true reward itself; they
trained the shipped CartPole expert and stay in ``reirl_torch.reproduce.control.EXPERT_PPO``. CartPole
never centres its reward (it terminates).
Hopper and HalfCheetah (gymnasium ``Hopper-v5`` / ``HalfCheetah-v5``, ``reirl_torch.envs.locomotion``): the
usual MuJoCo PPO settings (lr 3e-4, 2048 frames per batch, 10 epochs, gamma 0.99, lambda 0.95) with minibatches
of 128 instead of 64 (half the update cost on 2 cores) and 16 envs, plus :data:`MUJOCO_NORMALIZATION`; 1M frames
is the standard MuJoCo PPO budget. The learned reward is only ever scaled (Hopper terminates when it falls)."""
