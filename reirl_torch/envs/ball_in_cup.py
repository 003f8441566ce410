"""Ball-in-a-cup in MuJoCo (paper section 5.3): a step-wise TorchRL env and a batched open-loop path.

The model (``assets/ball_in_cup.xml``) is 3D: a cup translating in x, y, z whose action is the commanded
Cartesian cup acceleration (integrator-dyntype actuators tracked by a stiff velocity servo), a ball on a
string (spatial tendon, one-sided 0.40 m length limit), 2 ms physics step, ``implicitfast``.

Time grid: the agent acts at 100 Hz (``FRAME_SKIP = 5`` physics steps of 2 ms per env step, the action held
constant), so a 2 s episode is ``HORIZON = 200`` steps. Observations, features and the in-cup test live on
this 10 ms grid; ball-cup contacts are recorded on every 2 ms substep (``("next", "contact")`` is True when
any substep of the env step had a ball-cup contact).

Two ways to simulate, with the same tensordict keys:

* :class:`BallInCupEnv` (a :class:`torchrl.envs.custom.mujoco.MujocoEnv`, ``backend="mujoco"``) for step-wise
  use; its initial state is the ball hanging at rest below the cup plus a small random horizontal ball
  velocity (``reset_noise_scale`` m/s, uniform) drawn from the env seed.
* :class:`BallInCupSimulator`: batched open-loop rollouts over ``mujoco.rollout`` with a persistent 2-thread
  pool, for parameterized movement policies (:class:`MovementPrimitive`: Gaussian-basis acceleration
  trajectories that bring the cup to rest). It returns a ``[B, T]`` tensordict with the env's keys.

Example:
    >>> import torch
    >>> from reirl_torch.envs.ball_in_cup import BallInCupSimulator, MovementPrimitive
    >>> sim, mp = BallInCupSimulator(), MovementPrimitive()
    >>> td = sim.rollout(mp.accelerations(torch.zeros(2, mp.num_params)))
    >>> td.batch_size, td["observation"].shape
    (torch.Size([2, 200]), torch.Size([2, 200, 12]))
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import ClassVar

import mujoco
import mujoco.rollout
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Binary, Composite, Unbounded
from torchrl.envs.custom.mujoco.base import MujocoEnv

from reirl_torch import keys

__all__ = [
    "XML_PATH",
    "TIMESTEP",
    "FRAME_SKIP",
    "CONTROL_DT",
    "HORIZON",
    "CUP_INNER_RADIUS",
    "CUP_DEPTH",
    "BALL_RADIUS",
    "OBSERVATION_NAMES",
    "BallInCupEnv",
    "BallInCupSimulator",
    "MovementPrimitive",
    "in_cup",
    "trajectory_outcome",
    "shaped_objective",
    "FEATURE_NAMES",
    "ball_in_cup_features",
    "BallInCupFeatures",
]

XML_PATH = Path(__file__).parent / "assets" / "ball_in_cup.xml"
TIMESTEP = 0.002
"""Physics step [s]."""
FRAME_SKIP = 5
"""Physics steps per env step (action held constant)."""
CONTROL_DT = TIMESTEP * FRAME_SKIP
"""Env step [s] = 10 ms (100 Hz)."""
HORIZON = 200
"""Env steps of an episode (2 s)."""
CUP_INNER_RADIUS = 0.04
CUP_DEPTH = 0.08
"""Rim height above the cup body origin (the centre of the inner bottom surface)."""
BALL_RADIUS = 0.02
SUCCESS_STEPS = 20
"""A catch = ball in the cup on every one of the last 20 env steps (0.2 s)."""
OBSERVATION_NAMES = [
    "cup_x", "cup_y", "cup_z", "cup_vx", "cup_vy", "cup_vz",
    "ball_x", "ball_y", "ball_z", "ball_vx", "ball_vy", "ball_vz",
]  # fmt: skip
"""Layout of ``keys.OBSERVATION`` (world frame; the cup starts at the origin)."""
CONTACT = "contact"
"""Per-step bool ``[..., 1]`` under ``"next"``: a ball-cup contact on any physics substep of the step."""


def in_cup(observation: torch.Tensor) -> torch.Tensor:
    """Ball centre inside the cup: within the inner radius of the cup axis, between bottom and rim.

    Args:
        observation: ``[..., 12]`` (layout :data:`OBSERVATION_NAMES`).

    Returns:
        Bool ``[...]``.
    """
    r = observation[..., 6:9] - observation[..., 0:3]
    rxy = torch.linalg.vector_norm(r[..., :2], dim=-1)
    return (rxy < CUP_INNER_RADIUS) & (r[..., 2] > 0.0) & (r[..., 2] < CUP_DEPTH)


def _load_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(XML_PATH))


# ----------------------------------------------------------------------------------------------------
# Step-wise TorchRL env
# ----------------------------------------------------------------------------------------------------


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
        >>> td["step_count"].tolist(), td["next", "observation"].shape
        ([0, 1, 2, 3, 4], torch.Size([5, 12]))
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
        action = tensordict[keys.ACTION].to(self.dtype)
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


# ----------------------------------------------------------------------------------------------------
# Movement primitives
# ----------------------------------------------------------------------------------------------------


class MovementPrimitive:
    """Open-loop cup accelerations from Gaussian bases; the cup ends at rest.

    Per axis ``a(t_k) = sum_j w_j exp(-(t_k - c_j)^2 / (2 h^2))`` on the 100 Hz grid ``t_k = k * 10 ms``
    (held constant over each 10 ms step), ``num_bases`` centres equispaced on ``[0, duration]``,
    ``h`` = their spacing. The constraint ``sum_k a(t_k) = 0`` per axis (final cup velocity exactly zero)
    is built in: ``w = N z`` with ``N`` an orthonormal basis of the constraint's null space, so the policy
    parameters are ``z`` with ``3 * (num_bases - 1)`` entries (42 for 15 bases), laid out
    ``[x-block, y-block, z-block]``. Because the same ``N`` serves every axis, rotating a movement about
    the vertical axis rotates its x/y blocks of ``z``.

    Example:
        >>> mp = MovementPrimitive()
        >>> a = mp.accelerations(torch.randn(4, mp.num_params))
        >>> a.shape, bool(a.sum(1).abs().max() < 1e-9)
        (torch.Size([4, 200, 3]), True)
    """

    def __init__(self, num_bases: int = 15, duration: float = 1.5, horizon: int = HORIZON) -> None:
        self.num_bases, self.duration, self.horizon = int(num_bases), float(duration), int(horizon)
        t = torch.arange(horizon, dtype=torch.float64) * CONTROL_DT
        c = torch.linspace(0.0, duration, num_bases, dtype=torch.float64)
        h = duration / (num_bases - 1)
        self.phi = torch.exp(-0.5 * ((t[:, None] - c[None]) / h) ** 2)  # [T, nb]
        s = self.phi.sum(0, keepdim=True)  # constraint row [1, nb]
        # orthonormal null space of s
        _, _, vh = torch.linalg.svd(s)
        self.null = vh[1:].T.contiguous()  # [nb, nb-1]
        self.basis = self.phi @ self.null  # [T, nb-1]: a = basis @ z_axis
        self.params_per_axis = num_bases - 1
        self.num_params = 3 * self.params_per_axis

    def accelerations(self, z: torch.Tensor) -> torch.Tensor:
        """``[B, num_params]`` parameters -> ``[B, T, 3]`` cup accelerations (float64)."""
        if z.shape[-1] != self.num_params:
            raise ValueError(f"z has shape {tuple(z.shape)}; its last dim must be num_params = {self.num_params}.")
        zz = z.to(torch.float64).reshape(*z.shape[:-1], 3, self.params_per_axis)
        return torch.einsum("tp,...ap->...ta", self.basis, zz)

    def rotate(self, z: torch.Tensor, angle: float | torch.Tensor) -> torch.Tensor:
        """Rotate movements about the vertical axis by ``angle`` radians."""
        zz = z.reshape(*z.shape[:-1], 3, self.params_per_axis).clone()
        ang = torch.as_tensor(angle, dtype=z.dtype)
        c, s = torch.cos(ang), torch.sin(ang)
        x, y = zz[..., 0, :].clone(), zz[..., 1, :].clone()
        zz[..., 0, :] = c * x - s * y
        zz[..., 1, :] = s * x + c * y
        return zz.reshape(z.shape)


# ----------------------------------------------------------------------------------------------------
# Batched open-loop simulator
# ----------------------------------------------------------------------------------------------------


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
        self.model = _load_model()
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
        if actions.ndim != 3 or actions.shape[-1] != 3:
            raise ValueError(f"actions must be [B, T, 3], got shape {tuple(actions.shape)}.")
        B, T, _ = actions.shape
        act32 = actions.to(torch.float32).clamp(-40.0, 40.0)
        ctrl = np.repeat(act32.double().numpy(), FRAME_SKIP, axis=1)  # [B, T*FS, 3]
        s0 = self.initial_state(B) if initial_state is None else np.asarray(initial_state, dtype=np.float64)
        if s0.shape != (B, self.nstate):
            raise ValueError(f"initial_state must be [B={B}, nstate={self.nstate}], got {s0.shape}.")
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


# ----------------------------------------------------------------------------------------------------
# Outcomes and the shaped ("true") objective
# ----------------------------------------------------------------------------------------------------


def trajectory_outcome(td: TensorDictBase) -> TensorDict:
    """Per-trajectory outcome of a ``[B, T]`` rollout.

    Returns a ``[B]`` tensordict with ``caught`` (in the cup on each of the last :data:`SUCCESS_STEPS`
    steps: the paper's proxy success), ``clean`` (caught with no ball-cup contact before the ball first
    entered the cup), ``entry_step`` (first in-cup step, T if never), ``rim_distance`` (horizontal
    ball-rim-centre distance at the first downward crossing of the rim plane, linearly interpolated;
    1.0 if never), ``max_height`` (highest ball height relative to the rim) and ``contact_before_entry``.
    """
    obs = td[keys.NEXT, keys.OBSERVATION].to(torch.float64)
    B, T = obs.shape[:2]
    inside = in_cup(obs)  # [B, T]
    caught = inside[:, -SUCCESS_STEPS:].all(-1)
    steps = torch.arange(T).expand(B, T)
    entry = torch.where(inside, steps, torch.full_like(steps, T)).min(-1).values
    contact = td[keys.NEXT, CONTACT].squeeze(-1)
    before = steps < entry.unsqueeze(-1)
    contact_before = (contact & before).any(-1)
    r = obs[..., 6:9] - obs[..., 0:3]
    h = r[..., 2] - CUP_DEPTH  # height above the rim plane
    # first downward crossing of the rim plane: h[t-1] > 0 >= h[t]
    cross = (h[:, :-1] > 0) & (h[:, 1:] <= 0)
    has = cross.any(-1)
    tc = torch.where(cross, steps[:, 1:], torch.full_like(steps[:, 1:], T)).min(-1).values.clamp(max=T - 1)
    idx = tc.unsqueeze(-1)
    h1, h0 = h.gather(1, idx).squeeze(-1), h.gather(1, (idx - 1).clamp(min=0)).squeeze(-1)
    frac = (h0 / (h0 - h1).clamp(min=1e-9)).clamp(0, 1)
    rxy = r[..., :2]
    p1 = rxy.gather(1, idx.unsqueeze(-1).expand(B, 1, 2)).squeeze(1)
    p0 = rxy.gather(1, (idx - 1).clamp(min=0).unsqueeze(-1).expand(B, 1, 2)).squeeze(1)
    pc = p0 + frac.unsqueeze(-1) * (p1 - p0)
    rim_d = torch.where(has, torch.linalg.vector_norm(pc, dim=-1), torch.ones(B, dtype=torch.float64))
    return TensorDict(
        {
            "caught": caught,
            "clean": caught & ~contact_before,
            "entry_step": entry,
            "rim_distance": rim_d,
            "max_height": h.max(-1).values,
            "contact_before_entry": contact_before,
            "in_cup_fraction": inside.to(torch.float64).mean(-1),
            "max_excursion": torch.linalg.vector_norm(obs[..., 0:3], dim=-1).max(-1).values,
        },
        batch_size=[B],
    )


def shaped_objective(td: TensorDictBase, outcome: TensorDict | None = None) -> torch.Tensor:
    """The "true" shaped catch objective used to synthesize demonstrations (higher is better), ``[B]``.

    ``J = 2 * in_cup_fraction + exp(-100 d^2) + min(max_height, 0) - 1.0 * contact_before_entry
    - 1e-4 * mean |a|^2``, with d the horizontal ball-rim distance at the first downward rim crossing
    (Kober-style), max_height the ball's highest point above the rim plane (swing-up shaping) and the
    contact penalty against rim/outside "bounce catches" (docs/ball_in_cup.md). There is no penalty on
    the cup's excursion (``max_excursion`` is reported only): the synthesized catches move the cup
    0.7-2.8 m (docs/ball_in_cup.md, deviations).
    """
    o = trajectory_outcome(td) if outcome is None else outcome
    a = td[keys.ACTION].to(torch.float64)
    effort = (a * a).sum(-1).mean(-1)
    return (
        2.0 * o["in_cup_fraction"]
        + torch.exp(-100.0 * o["rim_distance"] ** 2)
        + o["max_height"].clamp(max=0.0)
        - 1.0 * o["contact_before_entry"].to(torch.float64)
        - 1e-4 * effort
    )


# ----------------------------------------------------------------------------------------------------
# Reward features (section 5.3)
# ----------------------------------------------------------------------------------------------------

_BASE_FEATURE_NAMES = [
    "cup_x", "cup_y", "cup_z", "cup_vx", "cup_vy", "cup_vz",
    "ball_rel_x", "ball_rel_y", "ball_rel_z", "ball_rel_vx", "ball_rel_vy", "ball_rel_vz",
    "distance", "angle",
]  # fmt: skip
FEATURE_NAMES = _BASE_FEATURE_NAMES + [f"{n}^2" for n in _BASE_FEATURE_NAMES] + ["in_cup"]
"""The 29 per-step features of section 5.3, in order."""


def ball_in_cup_features(observation: torch.Tensor) -> torch.Tensor:
    """The 29 per-step features (:data:`FEATURE_NAMES`) of ``[..., 12]`` observations -> ``[..., 29]``.

    Absolute cup position (the cup starts at the origin) and velocity; ball position and velocity relative
    to the rim centre (cup origin + 8 cm up); ball-rim distance; ball-cup angle ``atan2(|r_xy|, r_z)``
    (0 = ball straight above the rim, pi = hanging below); the squares of these 14; binary in-cup.
    """
    cup_p, cup_v = observation[..., 0:3], observation[..., 3:6]
    rim = cup_p.clone()
    rim[..., 2] = rim[..., 2] + CUP_DEPTH
    r = observation[..., 6:9] - rim
    rv = observation[..., 9:12] - cup_v
    dist = torch.linalg.vector_norm(r, dim=-1, keepdim=True)
    angle = torch.atan2(torch.linalg.vector_norm(r[..., :2], dim=-1), r[..., 2]).unsqueeze(-1)
    base = torch.cat([cup_p, cup_v, r, rv, dist, angle], dim=-1)
    inside = in_cup(observation).to(base.dtype).unsqueeze(-1)
    return torch.cat([base, base * base, inside], dim=-1)


try:  # the lead's FeatureMap base (reirl_torch.features)
    from reirl_torch.features import FeatureMap as _FeatureMap
except ImportError:  # pragma: no cover - standalone use
    _FeatureMap = torch.nn.Module  # type: ignore[misc, assignment]


class BallInCupFeatures(_FeatureMap):
    """FeatureMap of the 29 section-5.3 features, read from ``("next", "observation")`` (the state reached).

    Wrap with ``reirl_torch.features.TimeGaussianFeatures(BallInCupFeatures(), num_bases=10,
    horizon=HORIZON)`` for the paper's 290 time-localized features.

    Example:
        >>> from tensordict import TensorDict
        >>> fm = BallInCupFeatures()
        >>> td = TensorDict({("next", "observation"): torch.zeros(2, 5, 12)}, [2, 5])
        >>> fm(td).shape, fm.num_features
        (torch.Size([2, 5, 29]), 29)
    """

    def __init__(self, key=(keys.NEXT, keys.OBSERVATION)) -> None:
        super().__init__()
        self.key = key
        self.in_keys = [key]
        self.num_features = len(FEATURE_NAMES)
        self.feature_names = list(FEATURE_NAMES)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        return ball_in_cup_features(td.get(self.key))

    def forward(self, td: TensorDictBase) -> torch.Tensor:  # same as FeatureMap.forward when it exists
        if _FeatureMap is not torch.nn.Module:
            return super().forward(td)
        return self.features(td)


def _register() -> None:
    try:
        from reirl_torch.envs import register  # type: ignore[attr-defined]
    except ImportError:  # registry not there yet
        return
    try:
        register("ball_in_cup", BallInCupEnv, test_kwargs={"max_episode_steps": 20})
    except Exception:  # already registered (re-import)
        pass


_register()
