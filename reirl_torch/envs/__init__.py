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

from typing import Any

import torch

from reirl_torch.envs.gridworld import GridworldEnv, make_gridworld_model
from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.racetrack import RacetrackEnv, RacetrackLongEnv, make_racetrack_model
from reirl_torch.envs.tabular import GymTabularEnv, TabularEnv
from reirl_torch.envs.registry import (  # noqa: F401  (the registry, re-exported: reirl_torch.envs.register, ...)
    _EXPERTS,
    _OPTIONAL_MODULES,
    _REGISTRY,
    ENTRY_POINT_GROUP,
    GYM_PREFIX,
    _entry_points,
    _load_optional,
    _resolve,
    _unknown,
    has_expert,
    make_expert,
    register,
    registered,
    test_kwargs,
)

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


def make(name: str, **kwargs: Any) -> Any:
    """Build the env registered under ``name`` with ``kwargs``; every action is checked against its action
    spec before the env steps (:mod:`reirl_torch.envs.action_check`).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    from reirl_torch.envs.action_check import with_action_check
    from reirl_torch.validation import check_batch_size, check_env

    if kwargs.get("batch_size") is not None:  # [B], B >= 1: before a constructor meets [-1] or [0]
        kwargs["batch_size"] = check_batch_size(kwargs["batch_size"], f"env {name!r} batch_size")
    check_env(name, {k: v for k, v in kwargs.items() if k not in ("batch_size", "seed", "device")} or None)
    if name.startswith(GYM_PREFIX):
        return with_action_check(make_gym(name[len(GYM_PREFIX):], **kwargs), name)
    return with_action_check(_resolve(name)[0](**kwargs), name)


register("racetrack", RacetrackEnv, test_kwargs={"batch_size": [4]})
register("racetrack_long", RacetrackLongEnv, test_kwargs={"batch_size": [4]})
register("gridworld", GridworldEnv, test_kwargs={"batch_size": [4], "size": 8})
