"""What a config, a command line or a checkpoint file holds: local paths only (no URL is fetched), plain
data, and feature-map specs whose ``class_path`` lies in a trusted module (checked without importing it).

Example:
    >>> check_feature_spec({"class_path": "reirl_torch.features.PolynomialFeatures", "init_args": {"degree": 2}})
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

# Lightning's own names for ``--ckpt_path`` that it resolves to local files itself
LIGHTNING_CKPT_ALIASES = ("last", "best", "hpc", "registry")


_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://")



def check_local_path(path: Any, name: str = "checkpoint") -> Path:
    """A plain local filesystem path. URLs (``http://``, ``s3://``, ``file://``, ...) are refused: remote
    files are never fetched, so nothing from the network is ever deserialized."""
    if isinstance(path, Path):
        return path
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a local file path, got {type(path).__name__}.")
    s = os.fspath(path)
    if isinstance(s, bytes):
        s = s.decode(errors="replace")
    if _URL.match(s) or s.startswith(("hf:", "simplecache:")):
        raise ValueError(
            f"{name} {s!r} is not a local path: remote checkpoints are refused (nothing is downloaded or "
            "unpickled from a URL). Download the file yourself, check it, and pass its local path."
        )
    if not s:
        raise ValueError(f"{name} is empty; pass the path of a local .ckpt file.")
    return Path(s)


# ---------------------------------------------------------------------------------------------- plain data
def check_plain_data(value: Any, name: str, depth: int = 0) -> None:
    """Config/checkpoint values must be plain data (None, bool, numbers, strings, lists, str-keyed dicts)."""
    if depth > 16:
        raise ValueError(f"{name} is nested more than 16 levels deep.")
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain_data(v, f"{name}[{i}]", depth + 1)
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{name} must have string keys, got key {k!r} ({type(k).__name__}).")
            check_plain_data(v, f"{name}[{k!r}]", depth + 1)
        return
    raise TypeError(f"{name} must be plain data (numbers, strings, lists, dicts), got {type(value).__name__}.")


_CLASS_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)+$")


def check_feature_spec(spec: Any, name: str = "features", trusted: tuple[str, ...] = ("reirl_torch",)) -> None:
    """Structure of a feature-map spec (see ``reirl_torch.features.factory``), checked without importing:
    ``"model"``, ``"onehot"`` or ``{"class_path": "<trusted module>.Class", "init_args": {...}}`` with
    nested specs allowed. The module must exist (located, not executed, for submodules of trusted packages).
    """
    if isinstance(spec, str):
        if spec not in ("model", "onehot"):
            raise ValueError(f"{name}: unknown feature spec {spec!r}; use 'model', 'onehot' or a {{'class_path', 'init_args'}} dict.")
        return
    if not isinstance(spec, Mapping):
        raise TypeError(f"{name} must be 'model', 'onehot' or a dict with 'class_path', got {type(spec).__name__} {spec!r}.")
    extra = set(spec) - {"class_path", "init_args"}
    if "class_path" not in spec or extra:
        raise ValueError(f"{name} must be a dict with 'class_path' and optional 'init_args' only, got keys {sorted(map(str, spec))}.")
    path = spec["class_path"]
    if not isinstance(path, str) or not _CLASS_PATH.match(path):
        raise ValueError(f"{name}.class_path must be a dotted 'package.module.Class' name, got {path!r}.")
    if not any(path == t or path.startswith(t + ".") for t in trusted):
        from reirl_torch.trust import trust_hint

        hint = trust_hint(path.rpartition(".")[0])
        raise ValueError(
            f"{name}.class_path {path!r} lies outside the trusted modules {list(trusted)}; a checkpoint or "
            f"config cannot choose what gets imported. {hint[0].upper()}{hint[1:]} (Python: trusted_modules=[...])."
        )
    module_name = path.rpartition(".")[0]
    if module_name == "reirl_torch" or module_name.startswith("reirl_torch."):
        # located, not executed (find_spec imports only the parent packages, which are ours); modules of
        # other trusted packages are not touched here at all (their parents' __init__ would run)
        import importlib.util

        try:
            found = importlib.util.find_spec(module_name)
        except (ImportError, ValueError):
            found = None
        if found is None:
            raise ValueError(f"{name}.class_path {path!r}: module {module_name!r} does not exist.")
    init_args = spec.get("init_args", {})
    if init_args is None:
        init_args = {}
    if not isinstance(init_args, Mapping):
        raise TypeError(f"{name}.init_args must be a dict, got {type(init_args).__name__}.")
    for k, v in init_args.items():
        if isinstance(v, Mapping) and "class_path" in v:
            check_feature_spec(v, f"{name}.init_args.{k}", trusted)
        else:
            check_plain_data(v, f"{name}.init_args[{k!r}]")
