"""Actor/critic builders per action type: Categorical (discrete), TanhNormal (box-bounded), tabular.

Example:
    >>> from reirl_torch import envs
    >>> actor, critic = build_actor_critic(envs.make("pendulum", batch_size=[2]))
    >>> actor.policy_config.kind
    'tanh_normal'
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase, TransformedEnv

from reirl_torch import keys

__all__ = ["PolicyConfig", "PolicyNet", "TabularPolicyNet", "policy_config_for", "build_actor_critic", "set_obs_stats"]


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
