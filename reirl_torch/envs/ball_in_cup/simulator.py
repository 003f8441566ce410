"""Batched open-loop ball-in-a-cup rollouts over ``mujoco.rollout`` (:class:`BallInCupSimulator`)."""

from __future__ import annotations

import threading

import mujoco
import mujoco.rollout
import numpy as np
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.validation import check_rollout_actions
from reirl_torch.envs.ball_in_cup.model import CONTACT, FRAME_SKIP, HORIZON, in_cup, load_model  # noqa: F401 (HORIZON: doctest)

__all__ = ["BallInCupSimulator"]


class BallInCupSimulator:
    """Batched open-loop rollouts over ``mujoco.rollout`` (persistent thread pool).

    Args:
        nthread: threads of the persistent pool (2 on the reference machine).

    Example:
        >>> sim = BallInCupSimulator()
        >>> td = sim.rollout(torch.zeros(3, HORIZON, 3))
        >>> td["next", "reward"].shape
        torch.Size([3, 200, 1])
    """

    _lock = threading.Lock()

    def __init__(self, nthread: int = 2) -> None:
        self.model = load_model()
        self.nthread = int(nthread)
        self._datas = [mujoco.MjData(self.model) for _ in range(max(1, self.nthread))]
        self._pool = mujoco.rollout.Rollout(nthread=self.nthread)
        m = self.model
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(m, self._spec)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        # qpos/qvel/act offsets inside the full-physics state vector: time, qpos, qvel, act, ...
        self._iq = 1
        self._iv = 1 + m.nq
        self._ia = 1 + m.nq + m.nv
        # nominal start, rounded through float32 like BallInCupEnv's reset
        self.qpos0 = torch.as_tensor(d.qpos.copy(), dtype=torch.float32)
        self._sensor_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ball_cup_contact")])
        self._nsensordata = int(m.nsensordata)

    def close(self) -> None:
        """Shut the thread pool down."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def initial_state(
        self, batch: int, ball_velocity: torch.Tensor | None = None, qpos: torch.Tensor | None = None
    ) -> np.ndarray:
        """``[B, nstate]`` full-physics initial states: ball at rest below the cup unless overridden.

        Args:
            batch: B.
            ball_velocity: optional ``[B, 3]`` (or ``[3]``) initial ball velocity.
            qpos: optional ``[B, nq]`` initial positions (float32 values, as BallInCupEnv uses).
        """
        for name, value in (("ball_velocity", ball_velocity), ("qpos", qpos)):
            if value is not None and not bool(torch.isfinite(torch.as_tensor(value, dtype=torch.float64)).all()):
                raise ValueError(f"initial_state: {name} has NaN/inf entries, got {value}; give finite values.")
        m = self.model
        s = np.zeros((batch, self.nstate))
        q = self.qpos0 if qpos is None else qpos.to(torch.float32)
        s[:, self._iq : self._iq + m.nq] = q.double().numpy()
        if ball_velocity is not None:
            bv = ball_velocity.to(torch.float32).double().expand(batch, 3).numpy()
            s[:, self._iv + 3 : self._iv + 6] = bv
        return s

    def rollout(
        self,
        actions: torch.Tensor,
        initial_state: np.ndarray | None = None,
    ) -> TensorDict:
        """Simulate ``[B, T, 3]`` actions (cup accelerations, one per 10 ms step) open loop.

        Args:
            actions: ``[B, T, 3]`` commanded accelerations (clamped to the actuators' +-40 m/s^2).
            initial_state: optional ``[B, nstate]`` from :meth:`initial_state` (default: nominal start).

        Returns:
            ``[B, T]`` tensordict with the keys of :class:`BallInCupEnv`: ``observation``, ``action``
            (float32), ``step_count``, ``done``/``terminated``/``truncated`` (all False at the root) and
            ``next``: ``observation``, ``step_count``, ``reward`` (in-cup indicator), ``contact``, done flags.
        """
        check_rollout_actions(actions)  # before MuJoCo sees anything: B = 0 would crash it
        B, T, _ = actions.shape
        act32 = actions.to(torch.float32).clamp(-40.0, 40.0)
        ctrl = np.repeat(act32.double().numpy(), FRAME_SKIP, axis=1)  # [B, T*FS, 3]
        s0 = self.initial_state(B) if initial_state is None else np.asarray(initial_state, dtype=np.float64)
        if s0.shape != (B, self.nstate):
            raise ValueError(f"initial_state must be [B={B}, nstate={self.nstate}], got {s0.shape}.")
        if not np.isfinite(s0).all():  # MuJoCo would only warn and simulate NaN
            row = int(np.argwhere(~np.isfinite(s0))[0, 0])
            raise ValueError(f"initial_state row {row} has NaN/inf entries; give finite positions and velocities "
                             "(e.g. from initial_state(B) with finite ball_velocity / qpos).")
        shape = (B, T * FRAME_SKIP)
        if getattr(self, "_buf_shape", None) != shape:  # reuse output buffers (page faults cost ~10%)
            self._buf_shape = shape
            self._state_buf = np.empty((*shape, self.nstate))
            self._sens_buf = np.empty((*shape, self._nsensordata))
        state, sens = self._state_buf, self._sens_buf
        with self._lock:
            self._pool.rollout(
                [self.model] * B,
                self._datas,
                np.ascontiguousarray(s0),
                np.ascontiguousarray(ctrl),
                nstep=T * FRAME_SKIP,
                state=state,
                sensordata=sens,
                skip_checks=True,
            )
        return self._to_tensordict(s0, state, sens, act32)

    def _to_tensordict(self, s0: np.ndarray, state: np.ndarray, sens: np.ndarray, act32: torch.Tensor) -> TensorDict:
        B, T = act32.shape[:2]
        m = self.model
        st = torch.from_numpy(state[:, FRAME_SKIP - 1 :: FRAME_SKIP])  # state after each env step [B, T, ns]

        def obs_of(x: torch.Tensor) -> torch.Tensor:
            q = x[..., self._iq : self._iq + m.nq]
            v = x[..., self._iv : self._iv + m.nv]
            return torch.cat([q[..., 0:3], v[..., 0:3], q[..., 3:6], v[..., 3:6]], dim=-1).to(torch.float32)

        next_obs = obs_of(st)
        obs0 = obs_of(torch.from_numpy(s0)).unsqueeze(1)
        obs = torch.cat([obs0, next_obs[:, :-1]], dim=1)
        contact = torch.from_numpy(sens[..., self._sensor_adr].reshape(B, T, FRAME_SKIP) > 0).any(-1, keepdim=True)
        steps = torch.arange(T, dtype=torch.long).expand(B, T)
        false = torch.zeros(B, T, 1, dtype=torch.bool)
        truncated = (steps + 1 >= T).unsqueeze(-1)
        return TensorDict(
            {
                keys.OBSERVATION: obs,
                keys.STEP_COUNT: steps.clone(),
                CONTACT: torch.cat([false[:, :1], contact[:, :-1]], dim=1),
                keys.ACTION: act32,
                keys.DONE: false.clone(),
                keys.TERMINATED: false.clone(),
                keys.TRUNCATED: false.clone(),
                keys.NEXT: {
                    keys.OBSERVATION: next_obs,
                    keys.STEP_COUNT: steps + 1,
                    CONTACT: contact,
                    keys.REWARD: in_cup(next_obs).to(torch.float32).unsqueeze(-1),
                    keys.DONE: truncated.clone(),
                    keys.TERMINATED: false.clone(),
                    keys.TRUNCATED: truncated,
                },
            },
            batch_size=[B, T],
        )
