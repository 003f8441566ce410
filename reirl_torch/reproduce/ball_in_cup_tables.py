"""The tables and figures of the ball-in-a-cup reproduction: each cell's mean, std and 95 % t-interval over
run seeds with the pooled success rate (:func:`summarize`), the console and markdown tables, Figure 4 and
the learned weights.

Example:
    >>> summarize([])
    {}
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from reirl_torch.reproduce import harness
from reirl_torch.reproduce.ball_in_cup_protocol import CONTROLS, METHODS, OPTIONAL, REGIMES

__all__ = ["summarize", "format_table", "markdown_tables", "plot_figure4", "plot_weights"]


def _t95(n: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, n - 1)) if n > 1 else math.nan


def _cell(record: dict) -> tuple:
    """A record's table cell: (regime, method, N)."""
    return record.get("regime"), record["method"], None if record["num_samples"] is None else int(record["num_samples"])


def summarize(records: list[dict], metric: str = "success_rate") -> dict[tuple, dict]:
    """``{(regime, method, N): {"mean", "std", "ci95", "runs", "failed", "fits", "pooled"}}`` of ``metric``.

    Over the records that are results (``status == "ok"``): mean and std (ddof 1) over run seeds
    (:func:`reirl_torch.reproduce.harness.group_stats`), the half-width of the 95 % t-interval of the mean
    over seeds, and for the success rate the pooled ``successes / starts``. ``failed`` counts the failed
    fits of the group, ``fits`` all of its records.

    Example:
        >>> recs = [{"method": "reirl", "num_samples": 100, "seed": s, "regime": "hard", "success_rate": x,
        ...          "successes": int(2 * x), "starts": 2} for s, x in enumerate((0.5, 1.0))]
        >>> s = summarize(recs)[("hard", "reirl", 100)]
        >>> s["mean"], round(s["std"], 4), s["runs"], s["pooled"]
        (0.75, 0.3536, 2, (3, 4))
    """
    stats = harness.group_stats(records, _cell, lambda r: None if r.get(metric) is None else float(r[metric]))
    groups: dict[tuple, dict] = {}
    for r in records:
        g = groups.setdefault(_cell(r), {"failed": 0, "fits": 0, "succ": 0, "starts": 0})
        g["fits"] += 1
        if not harness.is_result(r):
            g["failed"] += 1
        elif metric == "success_rate" and r.get(metric) is not None and r.get("successes") is not None:
            g["succ"] += int(r["successes"])
            g["starts"] += int(r["starts"])
    order = list(METHODS + CONTROLS + OPTIONAL)
    reg_order = list(REGIMES)
    out = {}
    for key in sorted(groups, key=lambda k: (reg_order.index(k[0]) if k[0] in reg_order else 99,
                                             order.index(k[1]) if k[1] in order else 99, k[2] or 0)):
        g = groups[key]
        mean, sd, n = stats.get(key, (math.nan, 0.0, 0))
        out[key] = {"mean": mean, "std": sd, "ci95": _t95(n) * sd / math.sqrt(n) if n > 1 else math.nan, "runs": n,
                    "failed": g["failed"], "fits": g["fits"],
                    "pooled": (g["succ"], g["starts"]) if g["starts"] else None}
    return out


def format_table(records: list[dict]) -> str:
    """Plain-text summary per regime: one row per (method, N): success mean +- std over seeds [95 % CI],
    pooled successes, search check, failed fits, mean rollouts to learn, Spearman with the true objective.

    Example:
        >>> recs = [{"method": "reirl", "num_samples": 100, "seed": s, "regime": "hard", "success_rate": 0.5,
        ...          "successes": 1, "starts": 2, "search_reaches": 1.0, "spearman": 0.4, "rollouts": 100,
        ...          "sample_success": 0.01} for s in range(2)]
        >>> print(format_table(recs).splitlines()[-1])
        reirl              100   0.500 +- 0.000 [+-0.000]        2/4      1.00        -       100   +0.40
    """
    succ, reach, spear, ro = (summarize(records, m) for m in ("success_rate", "search_reaches", "spearman", "rollouts"))
    head = (f"{'method':16s} {'N':>5s}   {'success (seeds) [95% CI]':26s} {'pooled':>8s} {'reaches':>9s} "
            f"{'failed':>8s} {'rollouts':>9s} {'Spearman':>7s}")
    lines = []
    for regime in dict.fromkeys(k[0] for k in succ):
        norm = next((r.get("perturbation_norm") for r in records if r.get("regime") == regime), None)
        lines += [f"Figure 4 (ball-in-a-cup), regime {regime!s} (perturbation norm {norm}); "
                  "N = sampled trajectories (MMP: policy-search rollouts per round)", head, "-" * len(head)]
        for key, s in succ.items():
            if key[0] != regime:
                continue
            n = "-" if key[2] is None else str(key[2])
            if s["runs"]:
                ci = f"[+-{s['ci95']:.3f}]" if s["runs"] > 1 else "[-]"
                cell = f"{s['mean']:.3f} +- {s['std']:.3f} {ci}"
                pooled = f"{s['pooled'][0]}/{s['pooled'][1]}" if s["pooled"] else "-"
                rr = reach.get(key)
                rch = f"{rr['mean']:.2f}" if rr and rr["runs"] else "-"
            else:
                cell, pooled, rch = "failed", "-", "-"
            failed = f"{s['failed']}/{s['fits']}" if s["failed"] else "-"
            rv, sp = ro.get(key), spear.get(key)
            rol = f"{rv['mean']:.0f}" if rv and rv["runs"] else "-"
            spc = f"{sp['mean']:+.2f}" if sp and sp["runs"] else "-"
            lines.append(f"{key[1]:16s} {n:>5s}   {cell:26s} {pooled:>8s} {rch:>9s} {failed:>8s} {rol:>9s} {spc:>7s}")
        lines.append("")
    return "\n".join(lines).rstrip()


_ROW_LABELS = {"reirl": "RE-IRL, paper (Hoeffding eps, no l2)", "reirl_auto": "RE-IRL, held-out rule",
               "mmp": "MMP (model-free, cutting planes)", "mean_difference": "control: f_hat - E_pi f (no fit)",
               "random_theta": "control: random theta", "true_objective": "control: true objective",
               "in_cup_only": "control: in-cup indicator only"}


def markdown_tables(records: list[dict]) -> str:
    """The table of :func:`format_table` as markdown, one table per regime (``table.md``, docs/ball_in_cup.md):
    success mean +- std over seeds with the 95 % t-interval of the mean (clipped to [0, 1]), pooled
    successes, the search check, failed fits, mean rollouts to learn and Spearman with the true objective.

    Example:
        >>> recs = [{"method": "reirl", "num_samples": 100, "seed": s, "regime": "hard", "success_rate": 0.5,
        ...          "successes": 1, "starts": 2, "search_reaches": 1.0, "spearman": 0.4, "rollouts": 100}
        ...         for s in range(2)]
        >>> print(markdown_tables(recs).splitlines()[-1])
        | RE-IRL, paper (Hoeffding eps, no l2) | 100 | 0.50 +- 0.00 [0.50, 0.50] | 2/4 | 1.00 | - | 0 | 100 | +0.40 |
    """
    succ, reach, spear, ro = (summarize(records, m) for m in ("success_rate", "search_reaches", "spearman", "rollouts"))
    miss = summarize(records, "reward_misses")
    header = ["method", "N", "success, mean +- std over seeds [95 % CI]", "pooled", "search reaches the catch",
              "reward prefers a miss", "failed fits", "rollouts to learn", "Spearman"]
    parts = []
    for regime in dict.fromkeys(k[0] for k in succ):
        norm = next((r.get("perturbation_norm") for r in records if r.get("regime") == regime), None)
        rows = []
        for key, s in succ.items():
            if key[0] != regime:
                continue
            if s["runs"]:
                ci = (f" [{max(0.0, s['mean'] - s['ci95']):.2f}, {min(1.0, s['mean'] + s['ci95']):.2f}]"
                      if s["runs"] > 1 else "")
                cell = f"{s['mean']:.2f} +- {s['std']:.2f}{ci}"
                pooled = f"{s['pooled'][0]}/{s['pooled'][1]}" if s["pooled"] else "-"
                rch = f"{reach[key]['mean']:.2f}" if reach.get(key) and reach[key]["runs"] else "-"
                rol = f"{ro[key]['mean']:.0f}" if ro.get(key) and ro[key]["runs"] else "-"
                spc = f"{spear[key]['mean']:+.2f}" if spear.get(key) and spear[key]["runs"] else "-"
                rms = f"{miss[key]['mean']:.2f}" if miss.get(key) and miss[key]["runs"] else "-"
            else:
                cell, pooled, rch, rms, rol, spc = "**failed fit**", "-", "-", "-", "-", "-"
            failed = f"{s['failed']}/{s['fits']}" if s["failed"] else "0"
            rows.append([_ROW_LABELS.get(key[1], key[1]), "-" if key[2] is None else key[2], cell, pooled, rch,
                         rms, failed, rol, spc])
        parts.append("\n".join([f"**Regime `{regime}`** (perturbation norm {norm})", "",
                                *harness.markdown_table(header, rows)]))
    return "\n\n".join(parts)


_LABELS = {"reirl": "RE IRL (Hoeffding eps, paper)", "reirl_auto": "RE IRL (held-out rule)",
           "mmp": "MMP (model-free)", "mean_difference": "f_hat - E_pi f (no fit)"}
_STYLES = {"reirl": "o-", "reirl_auto": "P-", "mmp": "s-", "mean_difference": "d--"}


def plot_figure4(records: list[dict], path: str | Path) -> None:
    """Figure 4: success vs. N and vs. rollouts used to learn (log x), per regime; mean and 95 % CI over
    seeds; controls as horizontal lines; failed fits marked at the bottom."""
    stats = summarize(records)
    rollouts = summarize(records, "rollouts")
    regimes = list(dict.fromkeys(k[0] for k in stats)) or [None]
    with harness.figure(path, 2 * len(regimes), panel_size=(5.5, 3.8), dpi=110, rows=len(regimes)) as (fig, flat):
        axes = [flat[2 * i : 2 * i + 2] for i in range(len(regimes))]
        for row, regime in zip(axes, regimes):
            for col, ax in enumerate(row):
                xs = []
                for m in METHODS + ("mean_difference",):
                    pts = []
                    for (rg, mm, n), s in stats.items():
                        if rg != regime or mm != m or n is None:
                            continue
                        x = n if col == 0 else (rollouts[(rg, mm, n)]["mean"] if rollouts[(rg, mm, n)]["runs"] else None)
                        if s["runs"] and x is not None:
                            pts.append((x, s["mean"], 0.0 if math.isnan(s["ci95"]) else s["ci95"]))
                        elif s["failed"]:
                            ax.plot([n if col == 0 else n], [-0.03], "x", color="gray")
                    xs += [p[0] for p in pts]
                    if pts:
                        pts.sort()
                        x, mu, ci = zip(*pts)
                        ax.errorbar(x, mu, yerr=ci, fmt=_STYLES[m], capsize=3, label=_LABELS[m])
                xs = sorted(xs) or [1.0, 10.0]
                for m, st in (("true_objective", "k:"), ("random_theta", "r--"), ("in_cup_only", "g-.")):
                    s = stats.get((regime, m, None))
                    if s is not None and s["runs"]:
                        ax.plot([xs[0], xs[-1]], [s["mean"]] * 2, st, label=f"{m}: {s['mean']:.2f}")
                ax.set_xscale("log")
                ax.set_ylim(-0.06, 1.05)
                ax.set_xlabel("sampled trajectories N (MMP: rollouts per round)" if col == 0
                              else "rollouts used to learn (RE IRL: N; MMP: all rounds)")
                ax.set_ylabel("success rate")
                ax.set_title(f"regime {regime}: success vs " + ("N" if col == 0 else "total rollouts"), fontsize=9)
                ax.grid(alpha=0.3)
                ax.legend(loc="best", fontsize=6)
        fig.suptitle("Ball-in-a-cup (Figure 4), mean and 95 % CI over seeds (x at the bottom: failed fits)", fontsize=10)


def plot_weights(records: list[dict], path: str | Path, num_samples: int | None = None) -> None:
    """Learned time-localized weights of ``in_cup`` and ``distance`` (ball-rim) over the time bases at
    ``num_samples`` (default: the largest N), RE-IRL (held-out rule) next to MMP and the mean difference;
    mean +- std over runs (one regime's records: the weights do not depend on it)."""
    recs = [r for r in records if r.get("regime") in (None, next(iter(REGIMES)))] or records
    have = sorted({r["num_samples"] for r in recs if r["method"] in METHODS and "key_weights" in r})
    if not have:
        return
    num_samples = have[-1] if num_samples is None else num_samples
    with harness.figure(path, 2, panel_size=(4.5, 3.6), dpi=110) as (_, axes):
        for ax, feat in zip(axes, ("in_cup", "distance")):
            for m in ("reirl_auto", "mmp", "mean_difference"):
                w = [r["key_weights"][feat] for r in recs if r["method"] == m and r["num_samples"] == num_samples
                     and "key_weights" in r and r.get("status", "ok") == "ok"]
                if not w:
                    continue
                t = torch.tensor(w, dtype=torch.float64)
                t = t / t.abs().max(1, keepdim=True).values.clamp(min=1e-12)  # scale-free: the search ranks only
                x = torch.arange(t.shape[1]) + 1
                ax.errorbar(x.tolist(), t.mean(0).tolist(), yerr=t.std(0, unbiased=False).tolist(), fmt=_STYLES[m],
                            capsize=2, label=f"{_LABELS[m]} ({len(w)} runs)")
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_title(f"theta of '{feat}' (N = {num_samples}), scaled to max |.| = 1", fontsize=9)
            ax.set_xlabel("time basis (centres 0 ... 2 s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
