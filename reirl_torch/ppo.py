"""Policy recovery from a learned reward with TorchRL PPO (the one module of reirl_torch that holds PPO).

RE-IRL returns reward weights theta (section 4); to act, a policy must be trained on the learned reward
``R(s, a) = theta . f(s, a)``. On tabular envs the exact planner does that; this module does it
model-free with TorchRL's ``ClipPPOLoss`` + ``GAE`` + ``Collector``, as one would on an env without a
model, and reports the recovered policy's *true* reward per step next to the exact planner's under the
*same* learned reward (the paper's protocol: :func:`reirl_torch.protocol.evaluate`).

Pieces:

* :class:`LearnedRewardTransform`: a TorchRL transform that replaces the env's reward by theta . f of
  the step (root + ``"next"`` data) and keeps the env's reward under ``("next", keys.TRUE_REWARD)``.
* :func:`recover_policy`: PPO on the transformed env; returns a :class:`RecoveryResult`.
* :func:`recover_from_checkpoint` / :func:`recover_from_reward`: entry points of ``reirl recover``.

Example:
    >>> import torch
    >>> from reirl_torch import envs
    >>> from reirl_torch.features import TabularFeatures, LinearReward
    >>> env = envs.make("racetrack", batch_size=[4], seed=0, max_steps=10)
    >>> m = env.model
    >>> reward = LinearReward(TabularFeatures(m.feature_table), m.true_theta)
    >>> tenv = make_learned_reward_env(env, reward)
    >>> td = tenv.rollout(3)
    >>> td["next", "reward"].shape, td["next", "true_reward"].shape
    (torch.Size([4, 3, 1]), torch.Size([4, 3, 1]))
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from reirl_torch import keys
from reirl_torch.features import FeatureMap, LinearReward

__all__ = [
    "LearnedRewardTransform",
    "make_learned_reward_env",
    "TabularPolicyNet",
    "build_actor_critic",
    "RecoveryResult",
    "recover_policy",
    "recover_from_reward",
    "recover_from_checkpoint",
    "greedy_action_table",
]


# ----------------------------------------------------------------------------------------------------
# the learned-reward transform
# ----------------------------------------------------------------------------------------------------
class LearnedRewardTransform(Transform):
    """Replace the env's reward by the learned reward ``theta . f`` of each step (section 2).

    The feature map reads keys of a *step* tensordict: root entries at time t (``keys.STATE``,
    ``keys.ACTION``, ``keys.STEP_COUNT``, ...) and the ``"next"`` entries at t+1 (tabular envs write the
    transition's feature row under ``("next", keys.FEATURE_INDEX)``). A transform's ``_step`` gets the
    two halves separately, so it builds that view: ``root.exclude("next")`` with ``"next"`` set to the
    step's output (shallow: no tensor is copied). The env's own reward is kept under
    ``("next", true_reward_key)`` for reporting.

    Args:
        reward: the learned reward (feature map + theta).
        reward_key: the env's reward key (default ``keys.REWARD``).
        true_reward_key: where the env's reward is kept (default ``keys.TRUE_REWARD``).

    Example:
        >>> import torch
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> env = envs.make("racetrack", batch_size=[2], seed=0)
        >>> t = LearnedRewardTransform(LinearReward(TabularFeatures(env.model.feature_table),
        ...                                         torch.tensor([0.0, 0.0, 1.0])))
        >>> TransformedEnv(env, t).rollout(2)["next", "reward"].flatten().tolist()
        [1.0, 1.0, 1.0, 1.0]
    """

    def __init__(
        self,
        reward: LinearReward,
        reward_key: NestedKey = keys.REWARD,
        true_reward_key: NestedKey = keys.TRUE_REWARD,
    ) -> None:
        if not isinstance(reward, LinearReward):
            raise TypeError(
                f"LearnedRewardTransform(reward=...): expected a reirl_torch.features.LinearReward, got "
                f"{type(reward).__name__}; build one with LinearReward(feature_map, theta)."
            )
        super().__init__(in_keys=[], out_keys=[])
        self.reward = reward
        self.reward_key = reward_key
        self.true_reward_key = true_reward_key

    def learned_reward(self, step: TensorDictBase) -> torch.Tensor:
        """``[*batch, 1]`` learned reward of a step tensordict (root at t + ``"next"`` at t+1)."""
        with torch.no_grad():
            return self.reward.reward(step).unsqueeze(-1).to(torch.float32)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        step = tensordict.exclude(keys.NEXT)
        step.set(keys.NEXT, next_tensordict)
        r = self.learned_reward(step)
        true_r = next_tensordict.get(self.reward_key, None)
        if true_r is None:
            raise KeyError(
                f"LearnedRewardTransform: the env's step output has no reward under {self.reward_key!r}; "
                f"pass reward_key= with the env's reward key (env.reward_key)."
            )
        next_tensordict.set(self.true_reward_key, true_r)
        next_tensordict.set(self.reward_key, r.reshape(true_r.shape))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # the true reward is declared in the observation spec (so collectors keep it); reset has none
        shape = (*tensordict_reset.batch_size, 1)
        tensordict_reset.set(self.true_reward_key, torch.zeros(shape, device=tensordict_reset.device))
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline use on a collected step batch: rewrite ``("next", reward)`` from the learned reward."""
        r = self.learned_reward(tensordict)
        nxt = tensordict.get(keys.NEXT)
        true_r = nxt.get(self.reward_key, None)
        if true_r is not None:
            nxt.set(self.true_reward_key, true_r)
            r = r.reshape(true_r.shape)
        nxt.set(self.reward_key, r)
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        reward_spec = self.parent.full_reward_spec[self.reward_key] if self.parent is not None else None
        shape = reward_spec.shape if reward_spec is not None else (*observation_spec.shape, 1)
        observation_spec[self.true_reward_key] = Unbounded(
            shape=shape, dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec


def make_learned_reward_env(env: EnvBase, reward: LinearReward) -> TransformedEnv:
    """``TransformedEnv(env, LearnedRewardTransform(reward))``.

    Example:
        >>> import torch
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> env = envs.make("racetrack", batch_size=[2], seed=0)
        >>> r = LinearReward(TabularFeatures(env.model.feature_table), env.model.true_theta)
        >>> make_learned_reward_env(env, r).rollout(1)["next", "true_reward"].shape
        torch.Size([2, 1, 1])
    """
    return TransformedEnv(env, LearnedRewardTransform(reward, reward_key=env.reward_key))


# ----------------------------------------------------------------------------------------------------
# networks
# ----------------------------------------------------------------------------------------------------
class TabularPolicyNet(nn.Module):
    """Input encoder + MLP head for tabular envs: ``(state, observation) -> [*, out_dim]``.

    ``input="observation"``: the structured float observation, standardized with the model's
    observation table statistics (generalizes across states: fast on the racetrack).
    ``input="state"``: a learned embedding of the state index (= one-hot + linear layer; exact tabular).
    ``input="both"``: their concatenation.

    Args:
        num_states: S.
        obs_mean, obs_std: ``[d]`` standardization of the observation.
        out_dim: logits (A) or 1 (value).
        input: ``"observation"``, ``"state"`` or ``"both"``.
        hidden: hidden widths.
        embed_dim: width of the state embedding.

    Example:
        >>> net = TabularPolicyNet(10, torch.zeros(4), torch.ones(4), out_dim=5, input="both")
        >>> net(torch.tensor([1, 2]), torch.rand(2, 4)).shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        num_states: int,
        obs_mean: torch.Tensor,
        obs_std: torch.Tensor,
        out_dim: int,
        input: str = "observation",
        hidden: Sequence[int] = (64, 64),
        embed_dim: int = 32,
    ) -> None:
        super().__init__()
        if input not in ("observation", "state", "both"):
            raise ValueError(f"TabularPolicyNet: input must be 'observation', 'state' or 'both', got {input!r}.")
        self.input = input
        self.register_buffer("obs_mean", obs_mean.to(torch.float32).clone())
        self.register_buffer("obs_std", obs_std.to(torch.float32).clamp_min(1e-6).clone())
        width = 0
        if input in ("observation", "both"):
            width += obs_mean.shape[0]
        if input in ("state", "both"):
            self.embed = nn.Embedding(num_states, embed_dim)
            nn.init.normal_(self.embed.weight, std=0.1)
            width += embed_dim
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        last = nn.Linear(width, out_dim)
        layers.append(last)
        self.net = nn.Sequential(*layers)
        self.last = last

    def forward(self, state: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        parts = []
        if self.input in ("observation", "both"):
            parts.append((observation.to(torch.float32) - self.obs_mean) / self.obs_std)
        if self.input in ("state", "both"):
            parts.append(self.embed(state.long()))
        return self.net(torch.cat(parts, -1))


def build_actor_critic(
    model: Any,
    *,
    input: str = "both",
    hidden: Sequence[int] = (64, 64),
    embed_dim: int = 32,
) -> tuple[Any, Any]:
    """Categorical PPO actor (``ProbabilisticActor``, writes ``keys.ACTION`` and ``keys.PPO_LOG_PROB``)
    and value operator (writes ``keys.STATE_VALUE``) over a tabular model's state/observation.

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> actor, critic = build_actor_critic(make_racetrack_model())
        >>> sorted(map(str, actor.out_keys))
        ['action', 'logits', 'ppo_log_prob']
    """
    from torchrl.modules import ProbabilisticActor, ValueOperator

    obs_table = model.observation_table
    if obs_table is None:
        obs_table = torch.arange(model.num_states, dtype=torch.float32)[:, None]
    mean, std = obs_table.float().mean(0), obs_table.float().std(0)
    S, A = model.num_states, model.num_actions
    actor_net = TabularPolicyNet(S, mean, std, A, input=input, hidden=hidden, embed_dim=embed_dim)
    with torch.no_grad():  # near-uniform initial policy (standard PPO init of the policy head)
        actor_net.last.weight.mul_(0.01)
        actor_net.last.bias.zero_()
    critic_net = TabularPolicyNet(S, mean, std, 1, input=input, hidden=hidden, embed_dim=embed_dim)
    in_keys = [keys.STATE, keys.OBSERVATION]
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=in_keys, out_keys=["logits"]),
        in_keys=["logits"],
        out_keys=[keys.ACTION],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=keys.PPO_LOG_PROB,
    )
    critic = ValueOperator(critic_net, in_keys=in_keys, out_keys=[keys.STATE_VALUE])
    return actor, critic


def greedy_action_table(actor: Any, model: Any, batch: int = 8192) -> torch.Tensor:
    """``[S]`` argmax action of the actor on every state (exact for a tabular env).

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> actor, _ = build_actor_critic(m)
        >>> greedy_action_table(actor, m).shape
        torch.Size([5100])
    """
    S = model.num_states
    obs_table = model.observation_table
    if obs_table is None:
        obs_table = torch.arange(S, dtype=torch.float32)[:, None]
    net = actor.module[0] if hasattr(actor, "module") else actor
    out = []
    with torch.no_grad():
        for lo in range(0, S, batch):
            s = torch.arange(lo, min(S, lo + batch))
            td = TensorDict({keys.STATE: s, keys.OBSERVATION: obs_table[s].float()}, [len(s)])
            out.append(net(td)["logits"].argmax(-1))
    return torch.cat(out)


# ----------------------------------------------------------------------------------------------------
# PPO
# ----------------------------------------------------------------------------------------------------
@dataclass(repr=False)
class RecoveryResult:
    """Outcome of :func:`recover_policy`.

    Attributes:
        actor: the trained stochastic PPO actor (``ProbabilisticActor``).
        policy: the greedy PPO policy as a tabular ``[S]`` action table
            (:class:`reirl_torch.policies.TabularPolicy` when available, else the ``[S]`` tensor).
        action_table: ``[S]`` greedy actions.
        ppo_true_reward_per_step: the greedy PPO policy's true reward per step (paper protocol).
        planner_true_reward_per_step: the exact planner's, under the same learned theta.
        ratio: ``ppo / planner``.
        ppo_eval: the protocol's full evaluation record of the PPO policy.
        planner_eval: the protocol's record of the planner.
        frames: env frames used for training.
        wall_time_s: training wall time (seconds).
        cpu_time_s: process CPU time of training (seconds).
        history: per-iteration training log (frames, mean learned/true reward per step, losses).
    """

    actor: Any
    policy: Any
    action_table: torch.Tensor
    ppo_true_reward_per_step: float
    planner_true_reward_per_step: float
    ratio: float
    ppo_eval: Any = None
    planner_eval: Any = None
    frames: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    history: list[dict] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The headline figures as a flat dict (what ``reirl recover`` prints)."""
        out = {
            "ppo_true_reward_per_step": self.ppo_true_reward_per_step,
            "planner_true_reward_per_step": self.planner_true_reward_per_step,
            "ratio": self.ratio,
            "frames": self.frames,
            "wall_time_s": round(self.wall_time_s, 2),
            "cpu_time_s": round(self.cpu_time_s, 2),
        }
        if isinstance(self.ppo_eval, dict):
            for k in ("steps_to_goal", "goal_reached_fraction", "offtrack_rate"):
                out[f"ppo_{k}"] = self.ppo_eval.get(k)
        return out

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.summary().items())
        return f"RecoveryResult({body})"


def _make_env(env_name_or_env: Any, num_envs: int, horizon: int, seed: int, env_kwargs: dict | None) -> EnvBase:
    if isinstance(env_name_or_env, str):
        from reirl_torch import envs

        return envs.make(env_name_or_env, batch_size=[num_envs], max_steps=horizon, seed=seed, **(env_kwargs or {}))
    env = env_name_or_env
    if not isinstance(env, EnvBase):
        raise TypeError(
            f"recover_policy(env_name_or_env=...): expected an env name or a TorchRL EnvBase, got "
            f"{type(env).__name__}."
        )
    if getattr(env, "max_steps", horizon) != horizon:
        raise ValueError(
            f"recover_policy: the env truncates at max_steps={env.max_steps} but horizon={horizon}; build the "
            f"env with max_steps=horizon (or pass its name) so that trajectories are truncated at the horizon."
        )
    return env


def evaluate_action_table(
    model: Any, action_table: torch.Tensor, *, seed: int = 0, **protocol_kwargs: Any
) -> tuple[dict[str, Any], Any]:
    """Paper-protocol evaluation (:func:`reirl_torch.protocol.evaluate`) of an ``[S]`` action table.

    Returns:
        ``(record, policy)``: the protocol's metrics dict and the :class:`~reirl_torch.policies.TabularPolicy`.

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> rec, _ = evaluate_action_table(m, torch.zeros(m.num_states, dtype=torch.long), num_trials=10)
        >>> rec["reward_per_step"]
        0.0
    """
    from reirl_torch import protocol
    from reirl_torch.policies import TabularPolicy

    policy = TabularPolicy(action_table.long(), num_actions=model.num_actions)
    return protocol.evaluate(model, policy, seed=seed, **protocol_kwargs), policy


def evaluate_planner(model: Any, theta: torch.Tensor, *, seed: int = 0, **protocol_kwargs: Any) -> dict[str, Any]:
    """Paper-protocol metrics of the exact planner's greedy policy under reward weights ``theta``
    (:func:`reirl_torch.protocol.evaluate_reward`)."""
    from reirl_torch import protocol

    return protocol.evaluate_reward(model, theta, seed=seed, **protocol_kwargs)


def recover_policy(
    env_name_or_env: Any,
    reward: LinearReward,
    *,
    total_frames: int = 2_000_000,
    num_envs: int = 500,
    horizon: int = 50,
    lr: float = 1e-3,
    seed: int = 0,
    steps_per_batch: int | None = None,
    num_epochs: int = 4,
    minibatch_size: int = 4096,
    gamma: float | None = None,
    lmbda: float = 0.95,
    clip_epsilon: float = 0.2,
    entropy_coeff: float = 0.01,
    critic_coeff: float = 0.5,
    max_grad_norm: float = 0.5,
    input: str = "both",
    hidden: Sequence[int] = (64, 64),
    embed_dim: int = 32,
    anneal_lr: bool = True,
    normalize_reward: bool = True,
    evaluate: bool = True,
    protocol_kwargs: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    num_threads: int | None = 1,
    log_every: int = 0,
) -> RecoveryResult:
    """Train a categorical PPO policy on the learned reward ``theta . f`` and evaluate it.

    The env is wrapped with :class:`LearnedRewardTransform`, so PPO only ever sees the learned reward;
    trajectories are truncated at ``horizon`` (``truncated``, not ``terminated``: GAE bootstraps from
    V(s_H), so the discounted objective matches the planner's, gamma = ``model.gamma``).

    Args:
        env_name_or_env: a registered env name (built with ``batch_size=[num_envs]``,
            ``max_steps=horizon``) or a batched tabular env truncating at ``horizon``.
        reward: the learned reward (feature map + theta).
        total_frames: env steps for training (rounded up to whole batches of ``num_envs * steps_per_batch``).
        num_envs: parallel envs.
        horizon: trajectory length (truncation).
        lr: Adam learning rate (linearly annealed to 0 when ``anneal_lr``).
        seed: seeds torch (networks, sampling) and the env.
        steps_per_batch: env steps per env per PPO iteration (default ``horizon``).
        num_epochs: PPO epochs per batch.
        minibatch_size: PPO minibatch size.
        gamma: discount (default ``model.gamma``).
        lmbda: GAE lambda.
        clip_epsilon: PPO clip.
        entropy_coeff: entropy bonus.
        critic_coeff: value-loss weight.
        max_grad_norm: gradient clipping.
        input: network input ``"observation"`` / ``"state"`` / ``"both"`` (see :class:`TabularPolicyNet`);
            ``"both"`` is what reaches the planner on the racetrack (``benchmarks/bench_ppo.py``).
        hidden: hidden widths of actor and critic.
        embed_dim: state-embedding width.
        anneal_lr: linear lr decay.
        normalize_reward: train on ``theta / max|theta|`` (the optimal policy is invariant to a positive
            rescaling; the planner of :func:`reirl_torch.protocol.evaluate_reward` does the same). An
            unregularized RE-IRL fit can return ``|theta| ~ 1e6`` (unbounded dual), which PPO's critic
            cannot fit; the history's learned rewards are then in the normalized units.
        evaluate: run the paper protocol on the greedy policy and the planner; otherwise the
            figures are NaN.
        protocol_kwargs: extra kwargs of :func:`reirl_torch.protocol.evaluate` (``num_trials``, ``horizon``).
        env_kwargs: extra kwargs of ``reirl_torch.envs.make`` when ``env_name_or_env`` is a name.
        num_threads: ``torch.set_num_threads`` during training (restored afterwards). Default 1: the
            networks are small, and on a loaded machine extra intra-op threads make PPO ~30x slower.
        log_every: print a line every this many iterations (0: silent).

    Returns:
        :class:`RecoveryResult`.

    Example:
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> m = envs.make("racetrack", batch_size=[1]).model
        >>> r = LinearReward(TabularFeatures(m.feature_table), m.true_theta)
        >>> res = recover_policy("racetrack", r, total_frames=2000, num_envs=20, horizon=50, evaluate=False)
        >>> res.action_table.shape
        torch.Size([5100])
    """
    from torchrl.collectors import Collector
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    for name, v in (("total_frames", total_frames), ("num_envs", num_envs), ("horizon", horizon)):
        if int(v) < 1:
            raise ValueError(f"recover_policy: {name} must be >= 1, got {v}.")
    if not lr > 0:
        raise ValueError(f"recover_policy: lr must be > 0, got {lr}.")
    old_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))
    try:
        torch.manual_seed(seed)
        base_env = _make_env(env_name_or_env, num_envs, horizon, seed, env_kwargs)
        model = base_env.model
        gamma = float(model.gamma if gamma is None else gamma)
        train_reward = reward
        if normalize_reward:
            scale = reward.theta.detach().abs().max()
            if scale > 0 and torch.isfinite(scale):
                train_reward = LinearReward(reward.feature_map, reward.theta.detach() / scale)
        env = TransformedEnv(base_env, LearnedRewardTransform(train_reward, reward_key=base_env.reward_key))
        actor, critic = build_actor_critic(model, input=input, hidden=hidden, embed_dim=embed_dim)
        steps_per_batch = int(steps_per_batch or horizon)
        frames_per_batch = num_envs * steps_per_batch
        n_iters = max(1, math.ceil(total_frames / frames_per_batch))
        collector = Collector(
            env,
            actor,
            frames_per_batch=frames_per_batch,
            total_frames=n_iters * frames_per_batch,
            auto_register_policy_transforms=False,
        )
        # pinned key names shared by GAE and the PPO loss (TorchRL's defaults changed across releases)
        shared_keys = dict(
            advantage=keys.ADVANTAGE,
            value_target=keys.VALUE_TARGET,
            value=keys.STATE_VALUE,
            reward=keys.REWARD,
            done=keys.DONE,
            terminated=keys.TERMINATED,
        )
        advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
        advantage.set_keys(**shared_keys)
        loss = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coeff > 0,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            loss_critic_type="smooth_l1",
            normalize_advantage=True,
        )
        loss.set_keys(sample_log_prob=keys.PPO_LOG_PROB, action=keys.ACTION, **shared_keys)
        params = list(loss.parameters())
        optim = torch.optim.Adam(params, lr=lr, eps=1e-5)
        gen = torch.Generator().manual_seed(seed)
        history: list[dict] = []
        frames = 0
        t0, c0 = time.perf_counter(), time.process_time()
        for it, batch in enumerate(collector):
            frac = 1.0 - it / n_iters
            if anneal_lr:
                for g in optim.param_groups:
                    g["lr"] = lr * frac
            frames += batch.numel()
            with torch.no_grad():
                advantage(batch)
            flat = batch.reshape(-1)
            n = flat.numel()
            stats = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
            count = 0
            for _ in range(num_epochs):
                perm = torch.randperm(n, generator=gen)
                for lo in range(0, n, minibatch_size):
                    mb = flat[perm[lo : lo + minibatch_size]]
                    out = loss(mb)
                    total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                    optim.zero_grad(set_to_none=True)
                    total.backward()
                    nn.utils.clip_grad_norm_(params, max_grad_norm)
                    optim.step()
                    for k in stats:
                        if k in out.keys():
                            stats[k] += float(out[k].detach())
                    count += 1
            collector.update_policy_weights_()
            rec = {
                "iteration": it,
                "frames": frames,
                "learned_reward_per_step": float(batch["next", keys.REWARD].mean()),
                "true_reward_per_step": float(batch["next", keys.TRUE_REWARD].mean()),
                **{k: v / max(count, 1) for k, v in stats.items()},
            }
            history.append(rec)
            if log_every and (it % log_every == 0 or it == n_iters - 1):
                print(
                    f"[ppo] it {it:4d} frames {frames:9d} learned r/step {rec['learned_reward_per_step']:+.4f} "
                    f"true r/step {rec['true_reward_per_step']:+.4f} "
                    f"t {time.perf_counter() - t0:6.1f}s",
                    flush=True,
                )
        collector.shutdown()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        actions = greedy_action_table(actor, model)
    finally:
        torch.set_num_threads(old_threads)

    ppo_eval = planner_eval = None
    policy: Any = actions
    ppo_r = planner_r = ratio = float("nan")
    if evaluate:
        ppo_eval, policy = evaluate_action_table(model, actions, seed=seed, **(protocol_kwargs or {}))
        planner_eval = evaluate_planner(model, reward.theta.detach(), seed=seed, **(protocol_kwargs or {}))
        ppo_r = float(ppo_eval["reward_per_step"])
        planner_r = float(planner_eval["reward_per_step"])
        ratio = ppo_r / planner_r if planner_r != 0 else float("nan")
    return RecoveryResult(
        actor=actor,
        policy=policy,
        action_table=actions,
        ppo_true_reward_per_step=ppo_r,
        planner_true_reward_per_step=planner_r,
        ratio=ratio,
        ppo_eval=ppo_eval,
        planner_eval=planner_eval,
        frames=frames,
        wall_time_s=wall,
        cpu_time_s=cpu,
        history=history,
    )


# ----------------------------------------------------------------------------------------------------
# CLI entry points
# ----------------------------------------------------------------------------------------------------
def recover_from_reward(
    env_name: str, feature_map: FeatureMap, theta: torch.Tensor, **ppo_kwargs: Any
) -> RecoveryResult:
    """:func:`recover_policy` on ``env_name`` with the reward ``LinearReward(feature_map, theta)``.

    Example:
        >>> from reirl_torch.features import TabularFeatures
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> res = recover_from_reward("racetrack", TabularFeatures(m.feature_table), m.true_theta,
        ...                           total_frames=1000, num_envs=20, evaluate=False)
        >>> res.frames
        1000
    """
    theta = torch.as_tensor(theta).detach().to(torch.get_default_dtype())
    return recover_policy(env_name, LinearReward(feature_map, theta), **ppo_kwargs)


def recover_from_checkpoint(ckpt_path: str, **ppo_kwargs: Any) -> RecoveryResult:
    """Recover a policy from a RE-IRL Lightning checkpoint (``reirl recover --ckpt CKPT``).

    Loads ``reirl_torch.lightning.REIRLModule.load_from_checkpoint(ckpt_path)`` and runs
    :func:`recover_from_reward` with its env (``hparams.env`` or ``hparams.env_name``, plus
    ``hparams.env_kwargs``), ``loss.feature_map`` and ``loss.theta``. ``env_name`` in ``ppo_kwargs``
    overrides the checkpoint's; the other ``ppo_kwargs`` go to :func:`recover_policy`.

    Raises:
        ValueError: when the checkpoint is missing/corrupt or names no env.
    """
    from reirl_torch.lightning import REIRLModule  # the lead's module

    module = REIRLModule.load_from_checkpoint(ckpt_path, map_location="cpu")
    hp = module.hparams
    env_name = ppo_kwargs.pop("env_name", None) or hp.get("env_name", None) or hp.get("env", None)
    if env_name is None:
        raise ValueError(
            f"recover_from_checkpoint({ckpt_path!r}): the checkpoint's hparams have no 'env'/'env_name' "
            f"(hparams: {sorted(hp)}); pass env_name=..."
        )
    if hp.get("env_kwargs") and "env_kwargs" not in ppo_kwargs:
        ppo_kwargs["env_kwargs"] = {k: v for k, v in dict(hp["env_kwargs"]).items() if k not in ("batch_size", "seed", "max_steps")}
    feature_map = module.loss.feature_map
    theta = module.loss.theta.detach().reshape(-1)
    return recover_from_reward(env_name, feature_map, theta, **ppo_kwargs)
