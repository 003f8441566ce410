"""Batched torch ports of gymnasium's ``CartPole-v1`` and ``Pendulum-v1`` as TorchRL envs.

Why ports rather than ``torchrl.envs.GymEnv``: on this project's 2-core machines a single gymnasium env
steps ~2.5k steps/s through TorchRL, and gymnasium's vector envs spawn processes; the control benchmarks
(PPO experts, RE-IRL, GAIL, 5 seeds) need a few million steps. These ports step B envs at once in torch.
The dynamics, rewards, termination and initial-state distributions are gymnasium 1.x's, line for line;
``tests/test_control_envs.py`` checks them against gymnasium step by step. ``GymEnv("CartPole-v1")`` and
``GymEnv("Pendulum-v1")`` work with the same PPO code (``reirl_torch.ppo.train_ppo``) when exact
gymnasium is wanted.

* ``"cartpole"`` (:class:`CartPoleEnv`): observation ``(x, x_dot, theta, theta_dot)``, actions
  {0: push left, 1: push right} (``Categorical(2)``), reward +1 per step (also on the terminating step,
  as gymnasium), terminated when ``|x| > 2.4`` or ``|theta| > 12 deg``, truncated at 500 steps.
* ``"pendulum"`` (:class:`PendulumEnv`): observation ``(cos th, sin th, th_dot)``, action: torque in
  ``[-2, 2]`` (``Bounded``, shape ``[1]``), reward ``-(th^2 + 0.1 th_dot^2 + 0.001 u^2)`` with th
  normalized to ``[-pi, pi)``, never terminates, truncated at 200 steps.

Both write ``keys.STEP_COUNT`` (the time index t, 0 after reset). An action outside the action spec
(an index not in {0, 1}; a torque outside ``[-2, 2]`` or NaN) is an error, not clipped.

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("cartpole", batch_size=[8], seed=0)
    >>> td = env.rollout(5)
    >>> td["next", "observation"].shape, td["next", "reward"].shape
    (torch.Size([8, 5, 4]), torch.Size([8, 5, 1]))
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from reirl_torch import keys

__all__ = ["CartPoleEnv", "PendulumEnv"]


class _BatchedControlEnv(EnvBase):
    """Shared plumbing: batch ``[B]``, own generator, step counter, truncation at ``max_steps``."""

    batch_locked = True
    obs_dim: int
    default_max_steps: int

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 device: Any = "cpu") -> None:
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"{type(self).__name__}: batch_size must be [B] with B >= 1, got {tuple(batch_size)}.")
        max_steps = self.default_max_steps if max_steps is None else int(max_steps)
        if max_steps < 1:
            raise ValueError(f"{type(self).__name__}: max_steps must be >= 1, got {max_steps}.")
        super().__init__(batch_size=batch_size, device=device)
        self.max_steps = max_steps
        self._B = int(batch_size[0])
        self._rng = torch.Generator(device=torch.device(device))
        self.observation_spec = Composite(
            {
                keys.OBSERVATION: Unbounded(shape=(*batch_size, self.obs_dim), dtype=torch.float32, device=device),
                keys.STEP_COUNT: Unbounded(shape=batch_size, dtype=torch.int64, device=device),
            },
            shape=batch_size,
        )
        self.reward_spec = Unbounded(shape=(*batch_size, 1), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            {k: Categorical(2, shape=(*batch_size, 1), dtype=torch.bool, device=device)
             for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)},
            shape=batch_size,
        )
        self._physics = torch.zeros(self._B, self.obs_dim_physics, dtype=torch.float64)
        self._steps = torch.zeros(self._B, dtype=torch.int64)
        self._set_seed(seed)

    obs_dim_physics: int

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._rng.manual_seed(int(seed))

    # subclasses -------------------------------------------------------------------------------
    def _initial(self, n: int) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _observe(self, physics: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _dynamics(self, physics: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raise NotImplementedError  # pragma: no cover - abstract

    # EnvBase ----------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        fresh = self._initial(self._B)
        if mask is not None:  # partial reset: only the flagged envs restart, the others keep their state
            m = mask.reshape(self._B)
            self._physics = torch.where(m[:, None], fresh, self._physics)
            self._steps = torch.where(m, torch.zeros_like(self._steps), self._steps)
        else:
            self._physics = fresh
            self._steps = torch.zeros(self._B, dtype=torch.int64)
        false = torch.zeros(self._B, 1, dtype=torch.bool)
        return TensorDict(
            {
                keys.OBSERVATION: self._observe(self._physics),
                keys.STEP_COUNT: self._steps.clone(),
                keys.DONE: false.clone(),
                keys.TERMINATED: false.clone(),
                keys.TRUNCATED: false.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        physics, reward, terminated = self._dynamics(self._physics, action)
        self._physics = physics
        self._steps = self._steps + 1
        step = self._steps.clone()
        truncated = (step >= self.max_steps)[:, None] & ~terminated
        return TensorDict(
            {
                keys.OBSERVATION: self._observe(physics),
                keys.STEP_COUNT: step,
                keys.REWARD: reward.to(torch.float32)[:, None],
                keys.DONE: terminated | truncated,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )


class CartPoleEnv(_BatchedControlEnv):
    """gymnasium ``CartPole-v1`` (Barto, Sutton, Anderson 1983), batched in torch (float64 physics).

    Args:
        batch_size: ``[B]`` parallel envs.
        max_steps: truncation (default 500, as ``CartPole-v1``).
        seed: seed of the env's generator (initial states uniform in ``[-0.05, 0.05]^4``).

    Example:
        >>> env = CartPoleEnv(batch_size=[2], seed=0)
        >>> env.rollout(3)["next", "reward"].squeeze(-1).tolist()
        [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
    """

    obs_dim = 4
    obs_dim_physics = 4
    default_max_steps = 500
    gravity, masscart, masspole, length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02
    theta_threshold = 12 * 2 * math.pi / 360
    x_threshold = 2.4

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 device: Any = "cpu") -> None:
        super().__init__(batch_size, max_steps=max_steps, seed=seed, device=device)
        self.action_spec = Categorical(2, shape=self.batch_size, dtype=torch.int64, device=device)

    def _initial(self, n: int) -> torch.Tensor:
        return torch.rand(n, 4, generator=self._rng, dtype=torch.float64).mul_(0.1).sub_(0.05)

    def _observe(self, physics: torch.Tensor) -> torch.Tensor:
        return physics.to(torch.float32)

    def _dynamics(self, physics: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        a = action.reshape(self._B)
        if a.dtype.is_floating_point or ((a != 0) & (a != 1)).any():
            bad = a[(a != 0) & (a != 1)] if not a.dtype.is_floating_point else a
            raise ValueError(
                f"CartPoleEnv: actions must be integer indices in {{0, 1}} (Categorical(2)), got {a.dtype} "
                f"values {bad[:5].tolist()}; a one-hot policy must write the index (categorical_action_encoding)."
            )
        x, x_dot, th, th_dot = physics.unbind(-1)
        force = torch.where(a == 1, self.force_mag, -self.force_mag).to(torch.float64)
        cos, sin = torch.cos(th), torch.sin(th)
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        temp = (force + polemass_length * th_dot**2 * sin) / total_mass
        th_acc = (self.gravity * sin - cos * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * cos**2 / total_mass)
        )
        x_acc = temp - polemass_length * th_acc * cos / total_mass
        x = x + self.tau * x_dot
        x_dot = x_dot + self.tau * x_acc
        th = th + self.tau * th_dot
        th_dot = th_dot + self.tau * th_acc
        new = torch.stack([x, x_dot, th, th_dot], -1)
        terminated = ((x.abs() > self.x_threshold) | (th.abs() > self.theta_threshold))[:, None]
        return new, torch.ones(self._B, dtype=torch.float64), terminated


class PendulumEnv(_BatchedControlEnv):
    """gymnasium ``Pendulum-v1``, batched in torch (float64 physics).

    Args:
        batch_size: ``[B]`` parallel envs.
        max_steps: truncation (default 200, as ``Pendulum-v1``).
        seed: seed of the env's generator (initial angle uniform in ``[-pi, pi]``, speed in ``[-1, 1]``).

    Example:
        >>> env = PendulumEnv(batch_size=[2], seed=0)
        >>> td = env.rollout(3)
        >>> td["action"].shape, bool((td["next", "reward"] <= 0).all())
        (torch.Size([2, 3, 1]), True)
    """

    obs_dim = 3
    obs_dim_physics = 2
    default_max_steps = 200
    max_speed, max_torque, dt, g, m, l = 8.0, 2.0, 0.05, 10.0, 1.0, 1.0

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 device: Any = "cpu") -> None:
        super().__init__(batch_size, max_steps=max_steps, seed=seed, device=device)
        self.action_spec = Bounded(-self.max_torque, self.max_torque, shape=(*self.batch_size, 1),
                                   dtype=torch.float32, device=device)

    def _initial(self, n: int) -> torch.Tensor:
        u = torch.rand(n, 2, generator=self._rng, dtype=torch.float64)
        return torch.stack([u[:, 0] * 2 * math.pi - math.pi, u[:, 1] * 2 - 1], -1)

    def _observe(self, physics: torch.Tensor) -> torch.Tensor:
        th, th_dot = physics.unbind(-1)
        return torch.stack([torch.cos(th), torch.sin(th), th_dot], -1).to(torch.float32)

    def _dynamics(self, physics: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        u = action.reshape(self._B).to(torch.float64)
        bad = ~torch.isfinite(u) | (u.abs() > self.max_torque * (1 + 1e-6))
        if bad.any():
            raise ValueError(
                f"PendulumEnv: torques must be finite and in [-{self.max_torque}, {self.max_torque}] (the action "
                f"spec), got {u[bad][:5].tolist()}; bound the policy (TanhNormal) instead of clipping samples."
            )
        u = u.clamp(-self.max_torque, self.max_torque)
        th, th_dot = physics.unbind(-1)
        th_norm = ((th + math.pi) % (2 * math.pi)) - math.pi
        costs = th_norm**2 + 0.1 * th_dot**2 + 0.001 * u**2
        new_th_dot = th_dot + (3 * self.g / (2 * self.l) * torch.sin(th) + 3.0 / (self.m * self.l**2) * u) * self.dt
        new_th_dot = new_th_dot.clamp(-self.max_speed, self.max_speed)
        new_th = th + new_th_dot * self.dt
        terminated = torch.zeros(self._B, 1, dtype=torch.bool)
        return torch.stack([new_th, new_th_dot], -1), -costs, terminated


def shipped_expert(task: str) -> Any:
    """The shipped PPO expert of ``task`` (``reirl_torch/data/<task>_expert.pt``) as a deterministic policy
    writing ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB`` (``recipes/<task>/make_demos.py`` trains it)."""
    from pathlib import Path

    from tensordict.nn import TensorDictModuleBase

    from reirl_torch.ppo.evaluate import load_policy

    path = Path(__file__).resolve().parent.parent / "data" / f"{task}_expert.pt"
    actor, _ = load_policy(path, log_prob_key=keys.SAMPLING_LOG_PROB)

    class _Deterministic(TensorDictModuleBase):
        in_keys = list(actor.in_keys)
        out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]

        def __init__(self) -> None:
            super().__init__()
            self.actor = actor

        def forward(self, td: TensorDictBase) -> TensorDictBase:
            from torchrl.envs.utils import ExplorationType, set_exploration_type

            with set_exploration_type(ExplorationType.DETERMINISTIC):
                return self.actor(td)

    return _Deterministic()


def _register() -> None:
    import inspect

    from reirl_torch.envs import register

    takes_expert = "expert" in inspect.signature(register).parameters
    for name, cls in (("cartpole", CartPoleEnv), ("pendulum", PendulumEnv)):
        extra = {"expert": lambda _n=name, **_kw: shipped_expert(_n)} if takes_expert else {}
        register(name, cls, test_kwargs={"batch_size": [4]}, **extra)


_register()
