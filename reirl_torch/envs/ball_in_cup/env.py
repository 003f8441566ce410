"""Step-wise TorchRL ball-in-a-cup env (:class:`BallInCupEnv`, a ``MujocoEnv`` subclass)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import mujoco
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Binary, Composite, Unbounded
from torchrl.envs.custom.mujoco.base import MujocoEnv

from reirl_torch import keys
from reirl_torch.validation import check_continuous_action
from reirl_torch.envs.ball_in_cup.model import CONTACT, FRAME_SKIP, HORIZON, XML_PATH, in_cup

__all__ = ["BallInCupEnv"]


class BallInCupEnv(MujocoEnv):
    """Step-wise ball-in-a-cup (100 Hz actions = cup accelerations in m/s^2, 2 s episodes).

    Keys: ``observation`` ``[12]`` float32 (:data:`OBSERVATION_NAMES`), ``step_count`` long scalar
    (0 at the first step), ``action`` ``[3]``; after a step ``("next", ...)`` adds ``reward`` (1 while the
    ball is in the cup, the paper's proxy), ``contact`` and the done flags (``truncated`` at ``HORIZON``).

    Args:
        seed: seeds the reset noise (the random horizontal ball velocity at reset).
        reset_noise_scale: half-width [m/s] of the uniform initial ball velocity in x and y.
        max_episode_steps: truncation horizon in env steps.
        **kwargs: forwarded to :class:`~torchrl.envs.custom.mujoco.MujocoEnv` (``backend`` must be "mujoco").

    Example:
        >>> env = BallInCupEnv(seed=0)
        >>> td = env.rollout(5)
        >>> td["step_count"][0].tolist(), td["next", "observation"].shape  # batch [num_envs=1, T]
        ([0, 1, 2, 3, 4], torch.Size([1, 5, 12]))
    """

    DEFAULT_BACKEND: ClassVar[str] = "mujoco"
    XML_PATH: ClassVar[Path] = XML_PATH
    FRAME_SKIP: ClassVar[int] = FRAME_SKIP
    RESET_NOISE_SCALE: ClassVar[float] = 0.05

    def __init__(
        self,
        *,
        seed: int | None = None,
        reset_noise_scale: float | None = None,
        max_episode_steps: int = HORIZON,
        **kwargs,
    ) -> None:
        backend = kwargs.pop("backend", "mujoco")
        if backend != "mujoco":
            raise ValueError(f"BallInCupEnv supports backend='mujoco' only, got backend={backend!r}.")
        if int(kwargs.get("num_envs", 1)) != 1:
            raise ValueError(
                f"BallInCupEnv is single-env (num_envs={kwargs['num_envs']}); batch open-loop movements with "
                "BallInCupSimulator, or wrap BallInCupEnv in torchrl.envs.SerialEnv."
            )
        kwargs.setdefault("patch_xml", False)
        super().__init__(
            backend="mujoco",
            seed=seed,
            reset_noise_scale=reset_noise_scale,
            max_episode_steps=max_episode_steps,
            **kwargs,
        )
        m = self._backend.mj_model
        self._sensor_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ball_cup_contact")])

    # -- specs / observations ------------------------------------------------------------------------
    def _make_obs_spec(self) -> Composite:
        n = self.num_envs
        return Composite(
            {
                keys.OBSERVATION: Unbounded(shape=(n, 12), dtype=self.dtype, device=self.device),
                keys.STEP_COUNT: Unbounded(shape=(n,), dtype=torch.long, device=self.device),
                CONTACT: Binary(n=1, shape=(n, 1), dtype=torch.bool, device=self.device),
            },
            shape=(n,),
            device=self.device,
        )

    def _make_obs(self, state: TensorDictBase) -> torch.Tensor:
        q = state["qpos"].to(self.dtype)
        v = state["qvel"].to(self.dtype)
        return torch.cat([q[..., 0:3], v[..., 0:3], q[..., 3:6], v[..., 3:6]], dim=-1)

    def _build_obs_dict(self, state: TensorDictBase) -> dict[str, torch.Tensor]:
        out = super()._build_obs_dict(state)
        out[keys.STEP_COUNT] = self._step_count.clone()
        out[CONTACT] = getattr(self, "_contact", torch.zeros(self.num_envs, 1, dtype=torch.bool))
        return out

    # -- reset ---------------------------------------------------------------------------------------
    def _sample_initial_state(self, n: int, tensordict: TensorDictBase | None = None):
        qpos = self._backend.qpos0.unsqueeze(0).expand(n, -1).clone()
        qvel = torch.zeros(n, self._backend.nv, dtype=qpos.dtype)
        if self.reset_noise_scale > 0:
            qvel[:, 3:5] = torch.empty(n, 2).uniform_(
                -self.reset_noise_scale, self.reset_noise_scale, generator=self.rng
            )
        return qpos, qvel

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs):
        d = self._backend._d
        d.act[:] = 0.0  # the integrator state (cup velocity reference) restarts at rest
        self._contact = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        return super()._reset(tensordict, **kwargs)

    # -- step ----------------------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = check_continuous_action(tensordict.get(keys.ACTION, None), key=keys.ACTION).to(self.dtype)
        b = self._backend
        lo, hi = b.actuator_lo, b.actuator_hi
        ctrl = torch.minimum(torch.maximum(action, lo), hi)
        b._d.ctrl[:] = ctrl.detach().cpu().double().numpy()[0]
        contact = False
        for _ in range(self.frame_skip):
            mujoco.mj_step(b._m, b._d)
            contact = contact or bool(b._d.sensordata[self._sensor_adr] > 0)
        self._contact = torch.tensor([[contact]], dtype=torch.bool, device=self.device)
        self._step_count += 1
        next_state = self._state_td()
        obs = self._build_obs_dict(next_state)
        reward = in_cup(obs[keys.OBSERVATION]).to(self.dtype).unsqueeze(-1)
        terminated = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        truncated = (self._step_count >= self.max_episode_steps).unsqueeze(-1)
        return TensorDict(
            {
                **obs,
                keys.REWARD: reward,
                keys.DONE: terminated | truncated,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
            batch_size=(self.num_envs,),
            device=self.device,
        )

    def _compute_reward(self, state, action, next_state) -> torch.Tensor:  # unused: _step is overridden
        return in_cup(self._make_obs(next_state)).to(self.dtype).unsqueeze(-1)

    def _compute_done(self, state, next_state) -> torch.Tensor:
        return torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
