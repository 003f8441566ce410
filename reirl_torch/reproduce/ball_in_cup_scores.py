"""Search-free scores of a ball-in-a-cup reward, its EPIC distance to the true objective, and the verdict table.

- :func:`catch_auc`: under a reward, the rank of a held-out catch among near-misses: the share of the
  near-misses it scores above (ties count half), i.e. the AUC of "catch vs near-miss". No search under the
  reward is involved: the near-misses are a fixed set (:func:`near_misses`, the movements a reference search
  visited from the start that miss the cup), scored by every reward alike.
- :func:`trajectory_epic`: the EPIC distance (Gleave et al., ICLR 2021) of two rewards of whole movements
  on a declared coverage set of movements. Every movement starts from the same state and the true objective
  is not a sum of per-step rewards, so a movement is one transition from that start; the distance is then
  ``sqrt((1 - rho) / 2)`` of the Pearson correlation of the two rewards over the coverage
  (:func:`reirl_torch.reward_metrics.epic_from_canonical`): 0 for rewards equal up to a positive scale and a
  constant, 1 for opposite ones.
- :func:`verdict_rows` / :func:`markdown_verdict_table`: per condition, RE-IRL beside its controls (no fit,
  random theta, the true objective) with 95 % bootstrap intervals over seeds, the search check, the AUC, EPIC,
  the noise floor, and the verdict of :data:`reirl_torch.reward_verdict.VERDICT_RULE`.

Example:
    >>> catch_auc(torch.tensor([1.0]), [torch.tensor([0.0, 1.0, 2.0, 0.5])]).tolist()
    [0.625]
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from reirl_torch.reward_metrics import epic_from_canonical
from reirl_torch.reward_verdict import DOES_NOT_HOLD, VERDICT_RULE, bootstrap_interval, verdict

__all__ = ["catch_auc", "search_check", "near_misses", "trajectory_epic", "ROW_ORDER", "ROW_LABELS", "CONTROL_NAMES",
           "verdict_rows", "markdown_verdict_table"]

ROW_ORDER = ("reirl_auto", "reirl", "mean_difference", "random_theta", "true_objective")
ROW_LABELS = {"reirl_auto": "RE-IRL, held-out rule", "reirl": "RE-IRL, paper (Hoeffding eps, no l2)",
              "mean_difference": "control no_fit: f_hat - E_pi f", "random_theta": "control: random theta",
              "true_objective": "control: true objective"}
CONTROL_NAMES = {"mean_difference": "no_fit", "random_theta": "random_theta", "true_objective": "true"}
"""The reproduction's method names of the controls -> the names of :mod:`reirl_torch.controls` (the verdict's)."""


def catch_auc(catch_scores: torch.Tensor, miss_scores: Sequence[torch.Tensor]) -> torch.Tensor:
    """``[S]`` AUC of each start: ``P(score(catch) > score(miss)) + P(=) / 2`` over that start's near-misses.

    Args:
        catch_scores: ``[S]`` the reward of each start's held-out catch.
        miss_scores: per start, ``[M_s]`` the reward of its near-misses (NaN for a start without any).

    Example:
        >>> catch_auc(torch.tensor([0.0, 5.0]), [torch.tensor([1.0, -1.0]), torch.tensor([5.0])]).tolist()
        [0.5, 0.5]
    """
    c = torch.as_tensor(catch_scores, dtype=torch.float64).reshape(-1)
    if len(miss_scores) != c.shape[0]:
        raise ValueError(f"catch_auc: {c.shape[0]} catch scores but {len(miss_scores)} near-miss sets; "
                         "give one set per start.")
    out = torch.full_like(c, math.nan)
    for s, m in enumerate(miss_scores):
        m = torch.as_tensor(m, dtype=torch.float64).reshape(-1)
        if m.numel():
            out[s] = ((c[s] > m).double().mean() + 0.5 * (c[s] == m).double().mean())
    return out


def search_check(best_scores: torch.Tensor, positive_scores: Sequence[torch.Tensor],
                 caught: torch.Tensor) -> tuple[float | None, float | None]:
    """``(search_reaches, reward_misses)`` over the starts that have a positive (float64 throughout).

    ``search_reaches``: the share of those starts whose best movement scores at least the best positive (the
    held-out catch, or the catches a reference search found) under the same reward; ``reward_misses``: the
    share whose best movement misses the cup and still scores that high (the reward's own error). None
    where no start has a positive.

    Example:
        >>> search_check(torch.tensor([0.1, 2.0], dtype=torch.float64),
        ...              [torch.tensor([0.1], dtype=torch.float64), torch.tensor([3.0])], torch.tensor([False, True]))
        (0.5, 0.5)
    """
    has = torch.tensor([p.numel() > 0 for p in positive_scores], dtype=torch.bool)
    if not bool(has.any()):
        return None, None
    best_pos = torch.stack([torch.as_tensor(p, dtype=torch.float64).max() if p.numel() else
                            torch.tensor(math.inf, dtype=torch.float64) for p in positive_scores])
    reached = (torch.as_tensor(best_scores, dtype=torch.float64) >= best_pos)[has]
    missed = (~torch.as_tensor(caught, dtype=torch.bool))[has]
    return round(float(reached.double().mean()), 4), round(float((reached & missed).double().mean()), 4)


def near_misses(visited: dict[str, torch.Tensor], start_of: torch.Tensor, num_starts: int) -> list[torch.Tensor]:
    """Per start, the indices of the visited movements that miss the cup (the near-miss set of that start).

    Args:
        visited: the evaluations of the reference search's movements (``caught`` ``[M]`` at least).
        start_of: ``[M]`` the start each movement was searched from.
        num_starts: S.

    Example:
        >>> near_misses({"caught": torch.tensor([True, False, False])}, torch.tensor([0, 0, 1]), 2)
        [tensor([1]), tensor([2])]
    """
    miss = ~visited["caught"].bool()
    return [torch.nonzero(miss & (start_of == s)).flatten() for s in range(num_starts)]


def trajectory_epic(returns_a: torch.Tensor, returns_b: torch.Tensor) -> float:
    """EPIC distance of two rewards of whole movements over the same coverage set (see the module docstring).

    Example:
        >>> x = torch.tensor([0.0, 1.0, 3.0])
        >>> trajectory_epic(x, 2 * x + 1), trajectory_epic(x, -x)
        (0.0, 1.0)
    """
    a = torch.as_tensor(returns_a, dtype=torch.float64).reshape(-1)
    b = torch.as_tensor(returns_b, dtype=torch.float64).reshape(-1)
    if a.shape != b.shape or a.numel() < 2:
        raise ValueError(f"trajectory_epic: two returns per coverage movement are needed, got {tuple(a.shape)} "
                         f"and {tuple(b.shape)} (at least 2 movements).")
    return round(epic_from_canonical(a - a.mean(), b - b.mean()), 6)


def _by(records: list[dict], cond: str, method: str, metric: str, stream: int = 0) -> list[float]:
    out = []
    for r in sorted(records, key=lambda r: r["seed"]):
        if (r["condition"] == cond and r["method"] == method and r.get("stream", 0) == stream
                and r.get("status", "ok") == "ok" and r.get(metric) is not None and math.isfinite(float(r[metric]))):
            out.append(float(r[metric]))
    return out


def _interval(values: list[float]) -> str:
    if not values:
        return "-"
    m, lo, hi = bootstrap_interval(values)
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def verdict_rows(records: list[dict], cond: str, method: str = "reirl_auto") -> dict:
    """The verdict of :data:`~reirl_torch.reward_verdict.VERDICT_RULE` for ``method`` in condition ``cond``,
    on two declared scores per seed: the success rate of the search, and the search-free AUC.

    Returns:
        ``{"success": Verdict | None, "auc": Verdict | None}`` (None where the method has no result).
    """
    out: dict[str, object] = {}
    for metric in ("success_rate", "auc"):
        ms = _by(records, cond, method, metric)
        ctrl = {CONTROL_NAMES[c]: _by(records, cond, c, metric) for c in CONTROL_NAMES}
        ctrl = {k: v for k, v in ctrl.items() if v}
        epic_m = _by(records, cond, method, "epic")
        epic_c = {CONTROL_NAMES[c]: _by(records, cond, c, "epic") for c in ("mean_difference", "random_theta")}
        out["success" if metric == "success_rate" else "auc"] = (
            verdict(ms, ctrl, method_epic=epic_m or None, control_epic=epic_c if epic_m else None) if ms else None)
    return out


def markdown_verdict_table(records: list[dict], conditions: Sequence[str]) -> str:
    """One markdown table per condition: every row's success, search check, reward's own error, AUC and EPIC
    (mean [95 % bootstrap interval] over seeds), the noise floor of the rows searched twice, and the verdicts.

    Example:
        >>> recs = [{"condition": "slight", "method": m, "seed": s, "success_rate": x, "search_reaches": 1.0,
        ...          "reward_misses": 0.0, "auc": x, "epic": 1 - x, "rollouts": 10}
        ...         for s in range(3) for m, x in (("reirl_auto", 0.9), ("mean_difference", 0.5),
        ...                                         ("random_theta", 0.1), ("true_objective", 1.0))]
        >>> "holds" in markdown_verdict_table(recs, ["slight"])
        True
    """
    from reirl_torch.reproduce import harness

    header = ["reward", "success", "search reaches the catch", "reward prefers a miss", "AUC catch vs near-misses",
              "EPIC to true", "seeds", "noise floor |stream 0 - stream 1|"]
    parts = [f"Verdict rule (declared before the runs): {VERDICT_RULE} Scores: the success rate (and, apart, the "
             "search-free AUC) per seed; the no-fit controls here are no_fit and random_theta."]
    for cond in conditions:
        rows = []
        for m in ROW_ORDER:
            succ = _by(records, cond, m, "success_rate")
            failed = sum(1 for r in records if r["condition"] == cond and r["method"] == m
                         and r.get("status", "ok") != "ok" and r.get("stream", 0) == 0)
            if not succ and not failed:
                continue
            rep = {r["seed"]: r["success_rate"] for r in records if r["condition"] == cond and r["method"] == m
                   and r.get("stream", 0) == 1 and r.get("success_rate") is not None}
            base = {r["seed"]: r["success_rate"] for r in records if r["condition"] == cond and r["method"] == m
                    and r.get("stream", 0) == 0 and r.get("success_rate") is not None}
            diffs = [abs(base[s] - rep[s]) for s in rep if s in base]
            floor = f"{sum(diffs) / len(diffs):.3f} (max {max(diffs):.3f})" if diffs else "-"
            rows.append([ROW_LABELS.get(m, m), _interval(succ) if succ else f"**failed fit** ({failed})",
                         _interval(_by(records, cond, m, "search_reaches")),
                         _interval(_by(records, cond, m, "reward_misses")), _interval(_by(records, cond, m, "auc")),
                         _interval(_by(records, cond, m, "epic")), str(len(succ)), floor])
        v = verdict_rows(records, cond)
        lines = []
        for what, label in (("success", "success"), ("auc", "AUC")):
            vd = v.get(what)
            if vd is None:
                lines.append(f"- verdict ({label}): {DOES_NOT_HOLD} (RE-IRL has no {label} here: a failed fit, or no "
                             "positive to rank)")
                continue
            lines.append(f"- verdict ({label}): **{vd.outcome}** (RE-IRL {vd.method[0]:.2f} [{vd.method[1]:.2f}, "
                         f"{vd.method[2]:.2f}] against the best no-fit control {vd.best_control} "
                         + (f"{vd.controls[vd.best_control][0]:.2f} [{vd.controls[vd.best_control][1]:.2f}, "
                            f"{vd.controls[vd.best_control][2]:.2f}]" if vd.best_control else "-")
                         + f"; intervals separate: {vd.intervals_separate}; EPIC below the controls': "
                         f"{vd.epic_below_controls})")
        parts.append("\n".join([f"**Condition `{cond}`**", "", *harness.markdown_table(header, rows), "", *lines]))
    return "\n\n".join(parts)
