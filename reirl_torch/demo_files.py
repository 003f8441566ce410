"""Demonstrations from the files ``demos_path`` names (:func:`load_demonstrations_from`), among them plain
numpy arrays (``.npz``), and the list of what it accepts.

An ``.npz`` of demonstrations holds the real steps of every episode, one episode after the other:

=============  ============================  ===================================================================
key            shape                         meaning
=============  ============================  ===================================================================
``obs``        ``[S, obs_dim]`` float         the observation each step starts from
``acts``       ``[S]`` int or ``[S, a]``      the action taken (integers: a discrete action; floats: a box)
``next_obs``   ``[S, obs_dim]`` float         the observation the step leads to
``lengths``    ``[N]`` int                   steps of each of the N episodes (``S = sum(lengths)``); or give
                                             ``dones`` ``[S]`` bool, True on each episode's last step
``rews``       ``[S]`` float (optional)      the env's reward: ``reirl recover`` scores against its mean return
``terminated`` ``[S]`` bool (optional)       True where an episode's last step ended in a terminal state
                                             (default: none did, every episode was cut by a time limit)
=============  ============================  ===================================================================

``S`` is the total number of steps. It is the layout :func:`reirl_torch.interop.save_transitions` writes
(which adds a ``format`` entry; a file of your own needs none), and close to imitation's and Minari's flat
arrays. Arrays are read with ``allow_pickle=False``: nothing in the file runs.

Example:
    >>> import numpy as np, tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "demos.npz")
    >>> np.savez(path, obs=np.zeros((5, 2)), acts=np.array([0, 1, 1, 0, 1]), next_obs=np.ones((5, 2)),
    ...          lengths=np.array([2, 3]), rews=np.ones(5))
    >>> demos = load_npz_demonstrations(path)
    >>> tuple(demos.td.batch_size), demos.lengths.tolist()
    ((2, 3), [2, 3])
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

from reirl_torch.errors import MissingFileError, UserError

__all__ = ["DEMO_FORMATS", "NPZ_REQUIRED", "load_demonstrations_from", "load_npz_demonstrations", "is_npz_file",
           "npz_key_problem", "with_formats"]

DEMO_FORMATS = (
    "a Trajectories.save file (.pt), a tensordict memmap folder, an .npz of transitions (obs, acts, next_obs, "
    "lengths or dones; optional rews, terminated), a local Minari dataset (minari:<dataset_id>) or a shipped "
    "file (package://reirl_torch/data/<file>)")
"""What ``demos_path`` accepts: every demonstration loader error ends with this list."""

NPZ_REQUIRED = ("obs", "acts", "next_obs")
"""The arrays an ``.npz`` of demonstrations must have (with ``lengths`` or ``dones``)."""


def with_formats(error: UserError) -> UserError:
    """The same error (same class), its message ending with :data:`DEMO_FORMATS`."""
    text = " ".join(str(error).split())
    if DEMO_FORMATS in text:
        return error
    return type(error)(f"{text.rstrip('.')}. demos_path accepts {DEMO_FORMATS}.")


def is_npz_file(path: str | os.PathLike) -> bool:
    """An ``.npz`` by name, or a zip archive of ``.npy`` members only (``np.savez`` output renamed)."""
    p = Path(path)
    if p.suffix == ".npz":
        return True
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False
    return bool(names) and all(n.endswith(".npy") for n in names)


def npz_key_problem(path: str | os.PathLike) -> str | None:
    """What is missing from an ``.npz`` of demonstrations, read from its member names alone (no numpy, no
    array read: the CLI asks before any framework loads); None when the required keys are there or the file
    is not a readable zip (the loader then says why)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = {n.removesuffix(".npy") for n in z.namelist()}
    except (OSError, zipfile.BadZipFile):
        return None
    return _missing_keys(names, f"demonstration file {path}")


def _missing_keys(names: Any, where: str) -> str | None:
    missing = [k for k in NPZ_REQUIRED if k not in names]
    if "lengths" not in names and "dones" not in names:
        missing.append("lengths (or dones)")
    if not missing:
        return None
    return (f"{where}: missing array(s) {', '.join(missing)} (it has {', '.join(sorted(names)) or 'none'}); "
            "an .npz of demonstrations needs obs, acts, next_obs and lengths or dones")


def _read(path: Path) -> dict[str, Any]:
    import numpy as np

    if not path.is_file():
        raise MissingFileError(f"demonstration file {path} does not exist (or is not a file).")
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}  # every member read: a truncated one fails here
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise UserError(f"{path} is not a readable .npz file (truncated, corrupt, or holding pickled objects): "
                        f"{type(e).__name__}: {' '.join(str(e).split())}.") from None


def _complete(arrays: dict[str, Any], where: str) -> dict[str, Any]:
    """The documented keys checked; ``lengths`` / ``dones`` / ``terminated`` filled in from each other."""
    import numpy as np

    from reirl_torch.interop import TRANSITIONS_FORMAT

    fmt = arrays.pop("format", None)
    if fmt is not None and str(fmt) != TRANSITIONS_FORMAT:
        raise UserError(f"{where}: its 'format' entry is {str(fmt)!r}; an .npz of demonstrations has none or "
                        f"{TRANSITIONS_FORMAT!r}.")
    problem = _missing_keys(arrays, where)
    if problem:
        raise UserError(problem + ".")
    S = int(np.shape(arrays["obs"])[0]) if np.ndim(arrays["obs"]) else 0
    if "lengths" not in arrays:
        dones = np.asarray(arrays["dones"]).reshape(-1).astype(bool)
        if dones.shape[0] != S or S == 0 or not dones[-1]:
            raise UserError(f"{where}: 'dones' must have one entry per step ({S}) and be True on the last one, "
                            f"got {dones.shape[0]} entries ending in {bool(dones[-1]) if dones.size else None}.")
        ends = np.flatnonzero(dones) + 1
        arrays["lengths"] = np.diff(np.concatenate([[0], ends])).astype(np.int64)
    lengths = np.asarray(arrays["lengths"])
    if "dones" not in arrays and lengths.ndim == 1 and lengths.dtype.kind in "iu" and int(lengths.sum()) == S:
        dones = np.zeros(S, dtype=bool)
        dones[np.cumsum(lengths) - 1] = True
        arrays["dones"] = dones
    arrays.setdefault("terminated", np.zeros(S, dtype=bool))
    return arrays


def load_npz_demonstrations(path: str | os.PathLike) -> Any:
    """Read an ``.npz`` of demonstrations (the module docstring's keys) as masked ``Trajectories`` ``[N, T]``:
    ``observation``, ``action``, ``("next", "observation")``, ``("next", "reward")`` (with ``rews``),
    ``("next", "terminated")`` and ``("next", "done")``, padded to the longest episode.

    Raises:
        MissingFileError: when the file does not exist.
        UserError: naming the file, the key and what is wrong (missing, shape, NaN, not numbers, pickles).
    """
    import torch
    from tensordict import TensorDict

    from reirl_torch import keys
    from reirl_torch.data import Trajectories
    from reirl_torch.interop import _check_transitions

    where = f"demonstration file {path}"
    arrays = _complete(_read(Path(path)), where)
    try:
        _check_transitions(arrays, where)
    except ValueError as e:  # (its one check that is not yet a UserError)
        raise UserError(" ".join(str(e).split())) from None
    terminated = arrays["terminated"].reshape(-1).astype(bool) & arrays["dones"].reshape(-1).astype(bool)  # last steps only
    acts = arrays["acts"]
    discrete = acts.dtype.kind in "biu"
    if not discrete and acts.ndim == 1:
        acts = acts[:, None]
    items, start = [], 0
    for n in arrays["lengths"].tolist():
        end = start + int(n)
        step = {keys.OBSERVATION: torch.as_tensor(arrays["obs"][start:end], dtype=torch.float32),
                keys.ACTION: (torch.as_tensor(acts[start:end], dtype=torch.int64).reshape(-1) if discrete
                              else torch.as_tensor(acts[start:end], dtype=torch.float32))}
        nxt = {keys.OBSERVATION: torch.as_tensor(arrays["next_obs"][start:end], dtype=torch.float32),
               keys.TERMINATED: torch.as_tensor(terminated[start:end]).reshape(-1, 1),
               keys.DONE: torch.as_tensor(arrays["dones"][start:end].astype(bool)).reshape(-1, 1)}
        if "rews" in arrays:
            nxt[keys.REWARD] = torch.as_tensor(arrays["rews"][start:end], dtype=torch.float32).reshape(-1, 1)
        items.append(TensorDict({**step, keys.NEXT: TensorDict(nxt, [end - start])}, [end - start]))
        start = end
    return Trajectories.from_sequence(items, pad=True)


def load_demonstrations_from(path: str | os.PathLike, name: str = "demos_path") -> Any:
    """Demonstrations named the way ``demos_path`` names them: ``minari:<dataset_id>`` (a local Minari
    dataset), ``package://reirl_torch/...`` (a shipped file), a local ``Trajectories.save`` file / memmap
    folder, or an ``.npz`` of transitions (:func:`load_npz_demonstrations`). A refusal names what is wrong
    and ends with the accepted formats (:data:`DEMO_FORMATS`).

    Example:
        >>> load_demonstrations_from("package://reirl_torch/data/cartpole_demos.pt").num_trajectories
        20
    """
    from reirl_torch.data import Trajectories
    from reirl_torch.interop import MINARI_PREFIX, load_minari_dataset
    from reirl_torch.resources import resolve_path

    try:
        if isinstance(path, str) and path.startswith(MINARI_PREFIX):
            return load_minari_dataset(path)
        local = resolve_path(path, name)
        if is_npz_file(local):
            return load_npz_demonstrations(local)
        return Trajectories.load(local)
    except UserError as e:  # every loader's refusal also says what demos_path accepts
        raise with_formats(e) from None
