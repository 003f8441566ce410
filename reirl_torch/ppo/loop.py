"""The PPO loop on TorchRL parts: ``Collector`` + ``GAE`` + ``ClipPPOLoss`` (:func:`train_ppo`).

Example:
    >>> from reirl_torch import envs
    >>> train_ppo(envs.make("cartpole", batch_size=[4]), None, total_frames=64, frames_per_batch=64).frames
    64
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase, TransformedEnv

from reirl_torch import keys
from reirl_torch.ppo.networks import (PolicyConfig, PolicyNet, _input_nets, build_actor_critic, plain_actor, plain_critic,
                                      policy_config_for, set_obs_stats)
from reirl_torch.ppo.rollout import lean_rollout_for
from reirl_torch.ppo.transform import LearnedRewardTransform
from reirl_torch.ppo.update import LeanPPOUpdate

__all__ = ["PPOResult", "train_ppo", "STANDARDIZE", "OBS_NORM", "REWARD_NORM", "resolve_device"]

STANDARDIZE = ("none", "scale", "center")


@dataclass(repr=False)
class PPOResult:
    """Outcome of :func:`train_ppo`.

    Attributes:
        actor: the trained stochastic actor (``ProbabilisticActor``).
        critic: the value operator.
        config: the actor's :class:`PolicyConfig`.
        frames: env steps used for training.
        history: one dict per iteration: ``frames``, ``learned_reward_per_step`` (what PPO saw, after
            standardization), ``true_reward_per_step``, ``episode_true_return`` (mean true return of the
            episodes that ended in this batch; NaN if none), the PPO losses.
        evaluations: the dicts returned by ``eval_fn`` (each with its ``frames``).
        reward_loc, reward_scale: the learned reward's standardization (0 / 1 when none).
        wall_time_s, cpu_time_s: training time (wall, process CPU).
    """

    actor: Any
    critic: Any
    config: PolicyConfig
    frames: int = 0
    history: list[dict] = field(default_factory=list)
    evaluations: list[dict] = field(default_factory=list)
    reward_loc: float = 0.0
    reward_scale: float = 1.0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0

    def __repr__(self) -> str:
        last = self.history[-1] if self.history else {}
        return (f"PPOResult(kind={self.config.kind}, frames={self.frames}, "
                f"last_true_reward_per_step={last.get('true_reward_per_step', float('nan')):.4g}, "
                f"wall_time_s={self.wall_time_s:.1f})")


class _EpisodeTracker:
    """Running true returns of the envs of a batched collector ([B, T] batches, time last)."""

    def __init__(self) -> None:
        self.running: torch.Tensor | None = None

    def update(self, batch: TensorDictBase) -> list[float]:
        b = batch if batch.batch_dims == 2 else batch.unsqueeze(0)
        r = b.get((keys.NEXT, keys.TRUE_REWARD)).reshape(b.shape[0], b.shape[1]).to(torch.float64)
        done = b.get((keys.NEXT, keys.DONE)).reshape(b.shape[0], b.shape[1])
        if self.running is None or self.running.shape[0] != b.shape[0]:
            self.running = torch.zeros(b.shape[0], dtype=torch.float64)
        out: list[float] = []
        for t in range(b.shape[1]):
            self.running += r[:, t]
            d = done[:, t]
            if d.any():
                out += self.running[d].tolist()
                self.running[d] = 0.0
        return out


def _progress_bar(enabled: bool, total: int) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="frames", desc="PPO", dynamic_ncols=True, leave=True)


OBS_NORM = ("first_batch", "running")
REWARD_NORM = ("none", "return")


def resolve_device(device: str | torch.device | None) -> torch.device | None:
    """``device`` as a ``torch.device`` (None stays None), refused before any work when it is not usable here.

    Example:
        >>> resolve_device("cpu"), resolve_device(None)
        (device(type='cpu'), None)
    """
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda', got {device!r} ({e}).") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r}, but this torch build sees no CUDA device; use device='cpu' (or a "
                         "CUDA build of torch on a machine with a GPU).")
    if dev.type not in ("cpu", "cuda", "mps", "xpu"):
        raise ValueError(f"device={device!r}: PPO runs on 'cpu' or an accelerator ('cuda', 'mps', 'xpu').")
    return dev


class _RunningMoments:
    """Mean and std of every row seen so far (Chan et al.'s parallel update, in float64).

    Not TorchRL's ``VecNorm``: as an env transform it updates its statistics at every collected step, so the
    networks would see other statistics during a batch's PPO epochs than the ones its log-probabilities were
    computed with; here they change only between PPO iterations.
    """

    def __init__(self) -> None:
        self.count = 0
        self.mean: torch.Tensor | None = None
        self.m2: torch.Tensor | None = None

    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to("cpu", torch.float64)
        n, mean = x.shape[0], x.mean(0)
        m2 = ((x - mean) ** 2).sum(0)
        if self.mean is None:
            self.count, self.mean, self.m2 = n, mean, m2
            return
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * n / total
        self.m2 = self.m2 + m2 + delta**2 * self.count * n / total
        self.count = total

    def mean_std(self) -> tuple[torch.Tensor, torch.Tensor]:
        var = self.m2 / max(self.count - 1, 1)
        return self.mean.float(), var.sqrt().float()


class _ReturnScale:
    """Divides rewards by the running std of the per-env discounted return (gymnasium's ``NormalizeReward``).

    The return accumulator ``G`` of each env carries over from one batch to the next and restarts after an
    episode's last step; the std comes from every ``G_t`` seen so far, this batch's included.
    """

    def __init__(self, gamma: float, epsilon: float = 1e-8) -> None:
        self.gamma, self.epsilon = float(gamma), float(epsilon)
        self.moments = _RunningMoments()
        self.G: torch.Tensor | None = None

    def __call__(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        r = reward.detach().to("cpu", torch.float64)
        d = done.detach().to("cpu").reshape(r.shape).bool()
        shape = r.shape
        # batches are [*B, T, 1] (or [T, 1] for an unbatched env): time is the dimension before the last
        rt = r.reshape(-1, shape[-2], 1) if r.dim() >= 3 else r.reshape(1, shape[0], 1)
        dt = d.reshape(rt.shape)
        if self.G is None or self.G.shape[0] != rt.shape[0]:
            self.G = torch.zeros(rt.shape[0], 1, dtype=torch.float64)
        returns = torch.empty_like(rt)
        for t in range(rt.shape[1]):
            self.G = self.gamma * self.G + rt[:, t]
            returns[:, t] = self.G
            self.G = torch.where(dt[:, t], torch.zeros_like(self.G), self.G)
        self.moments.update(returns.reshape(-1, 1))
        std = float(self.moments.mean_std()[1].double().item()) if self.moments.count > 1 else 1.0
        return (reward / math.sqrt(std**2 + self.epsilon)).to(reward.dtype)


def train_ppo(
    env: EnvBase,
    reward: Any | None = None,
    *,
    total_frames: int = 100_000,
    frames_per_batch: int = 2048,
    num_epochs: int = 10,
    minibatch_size: int = 256,
    lr: float = 3e-4,
    gamma: float = 0.99,
    lmbda: float = 0.95,
    clip_epsilon: float = 0.2,
    entropy_coeff: float = 0.0,
    critic_coeff: float = 0.5,
    max_grad_norm: float = 0.5,
    hidden: Sequence[int] = (64, 64),
    standardize: str = "scale",
    anneal_lr: bool = True,
    loss_critic_type: str = "smooth_l1",
    obs_norm: str = "first_batch",
    reward_norm: str = "none",
    device: str | torch.device | None = None,
    seed: int = 0,
    actor: Any | None = None,
    critic: Any | None = None,
    policy_config: dict[str, Any] | None = None,
    batch_hook: Callable[[TensorDictBase, int], None] | None = None,
    iteration_hook: Callable[[Any, int, int], None] | None = None,
    eval_fn: Callable[[Any], dict] | None = None,
    eval_every: int = 0,
    progress: bool = False,
    log_every: int = 0,
    num_threads: int | None = 1,
    lean: bool = True,
) -> PPOResult:
    """PPO (TorchRL ``ClipPPOLoss`` + ``GAE`` + ``Collector``) on ``env``, on a learned reward or the env's.

    Args:
        env: a TorchRL env, batched ``[B]`` (recommended) or not; it must truncate its episodes itself
            (``max_steps`` of the built-in envs, or torchrl's ``StepCounter``). Truncation is
            bootstrapped by GAE from V(s_T); termination is not.
        reward: the learned reward (:class:`~reirl_torch.features.LinearReward` or a module with
            ``reward(step_td)``), applied by :class:`LearnedRewardTransform`; None trains on the env's reward.
        total_frames: env steps (rounded up to whole batches).
        frames_per_batch: env steps per PPO iteration (rounded up to a multiple of B).
        num_epochs, minibatch_size, lr, gamma, lmbda, clip_epsilon, entropy_coeff, critic_coeff,
            max_grad_norm, loss_critic_type: PPO / GAE settings (``lr`` linearly annealed to 0 when
            ``anneal_lr``).
        hidden: hidden widths of fresh actor/critic MLPs.
        standardize: ``"none"``, ``"scale"`` (divide the learned reward by its root mean square) or
            ``"center"`` (subtract its mean, divide by its std; changes the optimum where episodes terminate
            early); the statistics come from the first batch and are then frozen. Ignored when ``reward``
            is None.
        obs_norm: input standardization of fresh networks: ``"first_batch"`` (the mean / std of the first
            batch's observations, then frozen) or ``"running"`` (the mean / std of every observation seen
            so far, updated after each PPO update so that a batch is optimized with the statistics it was
            collected with; what SB3's ``VecNormalize`` and CleanRL's ``NormalizeObservation`` do). A
            warm-started actor keeps its own statistics, so ``"running"`` needs a fresh actor.
        reward_norm: ``"none"`` or ``"return"``: divide the reward PPO trains on (after ``standardize``) by
            the running std of the per-env discounted return ``G_t = gamma G_{t-1} + r_t`` (reset at
            episode ends), as gymnasium's ``NormalizeReward`` does; a positive rescale, so the optimal
            policy is unchanged, and it keeps the critic's targets near unit scale whatever the reward's.
        device: where the actor, critic, GAE and the PPO loss run (``"cuda"``, ``"cpu"``; None: where
            the networks are, the CPU for fresh ones). The env and the learned reward stay on the env's
            device; the collector moves the data across.
        seed: seeds torch (networks, sampling, minibatches) and the env through the collector.
        actor, critic: warm starts (e.g. a behaviour-cloned actor from
            :func:`reirl_torch.baselines.bc.behavioral_cloning`); fresh ones are built otherwise. A fresh
            actor's input standardization is set from the first batch's observations.
        policy_config: :class:`PolicyConfig` overrides for fresh networks (e.g. ``{"input": "both"}``).
        batch_hook: ``hook(batch, iteration)`` called on every collected batch before GAE; it may rewrite
            ``("next", "reward")`` (GAIL's discriminator reward) or record statistics.
        iteration_hook: ``hook(actor, iteration, frames)`` called after every iteration's PPO update (and
            its input-statistics update), before the next batch is collected; it may change the learned
            ``reward`` in place (e.g. ``reward.theta.copy_(new_theta)``), and the batches collected after it
            are paid the new reward: online iterated RE-IRL, where the reward is refitted on the current
            policy's samples while PPO goes on. The reward's standardization (from the first batch) is kept.
        eval_fn: ``eval_fn(actor) -> dict`` run every ``eval_every`` frames and at the end (its dicts,
            with ``frames`` added, land in ``PPOResult.evaluations``).
        eval_every: frames between evaluations (0: only at the end, when ``eval_fn`` is given).
        progress: show a tqdm progress bar (frames, learned and true reward).
        log_every: print a line every this many iterations (0: silent).
        num_threads: ``torch.set_num_threads`` during training (restored after).
        lean: the plain-tensor paths (the same algorithm, fewer layers): PPO's update by
            :class:`~reirl_torch.ppo.update.LeanPPOUpdate` (``ClipPPOLoss``'s loss without its per-call parameter
            swap; fused Adam; KL, clip fraction and ESS once per epoch, in ``history``) for actors and critics
            :func:`~reirl_torch.ppo.networks.plain_actor` / ``plain_critic`` can read, and the batches of the
            built-in MuJoCo envs from :class:`~reirl_torch.ppo.rollout.LeanRollout` (the collector's batches,
            value for value). False: TorchRL's ``Collector`` and ``ClipPPOLoss`` throughout.

    Returns:
        :class:`PPOResult`.

    Example:
        >>> from reirl_torch import envs
        >>> res = train_ppo(envs.make("pendulum", batch_size=[4], seed=0), None, total_frames=200,
        ...                 frames_per_batch=100, minibatch_size=50, num_epochs=1)
        >>> res.frames, len(res.history)
        (200, 2)
    """
    from torchrl.collectors import Collector
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    for name, v in (("total_frames", total_frames), ("frames_per_batch", frames_per_batch),
                    ("num_epochs", num_epochs), ("minibatch_size", minibatch_size)):
        if int(v) < 1:
            raise ValueError(f"train_ppo: {name} must be >= 1, got {v}.")
    if not lr > 0:
        raise ValueError(f"train_ppo: lr must be > 0, got {lr}.")
    if standardize not in STANDARDIZE:
        raise ValueError(f"train_ppo: standardize must be one of {STANDARDIZE}, got {standardize!r}.")
    if obs_norm not in OBS_NORM:
        raise ValueError(f"train_ppo: obs_norm must be one of {OBS_NORM}, got {obs_norm!r}.")
    if reward_norm not in REWARD_NORM:
        raise ValueError(f"train_ppo: reward_norm must be one of {REWARD_NORM}, got {reward_norm!r}.")
    if obs_norm == "running" and actor is not None:
        raise ValueError("train_ppo: obs_norm='running' updates a fresh actor's input statistics, but a warm-started "
                         "actor was given (it keeps the statistics it was trained with); use obs_norm='first_batch'.")
    device = resolve_device(device)
    if not isinstance(env, EnvBase):
        raise TypeError(f"train_ppo(env=...): expected a TorchRL EnvBase, got {type(env).__name__}.")
    old_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))
    try:
        torch.manual_seed(seed)
        transform = LearnedRewardTransform(reward, reward_key=env.reward_key)
        tenv = TransformedEnv(env, transform)
        fresh_actor = actor is None
        if actor is None:
            actor, _ = build_actor_critic(env, **{"hidden": tuple(hidden), **(policy_config or {})})
        if critic is None:  # built from the env (one that enumerates its states gives exact statistics)
            cfg = getattr(actor, "policy_config", None)
            over = {"hidden": tuple(hidden), **(policy_config or {})}
            if isinstance(cfg, PolicyConfig):
                over = {"hidden": cfg.hidden, "input": cfg.input, "embed_dim": cfg.embed_dim, "activation": cfg.activation}
            _, critic = build_actor_critic(env, **over)
            if not fresh_actor:  # a warm-started actor's input statistics go to the fresh critic too
                nets = _input_nets(actor)
                if nets and isinstance(nets[0], PolicyNet):
                    set_obs_stats([critic], nets[0].obs_mean, nets[0].obs_std)
        if device is not None:
            actor, critic = actor.to(device), critic.to(device)
        config = getattr(actor, "policy_config", None) or policy_config_for(env)
        B = int(env.batch_size.numel()) if len(env.batch_size) else 1
        frames_per_batch = int(math.ceil(frames_per_batch / B) * B)
        n_iters = max(1, math.ceil(total_frames / frames_per_batch))
        collector = (lean_rollout_for(tenv, actor, frames_per_batch=frames_per_batch, seed=seed, device=device,
                                      total_frames=n_iters * frames_per_batch) if lean else None)
        if collector is None:
            collector = Collector(
                tenv, actor, frames_per_batch=frames_per_batch, total_frames=n_iters * frames_per_batch,
                auto_register_policy_transforms=False,
                **({} if device is None else {"policy_device": device, "storing_device": device}),
            )
            collector.set_seed(seed)
        # pinned key names shared by GAE and the PPO loss (TorchRL's defaults changed across releases)
        shared_keys = dict(advantage=keys.ADVANTAGE, value_target=keys.VALUE_TARGET, value=keys.STATE_VALUE,
                           reward=keys.REWARD, done=keys.DONE, terminated=keys.TERMINATED)
        advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
        advantage.set_keys(**shared_keys)
        pa, value_net = (plain_actor(actor), plain_critic(critic)) if lean else (None, None)
        updater = None
        if pa is not None and value_net is not None and list(critic.in_keys) == pa.in_keys:
            params = list(dict.fromkeys([*actor.parameters(), *critic.parameters()]))
            optim = torch.optim.Adam(params, lr=lr, eps=1e-5, fused=True)
            updater = LeanPPOUpdate(lambda *x: pa.dist(pa.params(*x)), value_net, params, optim,
                                    clip_epsilon=clip_epsilon, critic_coeff=critic_coeff, entropy_coeff=entropy_coeff,
                                    loss_critic_type=loss_critic_type, max_grad_norm=max_grad_norm,
                                    log_prob=pa.log_prob)
        else:
            loss = ClipPPOLoss(
                actor, critic, clip_epsilon=clip_epsilon, entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff,
                critic_coeff=critic_coeff, loss_critic_type=loss_critic_type, normalize_advantage=True,
            )
            loss.set_keys(sample_log_prob=config.log_prob_key, action=keys.ACTION, **shared_keys)
            params = list(loss.parameters())
            optim = torch.optim.Adam(params, lr=lr, eps=1e-5)
        gen = torch.Generator().manual_seed(seed)
        history: list[dict] = []
        evaluations: list[dict] = []
        tracker = _EpisodeTracker()
        bar = _progress_bar(progress, n_iters * frames_per_batch)
        last_return: float | None = None  # the bar shows the latest finished episodes' return, never a nan
        frames, next_eval = 0, (eval_every if eval_every else None)
        running_obs = _RunningMoments() if (fresh_actor and obs_norm == "running") else None
        return_scale = _ReturnScale(gamma) if reward_norm == "return" else None
        t0, c0 = time.perf_counter(), time.process_time()
        for it, batch in enumerate(collector):
            if it == 0:
                if fresh_actor and config.input_stats == "batch":
                    obs = batch.get(keys.OBSERVATION).reshape(-1, config.obs_dim).float()
                    set_obs_stats([actor, critic], obs.mean(0), obs.std(0))
                if reward is not None and standardize != "none":
                    raw = batch.get((keys.NEXT, keys.REWARD)).float()
                    if standardize == "center":
                        loc, scale = float(raw.mean()), (float(raw.std()) if raw.numel() > 1 else 1.0)
                    else:  # root mean square: a pure positive rescale to unit per-step magnitude
                        loc, scale = 0.0, float(raw.pow(2).mean().sqrt())
                    transform.set_standardization(loc, scale if scale > 1e-8 else 1.0)
                    batch.set((keys.NEXT, keys.REWARD), (raw - loc) / transform.scale)
            if anneal_lr:
                for g in optim.param_groups:
                    g["lr"] = lr * (1.0 - it / n_iters)
            frames += batch.numel()
            if batch_hook is not None:
                batch_hook(batch, it)
            if return_scale is not None:  # after the hook, so that a rewritten reward (GAIL's) is scaled too
                r = batch.get((keys.NEXT, keys.REWARD))
                batch.set((keys.NEXT, keys.REWARD), return_scale(r, batch.get((keys.NEXT, keys.DONE))))
            episodes = tracker.update(batch)
            with torch.no_grad():
                advantage(batch)
            flat = batch.reshape(-1)
            n = flat.numel()
            stats = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
            count = 0
            if updater is not None:  # plain tensors, flattened once per iteration
                stats.update(updater.run(
                    [flat.get(k) for k in pa.in_keys], flat.get(keys.ACTION), flat.get(config.log_prob_key),
                    flat.get(keys.ADVANTAGE), flat.get(keys.VALUE_TARGET), num_epochs=num_epochs,
                    minibatch_size=minibatch_size, generator=gen))
                count = 1
            for _ in range(num_epochs if updater is None else 0):
                perm = torch.randperm(n, generator=gen)
                for lo in range(0, n, minibatch_size):
                    out = loss(flat[perm[lo : lo + minibatch_size]])
                    total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                    optim.zero_grad(set_to_none=True)
                    total.backward()
                    nn.utils.clip_grad_norm_(params, max_grad_norm)
                    optim.step()
                    for k in stats:
                        if k in out.keys():
                            stats[k] += float(out[k].detach())
                    count += 1
            if running_obs is not None and config.input_stats == "batch":
                running_obs.update(batch.get(keys.OBSERVATION).reshape(-1, config.obs_dim))
                set_obs_stats([actor, critic], *running_obs.mean_std())
            collector.update_policy_weights_()
            if iteration_hook is not None:
                iteration_hook(actor, it, frames)
            rec = {
                "iteration": it,
                "frames": frames,
                "learned_reward_per_step": float(batch["next", keys.REWARD].mean()),
                "true_reward_per_step": float(batch["next", keys.TRUE_REWARD].mean()),
                "episode_true_return": (sum(episodes) / len(episodes)) if episodes else float("nan"),
                "episodes": len(episodes),
                **(stats if updater is not None else {k: v / max(count, 1) for k, v in stats.items()}),
            }
            history.append(rec)
            if eval_fn is not None and next_eval is not None and frames >= next_eval:
                evaluations.append({"frames": frames, **eval_fn(actor)})
                while next_eval <= frames:
                    next_eval += eval_every
            if bar is not None:
                bar.update(batch.numel())
                last_return = rec["episode_true_return"] if episodes else last_return
                shown = {} if last_return is None else {"ep_return": f"{last_return:.1f}"}
                bar.set_postfix(learned=f"{rec['learned_reward_per_step']:+.3f}",
                                true=f"{rec['true_reward_per_step']:+.3f}", **shown)
            if log_every and (it % log_every == 0 or it == n_iters - 1):
                print(
                    f"[ppo] it {it:4d} frames {frames:9d} learned r/step {rec['learned_reward_per_step']:+.4f} "
                    f"true r/step {rec['true_reward_per_step']:+.4f} episode true return "
                    f"{rec['episode_true_return']:.2f} t {time.perf_counter() - t0:6.1f}s",
                    flush=True,
                )
        collector.shutdown()
        if bar is not None:
            bar.close()
        if eval_fn is not None and (not evaluations or evaluations[-1]["frames"] != frames):
            evaluations.append({"frames": frames, **eval_fn(actor)})
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        torch.set_num_threads(old_threads)
    return PPOResult(
        actor=actor, critic=critic, config=config, frames=frames, history=history, evaluations=evaluations,
        reward_loc=float(transform.loc), reward_scale=float(transform.scale), wall_time_s=wall, cpu_time_s=cpu,
    )
