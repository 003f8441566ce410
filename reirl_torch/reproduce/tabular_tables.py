"""Figure 2's tables and plots: per (method, N) summaries, the text and markdown tables, the figure.

The recovery block (RE-IRL against the no-fit controls, EPIC, the verdict) comes from
:mod:`reirl_torch.reproduce.tabular_recovery`.

Example:
    >>> summarize([{"method": "expert", "seed": 0, "num_samples": None, "num_demos": 10, "reward_per_step": 1.0}])
    {('expert', None): (1.0, 0.0, 1)}
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import torch

from reirl_torch.reproduce import harness
from reirl_torch.reproduce.tabular_recovery import CONTROL_METHODS, verdict_block

__all__ = ["METHODS", "IRL_METHODS", "FAILED", "REFERENCES", "METRICS", "failed_counts", "summarize", "format_table",
           "plot_figure", "markdown_tables", "TITLES", "YLABELS", "STYLE", "LABELS"]

METHODS = ("reirl", "reirl_auto", "maxent", "mmp", "mmp_sarsa", "knn", *CONTROL_METHODS)
"""``reirl``: the figure's declared settings (:data:`FIGURE2_REIRL`); ``reirl_auto``: the same fit with ``l2``
(and the epsilon scale, when ``hoeffding_delta`` is set) chosen by the held-out rule
(``fit_reirl(regularization="auto")``, :mod:`reirl_torch.selection`), declared before any run; ``no_fit`` and
``random_theta``: the no-fit controls (:mod:`reirl_torch.reproduce.tabular_recovery`), planned and evaluated as
the IRL rows."""
IRL_METHODS = ("reirl", "reirl_auto", "maxent", "mmp", *CONTROL_METHODS)
FAILED = "failed"
"""Table cell of a (method, N) whose every fit failed (unbounded, unattained or unconverged: not a result)."""
REFERENCES = ("expert", "random")
METRICS = ("expected_return", "reward_per_step", "steps_to_goal", "offtrack_rate")

def _x(rec: dict) -> int | None:
    return rec["num_demos"] if rec["method"] == "knn" else rec["num_samples"]


def failed_counts(records: list[dict]) -> dict[tuple[str, int | None], tuple[int, int]]:
    """``{(method, x): (failed fits, all fits)}``: a record whose ``status`` is not ``"ok"`` is a failed fit."""
    out: dict[tuple[str, int | None], list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        k = (r["method"], None if r["method"] in REFERENCES else _x(r))
        out[k][1] += 1
        out[k][0] += int(r.get("status", "ok") != "ok")
    return {k: (v[0], v[1]) for k, v in out.items()}


def summarize(records: list[dict], metric: str = "reward_per_step") -> dict[tuple[str, int | None], tuple[float, float, int]]:
    """``{(method, x): (mean, std, n_seeds)}`` of ``metric`` (x = num_samples, or num_demos for k-NN) over
    the fits that are results: failed fits (``status != "ok"``) are left out (see :func:`failed_counts`)."""
    return harness.group_stats(records, lambda r: (r["method"], None if r["method"] in REFERENCES else _x(r)),
                               lambda r: r.get(metric))


def _metrics_for(env_name: str) -> tuple[str, ...]:
    return METRICS if env_name.startswith("racetrack") else ("expected_return", "reward_per_step")


def format_table(records: list[dict], env_name: str) -> str:
    """Plain-text table: one row per (method, x), mean +- std over seeds of the share of the expert's expected
    return (the README's headline: J / J_expert per seed) and of each metric."""
    expert = {r["seed"]: r["expected_return"] for r in records if r["method"] == "expert"}
    share = [dict(r, share_of_expert=r["expected_return"] / expert[r["seed"]]) for r in records
             if r.get("expected_return") is not None and expert.get(r["seed"])]
    metrics = (("share_of_expert",) if share else ()) + tuple(_metrics_for(env_name))
    sums = {m: summarize(share if m == "share_of_expert" else records, m) for m in metrics}
    failed = failed_counts(records)
    order = list(REFERENCES) + list(METHODS)
    keys_ = sorted(set(sums["reward_per_step"]) | {k for k, v in failed.items() if v[0]}, key=lambda k: (
        order.index(k[0]) if k[0] in order else len(order), -1 if k[1] is None else k[1]))
    head = f"{'method':12s} {'x':>6s} " + " ".join(f"{m:>22s}" for m in metrics) + "  seeds  failed"
    lines = [f"Figure 2 ({env_name}); x = sampled trajectories (k-NN: demonstrations)", head, "-" * len(head)]
    for k in keys_:
        cells = []
        for m in metrics:
            v = sums[m].get(k)
            cells.append(f"{v[0]:>11.4f} +- {v[1]:<7.4f}" if v else f"{'-':>22s}")
            if not v and failed.get(k, (0, 0))[0]:
                cells[-1] = f"{FAILED:>22s}"
        x = "-" if k[1] is None else str(k[1])
        n_ok = sums["reward_per_step"][k][2] if k in sums["reward_per_step"] else 0
        f = failed.get(k, (0, 0))
        lines.append(f"{k[0]:12s} {x:>6s} " + " ".join(cells) + f"  {n_ok:5d}  {f[0]}/{f[1]}")
    block = verdict_block(records, env_name)
    return "\n".join(lines) + ("\n\n" + block if block else "")


TITLES = {"expected_return": "expected return d0 . V^pi (exact)", "reward_per_step": "average reward per step",
          "steps_to_goal": "steps to reach the finish", "offtrack_rate": "off-track frequency"}
YLABELS = {"expected_return": "J = d0 . V^pi (true reward, gamma 0.99)", "reward_per_step": "reward / step",
           "steps_to_goal": "steps (horizon if never)", "offtrack_rate": "off-track steps / steps"}
STYLE = {  # color, marker, line style: every method stays visible where lines overlap
    "reirl": ("C0", "o", "-"), "reirl_auto": ("C5", "P", "-"), "maxent": ("C1", "s", "-"), "mmp": ("C2", "^", "--"),
    "mmp_sarsa": ("C4", "v", ":"), "knn": ("C3", "D", "-."), "no_fit": ("C7", "x", ":"), "random_theta": ("C8", "*", ":"),
}
LABELS = {"reirl": "RE-IRL (model-free)", "reirl_auto": "RE-IRL, l2 from held-out demos", "maxent": "MaxEnt (learned model)", "mmp": "MMP reward, planned with true model",
          "mmp_sarsa": "MMP's own SARSA policy (model-free)", "knn": "k-NN (x = expert demos)",
          "no_fit": "no fit: theta = f_hat - E_U f", "random_theta": "random theta",
          "expert": "expert (= true reward, planned)", "random": "uniform random"}


def plot_figure(records: list[dict], env_name: str, path: str | Path) -> Path:
    """Figure 2 panels: expected return (first), reward/step, and on the racetrack steps to finish and
    off-track frequency; every method with its own marker and a small x offset (log axis)."""
    metrics = _metrics_for(env_name)
    present = [m for m in METHODS if any(r["method"] == m for r in records)]
    with harness.figure(path, len(metrics), panel_size=(4.6, 4.2), dpi=110, layout={"rect": (0, 0.1, 1, 1)}) as (fig, axes):
        _draw_figure2(fig, axes, records, env_name, metrics, present)
    return Path(path)


def _draw_figure2(fig, axes, records, env_name, metrics, present) -> None:
    for ax, metric in zip(axes, metrics):
        summ = summarize(records, metric)
        for i, method in enumerate(present):
            pts = sorted((k[1], v) for k, v in summ.items() if k[0] == method and k[1] is not None)
            if not pts:
                continue
            off = 1.0 + 0.06 * (i - (len(present) - 1) / 2)  # multiplicative offset on the log axis
            x = [p[0] * off for p in pts]
            mu = torch.tensor([p[1][0] for p in pts])
            sd = torch.tensor([p[1][1] for p in pts])
            color, marker, ls = STYLE[method]
            ax.errorbar(x, mu, yerr=sd, color=color, marker=marker, ls=ls, ms=5, lw=1.3, capsize=2,
                        label=LABELS[method], mfc="none" if method in ("mmp", "mmp_sarsa") else color)
        for ref, (color, ls) in {"expert": ("k", "--"), "random": ("0.5", ":")}.items():
            v = summ.get((ref, None))
            if v is not None:
                ax.axhline(v[0], color=color, ls=ls, lw=1, label=LABELS[ref])
        ax.set_xscale("log")
        ax.set_xlabel("sampled trajectories N (k-NN: expert demonstrations)")
        ax.set_ylabel(YLABELS[metric])
        ax.set_title(TITLES[metric], fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.suptitle(f"Figure 2 reproduction: {env_name} (mean +- std over seeds)")


def markdown_tables(records: list[dict], env_name: str) -> str:
    """Markdown tables (method x N, mean ± std over seeds) of every metric, plus the per-seed share of
    the expert's expected return (``python -m reirl_torch.reproduce.tabular runs/<env>/results.json``)."""
    metrics = _metrics_for(env_name)
    xs = sorted({_x(r) for r in records if r["method"] not in REFERENCES and _x(r) is not None})
    expert = {r["seed"]: r["expected_return"] for r in records if r["method"] == "expert"}
    share = [dict(r, share_of_expert=r["expected_return"] / expert[r["seed"]]) for r in records
             if r.get("expected_return") is not None and expert.get(r["seed"])]
    blocks = []
    extra = ["share_of_expert"] + [k for k in ("reward_correlation", "epic_to_true")
                                   if any(r.get(k) is not None for r in records)]
    for metric in list(metrics) + extra:
        summ = summarize(share if metric == "share_of_expert" else records, metric)
        lines = [f"**{metric}** (mean ± std over seeds; k-NN: x = expert demonstrations)", "",
                 *harness.markdown_table(["method", *xs], [])]
        failed = failed_counts(records)
        for m in METHODS:
            if any(k[0] == m for k in summ) or any(k[0] == m and v[0] for k, v in failed.items()):
                cells = []
                for x in xs:
                    nf, nall = failed.get((m, x), (0, 0))
                    cell = "{:.4f} ± {:.4f}".format(*summ[(m, x)][:2]) if (m, x) in summ else (FAILED if nf else "-")
                    cells.append(cell + (f" ({nf}/{nall} failed)" if nf and (m, x) in summ else ""))
                lines.append(harness.markdown_row([m, *cells]))
        for ref in REFERENCES:
            if (ref, None) in summ:
                lines.append(f"| {ref} (reference) | " + "{:.4f} ± {:.4f}".format(*summ[(ref, None)][:2]) + " |" * len(xs))
        blocks.append("\n".join(lines))
    block = verdict_block(records, env_name)
    return "\n\n".join(blocks + ([block] if block else []))
