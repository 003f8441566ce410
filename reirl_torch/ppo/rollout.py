"""PPO's batches from the built-in MuJoCo envs in one loop: actor and physics over preallocated buffers.

TorchRL's ``Collector`` around a :class:`~reirl_torch.envs.locomotion.GymnasiumBatchEnv` pays, per env step,
a ``TensorDict`` for the actor's input and output, the env's ``step`` (spec checks, a tensordict out),
``step_mdp`` and a partial reset through the transforms; the physics is a small share of it.
:class:`LeanRollout` runs the same steps on plain tensors: the actor's nets through
:class:`~reirl_torch.ppo.networks.PlainActor` (the same draw from the same torch RNG), the env's own
``_physics_step`` and ``_reset``, and writes every entry into ``[B, T]`` buffers allocated once per batch.
It returns the ``TensorDict`` the collector returns (the same keys, shapes and dtypes, the same values
under the same seed: ``tests/test_ppo_rollout.py``), so GAE, the hooks and the records downstream are
unchanged. The learned reward (:class:`~reirl_torch.ppo.transform.LearnedRewardTransform`) is paid once per
batch on the whole ``[B, T]`` step batch instead of once per step: it reads only its own step.

:func:`lean_rollout_for` says whether an env/actor pair can take this path (a ``GymnasiumBatchEnv`` under
at most that one transform, on the CPU, with an actor :func:`~reirl_torch.ppo.networks.plain_actor` can read
that reads only the observation); :func:`~reirl_torch.ppo.train_ppo` uses it where it can, the collector
elsewhere.

Example:
    >>> from torchrl.envs import TransformedEnv
    >>> from reirl_torch import envs
    >>> from reirl_torch.ppo.networks import build_actor_critic
    >>> from reirl_torch.ppo.transform import LearnedRewardTransform
    >>> env = envs.make("hopper", batch_size=[2], seed=0)
    >>> tenv = TransformedEnv(env, LearnedRewardTransform(None))
    >>> actor, _ = build_actor_critic(env)
    >>> rollout = lean_rollout_for(tenv, actor, frames_per_batch=8, total_frames=8, seed=0)
    >>> batch = next(iter(rollout))
    >>> tuple(batch.batch_size), tuple(batch["next", "observation"].shape)
    ((2, 4), (2, 4, 11))
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase, TransformedEnv

from reirl_torch import keys
from reirl_torch.ppo.networks import PlainActor, plain_actor
from reirl_torch.ppo.transform import LearnedRewardTransform

__all__ = ["LeanRollout", "lean_rollout_for"]

_TRAJ_IDS = ("collector", "traj_ids")


def lean_rollout_for(env: EnvBase, actor: Any, *, frames_per_batch: int, total_frames: int, seed: int,
                     device: torch.device | None = None) -> LeanRollout | None:
    """A :class:`LeanRollout` when ``env`` and ``actor`` allow it, else None (use TorchRL's collector).

    Example:
        >>> from reirl_torch import envs
        >>> lean_rollout_for(envs.make("cartpole", batch_size=[2]), None, frames_per_batch=4, total_frames=4,
        ...                  seed=0) is None
        True
    """
    from reirl_torch.envs.locomotion import GymnasiumBatchEnv

    transform = None
    base = env
    if isinstance(env, TransformedEnv):
        if not isinstance(env.transform, LearnedRewardTransform):
            return None
        transform, base = env.transform, env.base_env
    if type(base)._step is not GymnasiumBatchEnv._step or type(base)._reset is not GymnasiumBatchEnv._reset:
        return None
    if base.device is not None and torch.device(base.device).type != "cpu":
        return None
    if device is not None and torch.device(device).type != "cpu":
        return None
    pa = plain_actor(actor)
    if pa is None or pa.in_keys != [keys.OBSERVATION]:
        return None
    if transform is not None and (transform.reward_key != keys.REWARD or transform.true_reward_key != keys.TRUE_REWARD):
        return None
    return LeanRollout(env, base, pa, transform, frames_per_batch=frames_per_batch, total_frames=total_frames, seed=seed)


class LeanRollout:
    """``[B, T]`` batches of a :class:`~reirl_torch.envs.locomotion.GymnasiumBatchEnv` under an actor, as
    TorchRL's ``Collector(env, actor, frames_per_batch, total_frames)`` followed by ``set_seed(seed)`` gives them.

    The env is reset once when the rollout is built (as the collector does when it is built), then seeded
    with ``seed``; episodes that end are reset in place, and ``("collector", "traj_ids")`` numbers the
    trajectories as the collector does. Build it with :func:`lean_rollout_for`.

    Args:
        env: the env the collector would get (the base env, or it inside a ``LearnedRewardTransform``).
        base: the ``GymnasiumBatchEnv`` itself.
        actor: the actor's :class:`~reirl_torch.ppo.networks.PlainActor`.
        transform: the learned-reward transform (None: the env's reward).
        frames_per_batch: env steps per batch (a multiple of B).
        total_frames: steps in all (whole batches, rounded up).
        seed: the env's seed after the first reset.
    """

    def __init__(self, env: EnvBase, base: Any, actor: PlainActor, transform: LearnedRewardTransform | None, *,
                 frames_per_batch: int, total_frames: int, seed: int) -> None:
        self.env, self.base, self.actor, self.transform = env, base, actor, transform
        self.B = int(base.batch_size[0])
        if frames_per_batch % self.B:
            raise ValueError(f"LeanRollout: frames_per_batch={frames_per_batch} must be a multiple of the env's batch "
                             f"B={self.B}.")
        self.T = frames_per_batch // self.B
        self.num_batches = -(-int(total_frames) // int(frames_per_batch))
        first = env.reset()
        env.set_seed(seed)
        B = self.B
        self._obs = first.get(keys.OBSERVATION).clone()
        self._step = first.get(keys.STEP_COUNT).clone()
        self._done = {k: first.get(k).clone() for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
        self._true_r = (first.get(keys.TRUE_REWARD).clone() if transform is not None
                        else None)
        self._traj = torch.arange(B)
        self._next_traj = B

    def shutdown(self) -> None:
        """Nothing to stop (no worker); kept so that the rollout stands where a collector stood."""

    def update_policy_weights_(self) -> None:
        """Nothing to copy: the rollout calls the trained actor's own modules."""

    def __iter__(self) -> Iterator[TensorDict]:
        for _ in range(self.num_batches):
            yield self._batch()

    def _batch(self) -> TensorDict:
        base, pa, B, T = self.base, self.actor, self.B, self.T
        d_obs = self._obs.shape[-1]
        empty = torch.empty
        obs, nobs = empty(B, T, d_obs), empty(B, T, d_obs)
        step, nstep = empty(B, T, dtype=torch.int64), empty(B, T, dtype=torch.int64)
        flags = {k: empty(B, T, 1, dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
        nflags = {k: empty(B, T, 1, dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
        reward = empty(B, T, 1)
        true_r = empty(B, T, 1) if self._true_r is not None else None
        traj = empty(B, T, dtype=torch.int64)
        action = log_prob = None
        params: list[torch.Tensor] = []
        for t in range(T):
            p, a, lp = pa.sample(self._obs)
            if action is None:  # shapes of the actor's outputs are known after its first call
                action = empty(B, T, *a.shape[1:], dtype=a.dtype)
                log_prob = empty(B, T, *lp.shape[1:], dtype=lp.dtype)
                params = [empty(B, T, *x.shape[1:], dtype=x.dtype) for x in p]
            obs[:, t], step[:, t], traj[:, t] = self._obs, self._step, self._traj
            for k, buf in flags.items():
                buf[:, t] = self._done[k]
            if true_r is not None:
                true_r[:, t] = self._true_r
            action[:, t], log_prob[:, t] = a, lp
            for buf, x in zip(params, p):
                buf[:, t] = x
            base.check_action(a)
            r, terminated = base._physics_step(a.detach().to(torch.float64).numpy())
            base._steps += 1
            term = torch.as_tensor(terminated)[:, None]
            trunc = (base._steps >= base.max_steps)[:, None] & ~term
            done = term | trunc
            o = torch.as_tensor(base._obs, dtype=torch.float32)
            r_t = torch.as_tensor(r, dtype=torch.float32)[:, None]
            nobs[:, t], nstep[:, t], reward[:, t] = o, base._steps, r_t
            nflags[keys.DONE][:, t], nflags[keys.TERMINATED][:, t], nflags[keys.TRUNCATED][:, t] = done, term, trunc
            self._obs, self._step = o, base._steps.clone()
            self._done = {keys.DONE: done, keys.TERMINATED: term, keys.TRUNCATED: trunc}
            if true_r is not None:
                self._true_r = r_t
            ended = done.reshape(B)
            if bool(ended.any()):
                idx = ended.nonzero().flatten()
                self._traj = self._traj.clone()
                self._traj[idx] = torch.arange(self._next_traj, self._next_traj + idx.numel())
                self._next_traj += int(idx.numel())
                self._reset(ended)
        nxt = {keys.OBSERVATION: nobs, keys.STEP_COUNT: nstep, keys.REWARD: reward, **nflags}
        root = {keys.OBSERVATION: obs, keys.STEP_COUNT: step, **flags, pa.action_key: action,
                pa.log_prob_key: log_prob, **dict(zip(pa.param_keys, params))}
        if true_r is not None:
            root[keys.TRUE_REWARD] = true_r
            nxt[keys.TRUE_REWARD] = reward.clone()
        batch = TensorDict({**root, keys.NEXT: TensorDict(nxt, [B, T]),
                            "collector": TensorDict({"traj_ids": traj}, [B, T])}, [B, T])
        if self.transform is not None and self.transform.reward is not None:
            learned = self.transform.learned_reward(batch)
            batch.set((keys.NEXT, keys.REWARD), learned.reshape(reward.shape))
        return batch

    def _reset(self, ended: torch.Tensor) -> None:
        """Reset the ended envs in place, as the env's partial reset under the collector leaves the root."""
        out = self.base._reset(TensorDict({"_reset": ended[:, None]}, self.base.batch_size))
        keep = ~ended
        self._obs = torch.where(keep[:, None], self._obs, out.get(keys.OBSERVATION))
        self._step = torch.where(keep, self._step, out.get(keys.STEP_COUNT))
        self._done = {k: torch.where(keep[:, None], v, torch.zeros_like(v)) for k, v in self._done.items()}
        if self._true_r is not None:
            self._true_r = torch.where(keep[:, None], self._true_r, torch.zeros_like(self._true_r))
