"""Figure 2 of the paper: racetrack (a-c) and gridworld (d) vs. the number of sampled trajectories.

Protocol (sections 5, 5.1, 5.2; :mod:`reirl_torch.protocol` holds the numbers):

* ``demos`` (10) expert demonstrations of the optimal policy, horizon 40 (racetrack) / 100 (gridworld).
* For every N in ``samples``: N trajectories of the uniform policy, same horizon.
* ``reirl``: discounted feature counts (gamma of the model) of demos and samples -> :func:`fit_reirl`
  (Eq. 8 with pi = U: log importance weights 0, epsilon 0, ``l2 = REIRL_L2``) -> :func:`protocol.evaluate_reward`.
* ``maxent``: transition model LEARNED from the same N samples (:func:`baselines.learn_model`: racetrack
  = given next-state lists + estimated success probabilities, gridworld = transition counts with
  self-loops for unseen state-actions) -> :class:`baselines.MaxEntIRL` -> ``evaluate_reward`` with the
  TRUE model.
* ``mmp``: N = SARSA trials per subgradient step (:class:`baselines.MMP`) -> ``evaluate_reward``.
* ``knn``: x = number of EXPERT demonstrations (each N in ``samples``) -> :class:`baselines.KNNPolicy`
  -> :func:`protocol.evaluate`.
* references ``expert`` (optimal policy) and ``random`` (uniform policy), evaluated per seed.

Every learned reward is planned with the accurate model (section 5) and evaluated over 1000 trials of
length 50 (racetrack) / 100 (gridworld). All seeds derive from ``seed`` in :func:`run_seeds`; all
methods of one run seed share its demonstrations, samples and evaluation seed.

Example:
    >>> from reirl_torch.reproduce.tabular import reproduce_tabular
    >>> records = reproduce_tabular("racetrack", quick=True, out="/tmp/rt")   # doctest: +SKIP
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import torch

from reirl_torch import protocol
from reirl_torch.baselines import MMP, KNNPolicy, MaxEntIRL, learn_model
from reirl_torch.envs.model import TabularModel
from reirl_torch.features import TabularFeatures

__all__ = ["reproduce_tabular", "run_seeds", "fit_reirl_theta", "summarize", "plot_figure", "METHODS"]

METHODS = ("reirl", "maxent", "mmp", "knn")
REFERENCES = ("expert", "random")
METRICS = ("reward_per_step", "steps_to_goal", "offtrack_rate")
QUICK = {"seeds": 2, "samples": (10, 20), "eval_trials": 100, "mmp_steps": 3, "maxent_iter": 30}


def run_seeds(base: int, run: int) -> dict[str, int]:
    """The one place where seeds are derived: distinct streams for run ``run`` of base seed ``base``."""
    root = 1_000_003 * int(base) + 10_007 * int(run)
    return {"demos": root + 1, "samples": root + 2, "eval": root + 3, "mmp": root + 4, "knn": root + 5}


def _counts(model: TabularModel, trajectories) -> torch.Tensor:
    """``[N, k]`` discounted counts of the model's reward features (``("next", FEATURE_INDEX)`` rows), float64."""
    return trajectories.feature_counts(TabularFeatures(model.feature_table.to(torch.float64)), model.gamma)


REIRL_L2 = 1.0
"""l2 of every RE-IRL fit: the library default (``REIRLModule``, the recipes), a unit Gaussian prior on theta.

Not in the paper. With few samples the expert counts lie outside the convex hull of the sampled counts
and the plain dual is unbounded (``fit_reirl`` raises); the paper does not say how it stopped its
subgradient ascent. ``benchmarks/bench_regularization.py`` measures the sensitivity to this choice.
"""


def fit_reirl_theta(
    expert_counts: torch.Tensor, sample_counts: torch.Tensor, log_weights=None, epsilon=0.0, l2: float = REIRL_L2
) -> torch.Tensor:
    """RE-IRL fit (:func:`reirl_torch.fit.fit_reirl`: L-BFGS on the negative dual of section 4.2 plus
    ``l2/2 |theta|^2``, see :data:`REIRL_L2`)."""
    from reirl_torch.fit import fit_reirl

    return fit_reirl(expert_counts, sample_counts, log_weights, epsilon, l2=l2).theta


def _record(method: str, n_samples, n_demos, seed: int, ev: dict[str, Any], **extra) -> dict[str, Any]:
    rec = {"method": method, "num_samples": n_samples, "num_demos": n_demos, "seed": seed}
    for m in METRICS:
        v = ev.get(m)
        rec[m] = None if v is None else float(v)
    rec.update(extra)
    return rec


def reproduce_tabular(
    env_name: str,
    *,
    seeds: int = 5,
    samples: Sequence[int] = (10, 20, 50, 100, 200, 500, 1000),
    demos: int = 10,
    seed: int = 0,
    out: str | Path | None = None,
    quick: bool = False,
    progress: bool = True,
    methods: Sequence[str] = METHODS,
    eval_trials: int | None = None,
    num_threads: int | None = 1,
) -> list[dict]:
    """Run Figure 2's experiment on ``"racetrack"`` or ``"gridworld"``; write results.json and figure.png.

    Args:
        env_name: ``"racetrack"`` or ``"gridworld"``.
        seeds: number of run seeds (mean +- std over them).
        samples: the x-axis: sampled trajectories (RE-IRL, MaxEnt), SARSA trials per step (MMP), expert
            demonstrations (k-NN).
        demos: expert demonstrations of the IRL methods.
        seed: base seed (:func:`run_seeds`).
        out: output folder (default ``runs/<env_name>``).
        quick: tiny run for tests: 2 seeds, samples (10, 20), 100 evaluation trials, fewer iterations.
        progress: show a tqdm bar.
        methods: subset of :data:`METHODS`.
        eval_trials: evaluation trials (default: the paper's 1000; 100 in quick mode).
        num_threads: torch intra-op threads during the run (restored after; None leaves them). One
            thread is faster for these small sparse ops on a shared 2-core machine.

    Returns:
        the list of records also written to ``out/results.json``.
    """
    if env_name not in protocol.PAPER_PROTOCOL:
        raise ValueError(f"env_name must be one of {sorted(protocol.PAPER_PROTOCOL)}, got {env_name!r}")
    bad = set(methods) - set(METHODS)
    if bad:
        raise ValueError(f"methods must be a subset of {METHODS}, got unknown {sorted(bad)}")
    cfg = protocol.PAPER_PROTOCOL[env_name]
    mmp_steps, maxent_iter = 10, 50
    if quick:
        seeds = min(seeds, QUICK["seeds"])
        samples = tuple(n for n in samples if n <= max(QUICK["samples"])) or QUICK["samples"]
        eval_trials = eval_trials or QUICK["eval_trials"]
        mmp_steps, maxent_iter = QUICK["mmp_steps"], QUICK["maxent_iter"]
    samples = tuple(sorted(int(n) for n in samples))
    eval_trials = eval_trials or cfg["eval_trials"]
    H, eval_h = cfg["demo_horizon"], cfg["eval_horizon"]
    out = Path(out if out is not None else Path("runs") / env_name)
    out.mkdir(parents=True, exist_ok=True)
    model = protocol.resolve_model(env_name)
    saved_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        return _run(model, env_name, seeds, samples, demos, seed, out, quick, progress, methods, eval_trials,
                    mmp_steps, maxent_iter, H, eval_h)
    finally:
        torch.set_num_threads(saved_threads)


def _run(model, env_name, seeds, samples, demos, seed, out, quick, progress, methods, eval_trials,
         mmp_steps, maxent_iter, H, eval_h) -> list[dict]:
    per_seed = len(REFERENCES) + len(samples) * len(methods)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=seeds * per_seed, desc=f"reproduce {env_name}", unit="fit")
    records: list[dict] = []
    timings: dict[str, float] = defaultdict(float)
    t_start = time.perf_counter()

    def tick(label: str) -> None:
        if bar is not None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(1)

    for run in range(seeds):
        sd = run_seeds(seed, run)
        ev_kw = {"num_trials": eval_trials, "horizon": eval_h, "seed": sd["eval"]}
        demo = protocol.expert_demonstrations(model, demos, H, seed=sd["demos"])
        expert_counts = _counts(model, demo).mean(0)
        pool = protocol.uniform_samples(model, max(samples), H, seed=sd["samples"])
        pool_counts = _counts(model, pool)
        ev = protocol.evaluate(model, protocol.expert_policy(model), **ev_kw)
        records.append(_record("expert", None, demos, run, ev))
        tick("expert")
        ev = protocol.evaluate(model, protocol.UniformPolicy(model.num_actions), **ev_kw)
        records.append(_record("random", None, None, run, ev))
        tick("random")
        for n in samples:
            sub = pool[:n]
            if "reirl" in methods:
                t0 = time.perf_counter()
                theta = fit_reirl_theta(expert_counts, pool_counts[:n], sub.log_importance_weights())
                timings["reirl_fit"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                ev = protocol.evaluate_reward(model, theta, **ev_kw)
                timings["evaluate_reward"] += time.perf_counter() - t0
                records.append(_record("reirl", n, demos, run, ev, theta=_list(theta), l2=REIRL_L2))
                tick(f"reirl N={n}")
            if "maxent" in methods:
                t0 = time.perf_counter()
                learned = learn_model(sub, model)
                irl = MaxEntIRL(learned, demo, horizon=H)
                theta = irl.fit(max_iter=maxent_iter)
                timings["maxent_fit"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                ev = protocol.evaluate_reward(model, theta, **ev_kw)
                timings["evaluate_reward"] += time.perf_counter() - t0
                records.append(_record("maxent", n, demos, run, ev, theta=_list(theta),
                                       evaluations=irl.num_evaluations, l2_fallback=irl.regularized))
                tick(f"maxent N={n}")
            if "mmp" in methods:
                t0 = time.perf_counter()
                mmp = MMP(model, demo, num_trials=n, horizon=H, num_steps=mmp_steps, seed=sd["mmp"] + n)
                theta = mmp.fit()
                timings["mmp_fit"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                ev = protocol.evaluate_reward(model, theta, **ev_kw)
                timings["evaluate_reward"] += time.perf_counter() - t0
                records.append(_record("mmp", n, demos, run, ev, theta=_list(theta)))
                tick(f"mmp N={n}")
        if "knn" in methods:
            knn_pool = protocol.expert_demonstrations(model, max(samples), H, seed=sd["knn"])
            for n in samples:
                t0 = time.perf_counter()
                policy = KNNPolicy(model, knn_pool[:n]).policy
                timings["knn_fit"] += time.perf_counter() - t0
                ev = protocol.evaluate(model, policy, **ev_kw)
                records.append(_record("knn", None, n, run, ev))
                tick(f"knn demos={n}")
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(records, indent=1))
    meta = {
        "env": env_name, "seeds": seeds, "samples": list(samples), "demos": demos, "base_seed": seed,
        "quick": quick, "eval_trials": eval_trials, "eval_horizon": eval_h, "demo_horizon": H,
        "wall_s": wall, "timings_s": dict(timings), "methods": list(methods),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    plot_figure(records, env_name, out / "figure.png")
    print(format_table(records, env_name))
    print(f"wall time {wall:.1f} s; " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return records


def _list(theta: torch.Tensor) -> list[float]:
    return [float(x) for x in torch.as_tensor(theta).reshape(-1)]


# ------------------------------------------------------------------------------------------- summary
def _x(rec: dict) -> int | None:
    return rec["num_demos"] if rec["method"] == "knn" else rec["num_samples"]


def summarize(records: list[dict], metric: str = "reward_per_step") -> dict[tuple[str, int | None], tuple[float, float, int]]:
    """``{(method, x): (mean, std, n_seeds)}`` of ``metric`` (x = num_samples, or num_demos for k-NN)."""
    groups: dict[tuple[str, int | None], list[float]] = defaultdict(list)
    for r in records:
        if r.get(metric) is not None:
            groups[(r["method"], None if r["method"] in REFERENCES else _x(r))].append(r[metric])
    out = {}
    for k, v in groups.items():
        t = torch.tensor(v, dtype=torch.float64)
        out[k] = (float(t.mean()), float(t.std()) if len(v) > 1 else 0.0, len(v))
    return out


def _metrics_for(env_name: str) -> tuple[str, ...]:
    return METRICS if env_name == "racetrack" else ("reward_per_step",)


def format_table(records: list[dict], env_name: str) -> str:
    """Plain-text table: one row per (method, x), mean +- std over seeds of each metric."""
    metrics = _metrics_for(env_name)
    sums = {m: summarize(records, m) for m in metrics}
    keys_ = sorted(sums["reward_per_step"], key=lambda k: (
        (list(REFERENCES) + list(METHODS)).index(k[0]), -1 if k[1] is None else k[1]))
    head = f"{'method':8s} {'x':>6s} " + " ".join(f"{m:>22s}" for m in metrics) + "  seeds"
    lines = [f"Figure 2 ({env_name}); x = sampled trajectories (k-NN: demonstrations)", head, "-" * len(head)]
    for k in keys_:
        cells = []
        for m in metrics:
            v = sums[m].get(k)
            cells.append(f"{v[0]:>11.4f} +- {v[1]:<7.4f}" if v else f"{'-':>22s}")
        x = "-" if k[1] is None else str(k[1])
        lines.append(f"{k[0]:8s} {x:>6s} " + " ".join(cells) + f"  {sums['reward_per_step'][k][2]}")
    return "\n".join(lines)


def plot_figure(records: list[dict], env_name: str, path: str | Path) -> Path:
    """Figure 2 panels (racetrack: reward/step, steps to finish, off-track rate; gridworld: reward/step)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = _metrics_for(env_name)
    titles = {"reward_per_step": "average reward per step", "steps_to_goal": "steps to reach the finish",
              "offtrack_rate": "off-track frequency"}
    colors = {"reirl": "C0", "maxent": "C1", "mmp": "C2", "knn": "C3", "expert": "k", "random": "0.5"}
    labels = {"reirl": "RE-IRL (model-free)", "maxent": "MaxEnt (model-based)", "mmp": "MMP (model-free, SARSA)",
              "knn": "k-NN (x = expert demos)", "expert": "expert", "random": "uniform random"}
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.0), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        summ = summarize(records, metric)
        xs_all = sorted({k[1] for k in summ if k[1] is not None})
        for method in METHODS:
            pts = sorted((k[1], v) for k, v in summ.items() if k[0] == method and k[1] is not None)
            if not pts:
                continue
            x = [p[0] for p in pts]
            mu = torch.tensor([p[1][0] for p in pts])
            sd = torch.tensor([p[1][1] for p in pts])
            ax.plot(x, mu, "o-", color=colors[method], label=labels[method], ms=4)
            ax.fill_between(x, mu - sd, mu + sd, color=colors[method], alpha=0.15)
        for ref in REFERENCES:
            v = summ.get((ref, None))
            if v is not None and xs_all:
                ax.axhline(v[0], color=colors[ref], ls="--", lw=1, label=labels[ref])
        ax.set_xscale("log")
        ax.set_xlabel("number of sampled trajectories")
        ax.set_title(titles[metric])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Figure 2 reproduction: {env_name} (mean +- std over seeds)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
