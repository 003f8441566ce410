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
* **Minari datasets** (:func:`save_minari_dataset`, :func:`load_minari_dataset`): demonstrations written to
  and read from a local `Minari <https://minari.farama.org>`_ dataset (Farama's format for offline RL data;
  ``pip install "reirl_torch[minari]"``), found under ``MINARI_DATASETS_PATH`` (default
  ``~/.minari/datasets``). Nothing is ever downloaded: a dataset that is not local is an error.
  ``REIRLDataModule(demos_path="minari:<dataset_id>")`` (``--data.demos_path minari:<id>``) reads one.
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
    "MINARI_PREFIX",
    "save_minari_dataset",
    "load_minari_dataset",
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
    _, UserError = _errors()

    for name in (*_STEP_KEYS, "lengths"):
        if name not in arrays:
            raise UserError(f"{where}: missing array {name!r} (has {sorted(arrays)}).")
    lengths = np.asarray(arrays["lengths"])
    if lengths.ndim != 1 or lengths.size == 0 or lengths.dtype.kind not in "iu":
        raise UserError(f"{where}: 'lengths' must be a non-empty 1-d integer array, got {lengths.dtype} {lengths.shape}.")
    if (lengths < 1).any():
        raise UserError(f"{where}: every episode needs >= 1 step, got lengths {lengths.tolist()}.")
    S = sum(int(n) for n in lengths.tolist())  # Python ints: a crafted int64/uint64 sum cannot wrap around
    for name in (*_STEP_KEYS, *(("rews",) if "rews" in arrays else ())):
        if np.ndim(arrays[name]) == 0 or arrays[name].shape[0] != S:
            raise UserError(f"{where}: {name!r} has shape {np.shape(arrays[name])}, expected {S} rows (sum(lengths)).")
        if arrays[name].dtype.kind not in "biuf":
            raise UserError(f"{where}: {name!r} must hold real numbers (bool, int or float), got dtype "
                            f"{arrays[name].dtype}; write it again with numeric arrays.")
        if arrays[name].dtype.kind == "f" and not np.isfinite(arrays[name]).all():
            raise UserError(f"{where}: {name!r} has NaN/inf entries.")
    obs, nxt = arrays["obs"], arrays["next_obs"]
    if obs.ndim < 2 or nxt.shape != obs.shape:
        raise UserError(f"{where}: 'obs' must be [steps, obs_dim] and 'next_obs' the same shape, got {obs.shape} and "
                        f"{nxt.shape}; write it again with save_transitions.")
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


def _errors() -> tuple[type[Exception], type[Exception]]:
    """``(MissingFileError, UserError)``: the project's, or, where this file is loaded by path in a venv without
    ``reirl_torch`` (imitation's), their standard bases ``FileNotFoundError`` and ``ValueError``."""
    try:
        from reirl_torch.validation import MissingFileError, UserError
    except ImportError:
        return FileNotFoundError, ValueError
    return MissingFileError, UserError


def _load_npz(path: str | os.PathLike, fmt: str) -> dict[str, np.ndarray]:
    import zipfile

    MissingFileError, UserError = _errors()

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
        ValueError: for another kind of actor (categorical, one reading a state index, or not built by
            ``build_actor_critic``).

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
    if net.input != "observation":
        raise ValueError(
            f"policy_to_arrays: the actor reads a state index (input={net.input!r}); the arrays describe an MLP on "
            f"the observation only: build the actor with input='observation'."
        )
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


# ------------------------------------------------------------------------------------------- Minari
#: ``demos_path`` prefix of a local Minari dataset: ``minari:<dataset_id>`` (e.g. ``minari:cartpole/expert-v0``).
MINARI_PREFIX = "minari:"


def _minari():
    try:
        import minari
    except ImportError as e:  # an optional extra
        raise ImportError(f"Minari datasets need the minari package ({e}); install it with "
                          "pip install \"reirl_torch[minari]\" (or pip install \"minari[hdf5]\").") from None
    return minari


def _box(values: np.ndarray):
    from gymnasium import spaces

    return spaces.Box(-np.inf, np.inf, shape=tuple(values.shape[1:]), dtype=np.float32)


def save_minari_dataset(traj: Any, dataset_id: str, *, env: Any = None, observation_space: Any = None,
                        action_space: Any = None, author: str | None = None, description: str | None = None,
                        algorithm_name: str | None = None) -> Any:
    """Write demonstrations as a new local Minari dataset ``dataset_id`` (one Minari episode per trajectory).

    Each trajectory's real steps become one episode: ``observations`` ``[L + 1]`` (the last next
    observation appended), ``actions`` ``[L]``, ``rewards`` (``("next", "reward")``, zeros without it), and
    ``terminations`` / ``truncations`` on the last step (terminal when ``("next", "terminated")`` is set
    there, else a time-limit cut).

    Args:
        traj: :class:`~reirl_torch.data.Trajectories` with observations, actions and next observations.
        dataset_id: Minari id, ``[namespace/]name-v<k>`` (e.g. ``"cartpole/expert-v0"``); it must not exist.
        env: a gymnasium id or env whose spaces and spec the dataset records (e.g. ``"CartPole-v1"``).
        observation_space, action_space: the spaces, when ``env`` is not given (default: unbounded boxes of
            the data's shapes; integer actions: ``Discrete(max action + 1)``).
        author, description, algorithm_name: the dataset's metadata.

    Returns:
        the :class:`minari.MinariDataset` written.

    Raises:
        ValueError: when the dataset already exists locally (naming it and how to delete it), or the
            trajectories lack a key (see :func:`trajectories_to_arrays`).
        ImportError: without the ``minari`` package.

    Example:
        >>> from reirl_torch.protocol import expert_demonstrations  # doctest: +SKIP
        >>> save_minari_dataset(demos, "cartpole/expert-v0", env="CartPole-v1")  # doctest: +SKIP
    """
    minari = _minari()
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"save_minari_dataset: a local Minari dataset {dataset_id!r} already exists; pick a new "
                         f"id (bump -v<k>) or delete it first: minari.delete_dataset({dataset_id!r}).")
    arrays = trajectories_to_arrays(traj)
    buffers = []
    for i, ep in enumerate(episodes(arrays)):
        L = ep["acts"].shape[0]
        ends = np.zeros(L, dtype=bool)
        ends[-1] = True
        buffers.append(EpisodeBuffer(
            id=i, observations=ep["obs"].astype(np.float32), actions=ep["acts"],
            rewards=list(np.asarray(ep.get("rews", np.zeros(L)), dtype=np.float64)),
            terminations=list(ends & ep["terminal"]), truncations=list(ends & (not ep["terminal"])),
        ))
    if env is None:
        acts = arrays["acts"]
        observation_space = observation_space or _box(arrays["obs"])
        if action_space is None:
            action_space = spaces.Discrete(int(acts.max()) + 1) if acts.dtype.kind in "iu" else _box(acts)
    return minari.create_dataset_from_buffers(
        dataset_id, buffers, env=env, observation_space=observation_space, action_space=action_space,
        author=author, description=description, algorithm_name=algorithm_name or "reirl_torch demonstrations",
        data_format="hdf5",
    )


_MINARI_FORMATS = ("hdf5", "arrow", "parquet")


def _minari_metadata(dataset_id: str) -> tuple[Path, dict[str, Any]]:
    """The dataset's ``data`` folder and its ``metadata.json``, read as plain JSON (nothing is built from it)."""
    import json

    MissingFileError, UserError = _errors()
    parts = dataset_id.split("/")
    if not dataset_id or dataset_id.startswith("/") or any(p in ("", ".", "..") for p in parts):
        raise UserError(f"Minari dataset id {dataset_id!r} is not a dataset id; write [namespace/]name-v<k>, "
                        "e.g. minari:cartpole/expert-v0.")
    root = Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")  # (never created here)
    data = root / dataset_id / "data"
    if not data.is_dir():
        local = sorted(str(p.parent.parent.relative_to(root)) for p in root.glob("**/data/metadata.json"))
        raise MissingFileError(
            f"Minari dataset {dataset_id!r} is not in the local datasets folder {root} (set MINARI_DATASETS_PATH to "
            f"another folder); local datasets: {', '.join(local) or '(none)'}. Nothing is downloaded: fetch it "
            "yourself (minari download ...) or write one with save_minari_dataset.")
    file = data / "metadata.json"
    try:
        meta = json.loads(file.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"Minari dataset {dataset_id!r}: {file} is not readable JSON ({type(e).__name__}: {e}); the "
                        "dataset is corrupt: write it again.") from None
    if not isinstance(meta, dict):
        raise UserError(f"Minari dataset {dataset_id!r}: {file} must hold a JSON object; write the dataset again.")
    if meta.get("data_format") not in _MINARI_FORMATS:
        raise UserError(f"Minari dataset {dataset_id!r}: {file} gives data_format {meta.get('data_format')!r}; "
                        f"readable formats are {list(_MINARI_FORMATS)}.")
    return data, meta


def _minari_space(dataset_id: str, meta: dict[str, Any], name: str) -> Any:
    """A space stored as JSON in the metadata (Box / Discrete only), or None when the file has none. The
    dataset's ``env_spec`` is never used: building it would import its entry point and wrappers."""
    from gymnasium import spaces
    from minari.serialization import deserialize_space

    _, UserError = _errors()
    if name not in meta:
        return None
    try:
        space = deserialize_space(meta[name])
    except Exception as e:  # noqa: BLE001 - any malformed entry: name it
        raise UserError(f"Minari dataset {dataset_id!r}: metadata {name} {str(meta[name])[:80]!r} is not a "
                        f"readable space ({type(e).__name__}: {e}).") from None
    if not isinstance(space, (spaces.Box, spaces.Discrete)):
        raise UserError(f"Minari dataset {dataset_id!r}: {name} is {type(space).__name__}; only flat Box and "
                        "Discrete spaces can be read (dict or image data need a loader of their own).")
    return space


def _minari_actions(dataset_id: str, ep_id: Any, acts: np.ndarray, space: Any) -> Any:
    """Actions as a tensor, checked against the stored action space: a Discrete space takes integers in
    ``[start, start + n)`` only (a float action is refused, never truncated)."""
    import torch
    from gymnasium import spaces

    _, UserError = _errors()
    where = f"Minari dataset {dataset_id!r} episode {ep_id}"
    if acts.dtype.kind not in "biuf":
        raise UserError(f"{where}: actions of dtype {acts.dtype} are not numbers.")
    if acts.dtype.kind == "f" and not np.isfinite(acts).all():
        raise UserError(f"{where}: actions hold NaN/inf.")
    discrete = isinstance(space, spaces.Discrete) or (space is None and acts.dtype.kind in "biu")
    if not discrete:
        return torch.as_tensor(acts, dtype=torch.float32).reshape(acts.shape[0], -1)
    flat = acts.reshape(acts.shape[0], -1)
    if flat.shape[1] != 1:
        raise UserError(f"{where}: a discrete action is one integer per step, got actions of shape {acts.shape}.")
    if acts.dtype.kind == "f" and (flat != np.round(flat)).any():
        bad = flat[flat != np.round(flat)][0]
        raise UserError(f"{where}: action {bad} is not an integer, but the action space is {space}; a discrete "
                        "action is never rounded. Store integer actions, or a Box action_space for continuous ones.")
    if space is not None:
        lo, hi = int(space.start), int(space.start) + int(space.n)
        outside = (flat < lo) | (flat >= hi)
        if outside.any():
            raise UserError(f"{where}: action {flat[outside][0]} is outside the action space {space} (integers in "
                            f"[{lo}, {hi})); write the dataset again with valid actions.")
    return torch.as_tensor(flat.reshape(-1).astype(np.int64))


def load_minari_dataset(dataset_id: str, num_episodes: int | None = None) -> Any:
    """Demonstrations ``[N, T]`` (masked, padded to the longest episode) from a local Minari dataset.

    Keys: ``observation``, ``action`` (``int64 [N, T]`` for a ``Discrete`` space, ``float32 [N, T, a]`` for a
    ``Box``), and under ``next``: ``observation``, ``reward``, ``terminated``, ``truncated``, ``done``.

    Nothing named in the dataset is built or imported: its ``metadata.json`` is read as JSON, the spaces
    come from its stored ``observation_space`` / ``action_space`` or, when those are absent, from the stored
    arrays (integer actions: discrete; float: continuous). Its ``env_spec`` (an entry point and wrappers
    that ``minari.load_dataset`` would import and call) is ignored; the env you fit on checks the actions.

    Args:
        dataset_id: a dataset in ``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``); the ``minari:``
            prefix is accepted. Never downloaded.
        num_episodes: read only the first this many episodes (default: all).

    Raises:
        MissingFileError: for a dataset that is not local (naming the folder searched and how to make one).
        UserError: naming the dataset, for a corrupt ``metadata.json``, an empty dataset, an episode with no
            step, observations/actions that are not flat arrays, or actions outside the action space.
        ImportError: without the ``minari`` package.

    Example:
        >>> demos = load_minari_dataset("cartpole/expert-v0")  # doctest: +SKIP
    """
    _minari()
    import torch
    from gymnasium import spaces
    from minari.dataset._storages import get_minari_storage
    from tensordict import TensorDict

    from reirl_torch import keys
    from reirl_torch.data import Trajectories

    _, UserError = _errors()
    dataset_id = dataset_id[len(MINARI_PREFIX):] if dataset_id.startswith(MINARI_PREFIX) else dataset_id
    data, meta = _minari_metadata(dataset_id)
    obs_space = _minari_space(dataset_id, meta, "observation_space")
    act_space = _minari_space(dataset_id, meta, "action_space")
    total = meta.get("total_episodes")
    if not isinstance(total, int) or isinstance(total, bool) or total < 0:
        raise UserError(f"Minari dataset {dataset_id!r}: metadata total_episodes {total!r} is not a count.")
    n = total if num_episodes is None else min(int(num_episodes), total)
    raw = spaces.Discrete(1)  # a space the storage decodes as the stored array itself
    try:
        storage = get_minari_storage(meta["data_format"])(
            data, obs_space or raw, act_space or raw, jpeg_encoding=bool(meta.get("jpeg_encoding", True)))
        stored = list(storage.get_episodes(range(n)))
    except Exception as e:  # noqa: BLE001 - a missing or corrupt data file: name the dataset
        raise UserError(f"Minari dataset {dataset_id!r}: its episodes in {data} could not be read "
                        f"({type(e).__name__}: {' '.join(str(e).split())[:200]}); write the dataset again.") from None
    items = []
    for ep in stored:
        obs, acts = _stacked(ep["observations"]), _stacked(ep["actions"])
        where = f"Minari dataset {dataset_id!r} episode {ep['id']}"
        if not isinstance(obs, np.ndarray) or obs.ndim != 2 or not isinstance(acts, np.ndarray) or acts.ndim < 1:
            raise UserError(f"{where}: observations must be a flat array [L + 1, d] and actions an array (got "
                            f"{type(obs).__name__} / {type(acts).__name__}); dict or image observations need a "
                            "feature map of their own.")
        L = acts.shape[0]
        if L < 1 or obs.shape[0] != L + 1:
            raise UserError(f"{where}: {L} actions and {obs.shape[0]} observations; an episode needs >= 1 step and "
                            "one more observation than actions.")
        if obs.dtype.kind not in "biuf" or not np.isfinite(obs.astype(np.float64)).all():
            raise UserError(f"{where}: observations must be finite numbers (dtype {obs.dtype}).")
        steps = {}
        for name in ("rewards", "terminations", "truncations"):
            steps[name] = np.asarray(ep[name]).reshape(-1)
            if steps[name].shape[0] != L:
                raise UserError(f"{where}: {name} has {steps[name].shape[0]} entries for {L} steps.")
        action = _minari_actions(dataset_id, ep["id"], acts, act_space)
        term = torch.as_tensor(steps["terminations"].astype(bool)).reshape(L, 1)
        trunc = torch.as_tensor(steps["truncations"].astype(bool)).reshape(L, 1)
        o = torch.as_tensor(obs, dtype=torch.float32)
        items.append(TensorDict({
            keys.OBSERVATION: o[:-1], keys.ACTION: action,
            keys.NEXT: TensorDict({keys.OBSERVATION: o[1:], keys.TERMINATED: term, keys.TRUNCATED: trunc,
                                   keys.DONE: term | trunc,
                                   keys.REWARD: torch.as_tensor(steps["rewards"], dtype=torch.float32).reshape(L, 1)}, [L]),
        }, [L]))
    if not items:
        raise UserError(f"Minari dataset {dataset_id!r} holds no episodes.")
    return Trajectories.from_sequence(items, pad=True)


def _stacked(values: Any) -> Any:
    """An arrow column of fixed-size lists decodes as an object array of rows: stack it."""
    if isinstance(values, np.ndarray) and values.dtype == object and values.size and isinstance(values[0], np.ndarray):
        return np.stack(list(values))
    return values
