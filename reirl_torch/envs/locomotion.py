"""MuJoCo locomotion (gymnasium ``Hopper-v5``) as a batched TorchRL env: ``envs.make("hopper", batch_size=[B])``.

Why not ``torchrl.envs.GymEnv`` in a ``SerialEnv`` (what ``make("gym:Hopper-v5")`` builds): every one of the B
copies is a full TorchRL env, so each batch step pays B TorchRL steps (specs, tensordicts) on top of the
physics; ``GymEnv(num_envs=B)`` spawns an ``AsyncVectorEnv`` (B processes), which 2 shared cores cannot
feed. :class:`GymnasiumBatchEnv` holds B gymnasium envs in one process, steps them in a loop (what
``gymnasium.vector.SyncVectorEnv`` does) and converts once per batch step. The physics, reward,
termination and the initial-state noise are gymnasium's own (its env objects run them); truncation is
gymnasium's ``TimeLimit`` (1000 steps), written here so that partial resets (the collector's ``"_reset"``
mask) restart only the flagged envs. ``benchmarks/bench_locomotion.py --throughput`` measures it against a
bare ``gymnasium.vector.SyncVectorEnv`` of the same task and batch. TorchRL's own
``torchrl.envs.custom.mujoco.HopperEnv`` needs the ``mujoco-torch`` or ``mjx`` backend to batch (neither
is installed here), and its Hopper is a re-implementation (``frame_skip`` 5 against gymnasium's 4), not
the env that imitation's and TorchRL's published GAIL/AIRL numbers use.

Registered names: ``"hopper"`` (``Hopper-v5``), ``"hopper_v4"`` (``Hopper-v4``, deprecated in
gymnasium 1.x; the version imitation 1.0.1 runs) and ``"halfcheetah"`` (``HalfCheetah-v5``, stepped by the
generic loop of :class:`GymnasiumBatchEnv`; ``"halfcheetah_weak_back_leg"`` is the same with the back leg's
motors at half gear, :data:`WEAK_BACK_LEG`, a changed-dynamics variant for reward transfer). Observation: 11 floats (``qpos[1:]``, clipped
``qvel``), action: 3 torques in ``[-1, 1]`` (``Bounded``), reward: forward velocity + 1 (healthy)
- 1e-3 |a|^2, terminated when unhealthy. Each env writes ``keys.STEP_COUNT`` (t, 0 after reset).

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("hopper", batch_size=[2], seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, tuple(env.action_spec.shape)
    (torch.Size([2, 3, 11]), (2, 3))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from reirl_torch import keys

__all__ = ["GymnasiumBatchEnv", "HopperEnv", "HopperV4Env", "HalfCheetahEnv", "LOCOMOTION_IDS", "WEAK_BACK_LEG",
           "apply_model_scale"]

LOCOMOTION_IDS = {"hopper": "Hopper-v5", "hopper_v4": "Hopper-v4", "halfcheetah": "HalfCheetah-v5"}

WEAK_BACK_LEG: dict[str, dict[str, float]] = {"actuator_gear": {"bthigh": 0.5, "bshin": 0.5, "bfoot": 0.5}}
"""The changed dynamics of ``"halfcheetah_weak_back_leg"``: the back leg's three motors at half their gear (120, 90,
60 -> 60, 45, 30), the body, the task and the reward unchanged. A transfer test in the spirit of AIRL's disabled
ant: a reward that says *what* the expert does (run forward) still applies; the expert's policy, tuned to the
old motors, need not."""


def apply_model_scale(model: Any, model_scale: dict[str, dict[str, float]] | None, where: str) -> None:
    """Multiply entries of a MuJoCo model in place: ``{field: {element name: factor}}``.

    Fields: ``"body_mass"`` (body names), ``"actuator_gear"`` (actuator names; the gear's first entry, the
    torque scale), ``"geom_friction"`` (geom names; the sliding friction), ``"dof_damping"`` (joint names).
    Factors are validated by :func:`reirl_torch.validation.check_model_scale`; an unknown name is an error that
    lists the model's names.

    Example:
        >>> import gymnasium as gym
        >>> m = gym.make("HalfCheetah-v5").unwrapped.model
        >>> apply_model_scale(m, {"actuator_gear": {"bthigh": 0.5}}, "HalfCheetah-v5")
        >>> float(m.actuator_gear[0, 0])
        60.0
    """
    import mujoco

    from reirl_torch.validation import check_model_scale

    model_scale = check_model_scale(model_scale, f"{where}: model_scale")
    obj = mujoco.mjtObj
    # field: (the elements' object type, their count, the entry of element i that the factor multiplies)
    table = {"body_mass": (obj.mjOBJ_BODY, model.nbody, lambda i: (model.body_mass, i)),
             "actuator_gear": (obj.mjOBJ_ACTUATOR, model.nu, lambda i: (model.actuator_gear, (i, 0))),
             "geom_friction": (obj.mjOBJ_GEOM, model.ngeom, lambda i: (model.geom_friction, (i, 0))),
             "dof_damping": (obj.mjOBJ_JOINT, model.njnt, lambda i: (model.dof_damping, model.jnt_dofadr[i]))}
    for field, entries in model_scale.items():
        kind, count, entry = table[field]
        for name, factor in entries.items():
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                known = [mujoco.mj_id2name(model, kind, j) for j in range(count)]
                raise ValueError(f"{where}: model_scale[{field!r}] names {name!r}, which the model does not have; "
                                 f"its names: {[k for k in known if k]}.")
            array, index = entry(i)
            array[index] *= factor
    if "body_mass" in model_scale:  # the quantities MuJoCo derives from the masses at compile time
        mujoco.mj_setConst(model, mujoco.MjData(model))


class GymnasiumBatchEnv(EnvBase):
    """B gymnasium envs with a continuous box action stepped in one process, as one TorchRL env ``[B]``.

    Args:
        env_id: gymnasium id (a MuJoCo task, e.g. ``"Hopper-v5"``).
        batch_size: ``[B]``.
        max_steps: truncation (default: the id's registered ``max_episode_steps``).
        seed: env ``i`` is reset with ``seed + i`` the first time; later resets continue its own generator.
        env_kwargs: passed to ``gymnasium.make``.
        model_scale: changed dynamics, ``{field: {element name: factor}}`` applied to every copy's MuJoCo model
            (:func:`apply_model_scale`); ``None`` (default) leaves gymnasium's model as it is.

    Example:
        >>> env = GymnasiumBatchEnv("Hopper-v5", batch_size=[2], seed=0)
        >>> env.reset()["observation"].shape
        torch.Size([2, 11])
    """

    batch_locked = True

    def __init__(self, env_id: str, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 env_kwargs: dict | None = None, model_scale: dict[str, dict[str, float]] | None = None,
                 device: Any = "cpu") -> None:
        import warnings

        import gymnasium as gym

        from reirl_torch.validation import check_gym_id, check_model_scale

        if not isinstance(env_id, str):
            raise TypeError(f"GymnasiumBatchEnv: env_id must be a gymnasium id string (e.g. 'Hopper-v5'), got {env_id!r}.")
        # an id of the 'module:Id' form imports its module: trusted modules only, checked before gymnasium runs
        check_gym_id(env_id, where="GymnasiumBatchEnv")
        model_scale = check_model_scale(model_scale, f"GymnasiumBatchEnv({env_id!r}): model_scale")

        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"GymnasiumBatchEnv({env_id!r}): batch_size must be [B] with B >= 1, got {tuple(batch_size)}.")
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is out of date.*")
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            self._envs = [gym.make(env_id, **(env_kwargs or {})).unwrapped for _ in range(int(batch_size[0]))]
        for e in self._envs:
            apply_model_scale(e.model, model_scale, f"GymnasiumBatchEnv({env_id!r})")
        self.model_scale = model_scale
        spec = gym.spec(env_id)
        default_steps = spec.max_episode_steps or 1000
        self.max_steps = int(default_steps if max_steps is None else max_steps)
        if self.max_steps < 1:
            raise ValueError(f"GymnasiumBatchEnv({env_id!r}): max_steps must be >= 1, got {max_steps}.")
        space = self._envs[0].action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"GymnasiumBatchEnv({env_id!r}): needs a Box action space, got {type(space).__name__}; "
                            "use envs.make('gym:<id>') for other spaces.")
        super().__init__(batch_size=batch_size, device=device)
        self.env_id = env_id
        self._B = int(batch_size[0])
        obs_dim = int(np.prod(self._envs[0].observation_space.shape))
        self._low = torch.as_tensor(space.low, dtype=torch.float32)
        self._high = torch.as_tensor(space.high, dtype=torch.float32)
        self.observation_spec = Composite(
            {
                keys.OBSERVATION: Unbounded(shape=(*batch_size, obs_dim), dtype=torch.float32, device=device),
                keys.STEP_COUNT: Unbounded(shape=batch_size, dtype=torch.int64, device=device),
            },
            shape=batch_size,
        )
        self.action_spec = Bounded(low=self._low.expand(*batch_size, -1).clone(),
                                   high=self._high.expand(*batch_size, -1).clone(),
                                   shape=(*batch_size, space.shape[0]), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(*batch_size, 1), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            {k: Categorical(2, shape=(*batch_size, 1), dtype=torch.bool, device=device)
             for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)},
            shape=batch_size,
        )
        self._obs = np.zeros((self._B, obs_dim), dtype=np.float64)
        self._steps = torch.zeros(self._B, dtype=torch.int64)
        self._seeds: list[int | None] = [None] * self._B
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._seeds = [None if seed is None else int(seed) + i for i in range(self._B)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        which = range(self._B) if mask is None else mask.reshape(self._B).nonzero().flatten().tolist()
        for i in which:
            self._obs[i] = self._envs[i].reset(seed=self._seeds[i])[0]
            self._seeds[i] = None  # seeded once; later resets continue env i's own generator
            self._steps[i] = 0
        false = torch.zeros(self._B, 1, dtype=torch.bool)
        return TensorDict(
            {
                keys.OBSERVATION: torch.as_tensor(self._obs, dtype=torch.float32),
                keys.STEP_COUNT: self._steps.clone(),
                keys.DONE: false.clone(),
                keys.TERMINATED: false.clone(),
                keys.TRUNCATED: false.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def check_action(self, action: torch.Tensor) -> None:
        """Refuse a ``[B, d]`` action outside the box (or NaN), naming the first bad row and the fix."""
        if not bool(((action >= self._low - 1e-6) & (action <= self._high + 1e-6)).all()):
            bad = action[~((action >= self._low - 1e-6) & (action <= self._high + 1e-6)).all(-1)]
            raise ValueError(f"{self.env_id}: action outside the box [{self._low.tolist()}, {self._high.tolist()}] "
                             f"(or NaN), e.g. {bad[0].tolist()}; actors must act inside the action spec "
                             "(TanhNormal rescaled to the box), never clip a Gaussian sample.")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        self.check_action(action)
        reward, terminated = self._physics_step(action.detach().to(torch.float64).numpy())
        self._steps += 1
        term = torch.as_tensor(terminated)[:, None]
        truncated = (self._steps >= self.max_steps)[:, None] & ~term
        return TensorDict(
            {
                keys.OBSERVATION: torch.as_tensor(self._obs, dtype=torch.float32),
                keys.STEP_COUNT: self._steps.clone(),
                keys.REWARD: torch.as_tensor(reward, dtype=torch.float32)[:, None],
                keys.DONE: term | truncated,
                keys.TERMINATED: term,
                keys.TRUNCATED: truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )


    def _physics_step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step every env with its row of ``action``; writes ``self._obs``, returns ``(reward [B], terminated [B])``."""
        reward = np.zeros(self._B, dtype=np.float64)
        terminated = np.zeros(self._B, dtype=bool)
        for i, env in enumerate(self._envs):
            obs, r, term, _, _ = env.step(action[i])
            self._obs[i] = obs
            reward[i] = r
            terminated[i] = term
        return reward, terminated


class _HopperBase(GymnasiumBatchEnv):
    """Hopper's step with the per-env Python of gymnasium's ``step`` (reward, health, observation) done once
    for the batch in numpy: the same ``mj_step`` calls on the same ``MjData``, the same formulas
    (``gymnasium/envs/mujoco/hopper_v4.py`` and ``hopper_v5.py`` share them; ``tests/test_locomotion.py``
    checks them against ``gymnasium.make(...).step`` step by step). One difference between the versions:
    v4 pays the healthy reward whenever ``terminate_when_unhealthy`` (so also on the step that falls),
    v5 only on healthy steps (:attr:`healthy_reward_when_terminating`)."""

    healthy_reward_when_terminating = False

    def __init__(self, env_id: str, batch_size: Any, *, max_steps: int | None, seed: int | None, device: Any) -> None:
        super().__init__(env_id, batch_size, max_steps=max_steps, seed=seed, device=device)
        e = self._envs[0]
        self._frame_skip = int(e.frame_skip)
        self._dt = float(e.dt)
        self._state_range = tuple(map(float, e._healthy_state_range))
        self._z_range = tuple(map(float, e._healthy_z_range))
        self._angle_range = tuple(map(float, e._healthy_angle_range))
        self._forward_w = float(e._forward_reward_weight)
        self._healthy_r = float(e._healthy_reward)
        self._ctrl_w = float(e._ctrl_cost_weight)
        self._terminate = bool(e._terminate_when_unhealthy)
        self._exclude_x = bool(e._exclude_current_positions_from_observation)

    def _physics_step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import mujoco

        B = self._B
        x_before = np.empty(B)
        qpos = np.empty((B, self._envs[0].model.nq))
        qvel = np.empty((B, self._envs[0].model.nv))
        for i, env in enumerate(self._envs):
            x_before[i] = env.data.qpos[0]
            env.data.ctrl[:] = action[i]
            mujoco.mj_step(env.model, env.data, nstep=self._frame_skip)
            mujoco.mj_rnePostConstraint(env.model, env.data)
            qpos[i] = env.data.qpos
            qvel[i] = env.data.qvel
        x_velocity = (qpos[:, 0] - x_before) / self._dt
        state = np.concatenate([qpos, qvel], 1)[:, 2:]
        lo, hi = self._state_range
        healthy = (np.all((lo < state) & (state < hi), axis=1)
                   & (self._z_range[0] < qpos[:, 1]) & (qpos[:, 1] < self._z_range[1])
                   & (self._angle_range[0] < qpos[:, 2]) & (qpos[:, 2] < self._angle_range[1]))
        paid = (healthy | self._terminate) if self.healthy_reward_when_terminating else healthy
        reward = self._forward_w * x_velocity + paid * self._healthy_r - self._ctrl_w * np.square(action).sum(1)
        pos = qpos[:, 1:] if self._exclude_x else qpos
        self._obs[:] = np.concatenate([pos, np.clip(qvel, -10, 10)], 1)
        terminated = ~healthy if self._terminate else np.zeros(B, dtype=bool)
        return reward, terminated


class HopperEnv(_HopperBase):
    """gymnasium ``Hopper-v5``, batched ``[B]`` (see the module docstring)."""

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 device: Any = "cpu") -> None:
        super().__init__(LOCOMOTION_IDS["hopper"], batch_size, max_steps=max_steps, seed=seed, device=device)


class HopperV4Env(_HopperBase):
    """gymnasium ``Hopper-v4`` (deprecated there; imitation 1.0.1's version), batched ``[B]``."""

    healthy_reward_when_terminating = True

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 device: Any = "cpu") -> None:
        super().__init__(LOCOMOTION_IDS["hopper_v4"], batch_size, max_steps=max_steps, seed=seed, device=device)


class HalfCheetahEnv(GymnasiumBatchEnv):
    """gymnasium ``HalfCheetah-v5``, batched ``[B]``: 17 observation floats, 6 torques in ``[-1, 1]``, reward
    forward velocity - 0.1 |a|^2, never terminated (truncated at 1000 steps), so no alive bonus exists.

    ``model_scale`` changes the dynamics (:func:`apply_model_scale`); the registered
    ``"halfcheetah_weak_back_leg"`` is this env with :data:`WEAK_BACK_LEG`.

    Example:
        >>> env = HalfCheetahEnv(batch_size=[2], seed=0)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([2, 3, 17])
        >>> weak = HalfCheetahEnv(batch_size=[1], model_scale=WEAK_BACK_LEG)
        >>> weak.model_scale["actuator_gear"]["bshin"]
        0.5
    """

    def __init__(self, batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                 model_scale: dict[str, dict[str, float]] | None = None, device: Any = "cpu") -> None:
        super().__init__(LOCOMOTION_IDS["halfcheetah"], batch_size, max_steps=max_steps, seed=seed,
                         model_scale=model_scale, device=device)


def _weak_back_leg(batch_size: Any = (16,), *, max_steps: int | None = None, seed: int | None = 0,
                   device: Any = "cpu") -> HalfCheetahEnv:
    """``HalfCheetah-v5`` with :data:`WEAK_BACK_LEG` (the registered ``"halfcheetah_weak_back_leg"``)."""
    return HalfCheetahEnv(batch_size, max_steps=max_steps, seed=seed, model_scale=WEAK_BACK_LEG, device=device)


def _register() -> None:
    from reirl_torch.envs import register
    from reirl_torch.envs.control import shipped_expert

    register("hopper", HopperEnv, test_kwargs={"batch_size": [4]},
             expert=lambda **_kw: shipped_expert("hopper"))
    register("hopper_v4", HopperV4Env, test_kwargs={"batch_size": [4]})
    register("halfcheetah", HalfCheetahEnv, test_kwargs={"batch_size": [4]})
    register("halfcheetah_weak_back_leg", _weak_back_leg, test_kwargs={"batch_size": [4]})


_register()
