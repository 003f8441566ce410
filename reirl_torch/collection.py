"""Fixed-horizon trajectory collection with TorchRL collectors, and importance weights against U.

The sampling policy pi is any TensorDict module that writes ``keys.ACTION`` and, under a key we pin
ourselves, ``keys.SAMPLING_LOG_PROB`` (ln pi(a_t|s_t) of the action it took). The baseline policy U is
evaluated on the same actions (``keys.BASELINE_LOG_PROB``) so that ``Trajectories.log_importance_weights``
gives ln U(tau)/pi(tau) of section 4.3. One process uses ``torchrl.collectors.Collector``; ``num_workers > 1``
uses ``torchrl.collectors.MultiSyncCollector`` (one env copy per worker process).

Example:
    >>> from reirl_torch.collection import collect_trajectories
    >>> from reirl_torch.policies import UniformPolicy
    >>> from reirl_torch.envs import make
    >>> traj = collect_trajectories(lambda: make("gridworld", size=5, batch_size=[4]), UniformPolicy(4),
    ...                             num_trajectories=8, horizon=10, seed=0)
    >>> traj.num_trajectories, traj.horizon
    (8, 10)
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.validation import check_actions_in_spec, check_int

__all__ = ["collect_trajectories", "baseline_log_prob", "BaselinePolicy"]

_HORIZON_KEY = "_reirl_collect_step"


class BaselinePolicy(Protocol):
    """Anything that gives ln U(a | s): ``log_prob(state, action)`` (tabular) or ``log_prob_td(td)``."""

    def log_prob(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...


def baseline_log_prob(baseline: Any, td: TensorDictBase) -> torch.Tensor:
    """``[N, T]`` ln U(a_t | s_t) of the recorded actions under ``baseline``.

    Raises:
        TypeError: when ``baseline`` offers neither ``log_prob_td(td)`` nor ``log_prob(state, action)``.
    """
    if hasattr(baseline, "log_prob_td"):
        out = baseline.log_prob_td(td)
    elif hasattr(baseline, "log_prob"):
        out = baseline.log_prob(td.get(keys.STATE), td.get(keys.ACTION))
    else:
        raise TypeError(
            f"baseline {type(baseline).__name__} must define log_prob(state, action) or log_prob_td(td) giving ln U(a|s)."
        )
    return out.reshape(td.batch_size)


class _SeededPolicyFactory:
    """Builds one worker's copy of the policy with its own seed (policy generator and torch RNG).

    Without it, every worker would receive a copy of the same generator state and draw the same
    random numbers.
    """

    def __init__(self, policy: torch.nn.Module, seed: int) -> None:
        self.policy, self.seed = policy, seed

    def __call__(self) -> torch.nn.Module:
        torch.manual_seed(self.seed)
        policy = copy.deepcopy(self.policy)
        if hasattr(policy, "set_seed"):
            policy.set_seed(self.seed)
        return policy


def _with_horizon(env: EnvBase, horizon: int) -> EnvBase:
    return TransformedEnv(env, StepCounter(max_steps=horizon, step_count_key=_HORIZON_KEY))


def collect_trajectories(
    env_fn: Callable[[], EnvBase],
    policy: torch.nn.Module,
    num_trajectories: int,
    horizon: int,
    *,
    baseline: Any | None = None,
    seed: int = 0,
    num_workers: int = 1,
) -> Trajectories:
    """Collect ``num_trajectories`` trajectories of exactly ``horizon`` steps under ``policy``.

    Args:
        env_fn: zero-argument env factory (picklable when ``num_workers > 1``, e.g. a
            ``functools.partial(reirl_torch.envs.make, "racetrack", batch_size=[64])``). The env may be
            batched; it is truncated at ``horizon`` by a ``StepCounter`` and reset after every trajectory.
        policy: TensorDict module writing ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``.
        num_trajectories: N (extra trajectories of the last batch are dropped).
        horizon: T.
        baseline: policy U evaluated on the recorded actions (writes ``keys.BASELINE_LOG_PROB``); None means
            the samples are themselves from U (weights 1).
        seed: seeds the env(s) and torch's RNG through the collector.
        num_workers: processes; > 1 uses ``MultiSyncCollector``.

    Returns:
        :class:`Trajectories` ``[N, horizon]``.
    """
    num_trajectories = check_int(num_trajectories, "num_trajectories", minimum=1)
    horizon = check_int(horizon, "horizon", minimum=1)
    num_workers = check_int(num_workers, "num_workers", minimum=1)
    probe = env_fn()
    action_spec = probe.action_spec
    env_batch_dims = len(probe.batch_size)
    envs_per_worker = int(probe.batch_size.numel()) if len(probe.batch_size) else 1
    traj_per_batch = envs_per_worker * num_workers
    frames_per_batch = traj_per_batch * horizon
    num_batches = math.ceil(num_trajectories / traj_per_batch)

    def make_env() -> EnvBase:
        return _with_horizon(env_fn(), horizon)

    parts: list[Trajectories] = []
    # seeds live here: the env(s) through the collector, the policy's sampling through its own
    # generator (or torch's RNG, forked so the caller's global state is left untouched)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if num_workers == 1:
            worker_policy = _SeededPolicyFactory(policy, seed + 7919)()
            collector = Collector(
                _with_horizon(probe, horizon),
                worker_policy,
                frames_per_batch=frames_per_batch,
                total_frames=frames_per_batch * num_batches,
                auto_register_policy_transforms=False,  # our policies need no env transforms
            )
        else:
            probe.close()
            collector = MultiSyncCollector(
                [make_env] * num_workers,
                policy_factory=[_SeededPolicyFactory(policy, seed + 7919 * (i + 1)) for i in range(num_workers)],
                frames_per_batch=frames_per_batch,
                total_frames=frames_per_batch * num_batches,
                cat_results="stack",
                auto_register_policy_transforms=False,
            )
        collector.set_seed(seed)
        try:
            for batch in collector:
                if keys.ACTION in batch.keys():  # an invalid action is an error, never data
                    check_actions_in_spec(action_spec, batch.get(keys.ACTION), env_batch_dims, keys.ACTION)
                parts.append(Trajectories.from_collector(batch.exclude(_HORIZON_KEY, ("next", _HORIZON_KEY)), horizon))
        finally:
            collector.shutdown()
    traj = Trajectories.cat(parts)[:num_trajectories]
    td = traj.td
    if keys.SAMPLING_LOG_PROB not in td.keys():
        raise KeyError(
            f"the sampling policy did not write {keys.SAMPLING_LOG_PROB!r}; RE-IRL needs ln pi(a_t|s_t) of every "
            "sampled action. Make the policy write it (reirl_torch.policies do)."
        )
    if baseline is not None:
        td.set(keys.BASELINE_LOG_PROB, baseline_log_prob(baseline, td).to(td.get(keys.SAMPLING_LOG_PROB).dtype))
    return Trajectories(td)
