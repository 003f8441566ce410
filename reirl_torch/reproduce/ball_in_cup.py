"""Figure 4 of the paper: ball-in-a-cup success rate vs. number of sampled trajectories (section 5.3).

Protocol (every setting is a module constant, declared with its reason before the runs; details and
results in docs/ball_in_cup.md). The experiment is split into *methods* (each learns a reward from the
demonstrations and its own rollouts: :func:`learn_reirl`, :func:`learn_mean_difference`,
:func:`learn_mmp`, :func:`learn_random_theta`, the true objective) and one *metric*
(:func:`evaluate_reward`: the local test search from perturbed held-out starts under that reward, and
whether the search reached the reward of the held-out catch itself).

1. Movements (``reirl_torch/data/ball_in_cup_demos.pt``, made by ``recipes/ball_in_cup/make_demos.py``):
   clean catches that vary in direction, timing (re-timed by 0.85-1.15) and shape (noise + local
   repair); 10 expert demonstrations from *demonstration bases*, 21 held-out movements from *held-out
   bases*: no held-out movement shares a base catch with a demonstration.
2. Exploration distribution ``pi`` (:class:`ExplorationMixture`): an equal mixture over the 10
   demonstrations and the scales :data:`SAMPLE_SCALES` of ``N(z_d, s^2 I)`` in movement-parameter space.
   The open-loop dynamics are deterministic given z (nominal start), so trajectory densities are parameter
   densities and D(tau) cancels in Eq. (8). U = pi (the baseline policy is the user's exploration policy):
   importance weights 1.
3. Methods, all on the 290 time-localized feature counts (29 x 10 Gaussians, gamma = 1) standardized with
   the method's own samples:
   ``reirl`` (the paper: Hoeffding epsilon of section 4.1, delta = 0.1, no l2; FISTA);
   ``reirl_auto`` (the same samples; l2 and epsilon scale chosen by the declared held-out-demonstration
   rule, ``fit_reirl(regularization="auto")``); a fit that is unbounded, unattained or unconverged
   (``fit_diagnostics``) is a failed fit: recorded with its status and no success rate;
   ``mmp`` (model-free MMP, :func:`reirl_torch.baselines.mmp_continuous.mmp_policy_search`: cutting-plane
   rounds of an exact hinge solve and a policy search of N new rollouts, until the hinge converges;
   unconverged = failed fit);
   controls: ``mean_difference`` (theta = f_hat - E_pi f on the same N samples, no fit), ``random_theta``
   (theta ~ N(0, I)), ``true_objective`` (the shaped objective the demonstrations were made with).
4. Test (:func:`evaluate_reward`), two declared regimes (:data:`REGIMES`): each of the 21 held-out
   movements is perturbed by a fixed parameter norm in a random direction (re-drawn until it misses the
   rim centre by >= 3 cm), per run seed; a local CEM search (:data:`SEARCH`) scored ONLY by the reward
   under test runs from each start; success = its best movement catches the ball. The search check: the
   share of starts whose best movement scores at least the held-out catch's own score under that reward.

This module runs the grid (:func:`reproduce_ball_in_cup`); the declared settings, the movements and the task
are :mod:`~reirl_torch.reproduce.ball_in_cup_protocol`, the search and the metric
:mod:`~reirl_torch.reproduce.ball_in_cup_search`, the methods and controls
:mod:`~reirl_torch.reproduce.ball_in_cup_rewards`, the tables and figures
:mod:`~reirl_torch.reproduce.ball_in_cup_tables`; every name of theirs is re-exported here.

Example:
    >>> from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup
    >>> recs = reproduce_ball_in_cup(quick=True, out="runs/bic")  # doctest: +SKIP
"""


from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from reirl_torch.envs.ball_in_cup import FEATURE_NAMES
from reirl_torch.reproduce import harness
from reirl_torch.reproduce.ball_in_cup_protocol import (  # noqa: F401 - re-exported
    AUTO_GRID, CONTROLS, DEMOS_PATH, ESS_FLOOR, HOEFFDING_DELTA, METHODS, MMP, OPTIONAL, PERTURBATION_NORM, REGIMES,
    SAMPLE_SCALES, SAMPLES, SEARCH, SEEDS, TRAJECTORIES_PATH, BallInCupTask, ExplorationMixture, _generator, load_demos,
    save_demo_trajectories,
)
from reirl_torch.reproduce.ball_in_cup_rewards import (  # noqa: F401 - re-exported
    LearnedReward, _linear_score, _ranks, _samples, _standardizer, _tempered, fit_reirl_theta, hoeffding_epsilon,
    in_cup_only, learn_mean_difference, learn_mmp, learn_random_theta, learn_reirl, spearman, true_objective,
)
from reirl_torch.reproduce.ball_in_cup_search import (  # noqa: F401 - re-exported
    _SEARCH_KEYS, _unit_directions, cem_search, evaluate_reward, perturb_movements, run_search, search_rollouts,
)
from reirl_torch.reproduce.ball_in_cup_tables import (  # noqa: F401 - re-exported
    _cell, _t95, format_table, markdown_tables, plot_figure4, plot_weights, summarize,
)

__all__ = [
    "DEMOS_PATH",
    "TRAJECTORIES_PATH",
    "save_demo_trajectories",
    "SAMPLE_SCALES",
    "REGIMES",
    "PERTURBATION_NORM",
    "SEARCH",
    "MMP",
    "HOEFFDING_DELTA",
    "ESS_FLOOR",
    "METHODS",
    "CONTROLS",
    "SAMPLES",
    "SEEDS",
    "AUTO_GRID",
    "load_demos",
    "BallInCupTask",
    "ExplorationMixture",
    "LearnedReward",
    "cem_search",
    "run_search",
    "search_rollouts",
    "fit_reirl_theta",
    "perturb_movements",
    "spearman",
    "hoeffding_epsilon",
    "learn_reirl",
    "learn_mean_difference",
    "learn_mmp",
    "learn_random_theta",
    "evaluate_reward",
    "reproduce_ball_in_cup",
    "summarize",
    "format_table",
    "markdown_tables",
    "plot_figure4",
    "plot_weights",
]


# ----------------------------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------------------------


def _key_weights(theta: torch.Tensor, num_bases: int) -> dict[str, list[float]]:
    th = theta.reshape(len(FEATURE_NAMES), num_bases)
    return {n: [round(float(x), 6) for x in th[FEATURE_NAMES.index(n)]] for n in ("in_cup", "distance")}


def reproduce_ball_in_cup(
    seeds: int = SEEDS,
    samples: Sequence[int] = SAMPLES,
    seed: int = 0,
    out: str | Path = "runs/ball_in_cup",
    quick: bool = False,
    *,
    sample_scales: Sequence[float] = SAMPLE_SCALES,
    regimes: dict[str, float] | None = None,
    epsilon: float | None = None,
    delta: float = HOEFFDING_DELTA,
    search: dict | None = None,
    mmp: dict | None = None,
    methods: Sequence[str] = METHODS + CONTROLS,
    verbose: bool = True,
) -> list[dict]:
    """Run the Figure-4 protocol on :func:`reirl_torch.reproduce.harness.run_grid`; write ``out/results.json``,
    ``out/meta.json``, ``out/table.md``, ``out/figure.png`` and ``out/weights.png``.

    The grid is one group per (run seed, N, method) (N = None for the N-free controls), each a fit tested in
    every regime; ``results.json`` (the list of records) is written after every group, and a rerun into the
    same ``out`` with the same settings (``meta.json``) keeps the groups already there and runs the rest, so
    an interrupted reproduction resumes. Every draw is seeded by its own purpose (run seed, stream, N,
    regime), so a record never depends on which other groups are in the grid.

    Args:
        seeds: independent runs; run r uses seed ``seed + r`` (:data:`SEEDS`).
        samples: numbers N of sampled trajectories (MMP: rollouts of its policy search per round).
        seed: base seed.
        out: output directory.
        quick: tiny end-to-end run for smoke tests (1 seed, N in (30, 60), 6 starts, a tiny two-stage
            search, 2 MMP rounds): about 10 s.
        sample_scales: exploration scales of pi (:data:`SAMPLE_SCALES`).
        regimes: ``{name: perturbation norm}`` (:data:`REGIMES`).
        epsilon: L1 threshold on standardized features; ``None`` (default) uses Hoeffding's bound.
        delta: the confidence probability of that bound.
        search: test search settings (:data:`SEARCH`).
        mmp: MMP settings (:data:`MMP`).
        methods: which of :data:`METHODS`, :data:`CONTROLS` and :data:`OPTIONAL` to run.
        verbose: print progress and the summary table.

    Returns:
        One record per (method, N, seed, regime): ``method, num_samples, seed, regime, status,
        success_rate, successes, starts, search_reaches, rollouts, test_rollouts, sample_success,
        spearman, perturbation_norm`` and the method's diagnostics.
        ``elapsed_s`` / ``cpu_s`` are the wall and CPU seconds of the process that made the record
        (``meta.json`` has the last process's, with its rollouts).
    """
    from reirl_torch.validation import check_reproduce_args

    check_reproduce_args(seeds, samples, 1, seed)
    unknown = set(methods) - set(METHODS + CONTROLS + OPTIONAL)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; known: {METHODS + CONTROLS + OPTIONAL}.")
    samples = tuple(int(n) for n in samples)
    if min(samples) < 6:
        raise ValueError(f"every N must be >= 6 (MMP's policy search needs >= 2 rollouts per iteration); got samples={samples}.")
    regimes = dict(REGIMES if regimes is None else regimes)
    search = dict(SEARCH if search is None else search)
    mmp = {**MMP, **(mmp or {})}
    num_starts = None
    if quick:
        seeds, samples, num_starts = 1, (30, 60), 6
        mmp["max_rounds"] = 2
        search = {"population": 6, "elites": 2, "iterations": 2, "std_floor_fraction": 0.25,
                  "refine_population": 6, "refine_elites": 2, "refine_iterations": 1, "refine_std_fraction": 0.25,
                  "refine_floor_fraction": 0.2}
    methods = tuple(methods)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"seeds": seeds, "samples": list(samples), "base_seed": seed, "quick": quick,
                "sample_scales": [float(s) for s in sample_scales], "regimes": regimes, "epsilon": epsilon,
                "delta": delta, "search": search, "mmp": mmp, "num_starts": num_starts, "methods": list(methods)}
    finished = _finished(out, settings)
    harness.write_json(out / "meta.json", settings, indent=1)  # what a resume checks
    t_start, c_start = time.time(), time.process_time()
    demos = load_demos()
    z_all = demos["params"].to(torch.float64)
    z_exp = z_all[demos["expert_index"]]
    z_held = z_all[demos["heldout_index"]][:num_starts]
    task = BallInCupTask()
    P = z_all.shape[1]
    num_bases = task.feature_map.num_features // len(FEATURE_NAMES)
    pi = ExplorationMixture(z_exp, sample_scales)
    expert_counts = task.evaluate(z_exp)["counts"]
    catch_eval = task.evaluate(z_held)

    def log(msg: str) -> None:
        if verbose:
            print(f"[ball_in_cup {time.time() - t_start:6.1f}s] {msg}", flush=True)

    @functools.lru_cache(maxsize=1)
    def run_setup(rs: int) -> dict:
        """What every record of run seed ``rs`` shares: each regime's perturbed starts, the rank-correlation set."""
        starts = {}
        for name, norm in regimes.items():
            starts[name], tries = perturb_movements(task, z_held, _generator(rs, "perturb", name), norm=norm)
            log(f"seed {rs}: {name} starts (norm {norm}) after {int(tries.sum())} direction draws")
        g = _generator(rs, "spearman")
        k = 3 if quick else 10  # movements per held-out start in the rank-correlation set
        radii = torch.rand(z_held.shape[0], k, 1, generator=g, dtype=torch.float64) * 2 * max(regimes.values())
        z_eval = (z_held[:, None] + radii * _unit_directions(z_held.shape[0] * k, P, g).reshape(-1, k, P)).reshape(-1, P)
        return {"seed": rs, "starts": starts, "eval": task.evaluate(z_eval)}

    @functools.lru_cache(maxsize=1)
    def samples_at(rs: int, n: int) -> dict:
        """The N samples of pi that ``reirl``, ``reirl_auto`` and ``mean_difference`` of (rs, N) share."""
        return _samples(task, pi, n, _generator(rs, "reirl", n))

    def learn(method: str, rs: int, n: int | None) -> LearnedReward:
        if method == "true_objective":
            return true_objective()
        if method == "random_theta":
            return learn_random_theta(task, pi, _generator(rs, "random_theta"), 30 if quick else 300)
        if method == "in_cup_only":
            return in_cup_only(num_bases)
        if method == "reirl":
            return learn_reirl(samples_at(rs, n), expert_counts, rule="paper", epsilon=epsilon, delta=delta)
        if method == "reirl_auto":
            return learn_reirl(samples_at(rs, n), expert_counts, rule="auto", seed=rs, epsilon=epsilon, delta=delta)
        if method == "mean_difference":
            return learn_mean_difference(samples_at(rs, n), expert_counts)
        return learn_mmp(task, pi, expert_counts, n, _generator(rs, "mmp", n), mmp)

    def run_one(key: tuple[int, int | None, str]) -> list[dict]:
        """The group ``(run seed, N, method)``: one fit, tested in every regime (N = None: the N-free controls)."""
        rs, n, method = key
        run = run_setup(rs)
        reward = learn(method, rs, n)
        base = {"method": reward.method, "num_samples": n, "seed": rs, "status": reward.status,
                "rollouts": reward.rollouts, "sample_success": reward.sample_success,
                "spearman": spearman(reward.score(run["eval"]), run["eval"]["shaped"]), **reward.info}
        if reward.theta is not None and reward.method != "in_cup_only":
            base["key_weights"] = _key_weights(reward.theta, num_bases)
        group = []
        for name, norm in regimes.items():
            rec = {**base, "regime": name, "perturbation_norm": norm}
            if reward.status == "ok":
                rec.update(evaluate_reward(task, reward, run["starts"][name], z_held, norm,
                                           _generator(rs, reward.method, n, name, "search"), search, catch_eval))
            else:  # not a result: no success rate is reported for it
                rec.update({"success_rate": None, "successes": None, "starts": int(z_held.shape[0]),
                            "search_reaches": None, "test_rollouts": 0})
            group.append(rec)
            log(f"seed {rs} N={n} {name}: {reward.method} "
                + (f"success {rec['success_rate']:.3f} search reaches {rec['search_reaches']:.2f}"
                   if rec["success_rate"] is not None else f"FAILED FIT ({reward.status})")
                + f" spearman {rec['spearman']:+.3f} rollouts {reward.rollouts}"
                + "".join(f" {k}={reward.info[k]}" for k in ("l2", "epsilon_scale", "rounds") if k in reward.info))
        return group

    # runs outer: an interrupted run has every N and method of its first seeds; the N-free controls first
    grid = [(seed + r, n, m) for r in range(seeds)
            for n, ms in ((None, _N_FREE), *((n, _PER_N) for n in samples)) for m in ms if m in methods]
    if finished:
        log(f"resuming: {len(finished)} records of {out / 'results.json'} kept (same settings)")
    fresh: list[dict] = []
    records = harness.run_grid(
        grid, run_one, out / "results.json", key_of=_record_key, summarize=lambda rs: None, records=finished,
        on_record=lambda key, group: fresh.extend(group),
        write=lambda rs: harness.write_json(out / "results.json", rs, indent=1))
    elapsed, cpu = time.time() - t_start, time.process_time() - c_start
    for rec in fresh:  # this process's cost (a resumed run's earlier records keep their own)
        rec["elapsed_s"] = round(elapsed, 1)
        rec["cpu_s"] = round(cpu, 1)
    harness.write_json(out / "results.json", records, indent=1)
    harness.write_json(out / "meta.json", {**settings, "wall_s": round(elapsed, 1), "cpu_s": round(cpu, 1),
                                           "new_records": len(fresh), "rollouts": task.num_rollouts}, indent=1)
    plot_figure4(records, out / "figure.png")
    plot_weights(records, out / "weights.png")
    harness.write_table(out / "table.md", "# Figure 4 (ball-in-a-cup)\n\n" + markdown_tables(records))
    if verbose:
        print(format_table(records))
    log(f"done: {task.num_rollouts} rollouts, {elapsed:.1f}s wall, {cpu:.1f}s CPU of this process; "
        f"wrote {out / 'results.json'}, {out / 'table.md'}, {out / 'figure.png'}, {out / 'weights.png'}")
    return records


_N_FREE = ("true_objective", "random_theta", "in_cup_only")
"""The groups of a run that do not depend on N, in run order."""
_PER_N = ("reirl", "reirl_auto", "mean_difference", "mmp")
"""The groups of each (run, N), in run order (the first three share the N samples)."""


def _record_key(record: dict) -> tuple:
    """The grid key a record belongs to: (run seed, N, method)."""
    return record["seed"], record["num_samples"], record["method"]


def _finished(out: Path, settings: dict) -> list[dict]:
    """The records of an interrupted (or finished) run in ``out`` with the same settings; a folder of other
    settings is refused (:func:`harness.claim_out`), so that no finished record is replaced."""
    if not harness.claim_out(out, settings):
        return []
    return harness.read_results(out / "results.json", expect=list) or []
