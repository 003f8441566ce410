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
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.seeding import derive
from reirl_torch.validation import check_actions_in_spec, check_int

FIRST_RESET_SEED_OFFSET = 104_729
"""A TorchRL ``Collector`` resets its env when it is built, before its own ``set_seed``: the env is seeded with
``derive(seed, FIRST_RESET_SEED_OFFSET)`` first, so that the first episodes' start states depend on the
collection's seed (they came from the env's construction seed, the same for every collection, before), and
differ from those of the resets after ``set_seed(seed)``."""


def _seed_first_reset(env: EnvBase, seed: int) -> None:
    env.set_seed(derive(seed, FIRST_RESET_SEED_OFFSET))

__all__ = ["collect_trajectories", "collect_episodes", "baseline_log_prob", "policy_log_prob", "BaselinePolicy",
           "mixture_components"]

_HORIZON_KEY = "_reirl_collect_step"


class BaselinePolicy(Protocol):
    """Anything that gives ln U(a | s): ``log_prob(observation, action)`` or ``log_prob_td(td)``.

    ``observation`` is ``td[keys.STATE]`` on tabular envs (the integer state is the Markov state) and
    ``td[keys.OBSERVATION]`` elsewhere.
    """

    def log_prob(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...


def _observation(td: TensorDictBase) -> torch.Tensor | None:
    for key in (keys.STATE, keys.OBSERVATION):
        if key in td.keys():
            return td.get(key)
    return None


def baseline_log_prob(baseline: Any, td: TensorDictBase) -> torch.Tensor:
    """``[N, T]`` ln U(a_t | s_t) of the recorded actions under ``baseline``.

    Raises:
        TypeError: when ``baseline`` offers neither ``log_prob_td(td)`` nor ``log_prob(observation, action)``.
        ValueError: when its output does not have one value per step.
    """
    if hasattr(baseline, "log_prob_td"):
        out = baseline.log_prob_td(td)
    elif hasattr(baseline, "log_prob"):
        out = baseline.log_prob(_observation(td), td.get(keys.ACTION))
    else:
        raise TypeError(
            f"baseline {type(baseline).__name__} must define log_prob(observation, action) or log_prob_td(td) "
            "giving ln U(a|s)."
        )
    if out.numel() != td.batch_size.numel():
        raise ValueError(
            f"baseline {type(baseline).__name__}.log_prob returned shape {tuple(out.shape)}, expected one ln U(a|s) "
            f"per step: {tuple(td.batch_size)}."
        )
    return out.reshape(td.batch_size)


def policy_log_prob(policy: Any, td: TensorDictBase) -> torch.Tensor:
    """``[*td.batch_size]`` ln pi(a_t | s_t) of the RECORDED actions under ``policy`` (not re-sampled).

    ``policy`` offers ``log_prob_td(td)`` or ``log_prob(observation, action)`` (reirl_torch policies), or
    is a TorchRL probabilistic actor (``get_dist(td)``; e.g. ``ProbabilisticActor`` with ``TanhNormal`` or
    ``Categorical``), whose distribution's ``log_prob`` of the recorded action is taken. Used to weigh
    stored trajectories under every adaptive round's policy.

    Raises:
        TypeError: naming the policy when it offers none of these.
    """
    if hasattr(policy, "log_prob_td"):
        out = policy.log_prob_td(td)
    elif hasattr(policy, "get_dist"):
        with torch.no_grad():
            dist = policy.get_dist(td.copy())
            out = dist.log_prob(td.get(keys.ACTION))
    elif hasattr(policy, "log_prob"):
        out = policy.log_prob(_observation(td), td.get(keys.ACTION))
    else:
        raise TypeError(
            f"policy {type(policy).__name__} cannot evaluate ln pi(a|s) of recorded actions: give it log_prob_td(td), "
            "log_prob(observation, action), or use a TorchRL ProbabilisticActor (get_dist)."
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
            _seed_first_reset(probe, seed)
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


def _pad_time(td: TensorDictBase, horizon: int) -> TensorDictBase:
    """Pad ``[n, L]`` with masked zero steps to ``[n, horizon]``."""
    n, length = td.batch_size
    if length == horizon:
        return td
    pad = td[:, -1:].expand(n, horizon - length).clone()
    pad.apply_(lambda x: x.zero_())
    return torch.cat([td, pad], 1)


def collect_episodes(
    env_fn: Callable[[], EnvBase],
    policy: torch.nn.Module,
    num_trajectories: int,
    horizon: int,
    *,
    baseline: Any | None = None,
    seed: int = 0,
    horizon_handling: str = "pad",
) -> Trajectories:
    """Collect ``num_trajectories`` complete episodes of at most ``horizon`` steps, on any TorchRL env.

    The env may terminate early (CartPole): every episode runs from its reset to its first done (or to
    ``horizon``, where a ``StepCounter`` truncates it), and is padded to ``horizon`` with masked steps.
    TorchRL's ``Collector(trajs_per_batch=N)`` reassembles the complete trajectories. The policy's
    ``keys.SAMPLING_LOG_PROB`` is that of the action the env executed (record it before any clipping);
    ``baseline`` (U) is evaluated on the same recorded actions (``keys.BASELINE_LOG_PROB``), so that
    ``Trajectories.log_importance_weights`` gives ``ln w = sum_t ln U(a_t|s_t) - ln pi(a_t|s_t)``.

    Args:
        env_fn: zero-argument env factory (the env may be batched, e.g. ``SerialEnv``).
        policy: TensorDict module writing ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``.
        num_trajectories: N.
        horizon: T, the longest episode kept (longer ones are truncated there).
        baseline: U (``log_prob_td(td)`` or ``log_prob(observation, action)``); None = samples from U.
        seed: seeds the env(s), the policy's generator and torch's RNG (the caller's RNG state is kept).
        horizon_handling: ``"pad"`` (default): an episode that ends early is padded and masked;
            ``"absorbing"``: it moves to an absorbing state for the rest of the horizon
            (:meth:`Trajectories.to_absorbing`; see :data:`reirl_torch.data.HORIZON_HANDLING`).

    Returns:
        :class:`Trajectories` ``[N, horizon]`` with ``keys.MASK`` marking the real steps (and
        ``keys.ABSORBING`` the absorbing ones).

    Example:
        >>> from reirl_torch.envs import make
        >>> from reirl_torch.policies import UniformActionPolicy
        >>> env_fn = lambda: make("gym:CartPole-v1", batch_size=[2])
        >>> pi = UniformActionPolicy(env_fn().action_spec, batch_dims=1)
        >>> traj = collect_episodes(env_fn, pi, 4, 30, seed=0)
        >>> traj.horizon, bool(traj.lengths.max() <= 30)
        (30, True)
    """
    if num_trajectories < 1 or horizon < 1:
        raise ValueError(f"num_trajectories and horizon must be >= 1, got {num_trajectories} and {horizon}.")
    from reirl_torch.data import check_horizon_handling

    check_horizon_handling(horizon_handling, "collect_episodes")
    env = env_fn()
    has_step = keys.STEP_COUNT in env.observation_spec.keys(True, True)
    counter_key = _HORIZON_KEY if has_step else keys.STEP_COUNT
    env = TransformedEnv(env, StepCounter(max_steps=horizon, step_count_key=counter_key))
    envs = int(env.batch_size.numel()) if len(env.batch_size) else 1
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        worker_policy = _SeededPolicyFactory(policy, seed + 7919)()
        _seed_first_reset(env, seed)
        collector = Collector(
            env,
            worker_policy,
            frames_per_batch=envs * horizon,
            total_frames=-1,
            trajs_per_batch=num_trajectories,
            traj_format="padded",
            auto_register_policy_transforms=False,
        )
        collector.set_seed(seed)
        try:
            batch = next(iter(collector))
        finally:
            collector.shutdown()
    mask = batch.get(("collector", "mask")).clone()
    # keep the env's own entries and ours; a policy's intermediate outputs (e.g. "loc", "scale") are
    # dropped so that rounds from different policies have the same keys
    env_keys = [*env.full_observation_spec.keys(True, True), *env.full_done_spec.keys(True, True),
                *env.full_action_spec.keys(True, True)]
    next_keys = [*env.full_observation_spec.keys(True, True), *env.full_done_spec.keys(True, True),
                 *env.full_reward_spec.keys(True, True)]
    wanted = [*env_keys, keys.SAMPLING_LOG_PROB, *[(keys.NEXT, *((k,) if isinstance(k, str) else k)) for k in next_keys]]
    td = batch.select(*wanted, strict=False)
    if has_step:
        td = td.exclude(_HORIZON_KEY, (keys.NEXT, _HORIZON_KEY))
    td = td[:, :horizon]
    td.set(keys.MASK, mask[:, :horizon])
    if keys.STEP_COUNT in td.keys() and td.get(keys.STEP_COUNT).shape[-1:] == (1,) and td.get(keys.STEP_COUNT).ndim == 3:
        td.set(keys.STEP_COUNT, td.get(keys.STEP_COUNT).squeeze(-1))
    if (keys.NEXT, keys.STEP_COUNT) in td.keys(True) and td.get((keys.NEXT, keys.STEP_COUNT)).ndim == 3:
        td.set((keys.NEXT, keys.STEP_COUNT), td.get((keys.NEXT, keys.STEP_COUNT)).squeeze(-1))
    td = _pad_time(td, horizon)
    if keys.SAMPLING_LOG_PROB not in td.keys():
        raise KeyError(
            f"the sampling policy did not write {keys.SAMPLING_LOG_PROB!r}; RE-IRL needs ln pi(a_t|s_t) of every "
            "executed action. For a TorchRL ProbabilisticActor pass return_log_prob=True and "
            f"log_prob_key={keys.SAMPLING_LOG_PROB!r}."
        )
    lp = td.get(keys.SAMPLING_LOG_PROB)
    if lp.ndim == 3 and lp.shape[-1] == 1:
        td.set(keys.SAMPLING_LOG_PROB, lp.squeeze(-1))
    mask = td.get(keys.MASK)
    td.set(keys.SAMPLING_LOG_PROB, torch.where(mask, td.get(keys.SAMPLING_LOG_PROB), 0.0))
    if baseline is not None:
        b = baseline_log_prob(baseline, td).to(td.get(keys.SAMPLING_LOG_PROB).dtype)
        td.set(keys.BASELINE_LOG_PROB, torch.where(mask, b, 0.0))
    traj = Trajectories(td)
    return traj.to_absorbing() if horizon_handling == "absorbing" else traj


def mixture_components(parts: Sequence[Trajectories], policies: Sequence[Any], baseline: Any) -> tuple[Trajectories, list[int]]:
    """Pool the batches of M sampling policies into one batch weighted against their mixture.

    Part m was drawn from ``policies[m]``. Every step of the pooled batch gets ln U(a|s)
    (``keys.BASELINE_LOG_PROB``), ln pi_m(a|s) under every component (``keys.COMPONENT_LOG_PROBS``
    ``[N, T, M]``) and its own component's ln pi (``keys.SAMPLING_LOG_PROB``), all 0 on padding and
    absorbing steps (no action is taken there). ``traj.mixture_log_importance_weights(sizes)`` then gives
    ``ln U(tau) - ln sum_m (N_m/N) pi_m(tau)``, also after ``traj.segments(L)`` (over each segment's steps).

    **Demonstrations as a component** (guided cost learning puts them among the background samples so that
    f_hat lies inside the sampled hull and the dual is bounded without l2): the expert's density is unknown,
    so pass the demonstrations as one part with a *known proposal density* as its policy, e.g. the
    behaviour-cloned actor. The weights are then exact for the mixture in which the demonstrations are
    draws from that proposal; they are not, and the bias is that a demonstration's weight is
    ``U / (... + (N_d/N) pi_BC)`` instead of ``U / (... + (N_d/N) pi_E)``: where BC is sharper than the
    expert's own noise the demonstrations are under-weighted, where it is broader over-weighted. As the
    other components' share grows (N_d/N -> 0) the bias vanishes.

    Args:
        parts: M batches with the same horizon (their common keys are kept).
        policies: M policies (``log_prob_td`` / ``log_prob`` / a TorchRL actor's ``get_dist``), part m's first.
        baseline: U.

    Returns:
        ``(pooled, sizes)``: the ``[sum N_m, T]`` batch and ``[N_1, ..., N_M]``.

    Raises:
        ValueError: different numbers of parts and policies, or different horizons.

    Example:
        >>> from tensordict import TensorDict
        >>> from reirl_torch.policies import UniformPolicy
        >>> part = Trajectories(TensorDict({keys.STATE: torch.zeros(2, 3, dtype=torch.long),
        ...                                 keys.ACTION: torch.zeros(2, 3, dtype=torch.long)}, [2, 3]))
        >>> pooled, sizes = mixture_components([part, part], [UniformPolicy(2), UniformPolicy(2)], UniformPolicy(2))
        >>> sizes, pooled.mixture_log_importance_weights(sizes).abs().max().item() < 1e-12
        ([2, 2], True)
    """
    if len(parts) != len(policies) or not parts:
        raise ValueError(f"mixture_components: give one policy per part, got {len(parts)} parts and {len(policies)} policies.")
    horizons = {p.horizon for p in parts}
    if len(horizons) != 1:
        raise ValueError(f"mixture_components: the parts have different horizons {sorted(horizons)}; bring them to one "
                         "fixed horizon first (Trajectories.to_absorbing(horizon=...)).")
    common = set.intersection(*[set(p.td.keys(True, True)) for p in parts])
    pooled = []
    for m, part in enumerate(parts):
        td = part.td.select(*[k for k in part.td.keys(True, True) if k in common and k not in
                              (keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB, keys.COMPONENT_LOG_PROBS)])
        lived = part.lived
        zero = torch.zeros((), dtype=torch.float64)
        with torch.no_grad():
            rows = [torch.where(lived, policy_log_prob(p, part.td).to(torch.float64), zero) for p in policies]
            log_u = torch.where(lived, baseline_log_prob(baseline, part.td).to(torch.float64), zero)
        comp = torch.stack(rows, -1)
        td.set(keys.COMPONENT_LOG_PROBS, comp)
        td.set(keys.SAMPLING_LOG_PROB, comp[..., m].clone())
        td.set(keys.BASELINE_LOG_PROB, log_u)
        pooled.append(Trajectories(td))
    return Trajectories.cat(pooled), [len(p) for p in parts]
