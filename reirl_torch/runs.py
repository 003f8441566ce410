"""One layout for everything the commands write: ``runs/<command>/<name>/version_<k>/``.

Each run gets the next free ``version_<k>`` folder, so repeated runs never overwrite each other (no
``last-v1.ckpt``). ``runs/<command>/<name>/last`` (a symlink, or a small text file where symlinks are not
allowed) names the newest version; ``reirl fit`` also keeps ``runs/fit/<name>/last.ckpt`` pointing at the
newest run's ``version_<k>/last.ckpt``. Links are replaced atomically (``os.replace`` in the same folder).

Example:
    >>> import tempfile
    >>> root = tempfile.mkdtemp()
    >>> run_dir("fit", "racetrack", root=root).name, run_dir("fit", "racetrack", root=root).name
    ('version_0', 'version_0')
    >>> _ = run_dir("fit", "racetrack", root=root, create=True); run_dir("fit", "racetrack", root=root).name
    'version_1'
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

__all__ = ["RUNS_ROOT", "run_dir", "version_of", "link_latest", "replace_atomically"]

RUNS_ROOT = "runs"
_VERSION = re.compile(r"^version_(\d+)$")


def _versions(parent: Path) -> list[int]:
    if not parent.is_dir():
        return []
    return sorted(int(m.group(1)) for p in parent.iterdir() if p.is_dir() and (m := _VERSION.match(p.name)))


def run_dir(command: str, name: str, *, root: str | os.PathLike = RUNS_ROOT, version: int | None = None,
            create: bool = False) -> Path:
    """``root/<command>/<name>/version_<k>``: ``k = version``, or the next free one.

    Args:
        command: ``fit``, ``reproduce``, ``benchmarks``, ...
        name: recipe / benchmark name (a single path component).
        root: the runs folder.
        version: reuse this version (a resumed fit), else the next free one.
        create: make the folder. Without ``version`` the folder is *reserved* atomically: ``os.mkdir`` of
            the next free ``version_<k>``, and on ``FileExistsError`` (another run took it meanwhile) the
            next one, so concurrent runs of the same name always get distinct folders.

    Raises:
        ValueError: when ``name`` is empty or not a single path component.
    """
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"run name {name!r} must be one path component (e.g. 'racetrack'), without '/'.")
    parent = Path(root) / command / name
    if version is not None:
        path = parent / f"version_{int(version)}"
        if create:
            path.mkdir(parents=True, exist_ok=True)
        return path
    done = _versions(parent)
    k = done[-1] + 1 if done else 0
    if not create:
        return parent / f"version_{k}"
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"cannot create the run folder {parent} ({e.strerror}); choose a writable place "
                         "(e.g. --trainer.default_root_dir DIR or --out DIR).") from None
    while True:
        path = parent / f"version_{k}"
        try:
            os.mkdir(path)  # atomic: exactly one process creates a given folder
            return path
        except FileExistsError:
            k += 1
        except OSError as e:
            raise ValueError(f"cannot create the run folder {path} ({e.strerror}); choose a writable place "
                             "(e.g. --trainer.default_root_dir DIR or --out DIR).") from None


def version_of(path: str | os.PathLike) -> tuple[Path, int] | None:
    """``(version_folder, k)`` when ``path`` (links resolved) lies inside a ``version_<k>`` folder, else None."""
    p = Path(os.path.realpath(path))
    for q in (p, *p.parents):
        m = _VERSION.match(q.name)
        if m:
            return q, int(m.group(1))
    return None


def replace_atomically(link: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Make ``link`` a relative symlink to ``target``, atomically (a copy where symlinks are refused).

    The new link (or copy) is made under a temporary name in ``link``'s own folder and moved over
    ``link`` with ``os.replace``, so a reader sees the old or the new one, never a missing or partial file.
    """
    link, target = Path(link), Path(target)
    link.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{link.name}.", dir=link.parent)
    os.close(fd)
    os.unlink(tmp)
    try:
        try:
            os.symlink(os.path.relpath(target, link.parent), tmp)
        except OSError:  # e.g. Windows without the symlink privilege
            if target.is_dir():
                shutil.copytree(target, tmp)
            else:
                shutil.copyfile(target, tmp)
        os.replace(tmp, link)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return link


def link_latest(version_folder: str | os.PathLike, *files: str) -> list[Path]:
    """Point ``<name>/last`` at ``version_folder`` and ``<name>/<file>`` at ``version_folder/<file>``."""
    v = Path(version_folder)
    out = [replace_atomically(v.parent / "last", v)]
    for f in files:
        if (v / f).exists():
            out.append(replace_atomically(v.parent / f, v / f))
    return out
