"""True-return evaluation of a policy over episodes, and weights-only policy files.

Example:
    >>> from reirl_torch import envs
    >>> evaluate_policy(envs.make("cartpole", batch_size=[2]), None, 2)["num_episodes"]
    2
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from reirl_torch import keys
from reirl_torch.ppo.networks import PolicyConfig, build_actor_critic

__all__ = ["evaluate_policy", "random_policy_return", "save_policy", "load_policy"]

_POLICY_FORMAT = "reirl_torch.policy/v1"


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
    old_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny nets: extra intra-op threads only add contention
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
    torch.set_num_threads(old_threads)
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


def load_policy(path: str | os.PathLike, *, log_prob_key: str | None = None) -> tuple[Any, PolicyConfig]:
    """Rebuild an actor saved by :func:`save_policy`: ``(actor, config)``.

    ``log_prob_key`` overrides where the rebuilt actor writes ln pi(a|s) (e.g. ``keys.SAMPLING_LOG_PROB``
    to use it as a RE-IRL sampling policy or registered expert).

    Raises:
        ValueError: for a missing, corrupt or foreign file (naming it).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"load_policy: {path} does not exist.")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - one line: a pickle is refused by weights_only and never retried
        import pickle

        why = "a pickle" if isinstance(e, pickle.UnpicklingError) else f"{type(e).__name__}: {str(e).splitlines()[0][:120]}"
        raise ValueError(f"load_policy: {path} is not a loadable policy file of plain tensors ({why}); a pickled object "
                         "is never loaded. Write it with save_policy.") from None
    if not isinstance(obj, dict) or obj.get("format") != _POLICY_FORMAT:
        raise ValueError(f"load_policy: {path} is not a reirl_torch policy file (expected format {_POLICY_FORMAT!r}).")
    from reirl_torch.validation import check_loaded_state

    state = obj.get("state_dict")
    if not isinstance(state, dict) or not isinstance(obj.get("config"), dict):
        raise ValueError(f"load_policy: {path} needs a 'config' dict and a 'state_dict' of tensors; write it with save_policy.")
    check_loaded_state(state, f"load_policy: {path}")  # finite weights
    try:
        config = PolicyConfig(**obj["config"])
        if log_prob_key is not None:
            config.log_prob_key = log_prob_key
        actor, _ = build_actor_critic(config)
        actor.load_state_dict(state)
    except (TypeError, KeyError, RuntimeError, ValueError) as e:
        raise ValueError(f"load_policy: {path}: its config and weights do not rebuild an actor ({type(e).__name__}: "
                         f"{' '.join(str(e).split())[:200]}); write it with save_policy.") from None
    return actor, config


class SavedPolicy(TensorDictModuleBase):
    """A policy file (:func:`save_policy`) as a RE-IRL sampling policy, optionally with a fixed exploration scale.

    Writes ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB`` (ln pi of the action it executes) and scores recorded
    actions with ``log_prob_td(td)``, so it can be round 0's pi of ``REIRLDataModule`` from a config:
    ``sampling_policy: {class_path: reirl_torch.ppo.SavedPolicy, init_args: {path: ..., scale: 0.3}}``.

    Args:
        path: the policy file (a local path or ``package://reirl_torch/data/<file>``; loaded weights-only).
        scale: a ``tanh_normal`` actor's pre-tanh standard deviation, fixed to this value (a noisy copy of the
            policy, e.g. of a behaviour-cloned actor; > 0); None keeps the file's own.

    Example:
        >>> pi = SavedPolicy("package://reirl_torch/data/hopper_bc.pt", scale=0.3)
        >>> from reirl_torch import envs
        >>> td = pi(envs.make("hopper", batch_size=[2]).reset())
        >>> td["action"].shape, bool(torch.isfinite(td["sampling_log_prob"]).all())
        (torch.Size([2, 3]), True)
    """

    def __init__(self, path: str, scale: float | None = None) -> None:
        super().__init__()
        from reirl_torch.resources import resolve_path
        from reirl_torch.validation import check_real

        self.path = str(path)
        self.actor, self.config = load_policy(resolve_path(self.path, "SavedPolicy(path)"), log_prob_key=keys.SAMPLING_LOG_PROB)
        if scale is not None:
            if self.config.kind != "tanh_normal":
                raise ValueError(f"SavedPolicy({self.path!r}, scale={scale}): a fixed scale needs a 'tanh_normal' actor, "
                                 f"the file holds a {self.config.kind!r} one; leave scale out.")
            scale = check_real(scale, "SavedPolicy(scale)", low=0.0, low_open=True, fix="the pre-tanh standard deviation")
        self.scale = scale
        self.in_keys, self.out_keys = list(self.actor.in_keys), [keys.ACTION, keys.SAMPLING_LOG_PROB]

    def _dist(self, td: Any) -> Any:
        if self.scale is None:
            return self.actor.get_dist(td.select(*self.actor.in_keys).copy())
        from torchrl.modules import TanhNormal

        loc = self.actor.module[0](td.select(*self.actor.in_keys).copy()).get("loc")
        low = torch.as_tensor(self.config.action_low, dtype=loc.dtype)
        high = torch.as_tensor(self.config.action_high, dtype=loc.dtype)
        return TanhNormal(loc, torch.full_like(loc, self.scale), low=low, high=high)

    def forward(self, td: Any) -> Any:
        with torch.no_grad():
            d = self._dist(td)
            a = d.sample()
            td.set(keys.ACTION, a)
            td.set(keys.SAMPLING_LOG_PROB, d.log_prob(a))
        return td

    def log_prob_td(self, td: Any) -> torch.Tensor:
        """ln pi(a_t | s_t) of the recorded ``keys.ACTION``."""
        with torch.no_grad():
            return self._dist(td).log_prob(td.get(keys.ACTION))
