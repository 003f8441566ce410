"""The registry of adaptive-round trainers: a name -> how a round gets its sampling policy.

A light module at the bottom of the layers, so that :mod:`reirl_torch.validation` can check a
``round_trainer`` name without importing the trainers. The built-in ``"ppo"`` trainer lives in
:mod:`reirl_torch.adaptive`, which registers it when imported (the module that runs rounds imports it);
:func:`register_round_trainer` is re-exported there as ``reirl_torch.adaptive.register_round_trainer``.

Example:
    >>> "ppo" in round_trainers()
    True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["BUILTIN_ROUND_TRAINERS", "RoundTrainer", "register_round_trainer", "round_trainers"]

BUILTIN_ROUND_TRAINERS: tuple[str, ...] = ("ppo",)
"""Registered by :mod:`reirl_torch.adaptive` on import (PPO on the current learned reward)."""


@dataclass
class RoundTrainer:
    """How a model-free adaptive round gets its sampling policy.

    Attributes:
        train: ``train(env_fn, reward, *, seed, previous, **kwargs) -> (policy, state)``: a policy for the
            learned ``reward`` (a :class:`reirl_torch.features.LinearReward`) on envs ``env_fn(batch)()``
            (``env_fn(batch)`` is a zero-argument factory of a batch-``[batch]`` env),
            warm-started from the ``previous`` round's state (None in the first round); ``policy`` writes
            ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB`` and evaluates recorded actions
            (``reirl_torch.collection.policy_log_prob``); ``state`` is a plain dict (tensors, numbers,
            strings: checkpoint-safe) from which ``rebuild`` makes the same policy.
        rebuild: ``rebuild(state, env) -> policy`` (``env``: a batch-[1] env for the specs).
    """

    train: Callable[..., tuple[Any, dict]]
    rebuild: Callable[[dict, Any], Any]


_ROUND_TRAINERS: dict[str, RoundTrainer] = {}


def register_round_trainer(name: str, train: Callable[..., tuple[Any, dict]], rebuild: Callable[[dict, Any], Any]) -> None:
    """Register a round trainer under ``name`` (``REIRLDataModule(round_trainer=name)``)."""
    if not (callable(train) and callable(rebuild)):
        raise TypeError(f"register_round_trainer({name!r}): train and rebuild must be callable.")
    _ROUND_TRAINERS[name] = RoundTrainer(train, rebuild)


def round_trainers() -> list[str]:
    """Registered round trainer names ("ppo" is built in)."""
    return sorted({*_ROUND_TRAINERS, *BUILTIN_ROUND_TRAINERS})


def _trainer(name: str) -> RoundTrainer:
    if name not in _ROUND_TRAINERS:
        raise ValueError(
            f"unknown round trainer {name!r}; registered: {sorted(_ROUND_TRAINERS)}. Register one with "
            "reirl_torch.adaptive.register_round_trainer(name, train, rebuild)."
        )
    return _ROUND_TRAINERS[name]
