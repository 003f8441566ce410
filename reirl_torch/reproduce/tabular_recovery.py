"""Figure 2's rewards measured apart from the planner: the exact EPIC distance to the true reward, the no-fit
controls beside RE-IRL, and the declared verdict.

Declared before any run (2026-12-25), with the reasons:

* **Controls** (rows of the figure, same demonstrations, samples, features, planner and evaluation as RE-IRL):
  ``no_fit`` (theta = f_hat - E_U f over the learner's features, the same N uniform samples; the limit of the
  l2 fit as l2 grows, up to scale, which the planner ignores) and ``random_theta`` (a unit-norm Gaussian theta
  seeded by the run alone). ``true`` is the ``expert`` reference row: the exact planner under the true reward
  is the expert. ``survival`` and ``progress`` do not apply (fixed horizon, no locomotion).
* **EPIC** (:data:`EPIC_COVERAGE`): exact (:func:`reirl_torch.reward_metrics.epic_distance_tabular`) over the
  model's states and actions, with D = uniform over (s, a) times the model's dynamics for s'', D_S and D_A
  uniform, gamma the model's; a learned theta over the learner's features is the reward
  ``theta . f`` of :class:`~reirl_torch.reward_metrics.LinearTabularRewards` (its off-support rule declared there).
* **Score and verdict**: the share of the expert's exact expected return ``J / J_expert`` per seed; the
  verdict of :data:`reirl_torch.reward_verdict.VERDICT_RULE` compares the ``reirl`` row (the figure's declared
  settings) with the best no-fit control at each N, and the task's verdict is the one at the largest N of the run
  (where the samples inform the fit most).

Example:
    >>> from reirl_torch.envs import make_gridworld_model
    >>> m = make_gridworld_model(size=5)
    >>> round(EpicScorer(m, m.feature_table)(m.true_theta), 6)
    0.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch

from reirl_torch.reproduce import harness

__all__ = ["CONTROL_METHODS", "EPIC_COVERAGE", "EpicScorer", "verdict_rows", "verdict_block"]

CONTROL_METHODS = ("no_fit", "random_theta")
EPIC_COVERAGE = "D = uniform over (s, a) x the model's dynamics; D_S, D_A uniform; gamma = the model's"


class EpicScorer:
    """Exact EPIC distance to the true reward of ``theta . f`` over a learner's ``feature_table`` (rows indexed
    like ``model.feature_table``), on :data:`EPIC_COVERAGE`; the coverage and the true reward's canonical form are
    computed once."""

    def __init__(self, model: Any, feature_table: torch.Tensor) -> None:
        from reirl_torch.reward_metrics import LinearTabularRewards, canonicalize_tabular, tabular_coverage

        self.coverage = tabular_coverage(model)
        self.rewards = LinearTabularRewards(model, feature_table)
        truth = LinearTabularRewards(model)(model.true_theta)
        self.c_true = canonicalize_tabular(truth, self.coverage)

    def __call__(self, theta: torch.Tensor) -> float:
        from reirl_torch.reward_metrics import canonicalize_tabular, epic_from_canonical

        theta = torch.as_tensor(theta, dtype=torch.float64).reshape(-1)
        if not torch.isfinite(theta).all():
            return float("nan")
        return epic_from_canonical(canonicalize_tabular(self.rewards(theta), self.coverage), self.c_true,
                                   self.coverage.weight)


def _shares(records: list[dict], method: str, n: int) -> tuple[list[float], list[float]]:
    expert = {r["seed"]: r["expected_return"] for r in records if r["method"] == "expert"}
    rs = sorted((r for r in records if r["method"] == method and r.get("num_samples") == n
                 and r.get("status", "ok") == "ok" and expert.get(r["seed"])), key=lambda r: r["seed"])
    return ([r["expected_return"] / expert[r["seed"]] for r in rs],
            [r["epic_to_true"] for r in rs if r.get("epic_to_true") is not None])


def verdict_rows(records: list[dict]) -> list[tuple[int, Any]]:
    """``[(N, Verdict)]`` of the ``reirl`` row against the no-fit controls at each N both have."""
    from reirl_torch.reward_verdict import verdict

    ns = sorted({r["num_samples"] for r in records if r["method"] == "reirl" and r.get("num_samples") is not None})
    out = []
    for n in ns:
        score, epic = _shares(records, "reirl", n)
        ctrl = {c: _shares(records, c, n) for c in CONTROL_METHODS}
        ctrl = {c: v for c, v in ctrl.items() if v[0]}
        if not score or not ctrl:
            continue
        kw = {}
        if epic and all(v[1] for v in ctrl.values()):
            kw = {"method_epic": epic, "control_epic": {c: v[1] for c, v in ctrl.items()}}
        out.append((n, verdict(score, {c: v[0] for c, v in ctrl.items()}, **kw)))
    return out


def _cell(v: Sequence[float]) -> str:
    return f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"


def _epic(v: Any, key: str) -> str:
    e = v.epic.get(key)
    return "-" if e is None or not math.isfinite(e) else f"{e:.3f}"


def verdict_block(records: list[dict], env_name: str) -> str:
    """Markdown: per N, RE-IRL's and each control's share of the expert's return (mean [95 % bootstrap interval]
    over seeds), their mean EPIC to the true reward, and the verdict; then the task's verdict (largest N)."""
    from reirl_torch.reward_verdict import VERDICT_RULE

    rows = verdict_rows(records)
    if not rows:
        return ""
    head = ["N", "RE-IRL J/J*", *[f"{c} J/J*" for c in CONTROL_METHODS], "EPIC RE-IRL",
            *[f"EPIC {c}" for c in CONTROL_METHODS], "verdict"]
    body = []
    for n, v in rows:
        body.append([n, _cell(v.method), *[_cell(v.controls[c]) if c in v.controls else "-" for c in CONTROL_METHODS],
                     _epic(v, "method"), *[_epic(v, c) for c in CONTROL_METHODS], v.outcome])
    n_max, v_max = rows[-1]
    return "\n".join([
        f"**RE-IRL against the no-fit controls ({env_name})**: share of the expert's exact expected return "
        f"(mean [95 % bootstrap interval] over seeds), EPIC distance to the true reward (exact; {EPIC_COVERAGE}); "
        "the true-reward control is the expert row (EPIC 0).", "",
        f"Verdict rule (declared before the runs): {VERDICT_RULE}", "",
        *harness.markdown_table(head, body), "",
        f"Task verdict (at the largest N = {n_max}): **{v_max.outcome}** (best no-fit control {v_max.best_control}; "
        f"intervals separate: {v_max.intervals_separate}; EPIC below every control: {v_max.epic_below_controls}).",
    ])
