"""Build feature maps from plain, checkpoint-safe specs (strings and dicts, no pickled objects).

A spec is one of:

- ``"model"``: the tabular env's own reward features, ``TabularFeatures(model.feature_table)`` read from
  ``("next", keys.FEATURE_INDEX)`` (racetrack: finish / off-track / constant; gridworld: reward classes);
- ``"onehot"``: one indicator per entered state, read from ``("next", keys.STATE)``;
- ``{"class_path": "reirl_torch.features.MLPFeatures", "init_args": {...}}``: any ``FeatureMap`` class
  in a *trusted* module, with nested specs allowed as arguments (e.g. the ``base`` of
  ``TimeGaussianFeatures``). Only ``reirl_torch`` is trusted by default; a config adds its own package
  with ``trusted_modules: [reirl_torch, my_pkg]``. A module outside the list is refused before anything
  is imported, so a checkpoint cannot pick what gets imported.

Example:
    >>> spec = {"class_path": "reirl_torch.features.MLPFeatures",
    ...         "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 4}}
    >>> build_feature_map(spec).num_features
    4
"""

from __future__ import annotations

from typing import Any

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.features import FeatureMap, TabularFeatures

__all__ = ["build_feature_map", "build_component", "feature_class_paths", "check_trusted", "DEFAULT_TRUSTED_MODULES"]

DEFAULT_TRUSTED_MODULES: tuple[str, ...] = ("reirl_torch",)


def _is_trusted(module_name: str, trusted: tuple[str, ...]) -> bool:
    return any(module_name == t or module_name.startswith(t + ".") for t in trusted)


def _trusted(trusted_modules) -> tuple[str, ...]:
    if trusted_modules is None:
        return DEFAULT_TRUSTED_MODULES
    if isinstance(trusted_modules, str) or not all(isinstance(t, str) and t and not t.startswith(".") for t in trusted_modules):
        raise TypeError(f"trusted_modules must be a list of module names like ['reirl_torch', 'my_pkg'], got {trusted_modules!r}.")
    return (*DEFAULT_TRUSTED_MODULES, *(t for t in trusted_modules if t not in DEFAULT_TRUSTED_MODULES))  # always reirl_torch


def feature_class_paths(spec: Any) -> list[str]:
    """Every ``class_path`` a feature spec needs (nested specs included), without importing anything.

    Example:
        >>> feature_class_paths({"class_path": "my_pkg.Ring", "init_args": {"base": {"class_path": "reirl_torch.features.LinearFeatures"}}})
        ['my_pkg.Ring', 'reirl_torch.features.LinearFeatures']
    """
    out: list[str] = []
    if isinstance(spec, dict):
        if isinstance(spec.get("class_path"), str):
            out.append(spec["class_path"])
        init_args = spec.get("init_args")
        if isinstance(init_args, dict):  # anything else is refused by reirl_torch.validation.check_feature_spec
            for v in init_args.values():
                out += feature_class_paths(v)
    elif isinstance(spec, (list, tuple)):
        for v in spec:
            out += feature_class_paths(v)
    return out


def check_trusted(class_paths: list[str], trusted_modules=None, *, where: str = "feature spec") -> None:
    """Refuse class paths outside ``trusted_modules`` (default ``['reirl_torch']``), importing nothing.

    Raises:
        ValueError: naming the module and how to trust it.
    """
    trusted = _trusted(trusted_modules)
    for path in class_paths:
        if not isinstance(path, str) or "." not in path:
            raise ValueError(f"{where}: class_path {path!r} must be a dotted 'module.Class' string.")
        module_name = path.rpartition(".")[0]
        if not _is_trusted(module_name, trusted):
            from reirl_torch.trust import trust_hint

            top = module_name.split(".")[0]
            raise ValueError(
                f"{where} needs class {path!r} from module {module_name!r}, outside the trusted modules "
                f"{list(trusted)}; nothing was imported. {trust_hint(module_name)[0].upper()}{trust_hint(module_name)[1:]}"
                f"; from Python, trusted_modules=[{top!r}]."
            )


def _key(k: Any) -> Any:
    return tuple(k) if isinstance(k, list) else k


def build_feature_map(spec: str | dict, model: TabularModel | None = None, trusted_modules=None) -> FeatureMap:
    """Build a :class:`FeatureMap` from ``spec`` (see the module docstring).

    Args:
        spec: ``"model"``, ``"onehot"`` or a ``{"class_path", "init_args"}`` dict.
        model: the tabular env model (for ``"model"`` / ``"onehot"``).
        trusted_modules: modules whose classes may be built (default ``["reirl_torch"]``).

    Raises:
        ValueError: for an unknown spec string, a class outside ``trusted_modules`` (checked before any
            import) or a non-FeatureMap class.
    """
    if isinstance(spec, str):
        if spec in ("model", "onehot") and model is None:
            raise ValueError(f"feature spec {spec!r} needs a tabular env model; this env has none.")
        if spec == "model":
            return TabularFeatures(model.feature_table, key=(keys.NEXT, keys.FEATURE_INDEX), names=model.feature_names or None)
        if spec == "onehot":
            return TabularFeatures.one_hot(model.num_states, key=(keys.NEXT, keys.STATE))
        raise ValueError(f"unknown feature spec {spec!r}; use 'model', 'onehot' or a {{'class_path', 'init_args'}} dict.")
    if not isinstance(spec, dict) or "class_path" not in spec:
        raise ValueError(f"feature spec must be a string or a dict with 'class_path', got {spec!r}.")
    check_trusted(feature_class_paths(spec), trusted_modules)
    path = spec["class_path"]
    from reirl_torch.trust import import_trusted

    cls = import_trusted(path, _trusted(trusted_modules), "feature class_path")  # the class's own module is trusted
    if not (isinstance(cls, type) and issubclass(cls, FeatureMap)):
        raise ValueError(f"feature class_path {path!r} does not name a FeatureMap subclass.")
    kwargs = {}
    for name, value in dict(spec.get("init_args", {})).items():
        if isinstance(value, (dict, str)) and name in ("base", "base_map"):
            value = build_feature_map(value, model, trusted_modules)
        elif name in ("in_keys", "one_hot"):
            value = [_key(v) for v in value]
        elif name in ("key", "step_key"):
            value = _key(value)
        kwargs[name] = value
    return cls(**kwargs)


def build_component(spec: dict, role: str = "component") -> Any:
    """Build a non-feature component (a sampling policy pi or a baseline U) from a ``class_path`` spec.

    The same rule as feature maps: only ``torch.nn.Module`` classes of trusted modules
    (:func:`reirl_torch.trust.trusted_modules`: ``reirl_torch``, ``--trust``, ``REIRL_TRUSTED_MODULES``) are
    imported, never a function; ``init_args`` are passed as keyword arguments.

    Raises:
        ValueError: naming ``role`` for a malformed spec, a class outside the trusted modules (nothing is
            imported then) or a class_path that is not a module class.

    Example:
        >>> build_component({"class_path": "reirl_torch.policies.UniformPolicy", "init_args": {"num_actions": 3}}).num_actions
        3
    """
    import torch

    from reirl_torch.trust import check_class_paths, collect_class_paths, import_trusted, trusted_modules

    if not isinstance(spec, dict) or "class_path" not in spec or set(spec) - {"class_path", "init_args"}:
        raise ValueError(f"{role} spec must be a dict with 'class_path' (and 'init_args') only, got {spec!r}.")
    init_args = spec.get("init_args") or {}
    if not isinstance(init_args, dict):
        raise ValueError(f"{role}.init_args must be a dict of keyword arguments, got {init_args!r}.")
    path = spec["class_path"]
    # the class and any class path nested in its arguments: trusted modules only, checked before any import
    check_class_paths([path, *collect_class_paths(init_args)], trusted_modules(), where=role)
    cls = import_trusted(path, trusted_modules(), role)  # the class's own module is trusted, not just the path
    if not (isinstance(cls, type) and issubclass(cls, torch.nn.Module)):  # never a function (it would be called)
        raise ValueError(
            f"{role} class_path {path!r} must name a torch.nn.Module class (a policy / baseline module, e.g. "
            f"reirl_torch.policies.UniformActionPolicy), got {type(cls).__name__ if cls is not None else 'nothing'}.")
    return cls(**init_args)
