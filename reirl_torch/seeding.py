"""The one place where seeds are brought into range.

A user may pass any seed in ``[0, 2**32 - 1]`` (what numpy and Lightning's ``seed_everything`` accept);
seeds *derived* from it (``1_000_003 * seed + 17``, ``seed + shard * stride``, ``seed + 10_000``, ...) can
leave that range, so every derivation that reaches such a library goes through :func:`derive` (reduction
modulo ``2**32``: a derived seed below the limit is unchanged, so existing results stay as they were).

Example:
    >>> derive(7), derive(2**32 + 5), derive(1_000_003 * 9001 + 17) < 2**32
    (7, 5, True)
    >>> check_seed(9001)
    9001
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["SEED_LIMIT", "MAX_SEED", "derive", "check_seed", "global_seed"]

SEED_LIMIT = 2**32
MAX_SEED = SEED_LIMIT - 1


def derive(*parts: int) -> int:
    """``sum(parts) mod 2**32``: a derived seed every library accepts (unchanged when already in range)."""
    return int(sum(int(p) for p in parts)) % SEED_LIMIT


def check_seed(value: Any, name: str = "seed") -> int:
    """A seed a user passes: an integer in ``[0, 2**32 - 1]``.

    Raises:
        UserError: naming the option and the range.
    """
    from reirl_torch.errors import UserError

    if isinstance(value, bool) or not isinstance(value, int):
        try:
            if isinstance(value, str) and value.strip().lstrip("+").isdigit():
                value = int(value)
            else:
                raise ValueError
        except ValueError:
            raise UserError(f"{name} must be an integer >= 0 (at most {MAX_SEED}), got {value!r}.") from None
    if value < 0:
        raise UserError(f"{name} must be an integer >= 0 (at most {MAX_SEED}), got {value}; e.g. {name} 0.")
    if value > MAX_SEED:
        raise UserError(f"{name} must be in [0, {MAX_SEED}] (what numpy and Lightning accept), got {value}; "
                        f"e.g. {name} {value % SEED_LIMIT}.")
    return int(value)


def global_seed(seed: int | None) -> int:
    """Seeds live in one place: ``seed_everything`` (``PL_GLOBAL_SEED``) unless given explicitly."""
    if seed is not None:
        return int(seed)
    return int(os.environ.get("PL_GLOBAL_SEED", 0))
