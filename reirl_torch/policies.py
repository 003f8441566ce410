"""Tabular policies as TensorDict modules (what the TorchRL rollouts/collectors run).

Also :class:`UniformActionPolicy`, the uniform density over any bounded TorchRL action spec (the
default sampling policy pi and baseline U of the any-env pipeline).

A policy reads :data:`keys.STATE` and writes :data:`keys.ACTION` (sampled) and
:data:`keys.SAMPLING_LOG_PROB` (``ln pi(a | s)`` of the sampled action; never ``-inf`` for a sampled
action; 0 for a deterministic policy). ``policy.log_prob(state, action)`` makes it usable as the
baseline U of Eq. (2).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> pi = UniformPolicy(4, seed=0)
    >>> td = pi(TensorDict({"state": torch.zeros(3, dtype=torch.long)}, [3]))
    >>> td["sampling_log_prob"]
    tensor([-1.3863, -1.3863, -1.3863])
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from reirl_torch import keys

__all__ = ["TabularPolicy", "UniformPolicy", "UniformActionPolicy", "uniform_log_density"]


class TabularPolicy(TensorDictModuleBase):
    """Stochastic ``[S, A]`` or deterministic ``[S]`` tabular policy.

    Args:
        table: ``[S, A]`` float action probabilities (rows sum to 1) or ``[S]`` long actions.
        seed: seed of the policy's own ``torch.Generator``; None uses torch's global RNG.
        num_actions: A for a deterministic ``[S]`` table (default ``max action + 1``).

    Example:
        >>> import torch
        >>> greedy = TabularPolicy(torch.tensor([1, 0]))
        >>> greedy.log_prob(torch.tensor([0, 1]), torch.tensor([1, 0]))
        tensor([0., 0.])
    """

    in_keys = [keys.STATE]
    out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]

    def __init__(self, table: Tensor, seed: int | None = None, num_actions: int | None = None) -> None:
        super().__init__()
        self.in_keys = [keys.STATE]
        self.out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]
        if table.ndim == 1:
            if table.is_floating_point():
                raise ValueError(f"TabularPolicy: a 1-D table must be long actions [S], got dtype {table.dtype}")
            self.deterministic = True
            self.register_buffer("actions", table.long().clone())
            self.num_states = table.shape[0]
            self.num_actions = int(table.max().item()) + 1 if num_actions is None else int(num_actions)
            self.register_buffer("probs", None)
            self.register_buffer("log_probs", None)
            self.register_buffer("cum", None)
        elif table.ndim == 2:
            if not table.is_floating_point():
                raise ValueError(f"TabularPolicy: an [S, A] table must hold float probabilities, got {table.dtype}")
            if (table < 0).any() or not torch.allclose(table.sum(-1).double(), torch.ones(table.shape[0], dtype=torch.float64), atol=1e-5):
                raise ValueError("TabularPolicy: rows of the [S, A] probability table must be >= 0 and sum to 1")
            self.deterministic = False
            p = table.to(torch.float64)
            self.num_states, self.num_actions = table.shape
            self.register_buffer("actions", None)
            self.register_buffer("probs", p.to(torch.float32))
            self.register_buffer("log_probs", p.log().to(torch.float32))
            cum = p.cumsum(-1)
            cum = cum / cum[:, -1:]  # the zero-mass tail becomes exactly 1.0: never sampled
            self.register_buffer("cum", cum[:, :-1].contiguous())
        else:
            raise ValueError(f"TabularPolicy: table must be [S] long actions or [S, A] probabilities, got {tuple(table.shape)}")
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """(Re)seed the policy's own generator."""
        self.generator = torch.Generator().manual_seed(int(seed))

    @classmethod
    def from_log_probs(cls, log_probs: Tensor, seed: int | None = None) -> TabularPolicy:
        """Build from ``[S, A]`` log-probabilities (e.g. ``soft_value_iteration(...).log_policy``)."""
        return cls(torch.softmax(log_probs.to(torch.float64), -1), seed=seed)

    def sample(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """``(action, log_prob)`` for a batch of states (any shape)."""
        if self.deterministic:
            a = self.actions[state]
            return a, torch.zeros(state.shape, dtype=torch.float32, device=state.device)
        flat = state.reshape(-1)
        u = torch.rand(flat.shape[0], 1, generator=self.generator, dtype=torch.float64)
        a = (u >= self.cum[flat]).sum(-1)
        lp = self.log_probs[flat, a]
        return a.view(state.shape), lp.view(state.shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(keys.STATE)
        a, lp = self.sample(state)
        tensordict.set(keys.ACTION, a)
        tensordict.set(keys.SAMPLING_LOG_PROB, lp)
        return tensordict

    def log_prob(self, state: Tensor, action: Tensor) -> Tensor:
        """``ln pi(action | state)`` elementwise (0 / -inf for a deterministic policy)."""
        if self.deterministic:
            hit = self.actions[state] == action
            return torch.where(hit, 0.0, float("-inf")).to(torch.float32)
        return self.log_probs[state, action]

    def action_probs(self) -> Tensor:
        """``[S, A]`` probability table (one-hot for a deterministic policy)."""
        if self.deterministic:
            return torch.nn.functional.one_hot(self.actions, self.num_actions).float()
        return self.probs


class UniformPolicy(TabularPolicy):
    """Uniform random policy over ``num_actions`` (any state); ``log_prob = -ln A``.

    Example:
        >>> UniformPolicy(5).log_prob(torch.tensor([3]), torch.tensor([2]))
        tensor([-1.6094])
    """

    def __init__(self, num_actions: int, seed: int | None = None) -> None:
        TensorDictModuleBase.__init__(self)
        if num_actions < 1:
            raise ValueError(f"UniformPolicy: num_actions must be >= 1, got {num_actions}")
        self.in_keys = [keys.STATE]
        self.out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]
        self.deterministic = False
        self.num_actions = int(num_actions)
        self.num_states = None
        self._lp = -math.log(num_actions)
        self.generator = None
        if seed is not None:
            self.set_seed(seed)

    def sample(self, state: Tensor) -> tuple[Tensor, Tensor]:
        a = torch.randint(self.num_actions, state.shape, generator=self.generator, device=state.device)
        return a, torch.full(state.shape, self._lp, dtype=torch.float32, device=state.device)

    def log_prob(self, state: Tensor, action: Tensor) -> Tensor:
        return torch.full(action.shape, self._lp, dtype=torch.float32, device=action.device)

    def action_probs(self, num_states: int | None = None) -> Tensor:  # type: ignore[override]
        """``[S, A]`` uniform table (``num_states`` required)."""
        if num_states is None:
            raise ValueError("UniformPolicy.action_probs needs num_states")
        return torch.full((num_states, self.num_actions), 1.0 / self.num_actions)


def _leaf_action_spec(action_spec: Any) -> Any:
    from torchrl.data import Composite

    if isinstance(action_spec, Composite):
        leaves = list(action_spec.keys(True, True))
        if len(leaves) != 1:
            raise ValueError(f"the action spec has several entries {leaves}; pass the spec of the one action key.")
        return action_spec[leaves[0]]
    return action_spec


def uniform_log_density(action_spec: Any, batch_dims: int = 0) -> tuple[str, Any, float]:
    """``(kind, params, ln U(a))`` of the uniform density over a bounded action spec (Eq. (2)'s U).

    Discrete (``Categorical``/``OneHot`` with n actions): ``ln U = -ln n``; multi-discrete: ``-sum_i ln n_i``;
    a box ``[low, high]``: ``ln U = -sum_i ln(high_i - low_i)`` (density w.r.t. Lebesgue measure).

    Args:
        action_spec: the env's action spec (``env.action_spec``).
        batch_dims: leading env batch dims of the spec (``len(env.batch_size)``), dropped.

    Raises:
        ValueError: for an unbounded (or infinite) action space, where no uniform density exists: pass a
            baseline U with ``log_prob(observation, action)`` instead.

    Example:
        >>> from torchrl.data import Bounded, Categorical
        >>> uniform_log_density(Categorical(4))[2] == -math.log(4)
        True
        >>> round(uniform_log_density(Bounded(-2.0, 2.0, shape=(1,)))[2], 4)  # -ln 4
        -1.3863
    """
    from torchrl.data import Bounded, Categorical, MultiCategorical, MultiOneHot, OneHot

    spec = _leaf_action_spec(action_spec)
    index = (0,) * batch_dims
    if isinstance(spec, (MultiOneHot, MultiCategorical)):
        nvec = torch.as_tensor(spec.nvec)
        nvec = nvec[index] if nvec.ndim > 1 and batch_dims else nvec
        kind = "multionehot" if isinstance(spec, MultiOneHot) else "multicategorical"
        return kind, nvec.long(), -float(nvec.double().log().sum())
    if isinstance(spec, (OneHot, Categorical)):
        n = int(spec.space.n)
        return ("onehot" if isinstance(spec, OneHot) else "categorical"), n, -math.log(n)
    if isinstance(spec, Bounded) and spec.domain == "continuous":
        low, high = spec.space.low[index], spec.space.high[index]
        width = (high - low).double()
        if not torch.isfinite(width).all() or (width <= 0).any():
            raise ValueError(
                f"the action box [{low.tolist()}, {high.tolist()}] is not finite: no uniform baseline U exists; "
                "pass a baseline with log_prob(observation, action) (REIRLDataModule(baseline=...))."
            )
        return "box", (low.clone(), high.clone()), -float(width.log().sum())
    raise ValueError(
        f"action spec {type(spec).__name__} is unbounded (or not a supported bounded spec): no uniform baseline U "
        "exists over it. Pass a baseline U, a module with log_prob(observation, action) giving ln U(a|s) "
        "(REIRLDataModule(baseline=...)), or bound the actions (e.g. a TanhNormal actor on a Bounded spec)."
    )


class UniformActionPolicy(TensorDictModuleBase):
    """Uniform random policy over a bounded TorchRL action spec; also the default baseline U.

    Writes ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB`` (the constant ``ln U(a)`` of
    :func:`uniform_log_density`); ``log_prob(observation, action)`` / ``log_prob_td(td)`` give the same
    density for any recorded action (U of Eq. (2)).

    Args:
        action_spec: the env's action spec.
        batch_dims: leading env batch dims of the spec (``len(env.batch_size)``).
        seed: seed of the policy's own generator.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> pi = UniformActionPolicy(Bounded(-2.0, 2.0, shape=(1,)), seed=0)
        >>> td = pi(TensorDict({}, [3]))
        >>> td["action"].shape, round(float(td["sampling_log_prob"][0]), 4)
        (torch.Size([3, 1]), -1.3863)
    """

    def __init__(self, action_spec: Any, batch_dims: int = 0, seed: int | None = None) -> None:
        super().__init__()
        self.in_keys = []
        self.out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]
        self.kind, params, self.log_density = uniform_log_density(action_spec, batch_dims)
        if self.kind == "box":
            self.register_buffer("low", params[0])
            self.register_buffer("high", params[1])
            self.num_actions = None
        elif self.kind in ("multionehot", "multicategorical"):
            self.register_buffer("nvec", params)
            self.num_actions = None
        else:
            self.num_actions = int(params)
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """(Re)seed the policy's own generator."""
        self.generator = torch.Generator().manual_seed(int(seed))

    def sample(self, batch_shape: torch.Size) -> Tensor:
        """A uniform action for each entry of ``batch_shape``."""
        g = self.generator
        if self.kind == "box":
            u = torch.rand(*batch_shape, *self.low.shape, generator=g, dtype=torch.float64)
            return (self.low.double() + u * (self.high - self.low).double()).to(self.low.dtype)
        if self.kind in ("categorical", "onehot"):
            a = torch.randint(self.num_actions, tuple(batch_shape), generator=g)
            return torch.nn.functional.one_hot(a, self.num_actions).bool() if self.kind == "onehot" else a
        u = torch.rand(*batch_shape, self.nvec.numel(), generator=g, dtype=torch.float64)
        a = (u * self.nvec.double()).long().clamp(max=self.nvec - 1)
        if self.kind == "multicategorical":
            return a
        return torch.cat([torch.nn.functional.one_hot(a[..., i], int(n)) for i, n in enumerate(self.nvec)], -1).bool()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = self.sample(tensordict.batch_size)
        tensordict.set(keys.ACTION, a.to(tensordict.device) if tensordict.device is not None else a)
        tensordict.set(keys.SAMPLING_LOG_PROB, torch.full(tensordict.batch_size, self.log_density, dtype=torch.float32))
        return tensordict

    def _batch_shape(self, action: Tensor) -> torch.Size:
        if self.kind == "categorical":  # integer index per step; every other kind has a trailing action dim
            return action.shape
        return action.shape[:-1]

    def log_prob(self, observation: Tensor | None, action: Tensor) -> Tensor:
        """``ln U(action)`` (constant; ``observation`` is ignored), shape of the action's batch dims."""
        return torch.full(self._batch_shape(action), self.log_density, dtype=torch.float32, device=action.device)

    def log_prob_td(self, td: TensorDictBase) -> Tensor:
        """``ln U(a_t)`` of the recorded actions, ``[*td.batch_size]``."""
        return torch.full(td.batch_size, self.log_density, dtype=torch.float32, device=td.device)
