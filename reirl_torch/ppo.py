"""Policy recovery from a learned reward with TorchRL PPO (the one module of reirl_torch that holds PPO).

RE-IRL returns reward weights theta (section 4); to act, a policy must be trained on the learned reward
``R(s, a) = theta . f(s, a)``. This module does that model-free on any TorchRL env, with TorchRL's
``ClipPPOLoss`` + ``GAE`` + ``Collector``; on tabular envs the exact planner is the reference and the
paper-protocol scoring lives in :mod:`reirl_torch.tabular_eval`.

One trajectory through this file: the env is wrapped with :class:`LearnedRewardTransform` (PPO sees
theta . f, the env's reward is kept under ``("next", keys.TRUE_REWARD)``); :func:`build_actor_critic`
builds the actor for the env's action spec (``Categorical`` for discrete actions, ``TanhNormal``
rescaled to the box for bounded continuous ones) and a value net; :func:`train_ppo` runs the loop;
:func:`evaluate_policy` reports the true return over evaluation episodes; :func:`save_policy` /
:func:`load_policy` store the actor weights-only with its :class:`PolicyConfig`.

**Reward standardization** (``standardize=``): the learned reward's mean/std are measured once, on the
first collected batch (under the initial policy), and then frozen so that PPO optimizes a fixed reward.
``"scale"`` divides by the std only: a positive rescale leaves the optimal policy unchanged on every
env. ``"center"`` also subtracts the mean: that changes the optimal policy on envs whose episodes can
terminate early (a negative per-step reward makes ending the episode attractive, a positive one makes
surviving attractive), so use it only on envs that never terminate (Pendulum, the tabular tasks).

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("cartpole", batch_size=[8], seed=0)
    >>> res = train_ppo(env, None, total_frames=256, frames_per_batch=128, seed=0)
    >>> res.frames, res.config.kind
    (256, 'categorical')
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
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
from reirl_torch.tabular_eval import evaluate_action_table, evaluate_planner, greedy_action_table

__all__ = [
    "LearnedRewardTransform",
    "make_learned_reward_env",
    "PolicyConfig",
    "PolicyNet",
    "TabularPolicyNet",
    "policy_config_for",
    "build_actor_critic",
    "PPOResult",
    "train_ppo",
    "evaluate_policy",
    "random_policy_return",
    "save_policy",
    "load_policy",
    "RecoveryResult",
    "recover_policy",
    "recover_from_reward",
    "recover_from_checkpoint",
    "greedy_action_table",
    "evaluate_action_table",
    "evaluate_planner",
]

STANDARDIZE = ("none", "scale", "center")
_POLICY_FORMAT = "reirl_torch.policy/v1"


# ----------------------------------------------------------------------------------------------------
# the learned-reward transform
# ----------------------------------------------------------------------------------------------------
class LearnedRewardTransform(Transform):
    """Replace the env's reward by the learned reward ``(theta . f - loc) / scale`` of each step (section 2).

    The feature map reads keys of a *step* tensordict: root entries at time t (``keys.STATE``,
    ``keys.OBSERVATION``, ``keys.ACTION``, ``keys.STEP_COUNT``, ...) and the ``"next"`` entries at t+1
    (tabular envs write the transition's feature row under ``("next", keys.FEATURE_INDEX)``). A
    transform's ``_step`` gets the two halves separately, so it builds that view: ``root.exclude("next")``
    with ``"next"`` set to the step's output (shallow: no tensor is copied). The env's own reward is kept
    under ``("next", true_reward_key)`` for reporting.

    ``loc`` / ``scale`` (buffers, default 0 / 1) standardize the reward; :func:`train_ppo` sets them from
    its first batch (see the module docstring for when the shift is safe). With ``reward=None`` the
    env's reward passes through unchanged and is also copied to ``true_reward_key`` (plain PPO, or a
    reward rewritten later per batch, as GAIL does).

    Args:
        reward: the learned reward: a :class:`~reirl_torch.features.LinearReward` (feature map + theta),
            any module with a ``reward(step_td) -> [*batch]`` method, or None.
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
        reward: Any | None,
        reward_key: NestedKey = keys.REWARD,
        true_reward_key: NestedKey = keys.TRUE_REWARD,
    ) -> None:
        if reward is not None and not callable(getattr(reward, "reward", None)):
            raise TypeError(
                f"LearnedRewardTransform(reward=...): expected a reirl_torch.features.LinearReward (or a module "
                f"with a reward(step_td) method), got {type(reward).__name__}; build one with "
                f"LinearReward(feature_map, theta)."
            )
        super().__init__(in_keys=[], out_keys=[])
        self.reward = reward
        self.reward_key = reward_key
        self.true_reward_key = true_reward_key
        self.register_buffer("loc", torch.zeros(()))
        self.register_buffer("scale", torch.ones(()))

    def set_standardization(self, loc: float, scale: float) -> None:
        """Set the affine map ``r -> (r - loc) / scale`` (``scale > 0``)."""
        if not (math.isfinite(loc) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"LearnedRewardTransform: need finite loc and scale > 0, got loc={loc}, scale={scale}.")
        self.loc.fill_(float(loc))
        self.scale.fill_(float(scale))

    def learned_reward(self, step: TensorDictBase) -> torch.Tensor:
        """``[*batch, 1]`` standardized learned reward of a step tensordict (root at t + ``"next"`` at t+1)."""
        with torch.no_grad():
            r = self.reward.reward(step).unsqueeze(-1).to(torch.float32)
            return (r - self.loc) / self.scale

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        true_r = next_tensordict.get(self.reward_key, None)
        if true_r is None:
            raise KeyError(
                f"LearnedRewardTransform: the env's step output has no reward under {self.reward_key!r}; "
                f"pass reward_key= with the env's reward key (env.reward_key)."
            )
        next_tensordict.set(self.true_reward_key, true_r.clone())
        if self.reward is not None:
            step = tensordict.exclude(keys.NEXT)
            step.set(keys.NEXT, next_tensordict)
            next_tensordict.set(self.reward_key, self.learned_reward(step).reshape(true_r.shape))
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
        nxt = tensordict.get(keys.NEXT)
        true_r = nxt.get(self.reward_key, None)
        if self.true_reward_key not in nxt.keys() and true_r is not None:
            nxt.set(self.true_reward_key, true_r.clone())
        if self.reward is None:
            return tensordict
        r = self.learned_reward(tensordict)
        nxt.set(self.reward_key, r.reshape(true_r.shape) if true_r is not None else r)
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        reward_spec = self.parent.full_reward_spec[self.reward_key] if self.parent is not None else None
        shape = reward_spec.shape if reward_spec is not None else (*observation_spec.shape, 1)
        observation_spec[self.true_reward_key] = Unbounded(
            shape=shape, dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec


def make_learned_reward_env(env: EnvBase, reward: Any | None) -> TransformedEnv:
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
# networks and actor/critic builders (one per action type)
# ----------------------------------------------------------------------------------------------------
@dataclass
class PolicyConfig:
    """Everything needed to rebuild a PPO actor/critic pair (saved next to the weights).

    Attributes:
        kind: ``"categorical"`` (integer actions of a ``Categorical`` spec), ``"tanh_normal"`` (a box-bounded
            continuous action, TanhNormal rescaled to ``[action_low, action_high]``) or ``"tabular"``
            (categorical actions over a tabular env's state index and observation).
        obs_dim: width of ``keys.OBSERVATION``.
        action_dim: number of actions (categorical, tabular) or action size (tanh_normal).
        hidden: hidden widths of actor and critic MLPs (tanh).
        action_low, action_high: the action box (tanh_normal).
        num_states, input, embed_dim: tabular only (see :class:`TabularPolicyNet`).
        log_prob_key: where the actor writes ln pi(a|s) of the sampled action (``keys.PPO_LOG_PROB``; use
            ``keys.SAMPLING_LOG_PROB`` to make it a RE-IRL sampling policy).
        env, env_kwargs: the registry name and kwargs of the env, when known (for ``reirl recover``).
    """

    kind: str
    obs_dim: int
    action_dim: int
    hidden: tuple[int, ...] = (64, 64)
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    num_states: int = 0
    input: str = "observation"
    embed_dim: int = 32
    log_prob_key: str = keys.PPO_LOG_PROB
    env: str | None = None
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        if self.kind not in ("categorical", "tanh_normal", "tabular"):
            raise ValueError(f"PolicyConfig.kind must be 'categorical', 'tanh_normal' or 'tabular', got {self.kind!r}.")
        if self.kind == "tanh_normal":
            if self.action_low is None or self.action_high is None:
                raise ValueError("PolicyConfig(kind='tanh_normal') needs action_low and action_high (the action box).")
            if len(self.action_low) != self.action_dim or len(self.action_high) != self.action_dim:
                raise ValueError(
                    f"PolicyConfig: action_low/high have {len(self.action_low)}/{len(self.action_high)} entries, "
                    f"expected action_dim={self.action_dim}."
                )
        if self.kind == "tabular" and self.num_states < 1:
            raise ValueError(f"PolicyConfig(kind='tabular') needs num_states >= 1, got {self.num_states}.")


class PolicyNet(nn.Module):
    """Standardized-input tanh MLP ``observation [*, d] -> [*, out_dim]``.

    The input statistics are buffers (``obs_mean``, ``obs_std``; 0 / 1 until :meth:`set_obs_stats`), so
    they travel with the weights.

    Example:
        >>> net = PolicyNet(4, 2, hidden=(8,))
        >>> net(torch.rand(3, 4)).shape
        torch.Size([3, 2])
    """

    def __init__(self, obs_dim: int, out_dim: int, hidden: Sequence[int] = (64, 64)) -> None:
        super().__init__()
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        self.last = nn.Linear(width, out_dim)
        self.net = nn.Sequential(*layers, self.last)

    def set_obs_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the input standardization (std clamped at 1e-6)."""
        self.obs_mean.copy_(mean.reshape(self.obs_mean.shape).to(self.obs_mean.dtype))
        self.obs_std.copy_(std.reshape(self.obs_std.shape).to(self.obs_std.dtype).clamp_min(1e-6))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net((observation.to(torch.float32) - self.obs_mean) / self.obs_std)


class TabularPolicyNet(nn.Module):
    """Input encoder + MLP head for tabular envs: ``(state, observation) -> [*, out_dim]``.

    ``input="observation"``: the structured float observation, standardized with the model's
    observation table statistics (generalizes across states: fast on the racetrack).
    ``input="state"``: a learned embedding of the state index (= one-hot + linear layer; exact tabular).
    ``input="both"``: their concatenation.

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

    def set_obs_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the observation standardization (std clamped at 1e-6)."""
        self.obs_mean.copy_(mean.to(torch.float32))
        self.obs_std.copy_(std.to(torch.float32).clamp_min(1e-6))

    def forward(self, state: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        parts = []
        if self.input in ("observation", "both"):
            parts.append((observation.to(torch.float32) - self.obs_mean) / self.obs_std)
        if self.input in ("state", "both"):
            parts.append(self.embed(state.long()))
        return self.net(torch.cat(parts, -1))


def _tabular_model(source: Any) -> Any | None:
    if hasattr(source, "num_states") and hasattr(source, "next_state"):
        return source
    model = getattr(source, "model", None)
    if model is None and isinstance(source, TransformedEnv):
        model = getattr(source.base_env, "model", None)
    return model if model is not None and hasattr(model, "num_states") else None


def policy_config_for(source: Any, **overrides: Any) -> PolicyConfig:
    """The :class:`PolicyConfig` for a TorchRL env's specs (or a tabular model).

    ``Categorical`` action spec -> ``"categorical"``; a ``Bounded`` continuous one -> ``"tanh_normal"``;
    a tabular env/model -> ``"tabular"``. ``overrides`` set any other field (``hidden``, ``input``, ...).

    Raises:
        ValueError: for an unbounded continuous or a one-hot/multi-discrete action spec (naming the fix).

    Example:
        >>> from reirl_torch import envs
        >>> policy_config_for(envs.make("pendulum", batch_size=[2])).kind
        'tanh_normal'
    """
    from torchrl.data import Bounded, Categorical

    model = _tabular_model(source)
    if model is not None:
        obs = model.observation_table
        d = 1 if obs is None else int(obs.shape[1])
        base = dict(kind="tabular", obs_dim=d, action_dim=int(model.num_actions), num_states=int(model.num_states),
                    input="both", env=getattr(model, "name", None))
        return PolicyConfig(**{**base, **overrides})
    if not isinstance(source, EnvBase):
        raise TypeError(f"policy_config_for: expected a TorchRL EnvBase or a tabular model, got {type(source).__name__}.")
    obs_spec = source.observation_spec.get(keys.OBSERVATION, None)
    if obs_spec is None:
        raise ValueError(
            f"policy_config_for: the env has no {keys.OBSERVATION!r} observation (it has "
            f"{sorted(map(str, source.observation_spec.keys()))}); rename it with torchrl's RenameTransform or "
            f"CatTensors(out_key={keys.OBSERVATION!r})."
        )
    batch = tuple(source.batch_size)
    obs_dim = int(obs_spec.shape[len(batch):].numel())
    spec = source.action_spec
    if isinstance(spec, Categorical) and tuple(spec.shape) == batch:
        base = dict(kind="categorical", obs_dim=obs_dim, action_dim=int(spec.space.n))
    elif isinstance(spec, Bounded) and spec.dtype.is_floating_point:
        low = spec.space.low.reshape(-1, *spec.shape[len(batch):])[0].reshape(-1)
        high = spec.space.high.reshape(-1, *spec.shape[len(batch):])[0].reshape(-1)
        base = dict(kind="tanh_normal", obs_dim=obs_dim, action_dim=int(low.numel()),
                    action_low=low.tolist(), action_high=high.tolist())
    else:
        raise ValueError(
            f"policy_config_for: unsupported action spec {type(spec).__name__} (shape {tuple(spec.shape)}, "
            f"dtype {spec.dtype}). Supported: Categorical (integer actions; for gym envs pass "
            f"categorical_action_encoding=True) and Bounded continuous boxes (an unbounded action needs bounds: "
            f"wrap the env with torchrl's ActionScaling or clip it in the env, not in the policy)."
        )
    return PolicyConfig(**{**base, **overrides})


def build_actor_critic(source: Any, **overrides: Any) -> tuple[Any, Any]:
    """PPO actor (``ProbabilisticActor``: writes ``keys.ACTION`` and ``config.log_prob_key``) and value
    operator (writes ``keys.STATE_VALUE``) for a :class:`PolicyConfig`, a TorchRL env or a tabular model.

    * categorical: logits MLP on ``keys.OBSERVATION``, ``torch.distributions.Categorical``;
    * tanh_normal: loc MLP + a state-independent scale, ``torchrl.modules.TanhNormal`` rescaled to the
      action box (its log-prob includes the tanh Jacobian, so it is a density on the box: what the RE-IRL
      importance weights against a uniform U need);
    * tabular: :class:`TabularPolicyNet` on ``(keys.STATE, keys.OBSERVATION)``, with the model's
      observation statistics.

    The policy head starts near-uniform (last layer x 0.01). Non-tabular nets standardize their input
    with buffers set later (:func:`train_ppo` uses its first batch; BC uses the demonstrations).

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> actor, critic = build_actor_critic(make_racetrack_model())
        >>> sorted(map(str, actor.out_keys))
        ['action', 'logits', 'ppo_log_prob']
    """
    from tensordict.nn import AddStateIndependentNormalScale
    from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

    config = source if isinstance(source, PolicyConfig) else policy_config_for(source, **overrides)
    if isinstance(source, PolicyConfig) and overrides:
        config = PolicyConfig(**{**asdict(source), **overrides})
    c = config
    if c.kind == "tabular":
        model = _tabular_model(source)
        if model is not None:
            obs_table = model.observation_table
            if obs_table is None:
                obs_table = torch.arange(model.num_states, dtype=torch.float32)[:, None]
            mean, std = obs_table.float().mean(0), obs_table.float().std(0)
        else:  # rebuilt from a config: the statistics come with the state_dict
            mean, std = torch.zeros(c.obs_dim), torch.ones(c.obs_dim)
        mk = lambda out: TabularPolicyNet(c.num_states, mean, std, out, input=c.input, hidden=c.hidden,  # noqa: E731
                                          embed_dim=c.embed_dim)
        in_keys = [keys.STATE, keys.OBSERVATION]
    else:
        mk = lambda out: PolicyNet(c.obs_dim, out, hidden=c.hidden)  # noqa: E731
        in_keys = [keys.OBSERVATION]
    if c.kind in ("categorical", "tabular"):
        actor_net = mk(c.action_dim)
        with torch.no_grad():  # near-uniform initial policy (standard PPO init of the policy head)
            actor_net.last.weight.mul_(0.01)
            actor_net.last.bias.zero_()
        actor = ProbabilisticActor(
            TensorDictModule(actor_net, in_keys=in_keys, out_keys=["logits"]),
            in_keys=["logits"],
            out_keys=[keys.ACTION],
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
            log_prob_key=c.log_prob_key,
        )
    else:
        actor_net = mk(c.action_dim)
        with torch.no_grad():
            actor_net.last.weight.mul_(0.01)
            actor_net.last.bias.zero_()
        actor = ProbabilisticActor(
            TensorDictModule(
                nn.Sequential(actor_net, AddStateIndependentNormalScale(c.action_dim, scale_lb=1e-3)),
                in_keys=in_keys,
                out_keys=["loc", "scale"],
            ),
            in_keys=["loc", "scale"],
            out_keys=[keys.ACTION],
            distribution_class=TanhNormal,
            distribution_kwargs={
                "low": torch.tensor(c.action_low, dtype=torch.float32),
                "high": torch.tensor(c.action_high, dtype=torch.float32),
                "tanh_loc": False,
            },
            return_log_prob=True,
            log_prob_key=c.log_prob_key,
        )
    critic = ValueOperator(mk(1), in_keys=in_keys, out_keys=[keys.STATE_VALUE])
    actor.policy_config = config  # type: ignore[attr-defined]
    return actor, critic


def _input_nets(module: Any) -> list[nn.Module]:
    return [m for m in module.modules() if isinstance(m, (PolicyNet, TabularPolicyNet))]


def set_obs_stats(modules: Sequence[Any], mean: torch.Tensor, std: torch.Tensor) -> None:
    """Set the input standardization of every :class:`PolicyNet` inside ``modules`` (actor, critic, ...)."""
    for module in modules:
        for net in _input_nets(module):
            if isinstance(net, PolicyNet):
                net.set_obs_stats(mean, std)


# ----------------------------------------------------------------------------------------------------
# the PPO loop
# ----------------------------------------------------------------------------------------------------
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
    seed: int = 0,
    actor: Any | None = None,
    critic: Any | None = None,
    policy_config: dict[str, Any] | None = None,
    batch_hook: Callable[[TensorDictBase, int], None] | None = None,
    eval_fn: Callable[[Any], dict] | None = None,
    eval_every: int = 0,
    progress: bool = False,
    log_every: int = 0,
    num_threads: int | None = 1,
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
        standardize: ``"none"``, ``"scale"`` (divide the learned reward by its std) or ``"center"``
            (also subtract its mean; changes the optimum where episodes terminate early); the statistics
            come from the first batch and are then frozen. Ignored when ``reward`` is None.
        seed: seeds torch (networks, sampling, minibatches) and the env through the collector.
        actor, critic: warm starts (e.g. a behaviour-cloned actor from
            :func:`reirl_torch.baselines.bc.behavioral_cloning`); fresh ones are built otherwise. A fresh
            actor's input standardization is set from the first batch's observations.
        policy_config: :class:`PolicyConfig` overrides for fresh networks (e.g. ``{"input": "both"}``).
        batch_hook: ``hook(batch, iteration)`` called on every collected batch before GAE; it may rewrite
            ``("next", "reward")`` (GAIL's discriminator reward) or record statistics.
        eval_fn: ``eval_fn(actor) -> dict`` run every ``eval_every`` frames and at the end (its dicts,
            with ``frames`` added, land in ``PPOResult.evaluations``).
        eval_every: frames between evaluations (0: only at the end, when ``eval_fn`` is given).
        progress: show a tqdm progress bar (frames, learned and true reward).
        log_every: print a line every this many iterations (0: silent).
        num_threads: ``torch.set_num_threads`` during training (restored after).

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
        if critic is None:
            config0 = getattr(actor, "policy_config", None) or policy_config_for(env, hidden=tuple(hidden))
            _, critic = build_actor_critic(config0 if isinstance(config0, PolicyConfig) else env)
            if not fresh_actor:  # a warm-started actor's input statistics go to the fresh critic too
                nets = _input_nets(actor)
                if nets and isinstance(nets[0], PolicyNet):
                    set_obs_stats([critic], nets[0].obs_mean, nets[0].obs_std)
        config = getattr(actor, "policy_config", None) or policy_config_for(env)
        B = int(env.batch_size.numel()) if len(env.batch_size) else 1
        frames_per_batch = int(math.ceil(frames_per_batch / B) * B)
        n_iters = max(1, math.ceil(total_frames / frames_per_batch))
        collector = Collector(
            tenv, actor, frames_per_batch=frames_per_batch, total_frames=n_iters * frames_per_batch,
            auto_register_policy_transforms=False,
        )
        collector.set_seed(seed)
        # pinned key names shared by GAE and the PPO loss (TorchRL's defaults changed across releases)
        shared_keys = dict(advantage=keys.ADVANTAGE, value_target=keys.VALUE_TARGET, value=keys.STATE_VALUE,
                           reward=keys.REWARD, done=keys.DONE, terminated=keys.TERMINATED)
        advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
        advantage.set_keys(**shared_keys)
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
        frames, next_eval = 0, (eval_every if eval_every else None)
        t0, c0 = time.perf_counter(), time.process_time()
        for it, batch in enumerate(collector):
            if it == 0:
                if fresh_actor and config.kind != "tabular":
                    obs = batch.get(keys.OBSERVATION).reshape(-1, config.obs_dim).float()
                    set_obs_stats([actor, critic], obs.mean(0), obs.std(0))
                if reward is not None and standardize != "none":
                    raw = batch.get((keys.NEXT, keys.REWARD)).float()
                    loc = float(raw.mean()) if standardize == "center" else 0.0
                    scale = float(raw.std()) if raw.numel() > 1 else 1.0
                    transform.set_standardization(loc, scale if scale > 1e-8 else 1.0)
                    batch.set((keys.NEXT, keys.REWARD), (raw - loc) / transform.scale)
            if anneal_lr:
                for g in optim.param_groups:
                    g["lr"] = lr * (1.0 - it / n_iters)
            frames += batch.numel()
            if batch_hook is not None:
                batch_hook(batch, it)
            episodes = tracker.update(batch)
            with torch.no_grad():
                advantage(batch)
            flat = batch.reshape(-1)
            n = flat.numel()
            stats = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
            count = 0
            for _ in range(num_epochs):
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
            collector.update_policy_weights_()
            rec = {
                "iteration": it,
                "frames": frames,
                "learned_reward_per_step": float(batch["next", keys.REWARD].mean()),
                "true_reward_per_step": float(batch["next", keys.TRUE_REWARD].mean()),
                "episode_true_return": (sum(episodes) / len(episodes)) if episodes else float("nan"),
                "episodes": len(episodes),
                **{k: v / max(count, 1) for k, v in stats.items()},
            }
            history.append(rec)
            if eval_fn is not None and next_eval is not None and frames >= next_eval:
                evaluations.append({"frames": frames, **eval_fn(actor)})
                while next_eval <= frames:
                    next_eval += eval_every
            if bar is not None:
                bar.update(batch.numel())
                bar.set_postfix(learned=f"{rec['learned_reward_per_step']:+.3f}",
                                true=f"{rec['true_reward_per_step']:+.3f}",
                                ep_return=f"{rec['episode_true_return']:.1f}")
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


# ----------------------------------------------------------------------------------------------------
# evaluation by the true return, and policy files
# ----------------------------------------------------------------------------------------------------
def evaluate_policy(
    env: EnvBase,
    policy: Any | None,
    num_episodes: int = 10,
    *,
    max_steps: int | None = None,
    deterministic: bool = True,
    seed: int = 0,
) -> dict[str, Any]:
    """True (env) return of ``policy`` over ``num_episodes`` episodes: mean, std, per-episode returns.

    Each env of a batched ``env`` runs one episode per round (until its first ``done`` or ``max_steps``,
    default ``env.max_steps``); rounds repeat until ``num_episodes`` are done. ``policy=None`` acts
    uniformly at random (``env.rand_action``). ``deterministic`` evaluates the actor's mode (argmax /
    tanh of the Gaussian mean).

    Example:
        >>> from reirl_torch import envs
        >>> r = evaluate_policy(envs.make("cartpole", batch_size=[5], seed=0), None, num_episodes=5)
        >>> sorted(r)[:3], r["num_episodes"]
        (['episode_length', 'mean', 'num_episodes'], 5)
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    if num_episodes < 1:
        raise ValueError(f"evaluate_policy: num_episodes must be >= 1, got {num_episodes}.")
    T = int(max_steps or getattr(env, "max_steps", None) or 1000)
    B = int(env.batch_size.numel()) if len(env.batch_size) else 1
    returns: list[float] = []
    lengths: list[int] = []
    env.set_seed(seed)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(mode), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        rounds = 0
        while len(returns) < num_episodes:
            td = env.rollout(T, policy, break_when_any_done=False, auto_reset=True)
            td = td if td.batch_dims == 2 else td.unsqueeze(0)
            nxt = td.get(keys.NEXT)
            rkey = keys.TRUE_REWARD if keys.TRUE_REWARD in nxt.keys() else env.reward_key
            r = nxt.get(rkey).reshape(td.shape[0], td.shape[1]).to(torch.float64)
            done = nxt.get(keys.DONE).reshape(td.shape[0], td.shape[1])
            first = torch.where(done.any(-1), done.float().argmax(-1), torch.full((td.shape[0],), T - 1))
            alive = torch.arange(td.shape[1]) <= first[:, None]
            returns += (r * alive).sum(-1).tolist()
            lengths += (first + 1).tolist()
            rounds += 1
            if rounds > 10 * math.ceil(num_episodes / B) + 10:  # pragma: no cover - defensive
                break
    returns, lengths = returns[:num_episodes], lengths[:num_episodes]
    t = torch.tensor(returns, dtype=torch.float64)
    return {
        "mean": float(t.mean()),
        "std": float(t.std()) if len(returns) > 1 else 0.0,
        "num_episodes": len(returns),
        "returns": returns,
        "episode_length": float(sum(lengths) / len(lengths)),
    }


def random_policy_return(env: EnvBase, num_episodes: int = 10, *, seed: int = 0) -> dict[str, Any]:
    """:func:`evaluate_policy` of the uniform random policy over the env's action spec."""
    return evaluate_policy(env, None, num_episodes, seed=seed, deterministic=False)


def _atomic_save(obj: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def save_policy(path: str | os.PathLike, actor: Any, config: PolicyConfig | None = None,
                extra: dict[str, Any] | None = None) -> Path:
    """Save an actor weights-only (``torch.load(weights_only=True)`` reads it) with its :class:`PolicyConfig`.

    Written atomically (temporary file + rename). ``extra`` holds JSON-like metadata (evaluation figures).

    Example:
        >>> import tempfile, os
        >>> from reirl_torch import envs
        >>> actor, _ = build_actor_critic(envs.make("cartpole", batch_size=[2]))
        >>> p = save_policy(os.path.join(tempfile.mkdtemp(), "policy.pt"), actor)
        >>> load_policy(p)[1].kind
        'categorical'
    """
    config = config or getattr(actor, "policy_config", None)
    if not isinstance(config, PolicyConfig):
        raise ValueError("save_policy: pass config= (the actor was not built by build_actor_critic).")
    obj = {"format": _POLICY_FORMAT, "config": asdict(config), "state_dict": actor.state_dict(),
           "extra": dict(extra or {})}
    return _atomic_save(obj, Path(path))


def load_policy(path: str | os.PathLike) -> tuple[Any, PolicyConfig]:
    """Rebuild an actor saved by :func:`save_policy`: ``(actor, config)``.

    Raises:
        ValueError: for a missing, corrupt or foreign file (naming it).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"load_policy: {path} does not exist.")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"load_policy: {path} is not a loadable policy file ({type(e).__name__}: {e}).") from e
    if not isinstance(obj, dict) or obj.get("format") != _POLICY_FORMAT:
        raise ValueError(f"load_policy: {path} is not a reirl_torch policy file (expected format {_POLICY_FORMAT!r}).")
    config = PolicyConfig(**obj["config"])
    actor, _ = build_actor_critic(config)
    actor.load_state_dict(obj["state_dict"])
    return actor, config


# ----------------------------------------------------------------------------------------------------
# policy recovery: tabular envs (paper protocol beside the planner) and any env (true return)
# ----------------------------------------------------------------------------------------------------
@dataclass(repr=False)
class RecoveryResult:
    """Outcome of :func:`recover_policy` / :func:`recover_from_checkpoint`.

    Attributes:
        actor: the trained stochastic PPO actor (``ProbabilisticActor``).
        policy: tabular envs: the greedy policy as a :class:`~reirl_torch.policies.TabularPolicy` (or the
            ``[S]`` tensor when not evaluated); other envs: the actor.
        action_table: ``[S]`` greedy actions (tabular; None otherwise).
        ppo_true_reward_per_step, planner_true_reward_per_step, ratio: paper-protocol figures of the greedy
            PPO policy and of the exact planner under the same theta (tabular; NaN otherwise).
        ppo_eval, planner_eval: the protocol's full records (tabular).
        frames, wall_time_s, cpu_time_s, history: from :class:`PPOResult`.
        true_return, expert_return, random_return: :func:`evaluate_policy` records (mean, std, returns)
            of the recovered policy, the expert and the uniform policy on the same evaluation episodes.
        normalized_return: ``(R - R_random) / (R_expert - R_random)`` of the mean true returns.
        config: the actor's :class:`PolicyConfig`.
    """

    actor: Any
    policy: Any
    action_table: torch.Tensor | None
    ppo_true_reward_per_step: float = float("nan")
    planner_true_reward_per_step: float = float("nan")
    ratio: float = float("nan")
    ppo_eval: Any = None
    planner_eval: Any = None
    frames: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    history: list[dict] = field(default_factory=list)
    true_return: dict | None = None
    expert_return: dict | None = None
    random_return: dict | None = None
    normalized_return: float = float("nan")
    config: PolicyConfig | None = None

    def summary(self) -> dict[str, Any]:
        """The headline figures as a flat dict (what ``reirl recover`` prints and saves)."""
        out: dict[str, Any] = {}
        if self.action_table is not None:
            out.update(ppo_true_reward_per_step=self.ppo_true_reward_per_step,
                       planner_true_reward_per_step=self.planner_true_reward_per_step, ratio=self.ratio)
        for name, rec in (("ppo", self.true_return), ("expert", self.expert_return), ("random", self.random_return)):
            if rec is not None:
                out[f"{name}_return_mean"] = rec["mean"]
                out[f"{name}_return_std"] = rec["std"]
        if self.true_return is not None:
            out["normalized_return"] = self.normalized_return
            out["eval_episodes"] = self.true_return["num_episodes"]
        out.update(frames=self.frames, wall_time_s=round(self.wall_time_s, 2), cpu_time_s=round(self.cpu_time_s, 2))
        if isinstance(self.ppo_eval, dict):
            for k in ("steps_to_goal", "goal_reached_fraction", "offtrack_rate"):
                out[f"ppo_{k}"] = self.ppo_eval.get(k)
        return out

    def report(self) -> str:
        """Human-readable lines: true return mean +- std next to the expert's and random's."""
        lines = []
        if self.true_return is not None:
            n = self.true_return["num_episodes"]
            lines.append(f"true return over {n} evaluation episodes (mean +- std):")
            for name, rec in (("recovered (PPO)", self.true_return), ("expert", self.expert_return),
                              ("random", self.random_return)):
                if rec is not None:
                    lines.append(f"  {name:>16}: {rec['mean']:10.3f} +- {rec['std']:.3f}")
            lines.append(f"  {'normalized':>16}: {self.normalized_return:10.3f}   (0 = random, 1 = expert)")
        if self.action_table is not None and math.isfinite(self.ratio):
            lines.append(f"paper protocol: PPO {self.ppo_true_reward_per_step:.4f} / planner "
                         f"{self.planner_true_reward_per_step:.4f} true reward per step = {self.ratio:.3f}")
        lines.append(f"PPO frames {self.frames}, wall {self.wall_time_s:.1f} s")
        return "\n".join(lines)

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.summary().items())
        return f"RecoveryResult({body})"


def normalized_return(r: float, expert: float, random: float) -> float:
    """``(r - random) / (expert - random)`` (NaN when expert == random)."""
    return (r - random) / (expert - random) if expert != random else float("nan")


def _make_env(env_name_or_env: Any, num_envs: int, horizon: int | None, seed: int, env_kwargs: dict | None) -> EnvBase:
    if isinstance(env_name_or_env, str):
        from reirl_torch import envs

        kw = dict(env_kwargs or {})
        if horizon is not None:
            kw["max_steps"] = horizon
        return envs.make(env_name_or_env, batch_size=[num_envs], seed=seed, **kw)
    env = env_name_or_env
    if not isinstance(env, EnvBase):
        raise TypeError(
            f"recover_policy(env_name_or_env=...): expected an env name or a TorchRL EnvBase, got "
            f"{type(env).__name__}."
        )
    if horizon is not None and getattr(env, "max_steps", horizon) != horizon:
        raise ValueError(
            f"recover_policy: the env truncates at max_steps={env.max_steps} but horizon={horizon}; build the "
            f"env with max_steps=horizon (or pass its name) so that trajectories are truncated at the horizon."
        )
    return env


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
    standardize: str = "none",
    warm_start: Any | None = None,
    bc_epochs: int = 200,
    evaluate: bool = True,
    eval_episodes: int = 0,
    protocol_kwargs: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    num_threads: int | None = 1,
    log_every: int = 0,
    progress: bool = False,
) -> RecoveryResult:
    """PPO on a tabular env's learned reward ``theta . f``, scored by the paper protocol beside the planner.

    The env is wrapped with :class:`LearnedRewardTransform`, so PPO only ever sees the learned reward;
    trajectories are truncated at ``horizon`` (``truncated``, not ``terminated``: GAE bootstraps from
    V(s_H), so the discounted objective matches the planner's, gamma = ``model.gamma``). The loop is
    :func:`train_ppo`; the scoring is :mod:`reirl_torch.tabular_eval`.

    Args:
        env_name_or_env: a registered tabular env name (built with ``batch_size=[num_envs]``,
            ``max_steps=horizon``) or a batched tabular env truncating at ``horizon``.
        reward: the learned reward (feature map + theta).
        total_frames: env steps for training (rounded up to whole batches of ``num_envs * steps_per_batch``).
        num_envs, horizon, steps_per_batch: parallel envs, truncation, env steps per env per iteration
            (default ``horizon``).
        lr, num_epochs, minibatch_size, gamma (default ``model.gamma``), lmbda, clip_epsilon, entropy_coeff,
            critic_coeff, max_grad_norm, anneal_lr: PPO settings (see :func:`train_ppo`).
        input, hidden, embed_dim: network input ``"observation"`` / ``"state"`` / ``"both"`` (see
            :class:`TabularPolicyNet`); ``"both"`` is what reaches the planner on the racetrack.
        normalize_reward: train on ``theta / max|theta|`` (a positive rescale; the planner of
            :func:`reirl_torch.protocol.evaluate_reward` does the same). An unregularized RE-IRL fit can
            return ``|theta| ~ 1e6``, which PPO's critic cannot fit.
        standardize: :func:`train_ppo`'s reward standardization (``"none"``, ``"scale"``, ``"center"``;
            the tabular envs never terminate, so centering leaves the optimum unchanged).
        warm_start: demonstrations (:class:`~reirl_torch.data.Trajectories`) to behaviour-clone the actor
            from before PPO (:func:`reirl_torch.baselines.bc.behavioral_cloning`, ``bc_epochs`` epochs).
        evaluate: run the paper protocol on the greedy policy and the planner; otherwise NaN.
        eval_episodes: when > 0, also the true return of the greedy PPO policy, the expert and the uniform
            policy over this many episodes of ``horizon`` steps (:func:`evaluate_policy`).
        protocol_kwargs: extra kwargs of :func:`reirl_torch.protocol.evaluate` (``num_trials``, ``horizon``).
        env_kwargs: extra kwargs of ``reirl_torch.envs.make`` when ``env_name_or_env`` is a name.
        num_threads, log_every, progress: see :func:`train_ppo`.

    Example:
        >>> from reirl_torch import envs
        >>> from reirl_torch.features import TabularFeatures, LinearReward
        >>> m = envs.make("racetrack", batch_size=[1]).model
        >>> r = LinearReward(TabularFeatures(m.feature_table), m.true_theta)
        >>> res = recover_policy("racetrack", r, total_frames=2000, num_envs=20, horizon=50, evaluate=False)
        >>> res.action_table.shape
        torch.Size([5100])
    """
    for name, v in (("total_frames", total_frames), ("num_envs", num_envs), ("horizon", horizon)):
        if int(v) < 1:
            raise ValueError(f"recover_policy: {name} must be >= 1, got {v}.")
    base_env = _make_env(env_name_or_env, num_envs, horizon, seed, env_kwargs)
    model = _tabular_model(base_env)
    if model is None:
        raise ValueError(
            "recover_policy: the env has no tabular model (env.model); use train_ppo(env, reward) for model-free "
            "envs, or recover_from_checkpoint."
        )
    gamma = float(model.gamma if gamma is None else gamma)
    train_reward = reward
    if normalize_reward:
        scale = reward.theta.detach().abs().max()
        if scale > 0 and torch.isfinite(scale):
            train_reward = LinearReward(reward.feature_map, reward.theta.detach() / scale)
    actor = None
    if warm_start is not None:
        from reirl_torch.baselines.bc import behavioral_cloning

        torch.manual_seed(seed)
        actor, _ = build_actor_critic(model, input=input, hidden=tuple(hidden), embed_dim=embed_dim)
        behavioral_cloning(actor, warm_start, epochs=bc_epochs, seed=seed)
    res = train_ppo(
        base_env, train_reward, total_frames=total_frames, frames_per_batch=num_envs * int(steps_per_batch or horizon),
        num_epochs=num_epochs, minibatch_size=minibatch_size, lr=lr, gamma=gamma, lmbda=lmbda,
        clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
        max_grad_norm=max_grad_norm, standardize=standardize, anneal_lr=anneal_lr, seed=seed, actor=actor,
        policy_config={"input": input, "embed_dim": embed_dim}, hidden=hidden,
        num_threads=num_threads, log_every=log_every, progress=progress,
    )
    actions = greedy_action_table(res.actor, model)
    ppo_eval = planner_eval = None
    policy: Any = actions
    ppo_r = planner_r = ratio = float("nan")
    if evaluate:
        ppo_eval, policy = evaluate_action_table(model, actions, seed=seed, **(protocol_kwargs or {}))
        planner_eval = evaluate_planner(model, reward.theta.detach(), seed=seed, **(protocol_kwargs or {}))
        ppo_r = float(ppo_eval["reward_per_step"])
        planner_r = float(planner_eval["reward_per_step"])
        ratio = ppo_r / planner_r if planner_r != 0 else float("nan")
    out = RecoveryResult(
        actor=res.actor, policy=policy, action_table=actions, ppo_true_reward_per_step=ppo_r,
        planner_true_reward_per_step=planner_r, ratio=ratio, ppo_eval=ppo_eval, planner_eval=planner_eval,
        frames=res.frames, wall_time_s=res.wall_time_s, cpu_time_s=res.cpu_time_s, history=res.history,
        config=res.config,
    )
    if eval_episodes > 0:
        _tabular_true_returns(out, model, horizon, eval_episodes, seed, env_kwargs)
    return out


def _tabular_true_returns(out: RecoveryResult, model: Any, horizon: int, episodes: int, seed: int,
                          env_kwargs: dict | None) -> None:
    from reirl_torch import envs, protocol
    from reirl_torch.policies import TabularPolicy

    name = getattr(model, "name", None)
    if name is None:
        return
    eval_env = envs.make(name, batch_size=[min(episodes, 1000)], seed=seed + 10_000, max_steps=horizon,
                         **(env_kwargs or {}))
    greedy = TabularPolicy(out.action_table.long(), num_actions=model.num_actions)
    out.true_return = evaluate_policy(eval_env, greedy, episodes, seed=seed + 10_000)
    out.expert_return = evaluate_policy(eval_env, protocol.expert_policy(model), episodes, seed=seed + 10_000)
    out.random_return = random_policy_return(eval_env, episodes, seed=seed + 10_000)
    out.normalized_return = normalized_return(out.true_return["mean"], out.expert_return["mean"],
                                              out.random_return["mean"])


RECOVERY_PRESETS: dict[str, dict[str, Any]] = {
    "cartpole": dict(total_frames=150_000, num_envs=16, frames_per_batch=2048, num_epochs=10, minibatch_size=256,
                     lr=3e-4, gamma=0.99, lmbda=0.95, entropy_coeff=0.0, standardize="scale"),
    "pendulum": dict(total_frames=600_000, num_envs=32, frames_per_batch=4096, num_epochs=10, minibatch_size=512,
                     lr=1e-3, gamma=0.95, lmbda=0.95, entropy_coeff=0.0, standardize="center"),
}
"""PPO settings of ``reirl recover`` per built-in continuous env (declared before the control benchmarks;
the same settings train the experts on the true reward in ``recipes/<task>/make_demos.py``). Pendulum:
gamma 0.95 (a 20-step effective horizon; the swing-up is short) and a higher lr are the usual PPO
settings for it; CartPole: the standard PPO defaults. CartPole never centres its reward (it terminates)."""


def _expert_policy_path(env_name: str) -> Path:
    return Path(__file__).resolve().parent / "data" / f"{env_name}_expert.pt"


def recover_from_reward(
    env_name: str, feature_map: FeatureMap, theta: torch.Tensor, **ppo_kwargs: Any
) -> RecoveryResult:
    """:func:`recover_policy` on tabular ``env_name`` with the reward ``LinearReward(feature_map, theta)``.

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


def recover_any_env(
    env_name: str,
    reward: Any,
    *,
    seed: int = 0,
    eval_episodes: int = 10,
    env_kwargs: dict[str, Any] | None = None,
    expert_policy: str | os.PathLike | None = None,
    num_envs: int | None = None,
    progress: bool = False,
    **ppo_kwargs: Any,
) -> RecoveryResult:
    """PPO on a registered model-free env's learned reward, scored by the true return.

    PPO settings: :data:`RECOVERY_PRESETS` for the env (when it has one), overridden by ``ppo_kwargs``
    (any :func:`train_ppo` argument). The recovered policy is evaluated deterministically on
    ``eval_episodes`` episodes next to the expert (``expert_policy``, a :func:`save_policy` file; default:
    the shipped ``reirl_torch/data/<env>_expert.pt`` when it exists) and the uniform policy.
    """
    from reirl_torch import envs

    kw = {**RECOVERY_PRESETS.get(env_name, {}), **ppo_kwargs}
    B = int(num_envs or kw.pop("num_envs", 16))
    kw.pop("num_envs", None)
    env = envs.make(env_name, batch_size=[B], seed=seed, **(env_kwargs or {}))
    res = train_ppo(env, reward, seed=seed, progress=progress, **kw)
    eval_env = envs.make(env_name, batch_size=[eval_episodes], seed=seed + 10_000, **(env_kwargs or {}))
    out = RecoveryResult(
        actor=res.actor, policy=res.actor, action_table=None, frames=res.frames, wall_time_s=res.wall_time_s,
        cpu_time_s=res.cpu_time_s, history=res.history, config=res.config,
    )
    out.config.env, out.config.env_kwargs = env_name, dict(env_kwargs or {})
    out.true_return = evaluate_policy(eval_env, res.actor, eval_episodes, seed=seed + 10_000)
    out.random_return = random_policy_return(eval_env, eval_episodes, seed=seed + 10_000)
    path = Path(expert_policy) if expert_policy is not None else _expert_policy_path(env_name)
    if path.is_file():
        expert, _ = load_policy(path)
        out.expert_return = evaluate_policy(eval_env, expert, eval_episodes, seed=seed + 10_000)
        out.normalized_return = normalized_return(out.true_return["mean"], out.expert_return["mean"],
                                                  out.random_return["mean"])
    return out


def _reward_of_module(module: Any) -> LinearReward:
    feature_map = getattr(module.loss, "feature_map", None) if hasattr(module, "loss") else None
    theta = getattr(module.loss, "theta", None) if hasattr(module, "loss") else None
    if feature_map is None or theta is None:
        raise ValueError("the checkpoint's module has no loss.feature_map / loss.theta; it is not a RE-IRL fit.")
    return LinearReward(feature_map, theta.detach().reshape(-1).to(torch.get_default_dtype()))


def recover_from_checkpoint(
    ckpt_path: str, *, out: str | os.PathLike | None = None, eval_episodes: int | None = None, **ppo_kwargs: Any
) -> RecoveryResult:
    """Recover a policy from a RE-IRL Lightning checkpoint (``reirl recover --ckpt CKPT [--out DIR]``).

    Loads ``reirl_torch.lightning.REIRLModule.load_from_checkpoint(ckpt_path)``; its env
    (``hparams.env`` or ``hparams.env_name``, plus ``hparams.env_kwargs``) picks the path: a tabular env
    goes to :func:`recover_policy` (paper protocol beside the planner, plus the true return over
    ``eval_episodes`` episodes, default 100), any other registered env to :func:`recover_any_env`
    (default 10 episodes). ``env_name`` in ``ppo_kwargs`` overrides the checkpoint's; the other
    ``ppo_kwargs`` go to the PPO stage.

    With ``out``, writes ``out/policy.pt`` (:func:`save_policy`: weights-only, with its config) and
    ``out/recover.json`` (the summary, the settings and the training history).

    Raises:
        ValueError: when the checkpoint is missing/corrupt or names no env.
    """
    from reirl_torch.lightning import REIRLModule  # the lead's module

    if not Path(ckpt_path).is_file():
        raise ValueError(f"recover_from_checkpoint: checkpoint {ckpt_path} does not exist.")
    module = REIRLModule.load_from_checkpoint(ckpt_path, map_location="cpu")
    hp = module.hparams
    env_name = ppo_kwargs.pop("env_name", None) or hp.get("env_name", None) or hp.get("env", None)
    if env_name is None:
        raise ValueError(
            f"recover_from_checkpoint({ckpt_path!r}): the checkpoint's hparams have no 'env'/'env_name' "
            f"(hparams: {sorted(hp)}); pass env_name=..."
        )
    if hp.get("env_kwargs") and "env_kwargs" not in ppo_kwargs:
        ppo_kwargs["env_kwargs"] = {
            k: v for k, v in dict(hp["env_kwargs"]).items() if k not in ("batch_size", "seed", "max_steps")
        }
    reward = _reward_of_module(module)
    from reirl_torch import envs

    probe = envs.make(env_name, batch_size=[1], **(ppo_kwargs.get("env_kwargs") or {}))
    if _tabular_model(probe) is not None:
        res = recover_policy(env_name, reward, eval_episodes=100 if eval_episodes is None else eval_episodes,
                             **ppo_kwargs)
        if res.config is not None:
            res.config.env, res.config.env_kwargs = env_name, dict(ppo_kwargs.get("env_kwargs") or {})
    else:
        res = recover_any_env(env_name, reward, eval_episodes=10 if eval_episodes is None else eval_episodes,
                              **ppo_kwargs)
    if out is not None:
        out = Path(out)
        summary = res.summary()
        save_policy(out / "policy.pt", res.actor, res.config, extra={"checkpoint": str(ckpt_path), **summary})
        record = {
            "checkpoint": str(ckpt_path), "env": env_name, "summary": summary,
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in ppo_kwargs.items()},
            "true_return": res.true_return, "expert_return": res.expert_return, "random_return": res.random_return,
            "history": res.history,
        }
        tmp = out / ".recover.json.tmp"
        tmp.write_text(json.dumps(record, indent=1, default=str))
        os.replace(tmp, out / "recover.json")
    return res
