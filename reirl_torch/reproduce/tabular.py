"""Figure 2 of the paper: racetrack (a-c) and gridworld (d) vs. the number of sampled trajectories.

Protocol (sections 5, 5.1, 5.2; :mod:`reirl_torch.protocol` holds the numbers):

* ``demos`` (10) expert demonstrations of the optimal policy, horizon 40 (racetrack) / 100 (gridworld).
* For every N in ``samples``: N trajectories of the uniform policy, same horizon.
* ``reirl``: discounted feature counts (gamma of the model) of demos and samples -> :func:`fit_reirl`
  (Eq. 8 with pi = U: log importance weights 0; settings :data:`FIGURE2_REIRL`) -> plan with the TRUE model.
* ``maxent``: transition model LEARNED from the same N samples (:func:`baselines.learn_model`: racetrack
  = given next-state lists + estimated success probabilities, gridworld = transition counts with
  self-loops for unseen state-actions) -> :class:`baselines.MaxEntIRL` -> plan with the TRUE model.
* ``mmp``: N = SARSA trials per subgradient step (:class:`baselines.MMP`, Ratliff's loss augmentation)
  -> its reward planned with the TRUE model (the literal reading of section 5).
* ``mmp_sarsa``: the same MMP fit; its own final SARSA policy (:meth:`MMP.sarsa_policy`, N trials for the
  final theta) evaluated directly: what a model-free user gets.
* ``knn``: x = number of EXPERT demonstrations (each N in ``samples``) -> :class:`baselines.KNNPolicy`.
* references ``expert`` (optimal policy) and ``random`` (uniform policy), evaluated per seed.

Every record carries the paper's metrics over 1000 trials of length 50 (racetrack) / 100 (gridworld)
(:func:`protocol.evaluate`) and ``expected_return``: the exact ``d0 . V^pi`` of the evaluated policy under
the TRUE reward at the env's gamma (:func:`protocol.expected_return`). Gridworld IRL records also carry
``reward_correlation``: the Pearson correlation between the learned and the true per-cell reward.

Seeding (:func:`run_seeds`, the one place where seeds are derived): a record depends only on
``(method, N, run seed)``: the demonstrations and the evaluation seed depend on the run only, the N
uniform samples (shared by ``reirl`` and ``maxent``), MMP's SARSA seed and k-NN's demonstrations on
``(run, N)``; never on which other N are in ``samples`` (``tests/test_reproduce_tabular.py``).

Example:
    >>> from reirl_torch.reproduce.tabular import reproduce_tabular
    >>> records = reproduce_tabular("racetrack", quick=True, out="/tmp/rt")   # doctest: +SKIP
"""

from __future__ import annotations

import functools
import json
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import torch

from reirl_torch import validation
from reirl_torch import protocol
from reirl_torch.baselines import MMP, KNNPolicy, MaxEntIRL, learn_model
from reirl_torch.envs.model import TabularModel
from reirl_torch.features import TabularFeatures
from reirl_torch.policies import TabularPolicy
from reirl_torch.reproduce import harness
from reirl_torch.reproduce.tabular_tables import (  # noqa: F401  (re-exported: the tables of the figure)
    FAILED, IRL_METHODS, LABELS, METHODS, METRICS, REFERENCES, STYLE, TITLES, YLABELS, _metrics_for, _x, failed_counts,
    format_table, markdown_tables, plot_figure, summarize,
)
from reirl_torch.reproduce.tabular_recovery import CONTROL_METHODS, EpicScorer

__all__ = [
    "reproduce_tabular", "run_seeds", "fit_reirl_theta", "summarize", "plot_figure", "format_table",
    "METHODS", "FIGURE2_REIRL", "ENVS", "GRIDWORLD_FEATURES", "learner_view",
]

QUICK = {"seeds": 2, "samples": (10, 20), "eval_trials": 100, "mmp_steps": 3, "maxent_iter": 30}
ENVS = ("racetrack", "racetrack_long", "gridworld")
GRIDWORLD_FEATURES = ("classes", "onehot", "spatial")

FIGURE2_REIRL: dict[str, Any] = {"optimizer": "lbfgs", "l2": 1.0}
"""RE-IRL settings of the figure, declared before any run on the new track (and unchanged since the
previous figure): L-BFGS to convergence on the negative dual plus ``l2/2 |theta|^2`` with ``l2 = 1``,
epsilon = 0. Why: it is the library default (``REIRLModule``, the recipes), it gives the unique finite
maximizer whatever the samples (the plain dual is unbounded when the expert's counts lie outside the
sampled counts' hull), and it needs no stopping rule. The paper's optimizer (``optimizer="subgradient"``,
Eq. 8 ascent from theta = 0) needs a number of steps, which the paper does not state; so it is reported
as a sensitivity table (docs/reproduction.md), not chosen from it.
Other keys accepted by ``reirl=``: ``steps``, ``step_size`` (subgradient), ``hoeffding_delta``
(epsilon from Hoeffding's bound with n = number of demonstrations and H = demo horizon)."""

REIRL_L2 = FIGURE2_REIRL["l2"]
"""The figure's l2 (kept for callers of the previous API)."""


def _derive(base: int, run: int, stream: str, n: int | None = None) -> int:
    return harness.derive_seed("reirl-fig2", base, run, stream, n)


def run_seeds(base: int, run: int, n: int | None = None) -> dict[str, int]:
    """The one place where seeds are derived: distinct streams for run ``run`` of base seed ``base``.

    ``demos``, ``eval`` and ``controls`` (the random theta) depend on ``(base, run)``; ``samples`` (the N uniform trajectories, shared
    by RE-IRL and MaxEnt), ``mmp`` (SARSA) and ``knn`` (its N expert demonstrations) also on ``n``. So a
    record depends only on its own (method, N, seed), never on the other N of the list.

    Example:
        >>> run_seeds(0, 0, 10)["demos"] == run_seeds(0, 0, 20)["demos"]
        True
        >>> run_seeds(0, 0, 10)["samples"] == run_seeds(0, 0, 20)["samples"]
        False
    """
    out = {"demos": _derive(base, run, "demos"), "eval": _derive(base, run, "eval"), "controls": _derive(base, run, "controls")}
    for stream in ("samples", "mmp", "knn"):
        out[stream] = _derive(base, run, stream, n)
    return out


def _counts(model: TabularModel, trajectories) -> torch.Tensor:
    """``[N, k]`` discounted counts of the model's reward features (``("next", FEATURE_INDEX)`` rows), float64."""
    return trajectories.feature_counts(TabularFeatures(model.feature_table.to(torch.float64)), model.gamma)


def fit_reirl_record(fit) -> dict[str, Any]:
    """The trust fields of a RE-IRL record from a :class:`reirl_torch.fit.FitResult`: ``status`` (``"ok"``, or
    ``"unbounded"`` / ``"unattained"`` / ``"unconverged"``: a failed fit, left out of every table and mean), ``fit_diagnostics``,
    the ``l2``/``epsilon`` used and, under ``regularization="auto"``, the ``selection`` table."""
    out = {"status": fit.status, "fit_diagnostics": None if fit.diagnostics is None else fit.diagnostics.as_dict(),
           "l2": fit.l2}
    if fit.selection is not None:
        out["selection"] = fit.selection
    return out


def fit_reirl_theta(
    expert_counts: torch.Tensor, sample_counts: torch.Tensor, log_weights=None, epsilon=0.0, l2: float | None = None,
    **options: Any,
) -> torch.Tensor:
    """RE-IRL fit (:func:`reirl_torch.fit.fit_reirl`) with the figure's settings :data:`FIGURE2_REIRL`
    (``l2`` and ``options`` override them: ``optimizer``, ``steps``, ``step_size``)."""
    from reirl_torch.fit import fit_reirl

    opts = {k: v for k, v in FIGURE2_REIRL.items() if k in ("optimizer", "steps", "step_size")}
    opts.update({k: v for k, v in options.items() if k in ("optimizer", "steps", "step_size")})
    l2 = FIGURE2_REIRL["l2"] if l2 is None else l2
    return fit_reirl(expert_counts, sample_counts, log_weights, epsilon, l2=l2, **opts).theta


# ------------------------------------------------------------------------------------ features
def gridworld_feature_table(model: TabularModel, kind: str, block: int = 5) -> torch.Tensor:
    """``[S, k]`` learner features of the gridworld: ``"classes"`` (the model's goal / -1 / 0 indicators),
    ``"onehot"`` (one per cell) or ``"spatial"`` (indicators of ``block x block`` squares of cells: 10 x 10
    blocks of 5 x 5 cells on the 50 x 50 grid)."""
    S = model.num_states
    if kind == "classes":
        return model.feature_table.to(torch.float64)
    if kind == "onehot":
        return torch.eye(S, dtype=torch.float64)
    if kind == "spatial":
        N = int(round(S ** 0.5))
        if N * N != S:
            raise ValueError(f"spatial features need a square grid, got S={S}")
        nb = -(-N // block)
        cell = torch.arange(S)
        idx = (cell // N // block) * nb + (cell % N) // block
        return torch.nn.functional.one_hot(idx, nb * nb).to(torch.float64)
    raise ValueError(f"features must be one of {GRIDWORLD_FEATURES}, got {kind!r}")


def learner_view(model: TabularModel, table: torch.Tensor) -> TabularModel:
    """The same MDP with the learners' feature table ``table`` (``[F, k]`` rows indexed like
    ``model.feature_table``). Its ``true_theta`` is the least-squares fit of the true per-row reward (the
    learners never read it); evaluation always uses ``model``."""
    true_r = (model.feature_table.to(torch.float64) @ model.true_theta.to(torch.float64))
    t = table.to(torch.float64)
    theta_ls = torch.linalg.lstsq(t, true_r[:, None]).solution[:, 0]
    view = replace(
        model, feature_table=t.to(torch.float32), true_theta=theta_ls.to(torch.float32),
        feature_names=[f"f{i}" for i in range(t.shape[1])], goal_feature=None, offtrack_feature=None,
    )
    view._cache = {}
    return view


def _reward_correlation(model: TabularModel, view: TabularModel, theta: torch.Tensor) -> float | None:
    """Pearson correlation of learned and true reward over the feature rows (gridworld: the cells)."""
    if model.feature_table.shape[0] != model.num_states:
        return None  # racetrack: rows are 3 events, not cells
    learned = view.feature_table.to(torch.float64) @ torch.as_tensor(theta, dtype=torch.float64).reshape(-1)
    true = model.feature_table.to(torch.float64) @ model.true_theta.to(torch.float64)
    a, b = learned - learned.mean(), true - true.mean()
    den = float(a.norm() * b.norm())
    return float((a * b).sum()) / den if den > 0 else 0.0


def _record(method: str, n_samples, n_demos, seed: int, ev: dict[str, Any], **extra) -> dict[str, Any]:
    rec = {"method": method, "num_samples": n_samples, "num_demos": n_demos, "seed": seed, "status": "ok"}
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
    features: str = "classes",
    reirl: dict[str, Any] | None = None,
) -> list[dict]:
    """Run Figure 2's experiment on ``"racetrack"``, ``"racetrack_long"`` or ``"gridworld"``; write
    results.json, meta.json and figure.png.

    Args:
        env_name: one of :data:`ENVS`.
        seeds: number of run seeds (mean +- std over them).
        samples: the x-axis: sampled trajectories (RE-IRL, MaxEnt), SARSA trials per step (MMP), expert
            demonstrations (k-NN).
        demos: expert demonstrations of the IRL methods.
        seed: base seed (:func:`run_seeds`).
        out: output folder (default ``runs/<env_name>``): ``results.json`` (written after every (run, N)
            group), ``meta.json``, ``table.md``, ``figure.png``; a rerun with the same settings and methods
            keeps the groups already there and runs the rest (an interrupted reproduction resumes).
        quick: tiny run for tests: 2 seeds, samples (10, 20), 100 evaluation trials, fewer iterations.
        progress: show a tqdm bar.
        methods: subset of :data:`METHODS`.
        eval_trials: evaluation trials (default: the paper's 1000; 100 in quick mode).
        num_threads: torch intra-op threads during the run (restored after; None leaves them). One
            thread is faster for these small sparse ops on a shared 2-core machine.
        features: learners' features on the gridworld (:data:`GRIDWORLD_FEATURES`; the racetrack has
            its 3 features only).
        reirl: RE-IRL settings overriding :data:`FIGURE2_REIRL` (``optimizer``, ``l2``, ``steps``,
            ``step_size``, ``hoeffding_delta``).

    Returns:
        the list of records also written to ``out/results.json``.
    """
    if env_name not in ENVS:
        raise ValueError(f"env_name must be one of {ENVS}, got {env_name!r}")
    validation.check_reproduce_args(seeds, samples, demos, seed)
    bad = set(methods) - set(METHODS)
    if bad:
        raise ValueError(f"methods must be a subset of {METHODS}, got unknown {sorted(bad)}")
    if features not in GRIDWORLD_FEATURES or (features != "classes" and env_name != "gridworld"):
        raise ValueError(f"features must be one of {GRIDWORLD_FEATURES} (non-'classes' only on the gridworld), "
                         f"got {features!r} for {env_name!r}")
    reirl_opts = {**FIGURE2_REIRL, **(reirl or {})}
    unknown = set(reirl_opts) - {"optimizer", "l2", "steps", "step_size", "hoeffding_delta"}
    if unknown:
        raise ValueError(f"reirl options: unknown keys {sorted(unknown)}; known: optimizer, l2, steps, step_size, hoeffding_delta")
    cfg = protocol.PAPER_PROTOCOL[env_name]
    mmp_steps, maxent_iter = 10, 50
    if quick:
        seeds = min(seeds, QUICK["seeds"])
        samples = tuple(n for n in samples if n <= max(QUICK["samples"])) or QUICK["samples"]
        eval_trials = eval_trials or QUICK["eval_trials"]
        mmp_steps, maxent_iter = QUICK["mmp_steps"], QUICK["maxent_iter"]
    samples = tuple(sorted({int(n) for n in samples}))
    if not samples or samples[0] < 1:
        raise ValueError(f"samples must be positive integers, got {samples}")
    eval_trials = eval_trials or cfg["eval_trials"]
    H, eval_h = cfg["demo_horizon"], cfg["eval_horizon"]
    out = Path(out if out is not None else Path("runs") / env_name)
    out.mkdir(parents=True, exist_ok=True)
    model = protocol.resolve_model(env_name)
    view = model if features == "classes" else learner_view(model, gridworld_feature_table(model, features))
    saved_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        return _run(model, view, env_name, seeds, samples, demos, seed, out, quick, progress, methods, eval_trials,
                    mmp_steps, maxent_iter, H, eval_h, features, reirl_opts)
    finally:
        torch.set_num_threads(saved_threads)


def _evaluate_actions(model: TabularModel, actions: torch.Tensor, ev_kw: dict) -> dict[str, Any]:
    pi = TabularPolicy(actions, num_actions=model.num_actions)
    ev = protocol.evaluate(model, pi, **ev_kw)
    ev["expected_return"] = protocol.expected_return(model, actions)
    return ev


def _settings(env_name, seeds, samples, demos, seed, quick, eval_trials, eval_h, H, features, reirl_opts,
              mmp_steps, maxent_iter, methods) -> dict[str, Any]:
    """Every setting a record depends on (``meta.json``; a rerun resumes only from records of the same ones)."""
    return {
        "env": env_name, "seeds": seeds, "samples": list(samples), "demos": demos, "base_seed": seed,
        "quick": quick, "eval_trials": eval_trials, "eval_horizon": eval_h, "demo_horizon": H,
        "features": features, "reirl": reirl_opts, "mmp_steps": mmp_steps, "maxent_iter": maxent_iter,
    }


def _finished(out: Path, settings: dict[str, Any], methods: Sequence[str]) -> list[dict]:
    """The records of an interrupted (or finished) run in ``out`` with the same settings and methods; a folder
    of other settings is refused (:func:`harness.claim_out`), so that no finished record is replaced."""
    if not harness.claim_out(out, {**settings, "methods": list(methods)}):
        return []
    return harness.read_results(out / "results.json", expect=list) or []


def _run(model, view, env_name, seeds, samples, demos, seed, out, quick, progress, methods, eval_trials,
         mmp_steps, maxent_iter, H, eval_h, features, reirl_opts) -> list[dict]:
    """The figure's grid on :func:`harness.run_grid`: per run seed the group ``(run, None)`` (the expert and
    random references) then one group ``(run, N)`` per N (every method on the same N samples); ``results.json``
    (the list of records) is written after every group, and a rerun with the same settings resumes."""
    n_fits = sum(1 for m in methods if m != "mmp_sarsa") + (1 if "mmp_sarsa" in methods and "mmp" not in methods else 0)
    per_seed = len(REFERENCES) + len(samples) * n_fits
    settings = _settings(env_name, seeds, samples, demos, seed, quick, eval_trials, eval_h, H, features, reirl_opts,
                         mmp_steps, maxent_iter, methods)
    finished = _finished(out, settings, methods)
    harness.write_json(out / "meta.json", {**settings, "methods": list(methods)}, indent=1)  # what a resume checks
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=seeds * per_seed, desc=f"reproduce {env_name}", unit="fit")
    timings: dict[str, float] = defaultdict(float)
    t_start, cpu_start = time.perf_counter(), time.process_time()
    reirl_fit = {k: v for k, v in reirl_opts.items() if k in ("optimizer", "steps", "step_size")}
    reirl_extra = {"reirl_" + k: v for k, v in reirl_opts.items()}

    def tick(label: str) -> None:
        if bar is not None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(1)

    def timed(label: str, fn, *a, **kw):
        t0 = time.perf_counter()
        res = fn(*a, **kw)
        timings[label] += time.perf_counter() - t0
        return res

    @functools.lru_cache(maxsize=1)
    def run_data(run: int) -> dict[str, Any]:
        """The data every group of run ``run`` shares: its demonstrations, their counts, epsilon, the eval seed."""
        sd = run_seeds(seed, run)
        demo = protocol.expert_demonstrations(model, demos, H, seed=sd["demos"])
        demo_counts = _counts(view, demo)
        epsilon = 0.0
        if reirl_opts.get("hoeffding_delta") is not None:
            from reirl_torch.objectives import hoeffding_epsilon

            ft = view.feature_table.to(torch.float64)
            epsilon = hoeffding_epsilon(demos, float(reirl_opts["hoeffding_delta"]), view.gamma, H,
                                        ft.min(0).values, ft.max(0).values).to(torch.float64)
        return {"demo": demo, "demo_counts": demo_counts, "expert_counts": demo_counts.mean(0), "epsilon": epsilon,
                "ev_kw": {"num_trials": eval_trials, "horizon": eval_h, "seed": sd["eval"]}}

    scorer: list[EpicScorer] = []

    def epic(theta: torch.Tensor) -> float:
        """Exact EPIC distance of ``theta . f`` (the learner's features) to the true reward (built once)."""
        if not scorer:
            scorer.append(EpicScorer(model, view.feature_table))
        return scorer[0](theta)

    def references(run: int) -> list[dict]:
        ev_kw = run_data(run)["ev_kw"]
        records = []
        expert_actions = protocol.expert_policy(model).actions
        ev = timed("evaluate", _evaluate_actions, model, expert_actions, ev_kw)
        records.append(_record("expert", None, demos, run, ev))
        tick("expert")
        uniform = torch.full((model.num_states, model.num_actions), 1.0 / model.num_actions)
        ev = timed("evaluate", protocol.evaluate, model, protocol.UniformPolicy(model.num_actions), **ev_kw)
        ev["expected_return"] = protocol.expected_return(model, uniform)
        records.append(_record("random", None, None, run, ev))
        tick("random")
        return records

    def methods_at(run: int, n: int) -> list[dict]:
        d = run_data(run)
        demo, demo_counts, expert_counts, epsilon, ev_kw = (
            d["demo"], d["demo_counts"], d["expert_counts"], d["epsilon"], d["ev_kw"])
        records = []
        sdn, sd_run = run_seeds(seed, run, n), run_seeds(seed, run)
        sub = None
        if {"reirl", "reirl_auto", "maxent", "no_fit"} & set(methods):
            sub = protocol.uniform_samples(model, n, H, seed=sdn["samples"])
        for method in ("reirl", "reirl_auto"):
            if method not in methods:
                continue
            from reirl_torch.fit import fit_reirl

            auto = {"regularization": "auto", "expert_trajectory_counts": demo_counts, "seed": sdn["samples"]} \
                if method == "reirl_auto" else {}
            fit = timed(f"{method}_fit", fit_reirl, expert_counts, _counts(view, sub), sub.log_importance_weights(),
                        epsilon, l2=reirl_opts["l2"], warn=False, **reirl_fit, **auto)
            theta = fit.theta
            actions = timed("plan", protocol.plan_reward, view, theta)
            ev = timed("evaluate", _evaluate_actions, model, actions, ev_kw)
            records.append(_record(method, n, demos, run, ev, theta=_list(theta), features=features,
                                   reward_correlation=_reward_correlation(model, view, theta), **reirl_extra,
                                   **fit_reirl_record(fit), epic_to_true=timed("epic", epic, theta)))
            tick(f"{method} N={n}")
        for method in CONTROL_METHODS:
            if method not in methods:
                continue
            from reirl_torch.controls import control_theta

            theta = control_theta(method, env_name, num_features=view.num_features, seed=sd_run["controls"],
                                  expert_counts=expert_counts, sample_counts=None if sub is None else _counts(view, sub))
            actions = timed("plan", protocol.plan_reward, view, theta)
            ev = timed("evaluate", _evaluate_actions, model, actions, ev_kw)
            records.append(_record(method, n, demos, run, ev, theta=_list(theta), features=features,
                                   reward_correlation=_reward_correlation(model, view, theta),
                                   epic_to_true=timed("epic", epic, theta)))
            tick(f"{method} N={n}")
        if "maxent" in methods:
            t0 = time.perf_counter()
            learned = learn_model(sub, view)
            irl = MaxEntIRL(learned, demo, horizon=H)
            theta = irl.fit(max_iter=maxent_iter)
            timings["maxent_fit"] += time.perf_counter() - t0
            actions = timed("plan", protocol.plan_reward, view, theta)
            ev = timed("evaluate", _evaluate_actions, model, actions, ev_kw)
            records.append(_record("maxent", n, demos, run, ev, theta=_list(theta), features=features,
                                   reward_correlation=_reward_correlation(model, view, theta),
                                   epic_to_true=timed("epic", epic, theta),
                                   evaluations=irl.num_evaluations, l2_fallback=irl.regularized))
            tick(f"maxent N={n}")
        if "mmp" in methods or "mmp_sarsa" in methods:
            t0 = time.perf_counter()
            mmp = MMP(view, demo, num_trials=n, horizon=H, num_steps=mmp_steps, seed=sdn["mmp"])
            theta = mmp.fit()
            timings["mmp_fit"] += time.perf_counter() - t0
            corr, epic_mmp = _reward_correlation(model, view, theta), timed("epic", epic, theta)
            if "mmp" in methods:
                actions = timed("plan", protocol.plan_reward, view, theta)
                ev = timed("evaluate", _evaluate_actions, model, actions, ev_kw)
                records.append(_record("mmp", n, demos, run, ev, theta=_list(theta), features=features,
                                       reward_correlation=corr, loss_scale=mmp.loss_scale, epic_to_true=epic_mmp))
            if "mmp_sarsa" in methods:
                actions = timed("mmp_sarsa_policy", mmp.sarsa_policy)
                ev = timed("evaluate", _evaluate_actions, model, actions, ev_kw)
                records.append(_record("mmp_sarsa", n, demos, run, ev, theta=_list(theta), features=features,
                                       reward_correlation=corr, loss_scale=mmp.loss_scale, epic_to_true=epic_mmp))
            tick(f"mmp N={n}")
        if "knn" in methods:
            knn_demos = protocol.expert_demonstrations(model, n, H, seed=sdn["knn"])
            knn = timed("knn_fit", KNNPolicy, model, knn_demos)
            ev = timed("evaluate", protocol.evaluate, model, knn.policy, **ev_kw)
            ev["expected_return"] = protocol.expected_return(model, knn.probs)
            records.append(_record("knn", None, n, run, ev))
            tick(f"knn demos={n}")
        return records

    if bar is not None and finished:
        bar.update(min(len(finished), bar.total))
    grid = [(run, n) for run in range(seeds) for n in (None, *samples)]
    records = harness.run_grid(
        grid, lambda key: references(key[0]) if key[1] is None else methods_at(*key), out / "results.json",
        key_of=lambda r: (r["seed"], None if r["method"] in REFERENCES else _x(r)), summarize=lambda rs: None,
        records=finished, write=lambda rs: harness.write_json(out / "results.json", rs, indent=1),
    )
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - cpu_start
    harness.write_json(out / "results.json", records, indent=1)
    meta = {**settings, "wall_s": wall, "process_cpu_s": cpu, "timings_s": dict(timings), "methods": list(methods)}
    harness.write_json(out / "meta.json", meta, indent=1)
    plot_figure(records, env_name, out / "figure.png")
    harness.write_table(out / "table.md", f"# Figure 2 ({env_name})\n\n" + markdown_tables(records, env_name))
    print(format_table(records, env_name))
    print(f"wall time {wall:.1f} s (process CPU {cpu:.1f} s); " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return records


def _list(theta: torch.Tensor) -> list[float] | None:
    t = torch.as_tensor(theta).reshape(-1)
    return [float(x) for x in t] if t.numel() <= 100 else None  # one-hot: 2500 weights are not stored


if __name__ == "__main__":
    import sys

    for path in sys.argv[1:]:
        recs = json.loads(Path(path).read_text())
        meta_p = Path(path).with_name("meta.json")
        env = json.loads(meta_p.read_text())["env"] if meta_p.exists() else "racetrack"
        print(f"## {path}\n\n" + markdown_tables(recs, env) + "\n")
