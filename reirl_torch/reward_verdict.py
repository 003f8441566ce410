"""Does a learned reward rank behaviours as the true one does, and does RE-IRL beat its no-fit controls?

* :func:`spearman`: Spearman's rank correlation (ties get their average rank), e.g. between the returns of a
  fixed behaviour library under a learned reward and under the true reward (:func:`policy_ranking_correlation`).
* :func:`bootstrap_interval`: a percentile bootstrap interval of a mean (``scipy.stats.bootstrap``).
* :func:`verdict`: the declared rule :data:`VERDICT_RULE`, applied to per-seed scores, returning
  :class:`Verdict` ("holds" / "does not hold", with the numbers it read).

The rule is declared here, in code, before any run, and every table that prints a verdict states it.

Example:
    >>> v = verdict([1.0, 0.98, 0.99], {"no_fit": [0.5, 0.52, 0.49], "random_theta": [0.1, 0.0, 0.2]})
    >>> v.outcome, v.best_control
    ('holds', 'no_fit')
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from reirl_torch.errors import UserError

__all__ = ["spearman", "policy_ranking_correlation", "bootstrap_interval", "Verdict", "verdict", "VERDICT_RULE",
           "CONFIDENCE", "BOOTSTRAP_RESAMPLES", "NO_FIT_CONTROLS", "HOLDS", "DOES_NOT_HOLD", "TIE_TOLERANCE"]

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 10_000
NO_FIT_CONTROLS = ("no_fit", "survival", "progress", "random_theta")
"""The controls a fit must beat (the true reward is the ceiling, not a control to beat)."""
HOLDS, DOES_NOT_HOLD = "holds", "does not hold"
VERDICT_RULE = (
    "RE-IRL recovers the task's reward when, over at least 2 seeds per row, the 95 % bootstrap interval (percentile, "
    "over seeds) of its score lies "
    "entirely above that of the best no-fit control (the one of highest mean among no_fit, survival, progress, "
    "random_theta), and, where an EPIC distance to the true reward is measured, its mean EPIC is below every "
    "no-fit control's; otherwise the claim does not hold."
)
"""The declared verdict rule (stated in every table that prints a verdict)."""
TIE_TOLERANCE = 1e-6
"""Intervals closer than this (relative to the scores' size, at least 1) tie. Added after the first racetrack run,
where RE-IRL's and no_fit's planned policies differ in a few states and their exact returns by 5e-8 of 41.64 on
every seed (zero-width intervals): compared bit for bit, the rule said "holds" on a difference of 1.3e-9."""


def _values(x: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(list(x) if not isinstance(x, np.ndarray) else x, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise UserError(f"{name} is empty: give at least one score per seed.")
    if not np.isfinite(v).all():
        raise UserError(f"{name} has non-finite values {v[~np.isfinite(v)].tolist()}: a failed fit is not a score; "
                        "leave it out and report it as failed.")
    return v


def _ranks(v: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return rankdata(v, method="average")


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rho of two score lists (ties: average ranks); NaN when either is constant.

    Example:
        >>> spearman([1, 2, 3, 4], [10, 20, 30, 40]), spearman([1, 2, 3], [3, 2, 1])
        (1.0, -1.0)
    """
    a, b = _values(x, "x"), _values(y, "y")
    if a.shape != b.shape:
        raise UserError(f"spearman: x has {a.size} scores and y {b.size}; give one score per behaviour in each.")
    if a.size < 2:
        raise UserError("spearman: a rank correlation needs at least 2 behaviours.")
    ra, rb = _ranks(a), _ranks(b)
    da, db = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((da * da).sum() * (db * db).sum()))
    return float("nan") if den == 0 else float((da * db).sum() / den)


def policy_ranking_correlation(returns_learned: Mapping[str, float], returns_true: Mapping[str, float]) -> float:
    """Spearman's rho between a behaviour library's returns under a learned reward and under the true reward,
    matched by behaviour name.

    Example:
        >>> policy_ranking_correlation({"expert": 3.0, "random": 0.0, "zero": 1.0},
        ...                            {"expert": 10.0, "random": -1.0, "zero": 0.0})
        1.0
    """
    missing = sorted(set(returns_learned) ^ set(returns_true))
    if missing:
        raise UserError(f"policy_ranking_correlation: behaviours {missing} have a return under only one of the two "
                        "rewards; evaluate every behaviour under both.")
    names = sorted(returns_true)
    return spearman([returns_learned[n] for n in names], [returns_true[n] for n in names])


def bootstrap_interval(values: Sequence[float], confidence: float = CONFIDENCE, *, seed: int = 0,
                       n_resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float, float]:
    """``(mean, low, high)``: the percentile bootstrap interval of the mean (``scipy.stats.bootstrap``, seeded).

    One value gives the degenerate interval ``(v, v, v)``; equal values give a zero-width interval.

    Example:
        >>> bootstrap_interval([1.0, 1.0, 1.0])
        (1.0, 1.0, 1.0)
    """
    v = _values(values, "values")
    if not 0.0 < confidence < 1.0:
        raise UserError(f"confidence must be in (0, 1), got {confidence}.")
    mean = float(v.mean())
    if v.size == 1 or float(v.max() - v.min()) == 0.0:
        return mean, mean, mean
    from scipy.stats import bootstrap

    res = bootstrap((v,), np.mean, confidence_level=confidence, n_resamples=n_resamples, method="percentile",
                    random_state=np.random.default_rng(seed), vectorized=True)
    return mean, float(res.confidence_interval.low), float(res.confidence_interval.high)


@dataclass
class Verdict:
    """The outcome of :func:`verdict`: ``outcome`` is :data:`HOLDS` or :data:`DOES_NOT_HOLD`.

    Attributes:
        outcome: "holds" / "does not hold".
        method: (mean, low, high) of the method's score; controls: the same per control.
        best_control: the no-fit control of highest mean score (None without one).
        intervals_separate: the method's interval lies entirely above the best control's.
        epic: mean EPIC per row (method under ``"method"``) when given; epic_below_controls: the method's
            mean EPIC is below every no-fit control's (None when not measured).
        rule: :data:`VERDICT_RULE`.
    """

    outcome: str
    method: tuple[float, float, float]
    controls: dict[str, tuple[float, float, float]]
    best_control: str | None
    intervals_separate: bool
    epic: dict[str, float] = field(default_factory=dict)
    epic_below_controls: bool | None = None
    rule: str = VERDICT_RULE

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def verdict(method_scores: Sequence[float], control_scores: Mapping[str, Sequence[float]], *,
            method_epic: Sequence[float] | None = None, control_epic: Mapping[str, Sequence[float]] | None = None,
            higher_is_better: bool = True, confidence: float = CONFIDENCE, seed: int = 0) -> Verdict:
    """Apply :data:`VERDICT_RULE` to per-seed scores (e.g. the share of the expert's return).

    Args:
        method_scores: the fit's score per seed.
        control_scores: per control name, its score per seed; only :data:`NO_FIT_CONTROLS` count (``"true"``
            and other rows are reported, not beaten).
        method_epic, control_epic: EPIC distances to the true reward per seed (optional; NaN entries, an
            undefined distance, are left out of the means).
        higher_is_better: the score's direction.

    Example:
        >>> verdict([0.5, 0.6], {"no_fit": [0.55, 0.58]}).outcome
        'does not hold'
    """
    sign = 1.0 if higher_is_better else -1.0
    m = bootstrap_interval(method_scores, confidence, seed=seed)
    ctrl = {k: bootstrap_interval(v, confidence, seed=seed) for k, v in control_scores.items()}
    rivals = {k: v for k, v in ctrl.items() if k in NO_FIT_CONTROLS}
    best = max(rivals, key=lambda k: sign * rivals[k][0]) if rivals else None
    if best is None:
        separate = False
    else:  # "entirely above": by more than TIE_TOLERANCE of the scores' size (see there)
        b = rivals[best]
        gap = (m[1] - b[2]) if higher_is_better else (b[1] - m[2])
        separate = gap > TIE_TOLERANCE * max(1.0, abs(b[2]), abs(m[1]))
    epic: dict[str, float] = {}
    below = None
    if method_epic is not None and control_epic is not None:
        def _mean(xs: Sequence[float]) -> float:
            ok = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
            return float(np.mean(ok)) if ok else float("nan")

        epic["method"] = _mean(method_epic)
        epic.update({k: _mean(v) for k, v in control_epic.items()})
        rival_epic = [epic[k] for k in control_epic if k in NO_FIT_CONTROLS and math.isfinite(epic[k])]
        below = math.isfinite(epic["method"]) and all(epic["method"] < e for e in rival_epic)
    enough = len(list(method_scores)) >= 2 and best is not None and len(list(control_scores[best])) >= 2
    ok = separate and enough and (below is None or below)
    return Verdict(HOLDS if ok else DOES_NOT_HOLD, m, ctrl, best, bool(separate), epic, below)
