"""Ball-in-a-cup made discriminating: does the RE-IRL fit beat its no-fit controls, with common random numbers?

The Figure-4 reproduction (:mod:`reirl_torch.reproduce.ball_in_cup`) tests each reward by a local search from
perturbed held-out catches. This experiment asks whether the fit adds anything to the reward that needs no
fit, and measures it so that the answer cannot come from the search's streams or its weakness:

1. **Common random numbers** (:mod:`reirl_torch.reproduce.ball_in_cup_crn`): every reward is searched from
   the same start of the same run seed with the same noise; the noise floor is the same reward under a
   second stream (:data:`VERDICT_RUN` ``noise_floor``).
2. **The stronger search** :data:`~reirl_torch.reproduce.ball_in_cup_crn.STRONG_SEARCH` (461 rollouts per
   start with its final check, calibrated on the true objective on development seeds), and the search check per row.
3. **A search-free score**: the AUC of the held-out catch against the near-misses of a reference search (the
   true objective's, which every reward scores alike; :func:`~reirl_torch.reproduce.ball_in_cup_scores.catch_auc`).
4. **EPIC** to the true objective over that reference search's movements.
5. **The declared swing condition** (:data:`~reirl_torch.reproduce.ball_in_cup_crn.SWING`), where undoing
   a perturbation is not enough; positives there are the catches the reference search found.
6. The rows: RE-IRL (held-out rule), the controls no_fit (``f_hat - E_pi f``), random theta and the true
   objective, and the verdict of :data:`reirl_torch.reward_verdict.VERDICT_RULE` per condition.

Every draw is keyed by its purpose: the N samples by ``(seed, "reirl", N)`` as in the reproduction (the same
samples, so the same RE-IRL fits), the starts as the reproduction's, the search by (seed, condition, start,
stream) only.

Example:
    >>> from reirl_torch.reproduce.ball_in_cup_verdict import reproduce_ball_in_cup_verdict
    >>> recs = reproduce_ball_in_cup_verdict(quick=True, out="runs/bic_verdict")  # doctest: +SKIP
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from reirl_torch.controls import no_fit_theta, random_theta
from reirl_torch.reproduce import harness
from reirl_torch.reproduce import ball_in_cup as bic
from reirl_torch.reproduce.ball_in_cup_crn import (
    STRONG_SEARCH,
    SWING,
    SwingTask,
    crn_search,
    crn_search_rollouts,
    perturbed_starts,
    swing_starts,
)
from reirl_torch.reproduce.ball_in_cup_scores import (
    catch_auc,
    markdown_verdict_table,
    near_misses,
    search_check,
    trajectory_epic,
)

__all__ = ["VERDICT_RUN", "QUICK_RUN", "CONDITIONS", "reproduce_ball_in_cup_verdict"]

CONDITIONS = ("slight", "hard", "swing")
"""The test conditions: the reproduction's two regimes and the declared swing condition."""

VERDICT_RUN: dict[str, object] = {
    "seeds": 3, "base_seed": 0, "num_samples": 1000, "conditions": ("slight", "swing"),
    "methods": ("reirl_auto", "mean_difference", "random_theta", "true_objective"),
    "noise_floor": ("mean_difference",), "num_starts": 14,
}
"""The reported run's settings (declared before it; reported seeds 0-2, never used in development).

Why: each searched row costs 461 rollouts per start, and the shared 2-core machine ran 67 rollouts/s while
the search was calibrated (other jobs beside it); 3 seeds x 2 conditions x 5 searches x 21 starts would
take ~72 min, so the run uses the first 14 of the 21 held-out starts (3 x 14 = 42 starts per cell, ~200,000
rollouts, ~50 min at that rate). N = 1000 is the paper's 100 % claim and the N at which the held-out rule
chose an l2 below the grid's top on 4 of 5 reported seeds (at N = 100 it chose the top, i.e. the no-fit
control itself, on 4 of 5). The conditions are ``slight`` (the paper's "perturbed slightly") and ``swing``
(where imitation is not enough); ``hard`` is available (``conditions``) but not in the budget. The noise
floor is measured on the control that matters (no fit): the same reward searched under stream 1."""

QUICK_RUN: dict[str, object] = {
    "seeds": 1, "base_seed": 0, "num_samples": 60, "conditions": ("slight", "swing"),
    "methods": ("reirl_auto", "mean_difference", "random_theta", "true_objective"),
    "noise_floor": ("mean_difference",), "num_starts": 4,
    "search": {"population": 6, "elites": 2, "iterations": 2, "std_floor_fraction": 0.25, "refine_stages": 1,
               "refine_population": 4, "refine_elites": 2, "refine_iterations": 1, "refine_std_fraction": 0.25,
               "refine_decay": 0.7, "refine_floor_fraction": 0.2},
}
"""The smoke test (a few seconds): 1 seed, N = 60, 4 starts, a tiny search."""

_NORMS = {**bic.REGIMES, "swing": float(SWING["search_norm"])}


def _reward_of(method: str, samples: dict, expert_counts: torch.Tensor, seed: int) -> bic.LearnedReward:
    mean, std, F = samples["mean"], samples["std"], samples["F"]
    if method == "reirl_auto":
        return bic.learn_reirl(samples, expert_counts, rule="auto", seed=seed)
    if method == "reirl":
        return bic.learn_reirl(samples, expert_counts, rule="paper")
    if method == "mean_difference":  # no fit: theta = f_hat - E_pi f on the standardized counts
        theta = no_fit_theta((expert_counts - mean) / std, F)
    elif method == "random_theta":  # on the same standardized counts; the search ignores theta's scale
        theta = random_theta(F.shape[1], seed)
    elif method == "true_objective":
        return bic.true_objective()
    else:
        raise ValueError(f"unknown method {method!r}; known: reirl_auto, reirl, mean_difference, random_theta, "
                         "true_objective.")
    return bic.LearnedReward(method, lambda ev: ((ev["counts"] - mean) / std) @ theta, rollouts=F.shape[0],
                             theta=theta, info={"theta_norm": round(float(theta.norm()), 3)})


def _searched(task: bic.BallInCupTask, score, starts, norm, rs, cond, ids, search, stream, keep: bool) -> dict:
    """The CRN search from ``starts`` under ``score``; with ``keep``, every visited movement's evaluation."""
    visited: list[dict] = []
    origin: list[torch.Tensor] = []
    S = starts.shape[0]

    def scored(z: torch.Tensor) -> torch.Tensor:
        ev = task.evaluate(z)
        if keep:
            visited.append({k: ev[k] for k in ("counts", "caught", "shaped")})
            origin.append(torch.arange(S).repeat_interleave(z.shape[0] // S))
        return score(ev)

    z_best, s_best = crn_search(scored, starts, norm, rs, cond, ids, search, stream)
    out = {"z_best": z_best, "s_best": s_best, "caught": task.evaluate(z_best)["caught"]}
    if keep:
        out["visited"] = {k: torch.cat([v[k] for v in visited]) for k in visited[0]}
        out["start_of"] = torch.cat(origin)
    return out


def reproduce_ball_in_cup_verdict(
    seeds: int | None = None,
    seed: int | None = None,
    out: str | Path = "runs/ball_in_cup_verdict",
    quick: bool = False,
    *,
    conditions: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    noise_floor: Sequence[str] | None = None,
    num_samples: int | None = None,
    num_starts: int | None = None,
    search: dict | None = None,
    verbose: bool = True,
) -> list[dict]:
    """Run the discriminating test; write ``out/results.json`` (after every (seed, condition) group, resumable
    with the same settings) and ``out/table.md``. Unset arguments take :data:`VERDICT_RUN` (or
    :data:`QUICK_RUN` with ``quick``).

    Returns:
        One record per (seed, condition, method, stream): ``success_rate``, ``successes``, ``starts``,
        ``search_reaches`` (best score >= the positives' best under that reward; None in ``swing`` when the
        reference search found no catch from any start), ``reward_misses``, ``auc`` (mean over starts of the
        AUC of the positives against the reference's near-misses), ``epic`` (to the true objective over the
        reference's movements), ``test_rollouts`` and the fit's diagnostics.
    """
    run = dict(QUICK_RUN if quick else VERDICT_RUN)
    for k, v in (("seeds", seeds), ("base_seed", seed), ("conditions", conditions), ("methods", methods),
                 ("noise_floor", noise_floor), ("num_samples", num_samples), ("num_starts", num_starts)):
        if v is not None:
            run[k] = v
    search = dict(run.get("search", STRONG_SEARCH) if search is None else search)
    conds, methods = tuple(run["conditions"]), tuple(run["methods"])
    if set(conds) - set(CONDITIONS) or "true_objective" not in methods:
        raise ValueError(f"conditions must be among {CONDITIONS} (got {conds}) and methods must include "
                         f"'true_objective', the reference search (got {methods}).")
    settings = {"run": {k: (list(v) if isinstance(v, tuple) else v) for k, v in run.items() if k != "search"},
                "search": search, "swing": {k: list(v) if isinstance(v, tuple) else v for k, v in SWING.items()}}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    demos = bic.load_demos()
    z_all = demos["params"].to(torch.float64)
    z_exp, z_held = z_all[demos["expert_index"]], z_all[demos["heldout_index"]][: int(run["num_starts"])]
    task, swing_task = bic.BallInCupTask(), SwingTask(SWING["ball_velocity"])
    pi = bic.ExplorationMixture(z_exp, bic.SAMPLE_SCALES)
    expert_counts = task.evaluate(z_exp)["counts"]
    catch_eval = task.evaluate(z_held)
    n = int(run["num_samples"])

    def log(msg: str) -> None:
        if verbose:
            print(f"[ball_in_cup_verdict {time.time() - t0:6.1f}s] {msg}", flush=True)

    @functools.lru_cache(maxsize=1)
    def rewards_at(rs: int) -> dict[str, bic.LearnedReward]:
        """Every row's reward of run seed ``rs``, on the reproduction's N samples of that seed."""
        samples = bic._samples(task, pi, n, bic._generator(rs, "reirl", n))
        return {m: _reward_of(m, samples, expert_counts, rs) for m in methods}

    def run_one(key: tuple[int, str]) -> list[dict]:
        rs, cond = key
        ctask = swing_task if cond == "swing" else task
        if cond == "swing":
            sw = swing_starts(swing_task, z_held)
            ids, starts = sw["start_ids"].tolist(), sw["starts"]
        else:
            starts, ids = perturbed_starts(task, z_held, rs, cond, bic.REGIMES[cond]), list(range(z_held.shape[0]))
        norm = _NORMS[cond]
        before = ctask.num_rollouts
        ref = _searched(ctask, lambda ev: ev["shaped"], starts, norm, rs, cond, ids, search, 0, keep=True)
        ref_cost = ctask.num_rollouts - before
        visited, start_of = ref["visited"], ref["start_of"]
        misses = near_misses(visited, start_of, len(ids))
        if cond == "swing":  # positives: the catches the reference search found from each start
            pos = [torch.nonzero(visited["caught"] & (start_of == s)).flatten() for s in range(len(ids))]
        group = []
        for method in methods:
            reward = rewards_at(rs)[method]
            base = {"method": method, "num_samples": None if method == "true_objective" else n, "seed": rs,
                    "condition": cond, "status": reward.status, "rollouts": reward.rollouts, "starts": len(ids),
                    **{k: v for k, v in reward.info.items() if k in ("l2", "status", "theta_norm", "ess_fit")}}
            r_vis = reward.score(visited)
            if cond == "swing":
                r_pos = [r_vis[p] for p in pos]
            else:
                r_pos = [r.reshape(1) for r in reward.score({k: catch_eval[k][ids] for k in catch_eval})]
            has = [p.numel() > 0 for p in r_pos]
            auc = [catch_auc(p, [r_vis[m]] * p.numel()).mean() if h else torch.tensor(float("nan"))
                   for p, m, h in zip(r_pos, misses, has)]
            auc_t = torch.stack(auc)
            base["auc"] = round(float(auc_t[~auc_t.isnan()].mean()), 4) if bool((~auc_t.isnan()).any()) else None
            base["starts_with_positives"] = int(sum(has))
            base["epic"] = trajectory_epic(r_vis, visited["shaped"])
            for stream in (0, 1) if method in tuple(run["noise_floor"]) else (0,):
                rec = dict(base, stream=stream)
                if reward.status != "ok":
                    rec.update(success_rate=None, successes=None, search_reaches=None, reward_misses=None,
                               test_rollouts=0)
                    group.append(rec)
                    continue
                if method == "true_objective" and stream == 0:
                    res, cost = ref, ref_cost  # the reference search is this row's own search (same streams)
                else:
                    before = ctask.num_rollouts
                    res = _searched(ctask, reward.score, starts, norm, rs, cond, ids, search, stream, keep=False)
                    cost = ctask.num_rollouts - before
                reaches, misses_cup = search_check(res["s_best"], r_pos, res["caught"])
                rec.update(success_rate=round(float(res["caught"].double().mean()), 4),
                           successes=int(res["caught"].sum()), test_rollouts=cost, search_reaches=reaches,
                           reward_misses=misses_cup)
                group.append(rec)
                log(f"seed {rs} {cond} {method} stream {stream}: success {rec['success_rate']:.3f} reaches "
                    f"{rec['search_reaches']} AUC {rec['auc']} EPIC {rec['epic']} ({cost} rollouts)")
        return group

    grid = [(int(run["base_seed"]) + r, c) for r in range(int(run["seeds"])) for c in conds]
    records = harness.run_grid(grid, run_one, out / "results.json", key_of=lambda r: (r["seed"], r["condition"]),
                               summarize=lambda rs: None, header={"settings": settings})
    table = ("# Ball-in-a-cup: RE-IRL against its controls (common random numbers)\n\n"
             f"Search: {crn_search_rollouts(search) + 1} rollouts per start. " + markdown_verdict_table(records, conds))
    harness.write_table(out / "table.md", table)
    if verbose:
        print(table)
    log(f"done: {task.num_rollouts + swing_task.num_rollouts} rollouts; wrote {out / 'results.json'}, "
        f"{out / 'table.md'}")
    return records

