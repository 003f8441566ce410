"""Environments and the env registry.

``register(name, factory, test_kwargs=...)`` adds an env factory; ``make(name, **kwargs)`` builds it;
``registered()`` lists the names (the invariant tests in ``tests/test_envs.py`` run over all of them
with their ``test_kwargs``). ``"racetrack"``, ``"racetrack_long"`` (the original L-shaped track, a stress case) and ``"gridworld"`` are built in; ``"ball_in_cup"`` is
picked up lazily from ``reirl_torch.envs.ball_in_cup`` when that module exists (it registers itself).

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("gridworld", size=5, batch_size=[2])
    >>> env.model.num_states
    25
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any, Callable

from reirl_torch.envs.gridworld import GridworldEnv, make_gridworld_model
from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.racetrack import RacetrackEnv, RacetrackLongEnv, make_racetrack_model
from reirl_torch.envs.tabular import GymTabularEnv, TabularEnv

__all__ = [
    "TabularModel",
    "TabularEnv",
    "GymTabularEnv",
    "RacetrackEnv",
    "RacetrackLongEnv",
    "GridworldEnv",
    "make_racetrack_model",
    "make_gridworld_model",
    "register",
    "make",
    "registered",
    "test_kwargs",
]

_REGISTRY: dict[str, tuple[Callable[..., Any], dict]] = {}
_OPTIONAL_MODULES = ("reirl_torch.envs.ball_in_cup",)
_optional_loaded = False


def register(name: str, factory: Callable[..., Any], *, test_kwargs: dict | None = None) -> None:
    """Register an env factory under ``name`` (re-registering replaces it).

    Args:
        name: registry name.
        factory: callable ``factory(**kwargs) -> EnvBase``.
        test_kwargs: small, fast kwargs (e.g. ``batch_size=[4]``) used by the invariant tests.
    """
    if not callable(factory):
        raise TypeError(f"register({name!r}, factory): factory must be callable, got {type(factory).__name__}")
    _REGISTRY[name] = (factory, dict(test_kwargs or {}))


def _load_optional() -> None:
    global _optional_loaded
    if _optional_loaded:
        return
    _optional_loaded = True
    for mod in _OPTIONAL_MODULES:
        try:
            if importlib.util.find_spec(mod) is not None:
                importlib.import_module(mod)
        except ImportError:
            pass


def registered() -> list[str]:
    """Names of all registered envs (sorted)."""
    _load_optional()
    return sorted(_REGISTRY)


def test_kwargs(name: str) -> dict:
    """The small kwargs registered for tests under ``name``."""
    _load_optional()
    if name not in _REGISTRY:
        raise ValueError(f"unknown env name {name!r}; known: {sorted(_REGISTRY)}")
    return dict(_REGISTRY[name][1])


test_kwargs.__test__ = False  # not a pytest test


def make(name: str, **kwargs: Any) -> Any:
    """Build the env registered under ``name`` with ``kwargs``.

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    _load_optional()
    if name not in _REGISTRY:
        raise ValueError(f"unknown env name {name!r}; known: {sorted(_REGISTRY)}. Use register() to add one")
    return _REGISTRY[name][0](**kwargs)


register("racetrack", RacetrackEnv, test_kwargs={"batch_size": [4]})
register("racetrack_long", RacetrackLongEnv, test_kwargs={"batch_size": [4]})
register("gridworld", GridworldEnv, test_kwargs={"batch_size": [4], "size": 8})
