"""The env registry: names -> env factories (and expert policy factories), entry points included.

A light module (it imports no env): :mod:`reirl_torch.validation` checks env names against it before anything
is built, and :mod:`reirl_torch.envs` (which registers the built-in envs and builds them with ``make``)
re-exports every name here. The optional env modules (ball-in-a-cup, the control and locomotion ports)
register themselves when first listed or resolved; they are named by string, as entry points are.

Example:
    >>> from reirl_torch.envs.registry import registered
    >>> "gridworld" in registered()
    True
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
from typing import Any, Callable

__all__ = ["ENTRY_POINT_GROUP", "GYM_PREFIX", "register", "registered", "test_kwargs", "has_expert", "make_expert"]

ENTRY_POINT_GROUP = "reirl_torch.envs"

_REGISTRY: dict[str, tuple[Callable[..., Any], dict]] = {}
_EXPERTS: dict[str, Callable[..., Any]] = {}
GYM_PREFIX = "gym:"
_OPTIONAL_MODULES = ("reirl_torch.envs.ball_in_cup", "reirl_torch.envs.control", "reirl_torch.envs.locomotion")
_optional_loaded = False


def register(
    name: str,
    factory: Callable[..., Any],
    *,
    test_kwargs: dict | None = None,
    expert: Callable[..., Any] | None = None,
) -> None:
    """Register an env factory under ``name`` (re-registering replaces it).

    Args:
        name: registry name (must not start with ``"gym:"``).
        factory: callable ``factory(**kwargs) -> EnvBase``; it must accept ``batch_size=[B]``.
        test_kwargs: small, fast kwargs (e.g. ``batch_size=[4]``) used by the invariant tests.
        expert: optional callable ``expert(**env_kwargs) -> policy`` (a TensorDict module writing
            ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``) that demonstrates the task; ``REIRLDataModule``
            rolls it out when no ``demos_path`` is given.
    """
    if not callable(factory):
        raise TypeError(f"register({name!r}, factory): factory must be callable, got {type(factory).__name__}")
    if name.startswith(GYM_PREFIX):
        raise ValueError(f"register({name!r}): names starting with {GYM_PREFIX!r} are reserved for gymnasium ids.")
    if expert is not None and not callable(expert):
        raise TypeError(f"register({name!r}, expert=...): expert must be callable, got {type(expert).__name__}")
    _REGISTRY[name] = (factory, dict(test_kwargs or {}))
    if expert is not None:
        _EXPERTS[name] = expert
    else:
        _EXPERTS.pop(name, None)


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


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """Installed ``reirl_torch.envs`` entry points by name (nothing is imported)."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _unknown(name: str) -> ValueError:
    return ValueError(
        f"unknown env name {name!r}; known: {registered()}. Add one with reirl_torch.envs.register() in this "
        f"process, or, so that the reirl CLI sees it, an entry point in the {ENTRY_POINT_GROUP!r} group of your "
        f"package (pyproject: [project.entry-points.\"{ENTRY_POINT_GROUP}\"] {name} = \"my_pkg.envs:make_env\"), "
        f"or use '{GYM_PREFIX}<gymnasium id>' (e.g. 'gym:Pendulum-v1')."
    )


def _resolve(name: str) -> tuple[Callable[..., Any], dict]:
    _load_optional()
    if name not in _REGISTRY:
        ep = _entry_points().get(name)
        if ep is None:
            raise _unknown(name)
        try:
            factory = ep.load()
        except Exception as e:  # noqa: BLE001 - a broken plug-in is the user's to fix; say which one
            raise ValueError(f"env entry point {name} = {ep.value!r} ({ENTRY_POINT_GROUP}) failed to load: {type(e).__name__}: {e}") from e
        if not callable(factory) or isinstance(factory, type(importlib)):
            raise TypeError(f"env entry point {name} = {ep.value!r} must name a callable factory(**kwargs) -> EnvBase, got {type(factory).__name__}.")
        register(name, factory, test_kwargs=getattr(factory, "test_kwargs", None))
    return _REGISTRY[name]


def registered() -> list[str]:
    """Names of all registered envs, entry points included (sorted)."""
    _load_optional()
    return sorted({*_REGISTRY, *_entry_points()})


def test_kwargs(name: str) -> dict:
    """The small kwargs registered for tests under ``name``."""
    return dict(_resolve(name)[1])


test_kwargs.__test__ = False  # not a pytest test


def has_expert(name: str) -> bool:
    """Whether ``name`` was registered with an ``expert`` policy factory."""
    _load_optional()
    return name in _EXPERTS


def make_expert(name: str, **env_kwargs: Any) -> Any:
    """The expert policy registered for env ``name`` (see :func:`register`).

    Raises:
        ValueError: when ``name`` has no registered expert (give demonstrations from a file instead).
    """
    _load_optional()
    if name not in _EXPERTS:
        raise ValueError(
            f"env {name!r} has no registered expert; pass demonstrations from a file (demos_path=..., written by "
            "Trajectories.save) or register(name, factory, expert=...)."
        )
    return _EXPERTS[name](**env_kwargs)
