"""The files a set of trajectories is stored in: a plain dict of tensors (``torch.load(weights_only=True)``)
or a tensordict memmap folder, each checked whole before anything of it is used.

:class:`reirl_torch.data.Trajectories` reads and writes through here (``Trajectories.save`` / ``.load``);
this module knows the formats and their defects, never what a trajectory is (it is handed the function that
builds one), so a corrupt, truncated or foreign file is refused in one place.

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> folder = tempfile.mkdtemp()
    >>> _ = TensorDict({"action": torch.zeros(2, 3)}, [2, 3]).memmap(folder)
    >>> check_memmap_folder(folder)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["FORMAT", "write_trajectory_file", "read_trajectories", "check_memmap_folder"]

FORMAT = "reirl_torch.trajectories/v1"
"""The ``format`` tag of a trajectory file written by :func:`write_trajectory_file`."""

T = TypeVar("T")


def write_trajectory_file(td: TensorDictBase, path: str | os.PathLike) -> Path:
    """Save ``td`` (batch ``[N, T]``) atomically as a plain dict of tensors, loadable with
    ``torch.load(weights_only=True)``."""
    from reirl_torch.checkpoints import atomic_save

    return atomic_save({"format": FORMAT, "batch_size": list(td.batch_size), "data": td.to_dict()}, path)


def read_trajectories(path: str | os.PathLike, build: Callable[[TensorDictBase], T]) -> T:
    """Read a file written by :func:`write_trajectory_file` (``weights_only=True``) or a tensordict memmap folder
    and return ``build(td)``; an error ``build`` raises about the data is re-raised naming the file.

    A memmap folder is checked before it is opened (:func:`check_memmap_folder`: every entry of its
    ``meta.json`` has its ``.memmap`` file at exactly the size its shape and dtype need, and no data
    file is left out), so a missing or truncated file is refused instead of loading without the key
    or as zeros, and the user's files are never extended or written. A folder may hold a flat ``[L]`` TED
    batch of steps; a file always holds ``[N, T]``.

    Raises:
        MissingFileError: when ``path`` does not exist.
        UserError: naming the file and what is wrong with it (corrupt, truncated, missing or
            malformed keys, shapes).
    """
    from reirl_torch.validation import MissingFileError, UserError, check_local_path

    path = check_local_path(path, "demonstration file")
    if path.is_dir():
        check_memmap_folder(path)
        try:
            # read into memory (the folder stays untouched); a pickled entry is never unpickled
            td = TensorDict.load_memmap(path, allow_pickle=False).to_tensordict()
        except Exception as e:  # noqa: BLE001 - any failure to read is a bad folder
            raise UserError(f"{path} is not a tensordict memmap folder of trajectories: {type(e).__name__}: {e}") from None
        try:
            return build(td)  # (a flat [L] TED folder of steps, or [N, T])
        except (ValueError, TypeError, KeyError, RuntimeError) as e:
            raise UserError(f"memmap folder {path}: {e}") from None
    if not path.exists():
        raise MissingFileError(f"demonstration file {path} does not exist; give the path of a file written by "
                               "Trajectories.save (or a tensordict memmap folder).")
    if not path.is_file():
        raise UserError(f"demonstration file {path} is not a regular file or folder.")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        first = str(e).splitlines()[0] if str(e) else ""
        raise UserError(
            f"{path} could not be loaded as a reirl_torch trajectory file with weights_only=True "
            f"(corrupt, truncated or not ours): {type(e).__name__}: {first}"
        ) from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise UserError(f"{path} is not a reirl_torch trajectory file (expected format {FORMAT!r}); write one "
                        "with Trajectories.save.")
    data, size = obj.get("data"), obj.get("batch_size")
    if not isinstance(data, dict) or not data:
        raise UserError(f"trajectory file {path}: 'data' must be a non-empty dict of tensors, got {type(data).__name__}.")
    if not (isinstance(size, (list, tuple)) and len(size) == 2 and all(isinstance(n, int) and n >= 0 for n in size)):
        raise UserError(f"trajectory file {path}: 'batch_size' must be [N, T] (two integers), got {size!r}.")
    try:
        td = TensorDict.from_dict(data, batch_size=size)
        return build(td)
    except (ValueError, TypeError, KeyError, RuntimeError) as e:
        raise UserError(f"trajectory file {path}: {' '.join(str(e).split())}") from None


def check_memmap_folder(path: str | os.PathLike) -> None:
    """A tensordict memmap folder is whole: ``meta.json`` in it (and each sub-folder) parses, every tensor it
    lists has its ``<key>.memmap`` file with exactly ``prod(shape) * itemsize`` bytes, and every
    ``.memmap`` file is listed, and no file anywhere in it is a pickle (tensordict pickles a non-tensor entry
    to ``other.pickle``; unpickling it would run code of the file's choosing). Read-only: nothing is opened
    for writing.

    Raises:
        UserError: naming the folder, the file and what is wrong.
    """
    import json
    import math

    from reirl_torch.validation import UserError

    root = Path(path)
    pickles = _pickle_files(root)
    if pickles:
        raise UserError(f"memmap folder {root}: {pickles[0]} is a pickle ({len(pickles)} in all), which is never "
                        "loaded: unpickling runs code. Keep only tensors in the folder (write it again with "
                        "tensor entries only).")

    def check(folder: Path) -> None:
        meta_path = folder / "meta.json"
        if not meta_path.is_file():
            raise UserError(f"memmap folder {root}: {meta_path} is missing; the folder was not written by "
                            "TensorDict.memmap (or is incomplete). Write it again.")
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"memmap folder {root}: {meta_path} is not valid JSON ({e}); write the folder again.") from None
        if not isinstance(meta, dict):
            raise UserError(f"memmap folder {root}: {meta_path} must hold a JSON object.")
        listed: set[str] = set()
        for key, entry in meta.items():
            if not isinstance(entry, dict) or key.startswith("_") or key in ("shape", "device"):
                continue
            if "type" in entry:  # a nested tensordict: its own sub-folder
                if not (folder / key).is_dir():
                    raise UserError(f"memmap folder {root}: sub-folder {folder / key} listed in {meta_path} is missing.")
                check(folder / key)
                continue
            if "shape" not in entry or "dtype" not in entry:
                continue
            file = folder / f"{key}.memmap"
            listed.add(file.name)
            if not file.is_file():
                raise UserError(f"memmap folder {root}: {file} is missing (listed in {meta_path}); the data of "
                                f"{key!r} would be lost. Restore the file or write the folder again.")
            if entry.get("is_nested"):
                continue
            try:
                dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."))
                need = math.prod(int(n) for n in entry["shape"]) * torch.empty((), dtype=dtype).element_size()
            except (AttributeError, TypeError, ValueError):
                raise UserError(f"memmap folder {root}: {meta_path} gives {key!r} an unreadable shape/dtype "
                                f"{entry.get('shape')!r} / {entry.get('dtype')!r}.") from None
            have = file.stat().st_size
            if have != need:
                raise UserError(f"memmap folder {root}: {file} has {have} bytes, but shape {list(entry['shape'])} "
                                f"{entry['dtype']} needs {need} ({'truncated' if have < need else 'extra bytes'}); "
                                "it would load as padded or cut data. Write the folder again.")
        stray = sorted(p.name for p in folder.glob("*.memmap") if p.name not in listed)
        if stray:
            raise UserError(f"memmap folder {root}: {', '.join(stray)} in {folder} not listed in {meta_path}; "
                            "they would be dropped. Write the folder again.")

    check(root)


_PICKLE_SUFFIXES = (".pickle", ".pkl", ".pck")


def _pickle_files(root: Path) -> list[Path]:
    """Every pickle file under ``root`` (by name, and by its first bytes for any file that is not ``meta.json``
    or a ``.memmap``), sorted."""
    found = []
    for p in sorted(root.rglob("*")):
        if not p.is_file() or p.name == "meta.json" or p.suffix == ".memmap":
            continue
        if p.suffix in _PICKLE_SUFFIXES:
            found.append(p)
            continue
        try:
            with open(p, "rb") as f:
                head = f.read(2)
        except OSError:
            continue
        if len(head) == 2 and head[0] == 0x80 and head[1] <= 5:  # the pickle protocol 2-5 opcode
            found.append(p)
    return found
