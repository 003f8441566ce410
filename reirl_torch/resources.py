"""Files shipped inside the package, named independently of the working folder: ``package://reirl_torch/<path>``.

Recipes name the shipped demonstrations and policies as ``package://reirl_torch/data/cartpole_demos.pt``; the
loaders resolve that to the installed file (:mod:`importlib.resources`), so a recipe runs from any folder.
Only the ``reirl_torch`` package is resolved: naming another package would import it, and nothing named in a
file or config is imported unless its module was trusted.

Example:
    >>> resolve_path("package://reirl_torch/data/cartpole_demos.pt").endswith("cartpole_demos.pt")
    True
    >>> resolve_path("my_demos.pt")  # a plain path is returned as given
    'my_demos.pt'
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import PurePosixPath

__all__ = ["PACKAGE_SCHEME", "is_package_path", "resolve_path"]

PACKAGE_SCHEME = "package://"
_PACKAGES = ("reirl_torch",)


def is_package_path(path: object) -> bool:
    """Whether ``path`` is a ``package://`` name of a shipped file."""
    return isinstance(path, str) and path.startswith(PACKAGE_SCHEME)


def resolve_path(path: str | os.PathLike, name: str = "path") -> str:
    """The local file of ``package://reirl_torch/<path>``; any other path unchanged.

    Args:
        path: ``package://reirl_torch/data/<file>`` or a local path.
        name: the setting's name, for the error message (e.g. ``"demos_path"``).

    Raises:
        ValueError: for another package, a path leaving the package (``..``), or a file the package does
            not ship (naming it and the shipped files of that folder).
    """
    if not is_package_path(path):
        return os.fspath(path)
    rest = str(path)[len(PACKAGE_SCHEME):]
    package, _, inner = rest.partition("/")
    if package not in _PACKAGES:
        raise ValueError(f"{name} {path!r}: only files of {', '.join(_PACKAGES)} resolve as package://; "
                         f"give a local path for files of {package!r}.")
    parts = PurePosixPath(inner).parts
    if not inner or any(p in ("..", "") for p in parts) or PurePosixPath(inner).is_absolute():
        raise ValueError(f"{name} {path!r}: give a file inside the package, e.g. package://reirl_torch/data/cartpole_demos.pt")
    target = resources.files(package).joinpath(*parts)
    if not target.is_file():
        folder = resources.files(package).joinpath(*parts[:-1])
        shipped = sorted(p.name for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []
        raise ValueError(f"{name} {path!r}: {package} ships no such file"
                         + (f"; {PACKAGE_SCHEME}{package}/{'/'.join(parts[:-1])}/ holds {', '.join(shipped)}" if shipped else ""))
    return str(target)
