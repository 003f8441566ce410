"""Plain-array exchange with other RL libraries: demonstrations and deterministic policies as numpy arrays.

Used by the imitation 1.0.1 baselines (``benchmarks/bench_imitation.py``), which run in their own
virtual environment (gymnasium 0.29, stable-baselines3 2.2, no TorchRL): our side writes ``.npz`` files,
the other side reads them with numpy alone. This module imports only numpy at module level, so the other
venv loads it by file path (``importlib.util.spec_from_file_location``) without importing ``reirl_torch``.

* **Transitions** (:func:`trajectories_to_arrays`): the real steps of a masked :class:`~reirl_torch.data.Trajectories`
  ``[N, T]`` flattened episode after episode: ``obs``, ``acts``, ``next_obs``, ``rews`` (when the batch
  has ``("next", "reward")``), ``dones`` (True on each episode's last real step), ``terminated`` (True
  where that last step ended in a terminal state, from ``("next", "terminated")``; a time-limit cut is
  not terminal) and ``lengths`` ``[N]``. :func:`episodes` splits them back into per-episode dicts in
  imitation's ``Trajectory`` layout (``obs`` with ``L + 1`` rows, ``acts`` with ``L``, ``terminal``).
* **Policies** (:func:`policy_to_arrays`, :func:`deterministic_action`): a ``tanh_normal`` actor built by
  :func:`reirl_torch.ppo.build_actor_critic` as its weights, input statistics and action box; the numpy
  forward computes the actor's deterministic action ``low + (high - low) (tanh(loc) + 1) / 2``.

Example:
    >>> import numpy as np
    >>> arrays = {"obs": np.zeros((5, 2)), "next_obs": np.ones((5, 2)), "acts": np.zeros((5, 1)),
    ...           "dones": np.array([0, 1, 0, 0, 1], bool), "terminated": np.array([0, 1, 0, 0, 0], bool),
    ...           "lengths": np.array([2, 3])}
    >>> [(e["obs"].shape, e["terminal"]) for e in episodes(arrays)]
    [((3, 2), True), ((4, 2), False)]
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "TRANSITIONS_FORMAT",
    "POLICY_FORMAT",
    "trajectories_to_arrays",
    "save_transitions",
    "load_transitions",
    "episodes",
    "policy_to_arrays",
    "save_policy_arrays",
    "load_policy_arrays",
    "deterministic_action",
]

TRANSITIONS_FORMAT = "reirl_torch.transitions_npz/v1"
POLICY_FORMAT = "reirl_torch.policy_npz/v1"
_STEP_KEYS = ("obs", "next_obs", "acts", "dones", "terminated")


def trajectories_to_arrays(traj: Any) -> dict[str, np.ndarray]:
    """The real steps of masked trajectories ``[N, T]`` as flat numpy arrays (see the module docstring).

    Args:
        traj: a :class:`~reirl_torch.data.Trajectories` with ``keys.OBSERVATION``, ``keys.ACTION`` and
            ``("next", "observation")``; ``("next", "terminated")`` (else ``("next", "done")``) marks
            terminal last steps; ``("next", "reward")`` is exported as ``rews`` when present.

    Returns:
        ``obs`` / ``next_obs`` ``[S, d]``, ``acts`` ``[S, a]`` (``[S]`` for integer actions), ``rews``
        ``[S]``, ``dones`` / ``terminated`` bool ``[S]``, ``lengths`` ``[N]``; ``S = sum(lengths)``.

    Raises:
        ValueError: naming a missing key.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reirl_torch import keys
        >>> from reirl_torch.data import Trajectories
        >>> td = TensorDict({keys.OBSERVATION: torch.zeros(2, 3, 4), keys.ACTION: torch.zeros(2, 3, 1),
        ...     keys.MASK: torch.tensor([[1, 1, 1], [1, 0, 0]]).bool(),
        ...     keys.NEXT: TensorDict({keys.OBSERVATION: torch.ones(2, 3, 4),
        ...                            keys.TERMINATED: torch.ones(2, 3, 1, dtype=torch.bool)}, [2, 3])}, [2, 3])
        >>> a = trajectories_to_arrays(Trajectories(td))
        >>> a["obs"].shape, a["lengths"].tolist(), a["dones"].tolist()
        ((4, 4), [3, 1], [False, False, True, True])
    """
    from reirl_torch import keys

    td = traj.td
    names = td.keys(include_nested=True)
    for key in (keys.OBSERVATION, keys.ACTION, (keys.NEXT, keys.OBSERVATION)):
        if key not in names:
            raise ValueError(
                f"trajectories_to_arrays: the trajectories have no {key!r} entry (they have "
                f"{sorted(map(str, names))}); export needs observations, actions and next observations."
            )
    end_key = (keys.NEXT, keys.TERMINATED) if (keys.NEXT, keys.TERMINATED) in names else (keys.NEXT, keys.DONE)
    if end_key not in names:
        raise ValueError(
            f"trajectories_to_arrays: the trajectories have neither {(keys.NEXT, keys.TERMINATED)!r} nor "
            f"{(keys.NEXT, keys.DONE)!r}; one of them must say whether an episode ended in a terminal state."
        )
    mask = traj.mask
    N = mask.shape[0]

    def flat(key: Any) -> np.ndarray:
        value = td.get(key)[mask]  # [S, ...] real steps, episode after episode (row-major)
        if value.dim() == 2 and value.shape[1] == 1 and not value.is_floating_point():
            value = value.squeeze(1)
        return value.detach().cpu().numpy()

    lengths = mask.sum(-1)
    last = np.zeros(int(lengths.sum()), dtype=bool)
    last[np.cumsum(lengths.cpu().numpy()) - 1] = True
    ended = flat(end_key).reshape(-1).astype(bool)
    out = {
        "obs": flat(keys.OBSERVATION).reshape(int(lengths.sum()), -1).astype(np.float32),
        "next_obs": flat((keys.NEXT, keys.OBSERVATION)).reshape(int(lengths.sum()), -1).astype(np.float32),
        "acts": flat(keys.ACTION),
        "dones": last,
        "terminated": ended & last,
        "lengths": lengths.cpu().numpy().astype(np.int64).reshape(N),
    }
    if out["acts"].dtype.kind == "f":
        out["acts"] = out["acts"].reshape(out["obs"].shape[0], -1).astype(np.float32)
    if (keys.NEXT, keys.REWARD) in names:
        out["rews"] = flat((keys.NEXT, keys.REWARD)).reshape(-1).astype(np.float32)
    return out


def _check_transitions(arrays: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    from reirl_torch.validation import UserError

    for name in (*_STEP_KEYS, "lengths"):
        if name not in arrays:
            raise UserError(f"{where}: missing array {name!r} (has {sorted(arrays)}).")
    lengths = np.asarray(arrays["lengths"])
    if lengths.ndim != 1 or lengths.size == 0 or lengths.dtype.kind not in "iu":
        raise UserError(f"{where}: 'lengths' must be a non-empty 1-d integer array, got {lengths.dtype} {lengths.shape}.")
    S = int(lengths.sum())
    if (lengths < 1).any():
        raise UserError(f"{where}: every episode needs >= 1 step, got lengths {lengths.tolist()}.")
    for name in (*_STEP_KEYS, *(("rews",) if "rews" in arrays else ())):
        if np.ndim(arrays[name]) == 0 or arrays[name].shape[0] != S:
            raise UserError(f"{where}: {name!r} has shape {np.shape(arrays[name])}, expected {S} rows (sum(lengths)).")
        if arrays[name].dtype.kind == "f" and not np.isfinite(arrays[name]).all():
            raise UserError(f"{where}: {name!r} has NaN/inf entries.")
    if arrays["dones"].dtype.kind not in "bui":
        raise UserError(f"{where}: 'dones' must be boolean, got {arrays['dones'].dtype}.")
    ends = np.cumsum(lengths) - 1
    if not arrays["dones"][ends].all() or int(arrays["dones"].sum()) != len(lengths):
        raise ValueError(f"{where}: 'dones' must be True exactly on each episode's last step (lengths {lengths.tolist()}).")
    return arrays


def save_transitions(traj: Any, path: str | os.PathLike, **metadata: Any) -> Path:
    """Write :func:`trajectories_to_arrays` of ``traj`` to an ``.npz`` (``metadata``: plain scalars/strings)."""
    arrays = trajectories_to_arrays(traj)
    meta = {f"meta_{k}": np.asarray(v) for k, v in metadata.items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, format=np.asarray(TRANSITIONS_FORMAT), **arrays, **meta)
    return path


def _load_npz(path: str | os.PathLike, fmt: str) -> dict[str, np.ndarray]:
    import zipfile

    from reirl_torch.validation import MissingFileError, UserError

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist (or is not a file); give the path of a {fmt!r} .npz file.")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}  # reads every member: a truncated or corrupt one fails here
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as e:
        raise UserError(f"{path} is not a readable .npz file (truncated or corrupt?): {type(e).__name__}: {e}. "
                        "Write it again.") from None
    if str(arrays.get("format", "")) != fmt:
        raise UserError(f"{path} is not a {fmt!r} file (format {str(arrays.get('format'))!r}).")
    return arrays


def load_transitions(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read (and check) a file written by :func:`save_transitions` (numpy only, no pickles)."""
    return _check_transitions(_load_npz(path, TRANSITIONS_FORMAT), str(path))


def episodes(arrays: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Split flat transitions into episodes: ``obs`` ``[L + 1, d]`` (the last next observation appended),
    ``acts`` ``[L, ...]``, ``rews`` ``[L]`` (when present), ``terminal`` (bool)."""
    _check_transitions(arrays, "episodes")
    out = []
    start = 0
    for length in np.asarray(arrays["lengths"]).tolist():
        end = start + int(length)
        ep = {
            "obs": np.concatenate([arrays["obs"][start:end], arrays["next_obs"][end - 1:end]], 0),
            "acts": arrays["acts"][start:end],
            "terminal": bool(arrays["terminated"][end - 1]),
        }
        if "rews" in arrays:
            ep["rews"] = arrays["rews"][start:end]
        out.append(ep)
        start = end
    return out


def policy_to_arrays(actor: Any) -> dict[str, np.ndarray]:
    """A ``tanh_normal`` actor of :func:`reirl_torch.ppo.build_actor_critic` as numpy arrays: ``obs_mean``,
    ``obs_std``, ``weight_i`` / ``bias_i`` of each linear layer (tanh between them), ``low`` / ``high``.

    Raises:
        ValueError: for another kind of actor (categorical, tabular, or not built by ``build_actor_critic``).

    Example:
        >>> from reirl_torch import envs
        >>> from reirl_torch.ppo import build_actor_critic
        >>> actor, _ = build_actor_critic(envs.make("pendulum", batch_size=[1]))
        >>> deterministic_action(policy_to_arrays(actor), np.zeros((2, 3))).shape
        (2, 1)
    """
    import torch

    from reirl_torch.ppo.networks import PolicyNet

    config = getattr(actor, "policy_config", None)
    if config is None or config.kind != "tanh_normal":
        kind = None if config is None else config.kind
        raise ValueError(
            f"policy_to_arrays: needs a 'tanh_normal' actor built by build_actor_critic (or load_policy), got "
            f"kind {kind!r}."
        )
    nets = [m for m in actor.modules() if isinstance(m, PolicyNet)]
    if len(nets) != 1:
        raise ValueError(f"policy_to_arrays: expected one PolicyNet inside the actor, found {len(nets)}.")
    net = nets[0]
    linears = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    out = {"obs_mean": net.obs_mean, "obs_std": net.obs_std,
           "low": torch.tensor(config.action_low), "high": torch.tensor(config.action_high)}
    for i, layer in enumerate(linears):
        out[f"weight_{i}"] = layer.weight
        out[f"bias_{i}"] = layer.bias
    return {k: v.detach().cpu().numpy().astype(np.float64) for k, v in out.items()}


def save_policy_arrays(actor: Any, path: str | os.PathLike) -> Path:
    """Write :func:`policy_to_arrays` of ``actor`` to an ``.npz``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, format=np.asarray(POLICY_FORMAT), **policy_to_arrays(actor))
    return path


def load_policy_arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a file written by :func:`save_policy_arrays` (numpy only, no pickles)."""
    return _load_npz(path, POLICY_FORMAT)


def deterministic_action(policy: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
    """The actor's deterministic action for observations ``[..., d]``: tanh MLP on standardized input,
    ``low + (high - low) (tanh(loc) + 1) / 2``."""
    n_layers = sum(1 for k in policy if k.startswith("weight_"))
    if n_layers == 0:
        raise ValueError(f"deterministic_action: the policy arrays have no 'weight_i' entries (keys {sorted(policy)}).")
    x = (np.asarray(obs, dtype=np.float64) - policy["obs_mean"]) / policy["obs_std"]
    for i in range(n_layers):
        x = x @ policy[f"weight_{i}"].T + policy[f"bias_{i}"]
        if i < n_layers - 1:
            x = np.tanh(x)
    low, high = policy["low"], policy["high"]
    return low + (high - low) * (np.tanh(x) + 1.0) / 2.0
