"""Actor/critic builders per action type: Categorical (discrete) or TanhNormal (box-bounded), with the input
encoder chosen from the env's observation spec.

The input encoder reads ``keys.OBSERVATION`` (standardized), an embedding of a discrete state index
``keys.STATE``, or both (:class:`PolicyNet`, ``input=``). An env whose observation spec declares
``keys.STATE`` as a ``Categorical`` index gets both by default; any other env reads its observation.
The standardization is measured on data (the first PPO batch, or BC's demonstrations), or, where the env
enumerates its states (it exposes its exact model as ``env.model``), taken exactly over every state
when the networks are built (``PolicyConfig.input_stats``).

Example:
    >>> from reirl_torch import envs
    >>> actor, critic = build_actor_critic(envs.make("pendulum", batch_size=[2]))
    >>> actor.policy_config.kind, actor.policy_config.input
    ('tanh_normal', 'observation')
    >>> build_actor_critic(envs.make("racetrack", batch_size=[2]))[0].policy_config.input
    'both'
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase, TransformedEnv

from reirl_torch import keys, tensordict_shim

__all__ = ["PolicyConfig", "PolicyNet", "TabularPolicyNet", "policy_config_for", "build_actor_critic", "set_obs_stats",
           "state_observations", "PlainActor", "plain_actor", "plain_critic"]

tensordict_shim.apply()  # every actor and critic call writes its outputs through TensorDict.from_any

KINDS = ("categorical", "tanh_normal")
INPUTS = ("observation", "state", "both")
INPUT_STATS = ("batch", "states")
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
"""The hidden layers' nonlinearity of :class:`PolicyNet`, by name."""

_OLD_KINDS = {"tabular": {"kind": "categorical", "input_stats": "states"}}
"""Spellings of policy files saved before the input encoder was chosen from the env's spec: a ``"tabular"``
config is a categorical actor whose observation statistics are exact over the env's states (its
``num_states``, ``input`` and ``embed_dim`` mean what they mean now, and its weights load unchanged)."""


@dataclass
class PolicyConfig:
    """Everything needed to rebuild a PPO actor/critic pair (saved next to the weights).

    Attributes:
        kind: ``"categorical"`` (integer actions of a ``Categorical`` spec) or ``"tanh_normal"`` (a
            box-bounded continuous action, TanhNormal rescaled to ``[action_low, action_high]``). Files saved
            with the old kind ``"tabular"`` load as ``"categorical"`` with ``input_stats="states"``.
        obs_dim: width of ``keys.OBSERVATION``.
        action_dim: number of actions (categorical) or action size (tanh_normal).
        hidden: hidden widths of actor and critic MLPs.
        action_low, action_high: the action box (tanh_normal).
        num_states: size of the discrete state index ``keys.STATE`` (needed by ``input="state"`` / ``"both"``).
        input: what the networks read: ``"observation"``, ``"state"`` (a learned embedding of the state
            index, ``embed_dim`` wide) or ``"both"`` (their concatenation); see :class:`PolicyNet`.
        embed_dim: width of the state-index embedding.
        input_stats: where the observation standardization comes from: ``"batch"`` (measured on data:
            :func:`~reirl_torch.ppo.train_ppo`'s first batch, BC's demonstrations) or ``"states"`` (exact over
            every state of an env that enumerates them, set when the networks are built and then kept).
        log_prob_key: where the actor writes ln pi(a|s) of the sampled action (``keys.PPO_LOG_PROB``; use
            ``keys.SAMPLING_LOG_PROB`` to make it a RE-IRL sampling policy).
        env, env_kwargs: the registry name and kwargs of the env, when known (for ``reirl recover``).
        activation: the hidden layers' nonlinearity, ``"tanh"`` (the default, CleanRL's) or ``"relu"``.
        init_log_scale: ln of the initial pre-tanh standard deviation of a ``tanh_normal`` actor (0: a
            scale of 1; SB3's ``log_std_init``, e.g. -2 in rl-baselines3-zoo's HalfCheetah PPO).

    Example:
        >>> PolicyConfig(kind="categorical", obs_dim=4, action_dim=2).input
        'observation'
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
    input_stats: str = "batch"
    log_prob_key: str = keys.PPO_LOG_PROB
    env: str | None = None
    env_kwargs: dict = field(default_factory=dict)
    activation: str = "tanh"
    init_log_scale: float = 0.0

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        for name, value in _OLD_KINDS.get(self.kind, {}).items():
            setattr(self, name, value)
        if self.kind not in KINDS:
            raise ValueError(f"PolicyConfig.kind must be one of {KINDS}, got {self.kind!r}.")
        if self.input not in INPUTS:
            raise ValueError(f"PolicyConfig.input must be one of {INPUTS}, got {self.input!r}.")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"PolicyConfig.activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}.")
        if not isinstance(self.init_log_scale, (int, float)) or not math.isfinite(self.init_log_scale):
            raise ValueError(f"PolicyConfig.init_log_scale must be a finite number (ln of the initial action std), "
                             f"got {self.init_log_scale!r}.")
        self.init_log_scale = float(self.init_log_scale)
        if self.input_stats not in INPUT_STATS:
            raise ValueError(f"PolicyConfig.input_stats must be one of {INPUT_STATS}, got {self.input_stats!r}.")
        if self.input != "observation" and self.num_states < 1:
            raise ValueError(
                f"PolicyConfig(input={self.input!r}) embeds the state index {keys.STATE!r} and needs num_states >= 1, "
                f"got {self.num_states}; use input='observation' for an env whose observation spec has no "
                f"Categorical {keys.STATE!r} entry."
            )
        if self.kind == "tanh_normal":
            if self.action_low is None or self.action_high is None:
                raise ValueError("PolicyConfig(kind='tanh_normal') needs action_low and action_high (the action box).")
            if len(self.action_low) != self.action_dim or len(self.action_high) != self.action_dim:
                raise ValueError(
                    f"PolicyConfig: action_low/high have {len(self.action_low)}/{len(self.action_high)} entries, "
                    f"expected action_dim={self.action_dim}."
                )


class PolicyNet(nn.Module):
    """Input encoder + tanh MLP: ``observation [*, d]`` and/or ``state [*] -> [*, out_dim]``.

    ``input="observation"``: the observation, standardized by the buffers ``obs_mean`` / ``obs_std`` (0 / 1
    until :meth:`set_obs_stats`; they travel with the weights). ``input="state"``: a learned embedding of
    the integer state index (= one-hot + linear layer; exact on a finite state space). ``input="both"``:
    their concatenation. :meth:`input_keys` gives the tensordict keys ``forward`` reads, in its order.
    ``fixed_stats``: the statistics are exact (over every state of the env) and :func:`set_obs_stats`
    leaves them alone.

    Example:
        >>> PolicyNet(4, 2, hidden=(8,))(torch.rand(3, 4)).shape
        torch.Size([3, 2])
        >>> net = PolicyNet(4, 5, input="both", num_states=10)
        >>> net(torch.tensor([1, 2]), torch.rand(2, 4)).shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        obs_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (64, 64),
        *,
        input: str = "observation",
        num_states: int = 0,
        embed_dim: int = 32,
        fixed_stats: bool = False,
        activation: str = "tanh",
    ) -> None:
        super().__init__()
        if input not in INPUTS:
            raise ValueError(f"PolicyNet: input must be one of {INPUTS}, got {input!r}.")
        if activation not in ACTIVATIONS:
            raise ValueError(f"PolicyNet: activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}.")
        self.input = input
        self.fixed_stats = bool(fixed_stats)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        width = obs_dim if input != "state" else 0
        if input != "observation":
            if num_states < 1:
                raise ValueError(f"PolicyNet(input={input!r}) needs num_states >= 1, got {num_states}.")
            self.embed = nn.Embedding(num_states, embed_dim)
            nn.init.normal_(self.embed.weight, std=0.1)
            width += embed_dim
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
            width = h
        last = nn.Linear(width, out_dim)
        # the submodules are registered in the order of the two classes this one replaced (observation
        # input: head first; state index: trunk first), so that the parameter order (and with it
        # clip_grad_norm_'s sum, bit for bit) and the state_dict keys of saved policies are unchanged
        if input == "observation":
            self.last = last
            self.net = nn.Sequential(*layers, last)
        else:
            self.net = nn.Sequential(*layers, last)
            self.last = last

    @staticmethod
    def input_keys(input: str) -> list[str]:
        """The tensordict keys a net with this ``input`` reads, in the order of :meth:`forward`'s arguments."""
        return {"observation": [keys.OBSERVATION], "state": [keys.STATE], "both": [keys.STATE, keys.OBSERVATION]}[input]

    def set_obs_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the input standardization (std clamped at 1e-6)."""
        self.obs_mean.copy_(mean.reshape(self.obs_mean.shape).to(self.obs_mean.dtype))
        self.obs_std.copy_(std.reshape(self.obs_std.shape).to(self.obs_std.dtype).clamp_min(1e-6))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        named = dict(zip(self.input_keys(self.input), inputs))
        if len(named) != len(inputs) or len(inputs) != len(self.input_keys(self.input)):
            raise TypeError(
                f"PolicyNet(input={self.input!r}) takes {self.input_keys(self.input)}, got {len(inputs)} tensors."
            )
        parts = []
        if self.input != "state":
            parts.append((named[keys.OBSERVATION].to(torch.float32) - self.obs_mean) / self.obs_std)
        if self.input != "observation":
            parts.append(self.embed(named[keys.STATE].long()))
        return self.net(parts[0] if len(parts) == 1 else torch.cat(parts, -1))


class TabularPolicyNet(PolicyNet):
    """The former name of a :class:`PolicyNet` reading a state index, with exact statistics given up front.

    Example:
        >>> net = TabularPolicyNet(10, torch.zeros(4), torch.ones(4), out_dim=5, input="both")
        >>> net(torch.tensor([1, 2]), torch.rand(2, 4)).shape
        torch.Size([2, 5])
    """

    def __init__(self, num_states: int, obs_mean: torch.Tensor, obs_std: torch.Tensor, out_dim: int,
                 input: str = "observation", hidden: Sequence[int] = (64, 64), embed_dim: int = 32) -> None:
        super().__init__(int(obs_mean.shape[0]), out_dim, hidden, input=input, num_states=num_states,
                         embed_dim=embed_dim, fixed_stats=True)
        self.set_obs_stats(obs_mean, obs_std)


def state_observations(source: Any) -> torch.Tensor | None:
    """``[num_states, obs_dim]`` observation of every state, for an env that enumerates its states; else None.

    An env enumerates its states when it exposes its exact model as ``env.model`` (every tabular env):
    the model's ``observation_table``, or the state index as one float column where it has none (what
    such an env writes under ``keys.OBSERVATION``).

    Example:
        >>> from reirl_torch import envs
        >>> state_observations(envs.make("racetrack", batch_size=[1])).shape
        torch.Size([5100, 4])
        >>> state_observations(envs.make("cartpole", batch_size=[1])) is None
        True
    """
    model = getattr(source, "model", None)
    if model is None and isinstance(source, TransformedEnv):
        model = getattr(source.base_env, "model", None)
    if model is None or not hasattr(model, "num_states"):
        return None
    table = model.observation_table
    if table is None:
        return torch.arange(model.num_states, dtype=torch.float32)[:, None]
    return table.float()


def _state_index_size(source: EnvBase) -> int:
    """Number of values of a ``Categorical`` ``keys.STATE`` observation spec (0: the env has none)."""
    from torchrl.data import Categorical

    spec = source.observation_spec.get(keys.STATE, None)
    if isinstance(spec, Categorical) and not spec.dtype.is_floating_point:
        return int(spec.space.n)
    return 0


def policy_config_for(source: Any, **overrides: Any) -> PolicyConfig:
    """The :class:`PolicyConfig` for a TorchRL env's specs.

    ``Categorical`` action spec -> ``"categorical"``; a ``Bounded`` continuous one -> ``"tanh_normal"``.
    A ``Categorical`` ``keys.STATE`` observation spec (a discrete state index) -> ``input="both"`` with
    its ``num_states``; otherwise ``input="observation"``. An env that enumerates its states
    (:func:`state_observations`) -> ``input_stats="states"``. ``overrides`` set any other field
    (``hidden``, ``input``, ...).

    Raises:
        ValueError: for an unbounded continuous or a one-hot/multi-discrete action spec (naming the fix).

    Example:
        >>> from reirl_torch import envs
        >>> policy_config_for(envs.make("pendulum", batch_size=[2])).kind
        'tanh_normal'
        >>> c = policy_config_for(envs.make("gridworld", batch_size=[2], size=5))
        >>> c.kind, c.input, c.num_states, c.input_stats
        ('categorical', 'both', 25, 'states')
    """
    from torchrl.data import Bounded, Categorical

    if not isinstance(source, EnvBase):
        raise TypeError(
            f"policy_config_for: expected a TorchRL EnvBase, got {type(source).__name__}; for an exact model, pass "
            f"the env that steps it (e.g. reirl_torch.envs.make(name, batch_size=[1]))."
        )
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
    num_states = _state_index_size(source)
    if num_states:
        base.update(num_states=num_states, input="both")
    if state_observations(source) is not None:
        base["input_stats"] = "states"
    return PolicyConfig(**{**base, **overrides})


def build_actor_critic(source: Any, **overrides: Any) -> tuple[Any, Any]:
    """PPO actor (``ProbabilisticActor``: writes ``keys.ACTION`` and ``config.log_prob_key``) and value
    operator (writes ``keys.STATE_VALUE``) for a :class:`PolicyConfig` or a TorchRL env.

    * categorical: logits of a :class:`PolicyNet`, ``torch.distributions.Categorical``;
    * tanh_normal: loc of a :class:`PolicyNet` + a state-independent scale, ``torchrl.modules.TanhNormal``
      rescaled to the action box (its log-prob includes the tanh Jacobian, so it is a density on the box:
      what the RE-IRL importance weights against a uniform U need).

    Actor and critic read :meth:`PolicyNet.input_keys` of ``config.input``. The policy head starts
    near-uniform (last layer x 0.01). With ``input_stats="batch"`` the input standardization is set later
    (:func:`train_ppo` uses its first batch; BC uses the demonstrations); with ``"states"`` it is set here,
    exactly over the env's states (:func:`state_observations`), and kept; rebuilt from a config, the
    statistics come with the state_dict.

    Raises:
        ValueError: ``input_stats="states"`` for an env that does not enumerate its states.

    Example:
        >>> from reirl_torch import envs
        >>> actor, _ = build_actor_critic(envs.make("racetrack", batch_size=[1]))
        >>> sorted(map(str, actor.out_keys))
        ['action', 'logits', 'ppo_log_prob']
    """
    from tensordict.nn import AddStateIndependentNormalScale
    from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

    if isinstance(source, PolicyConfig):
        config = PolicyConfig(**{**asdict(source), **overrides}) if overrides else source
    else:
        config = policy_config_for(source, **overrides)
    c = config
    table = None
    if c.input_stats == "states" and not isinstance(source, PolicyConfig):
        table = state_observations(source)
        if table is None:
            raise ValueError(
                "build_actor_critic: input_stats='states' takes the observation statistics over every state, but "
                "the env does not enumerate its states (it exposes no exact model env.model); use "
                "input_stats='batch'."
            )
    in_keys = PolicyNet.input_keys(c.input)

    def mk(out: int) -> PolicyNet:
        return PolicyNet(c.obs_dim, out, hidden=c.hidden, input=c.input, num_states=c.num_states,
                         embed_dim=c.embed_dim, fixed_stats=c.input_stats == "states", activation=c.activation)

    actor_net = mk(c.action_dim)
    with torch.no_grad():  # near-uniform initial policy (standard PPO init of the policy head)
        actor_net.last.weight.mul_(0.01)
        actor_net.last.bias.zero_()
    if c.kind == "categorical":
        actor = ProbabilisticActor(
            TensorDictModule(actor_net, in_keys=in_keys, out_keys=["logits"]),
            in_keys=["logits"],
            out_keys=[keys.ACTION],
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
            log_prob_key=c.log_prob_key,
        )
    else:
        actor = ProbabilisticActor(
            TensorDictModule(
                nn.Sequential(actor_net, AddStateIndependentNormalScale(c.action_dim, scale_lb=1e-3, init_value=c.init_log_scale)),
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
    critic_net = mk(1)
    critic = ValueOperator(critic_net, in_keys=in_keys, out_keys=[keys.STATE_VALUE])
    if table is not None:
        for net in (actor_net, critic_net):
            net.set_obs_stats(table.mean(0), table.std(0))
    actor.policy_config = config  # type: ignore[attr-defined]
    return actor, critic


def _input_nets(module: Any) -> list[nn.Module]:
    return [m for m in module.modules() if isinstance(m, PolicyNet)]


def set_obs_stats(modules: Sequence[Any], mean: torch.Tensor, std: torch.Tensor) -> None:
    """Set the input standardization of every :class:`PolicyNet` inside ``modules`` (actor, critic, ...)
    whose statistics are measured (``input_stats="batch"``); exact ones (``fixed_stats``) are kept."""
    for module in modules:
        for net in _input_nets(module):
            if not net.fixed_stats:
                net.set_obs_stats(mean, std)


class PlainActor:
    """The tensor path of a two-module TorchRL actor (a ``TensorDictModule`` that writes the distribution's
    parameters, then a ``ProbabilisticTensorDictModule``), as :func:`build_actor_critic` builds it.

    :meth:`params` calls the parameter net on plain tensors (the actor's ``in_keys``, in order), :meth:`dist`
    builds the same distribution as the actor's ``get_dist``, and :meth:`sample` draws as the actor does in
    ``ExplorationType.RANDOM`` (torchrl's ``sample_and_log_prob``, reparameterized when the distribution
    allows it), so the same torch RNG state gives the same action. No ``TensorDict`` is built on the way.

    Example:
        >>> from reirl_torch import envs
        >>> actor, _ = build_actor_critic(envs.make("pendulum", batch_size=[2]))
        >>> pa = plain_actor(actor)
        >>> params, action, log_prob = pa.sample(torch.zeros(2, 3))
        >>> pa.param_keys, tuple(action.shape), tuple(log_prob.shape)
        (['loc', 'scale'], (2, 1), (2,))
    """

    def __init__(self, actor: Any) -> None:
        net, prob = actor.module[0], actor.module[1]
        self.net = net.module
        self.in_keys = list(net.in_keys)
        self.param_keys = list(net.out_keys)
        self.dist_keys = [k[-1] if isinstance(k, tuple) else k for k in prob.dist_keys]
        self.action_key = prob.dist_sample_keys[0]
        self.log_prob_key = prob.log_prob_key
        self.distribution_class = prob.distribution_class
        self.distribution_kwargs = dict(prob.distribution_kwargs)
        self.unit_tanh_normal = _is_unit_tanh_normal(self.distribution_class, self.distribution_kwargs, self.dist_keys)

    def params(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The distribution's parameters (``param_keys``) for the inputs (``in_keys``)."""
        out = self.net(*inputs)
        return tuple(out) if isinstance(out, (tuple, list)) else (out,)

    def dist(self, params: Sequence[torch.Tensor]) -> torch.distributions.Distribution:
        """The actor's distribution for these parameters."""
        return self.distribution_class(**dict(zip(self.dist_keys, params)), **self.distribution_kwargs)

    def sample(self, *inputs: torch.Tensor) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
        """``(params, action, ln pi(action))`` without gradients, drawn as the actor draws in RANDOM mode."""
        from torchrl.modules.distributions.utils import sample_and_log_prob

        with torch.no_grad():
            params = self.params(*inputs)
            if self.unit_tanh_normal:
                loc, scale = params
                preimage = loc + torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_() * scale
                lim = 1.0 - torch.finfo(loc.dtype).resolution
                action = preimage.tanh().clamp(-lim, lim)
                return params, action, _normal_log_prob(preimage, loc, scale) - _tanh_log_det(preimage)
            d = self.dist(params)
            action, log_prob = sample_and_log_prob(d, torch.Size(), reparameterize=d.has_rsample)
        return params, action, log_prob

    def log_prob(self, inputs: Sequence[torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """``[m]`` ln pi(action | inputs) under the current parameters, differentiable in them."""
        params = self.params(*inputs)
        if self.unit_tanh_normal:
            loc, scale = params
            lim = 1.0 - torch.finfo(action.dtype).resolution
            preimage = action.clamp(-lim, lim).atanh()
            return -_tanh_log_det(preimage) + _normal_log_prob(preimage, loc, scale)
        return self.dist(params).log_prob(action)


TORCHRL_TANH_NORMAL_CHECKED = ("0.14.1",)
"""torchrl releases whose ``TanhNormal`` on the box [-1, 1] (``tanh_loc=False``, safe tanh) :class:`PlainActor`
computes in plain torch: the draw ``tanh(loc + eps scale)`` clamped at 1 - float resolution, and ln pi = the
Normal's log-density of the pre-image minus the tanh's log-Jacobian ``2 (ln 2 - x - softplus(-2x))``, summed
over the action, in the order torchrl computes them (``tests/test_ppo_rollout.py`` checks the draws bit for
bit against the collector, ``tests/test_ppo_update.py`` the loss against ``ClipPPOLoss``). Other versions and
other boxes take torchrl's distribution object."""


def _is_unit_tanh_normal(cls: Any, kwargs: dict, dist_keys: list) -> bool:
    import torchrl
    from torchrl.modules import TanhNormal

    if cls is not TanhNormal or torchrl.__version__ not in TORCHRL_TANH_NORMAL_CHECKED or dist_keys != ["loc", "scale"]:
        return False
    if set(kwargs) - {"low", "high", "tanh_loc"} or kwargs.get("tanh_loc", False):
        return False
    low, high = (torch.as_tensor(kwargs.get(k, d)) for k, d in (("low", -1.0), ("high", 1.0)))
    return bool((low == -1).all() and (high == 1).all())


def _normal_log_prob(x: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``sum_i ln N(x_i; loc_i, scale_i)`` as ``torch.distributions.Normal.log_prob`` computes each term."""
    return (-((x - loc) ** 2) / (2 * scale**2) - scale.log() - math.log(math.sqrt(2 * math.pi))).sum(-1)


def _tanh_log_det(x: torch.Tensor) -> torch.Tensor:
    """``sum_i ln |d tanh(x_i) / dx_i|`` as ``torch.distributions.TanhTransform`` computes each term."""
    return (2.0 * (math.log(2.0) - x - torch.nn.functional.softplus(-2.0 * x))).sum(-1)


def plain_actor(actor: Any) -> PlainActor | None:
    """A :class:`PlainActor` for ``actor`` when it has the two-module form whose tensor path is exact, else None.

    Recognised: a sequence of exactly a plain ``TensorDictModule`` (no ``method``) and a
    ``ProbabilisticTensorDictModule`` that reads what the first writes, samples one action, with no
    generator of its own, no sample count, and no safety projection. Anything else (a warm start of another
    shape) gets None, and the caller keeps TorchRL's tensordict path.

    Example:
        >>> from reirl_torch import envs
        >>> plain_actor(build_actor_critic(envs.make("racetrack", batch_size=[1]))[0]).param_keys
        ['logits']
        >>> plain_actor(torch.nn.Linear(2, 2)) is None
        True
    """
    from tensordict.nn import ProbabilisticTensorDictModule

    mods = getattr(actor, "module", None)
    if not isinstance(mods, nn.ModuleList) or len(mods) != 2:
        return None
    net, prob = mods
    if type(net) is not TensorDictModule or net.method is not None or net.method_kwargs:
        return None
    if not isinstance(prob, ProbabilisticTensorDictModule) or len(prob.dist_sample_keys) != 1:
        return None
    if (getattr(prob, "safe", False) or prob.num_samples is not None or getattr(prob, "_generator", None) is not None
            or getattr(prob, "_generator_key", None) is not None or list(prob.in_keys) != list(net.out_keys)):
        return None
    return PlainActor(actor)


def plain_critic(critic: Any) -> nn.Module | None:
    """The plain module inside a value operator that reads its inputs and writes ``keys.STATE_VALUE`` only; else None.

    Example:
        >>> from reirl_torch import envs
        >>> type(plain_critic(build_actor_critic(envs.make("pendulum", batch_size=[2]))[1])).__name__
        'PolicyNet'
    """
    if not isinstance(critic, TensorDictModule) or type(critic).forward is not TensorDictModule.forward:
        return None
    if critic.method is not None or critic.method_kwargs or list(critic.out_keys) != [keys.STATE_VALUE]:
        return None
    return critic.module
