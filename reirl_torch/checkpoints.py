"""Safe checkpoint files: atomic writes on the checkpoint's own filesystem, and checked reads.

* :func:`atomic_save` writes ``torch.save(obj)`` to a temporary file in the destination's own directory,
  fsyncs it and ``os.replace``-s it over the destination (then fsyncs the directory): a crash or
  ``kill -9`` at any moment leaves either the old file or the new one, never a truncated one. (Lightning's
  default writer goes through an fsspec transaction whose temporary file lives in ``TMPDIR``; on another
  filesystem the final move is a copy, and a kill during it leaves a 0-byte ``last.ckpt``.)
* :func:`read_checkpoint` refuses non-local paths, checks the zip container's CRC-32 of every record
  (a flipped bit or a truncated file is refused), then loads with ``torch.load(weights_only=True)``:
  nothing in a checkpoint is ever executed.

Example:
    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> p = Path(tempfile.mkdtemp()) / "x.ckpt"
    >>> _ = atomic_save({"state_dict": {"w": torch.ones(2)}}, p)
    >>> read_checkpoint(p)["state_dict"]["w"]
    tensor([1., 1.])
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch

from reirl_torch.validation import LIGHTNING_CKPT_ALIASES, check_local_path

__all__ = ["atomic_save", "read_checkpoint", "verify_checkpoint_file", "shippable_checkpoint", "SHIPPED_KEYS"]

#: What a shipped checkpoint keeps: the weights, the hyperparameters that rebuild the module and its data, and
#: Lightning's version/epoch records. Dropped: the callbacks' state (``ModelCheckpoint`` stores the absolute
#: ``dirpath`` of the machine that wrote it), the optimizer and loop state, and the DataModule's data (only a
#: resumed fit needs those; fit again from the recipe instead).
SHIPPED_KEYS = ("epoch", "global_step", "pytorch-lightning_version", "state_dict", "hparams_name", "hyper_parameters",
                "datamodule_hparams_name", "datamodule_hyper_parameters", "reirl_class_paths")


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _save_target(path: Path) -> tuple[Path, int]:
    """Where :func:`atomic_save` writes and with which mode: a symlink is followed (its target is written,
    so the link keeps pointing where it did); only a regular file (or nothing) may be there; an existing
    file keeps its mode, a new one gets ``0o666 & ~umask``.

    Raises:
        ValueError: for a directory, a device, a FIFO, a socket or anything else that is not a regular file.
    """
    try:
        target = Path(os.path.realpath(path, strict=False)) if path.is_symlink() else path
        st = os.stat(target)
    except FileNotFoundError:
        return target, 0o666 & ~_current_umask()
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ValueError(f"checkpoint path {path} is a symlink loop (a link that leads back to itself); remove "
                             "the link or give another file path.") from None
        raise
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a character device" if stat.S_ISCHR(st.st_mode)
                else "a block device" if stat.S_ISBLK(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        shown = f"{path} (-> {target})" if target != path else str(path)
        raise ValueError(f"checkpoint path {shown} is {kind}; checkpoints are written to regular files only: "
                         "give a file path (e.g. runs/my_fit/last.ckpt).")
    return target, stat.S_IMODE(st.st_mode)


class _WriteErrors:
    """The file ``torch.save`` writes through, keeping the ``OSError`` of a failed write (``ENOSPC``, ``EDQUOT``)
    that torch would report as a ``RuntimeError`` without its errno."""

    def __init__(self, f: Any, name: str) -> None:
        self.f, self.name, self.error = f, name, None

    def write(self, data: Any) -> int:
        try:
            return self.f.write(data)
        except OSError as e:
            self.error = OSError(e.errno, e.strerror, self.name)
            raise

    def flush(self) -> None:
        self.f.flush()


def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj, path)`` atomically (temp file in the same directory, fsync, ``os.replace``).

    Only regular files are written: a symlinked ``path`` is followed (its target is replaced, the link
    stays), a directory, device, FIFO or socket there is refused. A new file gets ``0o666 & ~umask``, an
    existing one keeps its mode.

    Raises:
        ValueError: for a URL or a destination that is not a regular file.
        OSError: when a write fails (a full disk: ``ENOSPC``), with its errno; the file already at ``path``
            stays whole and no temporary file is left.
    """
    if isinstance(path, (str, os.PathLike)) and os.fspath(path).endswith(("/", os.sep)):  # "out/" names a folder
        raise ValueError(f"checkpoint path {os.fspath(path)} ends in '/', so it names a directory; checkpoints are "
                         "written to regular files only: give a file path (e.g. runs/my_fit/last.ckpt).")
    path = check_local_path(path, "checkpoint path")
    path, mode = _save_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, mode)  # mkstemp makes 0600; the saved file honours the umask like any other
        with os.fdopen(fd, "wb") as f:
            out = _WriteErrors(f, tmp)
            try:
                torch.save(obj, out)
            except RuntimeError:
                if out.error is not None:  # torch turns a failed write (a full disk) into a RuntimeError without errno
                    raise out.error from None
                raise
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - e.g. filesystems without directory fsync
        pass
    return path


def verify_checkpoint_file(path: Any, name: str = "checkpoint") -> Path:
    """Refuse URLs, missing files and files whose zip records fail their CRC-32 (corrupt or truncated).

    Raises:
        ValueError: naming the file and what is wrong.
    """
    p = check_local_path(path, name)
    if not p.is_file():
        raise ValueError(f"{name} {p} does not exist (or is not a file).")
    if p.stat().st_size == 0:
        raise ValueError(f"{name} {p} is empty (0 bytes): an interrupted write? Resume from an earlier checkpoint.")
    try:
        with zipfile.ZipFile(p) as zf:
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, RuntimeError) as e:
        raise ValueError(
            f"{name} {p} is corrupt or truncated (not a valid torch zip archive: {e}); it cannot be loaded."
        ) from None
    if bad is not None:
        raise ValueError(f"{name} {p} is corrupt: record {bad!r} fails its CRC-32 check (flipped bits?).")
    return p


def read_checkpoint(path: Any, map_location: Any = "cpu", name: str = "checkpoint") -> dict:
    """Load a checkpoint dict after :func:`verify_checkpoint_file`, with ``weights_only=True``.

    Raises:
        ValueError: for a URL, a missing/corrupt/truncated file, or content that is not plain tensors and
            containers (``weights_only`` refuses arbitrary pickled objects).
    """
    p = verify_checkpoint_file(path, name)
    try:
        ckpt = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure to decode is a bad file
        first = str(e).splitlines()[0] if str(e) else ""
        raise ValueError(
            f"{name} {p} could not be loaded with weights_only=True (corrupt, or it holds arbitrary pickled "
            f"objects, which are never executed): {type(e).__name__}: {first}"
        ) from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"{name} {p} holds a {type(ckpt).__name__}, not a checkpoint dict.")
    return ckpt


def is_lightning_alias(path: Any) -> bool:
    """``--ckpt_path last|best|hpc|registry``: names Lightning resolves to its own local files."""
    return isinstance(path, str) and path in LIGHTNING_CKPT_ALIASES


def shippable_checkpoint(ckpt: dict, **datamodule_hparams: Any) -> dict:
    """The part of a Lightning checkpoint a user of a shipped reward needs (:data:`SHIPPED_KEYS`).

    ``datamodule_hparams`` replace entries of ``datamodule_hyper_parameters`` (e.g. ``demos_path`` as a
    ``package://reirl_torch/...`` name instead of a path of the machine that fitted it).

    Example:
        >>> shippable_checkpoint({"state_dict": {}, "callbacks": {"ModelCheckpoint": {"dirpath": "/x"}}})
        {'state_dict': {}}
    """
    out = {k: ckpt[k] for k in SHIPPED_KEYS if k in ckpt}
    if datamodule_hparams:
        out["datamodule_hyper_parameters"] = {**dict(out.get("datamodule_hyper_parameters") or {}), **datamodule_hparams}
    return out
