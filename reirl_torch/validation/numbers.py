"""Numbers a user sets: reals and integers in a range, the paper's gamma, epsilon, delta and l2, iteration
and seed counts, the ``--samples`` list, and a number of trajectories this machine could never hold.

Example:
    >>> check_int(3, "num_envs")
    3
"""

from __future__ import annotations

import math
import numbers
import os
from typing import Any

import torch

# ---------------------------------------------------------------------------------------------- numbers
def _fix(fix: str) -> str:
    return f"; {fix}" if fix else "."


def check_real(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    fix: str = "",
) -> float:
    """A finite real number within ``[low, high]`` (open ends as flagged), as a Python float.

    Raises:
        TypeError: for a non-number (bools, strings, multi-element tensors included).
        ValueError: for NaN/inf or a value outside the range.

    Example:
        >>> check_real(0.5, "lr", low=0.0, low_open=True)
        0.5
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_complex():
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}{_fix(fix)}")
    v = float(value)
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    bad = not math.isfinite(v)
    if low is not None and (v < low or (low_open and v == low)):
        bad = True
    if high is not None and (v > high or (high_open and v == high)):
        bad = True
    if bad:
        raise ValueError(f"{name} must be a finite number in {rng}, got {value!r}{_fix(fix)}")
    return v



def check_int(value: Any, name: str, *, minimum: int | None = 1, maximum: int | None = None, fix: str = "") -> int:
    """An integer (not a bool, not a float) with ``minimum <= value <= maximum``.

    Example:
        >>> check_int(3, "num_envs")
        3
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_floating_point():
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}{_fix(fix)}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name} must be an integer {rng}, got {v}{_fix(fix)}")
    return v


def check_gamma(gamma: Any, name: str = "gamma") -> float:
    """Discount factor in ``(0, 1]``."""
    try:
        return check_real(gamma, name, low=0.0, high=1.0, low_open=True)
    except ValueError:
        raise ValueError(f"{name} must be a number in (0, 1], got {gamma!r}; use a discount factor such as 0.99.") from None


def check_gamma_representable(gamma: float, dtype: torch.dtype, name: str = "gamma") -> None:
    """Refuse a ``gamma < 1`` that ``dtype`` rounds to 1 (the counts would silently stop discounting)."""
    if gamma < 1.0 and float(torch.tensor(gamma, dtype=dtype)) >= 1.0:
        raise ValueError(
            f"{name} = {gamma} rounds to 1.0 in {dtype}, so the counts would not be discounted; compute in "
            "float64 (pass float64 features) or use a smaller gamma."
        )


def check_epsilon(epsilon: Any, name: str = "epsilon", k: int | None = None) -> Any:
    """Slack of constraint (3): a finite number >= 0, or a ``[k]`` vector of them. Returns it unchanged
    (a tensor stays a tensor)."""
    if isinstance(epsilon, (list, tuple)):
        epsilon = torch.as_tensor(epsilon, dtype=torch.float64) if all(
            isinstance(e, numbers.Real) and not isinstance(e, bool) for e in epsilon
        ) else epsilon
    if isinstance(epsilon, torch.Tensor):
        if epsilon.is_complex() or epsilon.dtype == torch.bool:
            raise TypeError(f"{name} must be a real tensor, got dtype {epsilon.dtype}.")
        if epsilon.ndim > 1 or (epsilon.ndim == 1 and k is not None and epsilon.shape[0] != k):
            raise ValueError(f"{name} must be a scalar or a [k] = [{k if k is not None else 'k'}] vector, got shape {tuple(epsilon.shape)}.")
        e = epsilon.detach()
        if e.numel() and (not torch.isfinite(e).all() or (e < 0).any()):
            raise ValueError(
                f"{name} must be finite and >= 0 (the slack of constraint (3)), got {e.tolist()}; use 0 for the "
                "hard constraint or hoeffding_epsilon(...)."
            )
        return epsilon
    check_real(epsilon, name, low=0.0, fix="epsilon is the slack of constraint (3); use 0 or hoeffding_epsilon(...).")
    return epsilon


def check_delta(delta: Any, name: str = "hoeffding_delta") -> float:
    """Confidence probability of Hoeffding's bound, in ``(0, 1)``."""
    return check_real(delta, name, low=0.0, high=1.0, low_open=True, high_open=True, fix="use e.g. 0.5 (section 4.1).")


def check_l2(l2: Any, name: str = "l2") -> float:
    """Weight of the ``l2/2 |theta|^2`` prior: finite and >= 0 (a negative weight makes the objective unbounded)."""
    return check_real(l2, name, low=0.0, fix="a negative l2 rewards large theta and the fit diverges; use 0 or e.g. 1.0.")


MAX_ITERATIONS = 10**7
"""The most iterations one call of a solver may be given (L-BFGS / subgradient steps per epoch, ``max_iter``):
fits stop on the residual tolerance, so this is only a guard against a typo that would never finish."""

MAX_SEEDS = 10_000
"""The most seeds one reproduction may run (each seed is a full run of every method)."""


def check_iterations(value: Any, name: str) -> int:
    """An iteration count in ``[1, MAX_ITERATIONS]``.

    Example:
        >>> check_iterations(300, "lbfgs_max_iter")
        300
    """
    return check_int(value, name, minimum=1, maximum=MAX_ITERATIONS,
                     fix=f"fits stop on the residual tolerance; give at most {MAX_ITERATIONS:,} (a few thousand is plenty).")



_MAX_SEED = 2**32 - 1  # = reirl_torch.seeding.MAX_SEED (what numpy and Lightning's seed_everything accept)



# ---------------------------------------------------------------------------------------------- CLI lists
def check_samples_list(text: Any, name: str = "--samples") -> tuple[int, ...]:
    """Parse a comma-separated list of positive integers (``"10,20,50"``).

    Example:
        >>> check_samples_list("10, 20")
        (10, 20)
    """
    if not isinstance(text, str):
        raise TypeError(f"{name} must be a comma-separated string of integers, got {type(text).__name__}.")
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(p == "" for p in parts):
        raise ValueError(f"{name} must be a comma-separated list of positive integers such as 10,20,50; got {text!r}.")
    out = []
    for p in parts:
        try:
            n = int(p)
        except ValueError:
            raise ValueError(f"{name}: {p!r} is not an integer; pass e.g. {name} 10,20,50.") from None
        if n < 1:
            raise ValueError(f"{name}: every number of sampled trajectories must be >= 1, got {n} in {text!r}.")
        check_trajectory_budget(n, None, f"{name} {n}")
        out.append(n)
    return tuple(out)


BYTES_PER_STEP = 8  # the least one recorded step costs (one float64 / int64 action, nothing else)


def _memory_bytes() -> int:
    """The memory a run may take now: ``MemAvailable`` of ``/proc/meminfo`` (on a machine others share, the
    physical size overstates it), else the physical memory, else 1 TiB."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 2**40  # unknown: 1 TiB


def check_trajectory_budget(count: Any, horizon: Any, name: str, bytes_per_step: int = BYTES_PER_STEP) -> None:
    """Refuse a number of trajectories (times their horizon) that cannot fit this machine's memory even at
    ``bytes_per_step`` (default :data:`BYTES_PER_STEP`, the least any step costs; a data module passes what one
    step of its env records), before any work (else: an allocation error or a run that never ends).

    Example:
        >>> check_trajectory_budget(100, 50, "num_samples")
    """
    if count is None or isinstance(count, bool) or not isinstance(count, numbers.Integral):
        return
    steps = int(count) * (int(horizon) if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool) else 1)
    need, have = steps * int(bytes_per_step), _memory_bytes()
    if need > have:
        h = f" x horizon {int(horizon)}" if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool) else ""
        raise ValueError(f"{name}: {int(count)} trajectories{h} = {steps} steps need at least {need} bytes "
                         f"({int(bytes_per_step)} per step), more than the {have} bytes of memory this machine has free; use a smaller number.")


def check_reproduce_args(seeds: Any = 1, samples: Any = (1,), demos: Any = 1, seed: Any = 0) -> None:
    """Arguments of the reproductions: ``seeds >= 1`` runs, ``samples`` a non-empty list of positive
    integers, ``demos >= 1``, a base ``seed >= 0`` (an empty run would write an empty results.json)."""
    check_int(seeds, "seeds", minimum=1, maximum=MAX_SEEDS,
              fix=f"a reproduction runs every method once per seed: give 1 to {MAX_SEEDS:,} (e.g. --seeds 5).")
    check_int(demos, "demos", minimum=1, fix="RE-IRL needs at least one expert demonstration.")
    check_int(seed, "seed", minimum=0, maximum=_MAX_SEED, fix="seeds are in [0, 2**32 - 1].")
    if isinstance(samples, str):
        raise TypeError(f"samples must be a sequence of integers, got the string {samples!r}; use check_samples_list to parse it.")
    try:
        items = list(samples)
    except TypeError:
        raise TypeError(f"samples must be a sequence of positive integers, got {type(samples).__name__}.") from None
    if not items:
        raise ValueError("samples is empty: pass at least one number of sampled trajectories, e.g. (10, 20, 50).")
    for n in items:
        check_int(n, f"samples entry {n!r}", minimum=1)
