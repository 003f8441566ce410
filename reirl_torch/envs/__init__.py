"""Environments and the env registry.

``register(name, factory, test_kwargs=..., expert=...)`` adds an env factory (and optionally an expert
policy factory, used by ``REIRLDataModule`` to generate demonstrations); ``make(name, **kwargs)`` builds it;
``"gym:<id>"`` builds any gymnasium env through TorchRL's ``GymEnv`` (e.g. ``make("gym:Pendulum-v1",
batch_size=[4])``, or ``env: gym:Pendulum-v1`` in a recipe); ``registered()`` lists the names (the invariant tests in ``tests/test_envs.py`` run over all of them
with their ``test_kwargs``). ``"racetrack"``, ``"racetrack_long"`` (the original L-shaped track, a stress case) and ``"gridworld"`` are built in; ``"ball_in_cup"`` is
picked up lazily from ``reirl_torch.envs.ball_in_cup`` when that module exists (it registers itself).

Envs of your own package reach every process (and so the ``reirl`` CLI) through an entry point in the
``reirl_torch.envs`` group, e.g. in your ``pyproject.toml``::

    [project.entry-points."reirl_torch.envs"]
    my_chain = "my_pkg.envs:make_chain_env"     # factory(**kwargs) -> EnvBase

The entry point is listed by ``registered()`` without being imported; it is loaded on the first
``make("my_chain", ...)``. A factory may carry a ``test_kwargs`` dict attribute for the invariant tests.
Entry points are code you installed: they are trusted as such.

Example:
    >>> from reirl_torch import envs
    >>> env = envs.make("gridworld", size=5, batch_size=[2])
    >>> env.model.num_states
    25
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
from typing import Any, Callable

import torch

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
    "make_gym",
    "has_expert",
    "make_expert",
    "ENTRY_POINT_GROUP",
]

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


def make_gym(env_id: str, batch_size: Any = None, seed: int | None = None, **kwargs: Any) -> Any:
    """A gymnasium env through TorchRL's ``GymEnv`` (``SerialEnv`` of copies for ``batch_size=[B]``).

    Discrete actions are integer indices (``categorical_action_encoding=True``, like the tabular envs)
    unless ``kwargs`` says otherwise. ``seed`` seeds it at once (``env.set_seed``: sub-env i gets its own
    seed from it), as the built-in ports are seeded at construction: a TorchRL ``Collector`` resets its
    env when it is built, before its own ``set_seed``, so an env seeded only through the collector
    starts its first episodes from unseeded states (``train_ppo`` on ``gym:Pendulum-v1`` then differed
    between two runs with the same seed).

    Example:
        >>> env = make_gym("Pendulum-v1", batch_size=[2])
        >>> tuple(env.batch_size), tuple(env.action_spec.shape)
        ((2,), (2, 1))
    """
    import functools

    from torchrl.envs import GymEnv, SerialEnv

    from reirl_torch.validation import check_gym_id

    check_gym_id(env_id)  # unknown ids and untrusted "module:Id" forms, before gymnasium imports anything

    kwargs.setdefault("categorical_action_encoding", True)
    size = [] if batch_size is None else list(torch.Size(batch_size))
    if len(size) > 1:
        raise ValueError(f"gym envs take batch_size=[B] (one batch dim), got {size}.")
    if not size:
        env = GymEnv(env_id, **kwargs)
    else:
        env = SerialEnv(size[0], functools.partial(GymEnv, env_id, **kwargs))
        env.start()  # an unstarted SerialEnv recurses on getattr(env, "missing_attribute", default)
    if seed is not None:
        env.set_seed(int(seed))
    return env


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


def make(name: str, **kwargs: Any) -> Any:
    """Build the env registered under ``name`` with ``kwargs``; every action is checked against its action
    spec before the env steps (:mod:`reirl_torch.envs.action_check`).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    from reirl_torch.envs.action_check import with_action_check

    if name.startswith(GYM_PREFIX):
        return with_action_check(make_gym(name[len(GYM_PREFIX):], **kwargs), name)
    return with_action_check(_resolve(name)[0](**kwargs), name)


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


register("racetrack", RacetrackEnv, test_kwargs={"batch_size": [4]})
register("racetrack_long", RacetrackLongEnv, test_kwargs={"batch_size": [4]})
register("gridworld", GridworldEnv, test_kwargs={"batch_size": [4], "size": 8})
