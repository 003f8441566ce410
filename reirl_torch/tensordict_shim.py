"""A fast path around a per-call package lookup in ``tensordict``'s ``TensorDictBase.from_any``.

Every ``TensorDictModule`` writes each output through ``tensordict_out.set(key, TensorDict.from_any(tensor))``
(``tensordict/nn/common.py``, ``_write_to_tensordict``). For a plain ``torch.Tensor`` ``from_any`` falls through
all its conversions (dict, numpy structured array, tuple, list, dataclass) to
``importlib.util.find_spec("pandas")``, which walks ``sys.path`` on every call, and then returns the tensor
unchanged. On the PPO hot path (an actor call per env step, a critic call per minibatch) that lookup is a
measurable share of the time.

:func:`apply` wraps ``from_any`` so that an object whose type is exactly ``torch.Tensor`` is returned at once,
which is what the original returns for it (none of its branches accepts a plain tensor: not a tensor
collection, a dict, a numpy array, a tuple, a list, a dataclass, a ``pandas.DataFrame`` nor an ``h5py.File``).
Every other object goes to the original. Nothing is cached, so a package installed mid-process is still seen.
The wrapper is installed only on the tensordict versions in :data:`CHECKED_VERSIONS`, whose ``from_any`` was
read against the reasoning above; on any other version :func:`apply` leaves tensordict alone. It is idempotent.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> _ = apply()
    >>> t = torch.zeros(2)
    >>> TensorDict.from_any(t) is t
    True
"""

from __future__ import annotations

import functools
from typing import Any

import torch

__all__ = ["CHECKED_VERSIONS", "apply", "is_applied", "remove"]

CHECKED_VERSIONS = ("0.14.3",)
"""The tensordict releases whose ``TensorDictBase.from_any`` returns a plain tensor unchanged after the
``find_spec("pandas")`` lookup (read in their source); the shim is installed on these only."""

_MARK = "_reirl_plain_tensor_fast_path"


def _base() -> Any:
    from tensordict.base import TensorDictBase

    return TensorDictBase


def is_applied() -> bool:
    """Whether ``TensorDictBase.from_any`` carries the fast path.

    Example:
        >>> isinstance(is_applied(), bool)
        True
    """
    return bool(getattr(_base().__dict__["from_any"].__func__, _MARK, False))


def apply(version: str | None = None) -> bool:
    """Install the fast path on ``TensorDictBase.from_any`` (once); True when it is installed after the call.

    Args:
        version: the tensordict version to check against :data:`CHECKED_VERSIONS` (default: the installed one;
            given only by tests).

    Returns:
        True when the fast path is in place, False when the version was not checked (tensordict untouched).

    Example:
        >>> apply() == ("0.14.3" == __import__("tensordict").__version__)
        True
    """
    import tensordict

    if (tensordict.__version__ if version is None else version) not in CHECKED_VERSIONS:
        return is_applied()
    if is_applied():
        return True
    base = _base()
    original = base.__dict__["from_any"].__func__

    @functools.wraps(original)
    def from_any(cls: type, obj: Any, **kwargs: Any) -> Any:
        if type(obj) is torch.Tensor:
            return obj
        return original(cls, obj, **kwargs)

    setattr(from_any, _MARK, True)
    from_any.__reirl_original__ = original  # type: ignore[attr-defined]
    base.from_any = classmethod(from_any)
    return True


def remove() -> None:
    """Put the original ``from_any`` back (a no-op when the fast path is not installed).

    Example:
        >>> remove(); is_applied()
        False
        >>> _ = apply()
    """
    base = _base()
    func = base.__dict__["from_any"].__func__
    if getattr(func, _MARK, False):
        base.from_any = classmethod(func.__reirl_original__)
