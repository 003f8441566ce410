"""Build feature maps from plain, checkpoint-safe specs (strings and dicts, no pickled objects).

A spec is one of:

- ``"model"``: the tabular env's own reward features, ``TabularFeatures(model.feature_table)`` read from
  ``("next", keys.FEATURE_INDEX)`` (racetrack: finish / off-track / constant; gridworld: reward classes);
- ``"onehot"``: one indicator per entered state, read from ``("next", keys.STATE)``;
- ``{"class_path": "reirl_torch.features.MLPFeatures", "init_args": {...}}``: any ``FeatureMap`` class
  under ``reirl_torch.`` (other modules are refused: a checkpoint must not pick what gets imported),
  with nested specs allowed as arguments (e.g. the ``base`` of ``TimeGaussianFeatures``).

Example:
    >>> spec = {"class_path": "reirl_torch.features.MLPFeatures",
    ...         "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 4}}
    >>> build_feature_map(spec).num_features
    4
"""

from __future__ import annotations

import importlib
from typing import Any

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.features import FeatureMap, TabularFeatures

__all__ = ["build_feature_map", "build_component"]

_ALLOWED_PREFIX = "reirl_torch."


def _key(k: Any) -> Any:
    return tuple(k) if isinstance(k, list) else k


def build_feature_map(spec: str | dict, model: TabularModel | None = None) -> FeatureMap:
    """Build a :class:`FeatureMap` from ``spec`` (see the module docstring).

    Raises:
        ValueError: for an unknown spec string, a class outside ``reirl_torch`` or a non-FeatureMap class.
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
    path = spec["class_path"]
    if not path.startswith(_ALLOWED_PREFIX):
        raise ValueError(f"feature class_path {path!r} is outside {_ALLOWED_PREFIX}*; only reirl_torch feature maps are built from specs.")
    module_name, _, cls_name = path.rpartition(".")
    cls = getattr(importlib.import_module(module_name), cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, FeatureMap)):
        raise ValueError(f"feature class_path {path!r} does not name a FeatureMap subclass.")
    kwargs = {}
    for name, value in dict(spec.get("init_args", {})).items():
        if isinstance(value, (dict, str)) and name in ("base", "base_map"):
            value = build_feature_map(value, model)
        elif name in ("in_keys", "one_hot"):
            value = [_key(v) for v in value]
        elif name in ("key", "step_key"):
            value = _key(value)
        kwargs[name] = value
    return cls(**kwargs)


def build_component(spec: dict, role: str = "component") -> Any:
    """Build a non-feature component (a sampling policy pi or a baseline U) from a ``class_path`` spec.

    The same rule as feature maps: only classes under ``reirl_torch.`` are imported (a config or a
    checkpoint must not pick what gets imported); ``init_args`` are passed as keyword arguments.

    Raises:
        ValueError: naming ``role`` for a malformed spec or a class outside ``reirl_torch``.

    Example:
        >>> build_component({"class_path": "reirl_torch.policies.UniformPolicy", "init_args": {"num_actions": 3}}).num_actions
        3
    """
    if not isinstance(spec, dict) or "class_path" not in spec:
        raise ValueError(f"{role} spec must be a dict with 'class_path' (and 'init_args'), got {spec!r}.")
    path = spec["class_path"]
    if not isinstance(path, str) or not path.startswith(_ALLOWED_PREFIX):
        raise ValueError(f"{role} class_path {path!r} is outside {_ALLOWED_PREFIX}*; pass the object itself from Python instead.")
    module_name, _, cls_name = path.rpartition(".")
    cls = getattr(importlib.import_module(module_name), cls_name, None)
    if not callable(cls):
        raise ValueError(f"{role} class_path {path!r} does not name a class.")
    return cls(**dict(spec.get("init_args", {})))
