"""The methods and controls of the ball-in-a-cup reproduction: each learns (or is) a reward of simulated
movements, a :class:`LearnedReward` with its provenance: RE-IRL (the paper's Hoeffding epsilon, or the
held-out rule), model-free MMP, and the no-fit controls (the mean difference, a random theta, the true
objective, the in-cup indicator); with the Spearman correlation that scores a reward against the objective.

Example:
    >>> spearman(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, 30.0, 20.0]))
    0.5
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from reirl_torch.envs.ball_in_cup import FEATURE_NAMES
from reirl_torch.features.standardized import count_scales
from reirl_torch.fit import fit_reirl, fit_reirl_proximal
from reirl_torch.objectives import effective_sample_size, hoeffding_epsilon_of_counts
from reirl_torch.reproduce.ball_in_cup_protocol import AUTO_GRID, HOEFFDING_DELTA, MMP, BallInCupTask, ExplorationMixture

__all__ = ["LearnedReward", "fit_reirl_theta", "spearman", "hoeffding_epsilon", "learn_reirl", "learn_mean_difference",
           "learn_mmp", "learn_random_theta", "true_objective", "in_cup_only"]


def _tempered(log_w: torch.Tensor, floor: float) -> tuple[torch.Tensor, float]:
    """``(tau * log_w, tau)`` with the largest tau in [0, 1] whose ESS >= floor * N (bisection)."""
    n = log_w.shape[0]
    if float(effective_sample_size(log_w)) >= floor * n:
        return log_w, 1.0
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if float(effective_sample_size(mid * log_w)) >= floor * n:
            lo = mid
        else:
            hi = mid
    return lo * log_w, lo


# ----------------------------------------------------------------------------------------------------
# RE-IRL fit and helpers
# ----------------------------------------------------------------------------------------------------


# The L1 (epsilon) problem is solved by the proximal solver of the core fit module.
fit_reirl_theta = fit_reirl_proximal


def _standardizer(counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return count_scales(counts)


def _ranks(x: torch.Tensor) -> torch.Tensor:
    """Average ranks (ties share their mean rank), float64."""
    xs, order = torch.sort(x.to(torch.float64))
    ranks = torch.empty_like(xs)
    ranks[order] = torch.arange(len(x), dtype=torch.float64)
    uniq, inv = torch.unique_consecutive(xs, return_inverse=True)
    sums = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, ranks[order])
    cnt = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, torch.ones_like(xs))
    out = torch.empty_like(ranks)
    out[order] = (sums / cnt)[inv]
    return out


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman rank correlation of two ``[n]`` vectors (average ranks for ties; 0 if one is constant).

    Example:
        >>> spearman(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, 30.0, 20.0]))
        0.5
    """
    if a.shape != b.shape or a.ndim != 1 or a.shape[0] < 2:
        raise ValueError(f"spearman needs two [n >= 2] vectors, got {tuple(a.shape)} and {tuple(b.shape)}.")
    ra, rb = _ranks(a), _ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = float(ra.norm() * rb.norm())
    return 0.0 if den == 0.0 else round(float(ra @ rb) / den, 6)



def _linear_score(theta: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> Callable[[dict], torch.Tensor]:
    return lambda ev: ((ev["counts"] - mean) / std) @ theta


# ----------------------------------------------------------------------------------------------------
# Methods: each returns a LearnedReward (a score of simulated movements) and how it was learned
# ----------------------------------------------------------------------------------------------------


@dataclass
class LearnedReward:
    """A reward to test, with its provenance.

    Attributes:
        method: method name.
        score: ``evaluate`` output dict -> ``[B]`` reward of each movement (higher is better).
        status: ``"ok"``, or ``"unbounded"`` / ``"unconverged"`` (a failed fit: not tested).
        rollouts: rollouts the method used to learn.
        sample_success: share of those rollouts that caught the ball (None when it used none).
        theta: ``[290]`` weights on standardized counts (None for the true objective).
        info: method-specific diagnostics recorded with the result.
    """

    method: str
    score: Callable[[dict], torch.Tensor]
    status: str = "ok"
    rollouts: int = 0
    sample_success: float | None = None
    theta: torch.Tensor | None = None
    info: dict = field(default_factory=dict)


def hoeffding_epsilon(F: torch.Tensor, n_demos: int, delta: float = HOEFFDING_DELTA) -> torch.Tensor:
    """Section 4.1's thresholds ``eps_i = sqrt(-ln(1 - delta) / (2 n)) * range_i`` over the samples' counts ``F``
    (:func:`reirl_torch.objectives.hoeffding_epsilon_of_counts`)."""
    return hoeffding_epsilon_of_counts(n_demos, delta, F)


def _samples(task: "BallInCupTask", pi: "ExplorationMixture", n: int, g: torch.Generator) -> dict:
    z = pi.sample(n, g)
    ev = task.evaluate(z)
    mean, std = _standardizer(ev["counts"])
    return {"z": z, "ev": ev, "mean": mean, "std": std, "F": (ev["counts"] - mean) / std}


def learn_reirl(samples: dict, expert_counts: torch.Tensor, *, rule: str = "paper", seed: int = 0,
                epsilon: float | None = None, delta: float = HOEFFDING_DELTA) -> LearnedReward:
    """RE-IRL on the N samples of ``samples`` (U = pi, weights 1), counts standardized with them.

    ``rule="paper"``: the paper's Hoeffding epsilon (or ``epsilon``), no l2. ``rule="auto"``: l2 and the
    epsilon scale (0 or 1 x the same epsilon) from the held-out-demonstration rule of
    :func:`reirl_torch.selection.select_regularization`. Features constant over the samples get theta_i = 0.
    The fit's ``status`` is :func:`reirl_torch.objectives.diagnostics.fit_diagnostics`'s.
    """
    F, mean, std = samples["F"], samples["mean"], samples["std"]
    demos = (expert_counts - mean) / std
    fhat = demos.mean(0)
    eps = (hoeffding_epsilon(F, demos.shape[0], delta) if epsilon is None
           else torch.full((F.shape[1],), float(epsilon), dtype=torch.float64))
    varied = (F.max(0).values - F.min(0).values) > 0
    auto = {} if rule == "paper" else {"regularization": "auto", "seed": seed, "selection_grid": AUTO_GRID,
                                        "expert_trajectory_counts": demos[:, varied]}
    # the paper's L1 problem by FISTA; the held-out rule's grid by L-BFGS where its epsilon scale is 0 (FISTA
    # where it is 1), the same solvers the card's pipeline uses
    fit = fit_reirl(fhat[varied], F[:, varied], None, eps[varied], optimizer="proximal" if rule == "paper" else "lbfgs",
                    l2=0.0, warn=False, **auto)
    theta = torch.zeros(F.shape[1], dtype=torch.float64)
    theta[varied] = fit.theta
    info = {"status": fit.status, "fit_diagnostics": fit.diagnostics.as_dict(), "l2": fit.l2,
            "ess_fit": round(float(effective_sample_size(F @ theta)), 1), "nonzero": int((theta != 0).sum()),
            "theta_norm": round(float(theta.norm()), 3)}
    if fit.selection is not None:
        info["selection"] = fit.selection
        info["epsilon_scale"] = fit.selection["choice"]["epsilon_scale"]
    return LearnedReward("reirl" if rule == "paper" else "reirl_auto", _linear_score(theta, mean, std),
                         status=fit.status, rollouts=F.shape[0],
                         sample_success=float(samples["ev"]["caught"].double().mean()), theta=theta, info=info)


def learn_mean_difference(samples: dict, expert_counts: torch.Tensor) -> LearnedReward:
    """The control ``theta = f_hat - E_pi f`` on standardized counts (no fit; the first step of Eq. (8))."""
    theta = ((expert_counts - samples["mean"]) / samples["std"]).mean(0) - samples["F"].mean(0)
    return LearnedReward("mean_difference", _linear_score(theta, samples["mean"], samples["std"]),
                         rollouts=samples["F"].shape[0],
                         sample_success=float(samples["ev"]["caught"].double().mean()), theta=theta,
                         info={"theta_norm": round(float(theta.norm()), 3)})


def learn_mmp(task: "BallInCupTask", pi: "ExplorationMixture", expert_counts: torch.Tensor, n: int,
              g: torch.Generator, settings: dict | None = None) -> LearnedReward:
    """Model-free MMP with N policy-search rollouts per round (the paper's SARSA trials per step).

    MMP standardizes with a first batch of N // 3 of its own exploration rollouts and the demonstrations;
    the batch and f_hat start its pool of trajectories (:data:`MMP`). ``status`` is ``"unconverged"`` when the cap of rounds was hit before the hinge
    converged (a failed fit).
    """
    from reirl_torch.baselines.mmp_continuous import mmp_policy_search

    s = {**MMP, **(settings or {})}
    state = {"caught": 0, "seen": 0}

    def simulate(z: torch.Tensor) -> torch.Tensor:
        e = task.evaluate(z)
        state["caught"] += int(e["caught"].sum())
        state["seen"] += z.shape[0]
        return e["counts"]

    C0 = simulate(pi.sample(max(n // 3, 2), g))
    state["mean"], state["std"] = _standardizer(torch.cat([C0, expert_counts]))
    counts_of = lambda z: (simulate(z) - state["mean"]) / state["std"]  # noqa: E731
    F0 = (C0 - state["mean"]) / state["std"]
    fhat = ((expert_counts - state["mean"]) / state["std"]).mean(0)
    res = mmp_policy_search(fhat, counts_of, pi.sample, rollouts_per_step=n, steps=s["max_rounds"],
                            search_iterations=s["search_iterations"], regularization=s["regularization"],
                            tol=s["tol"], solve_tol=s["solve_tol"], solve_max_iter=s["solve_max_iter"],
                            initial_counts=F0, expert_in_pool=True, generator=g)
    theta = res.theta
    return LearnedReward("mmp", _linear_score(theta, state["mean"], state["std"]),
                         status="ok" if res.converged else "unconverged", rollouts=res.rollouts + F0.shape[0],
                         sample_success=state["caught"] / state["seen"], theta=theta,
                         info={"status": "ok" if res.converged else "unconverged", "converged": res.converged,
                               "rounds": res.rounds, "hinge": [round(h, 4) for h in res.hinge],
                               "violation": [round(v, 5) for v in res.violation],
                               "solve_gap": [float(f"{x:.3g}") for x in res.gap],
                               "nonzero": int((theta != 0).sum()), "theta_norm": round(float(theta.norm()), 3)})


def learn_random_theta(task: "BallInCupTask", pi: "ExplorationMixture", g: torch.Generator, n: int = 300) -> LearnedReward:
    """The control theta ~ N(0, I) on counts standardized with ``n`` draws of pi (must fail)."""
    mean, std = _standardizer(task.evaluate(pi.sample(n, g))["counts"])
    theta = torch.randn(mean.shape[0], generator=g, dtype=torch.float64)
    return LearnedReward("random_theta", _linear_score(theta, mean, std), rollouts=n, theta=theta)


def true_objective() -> LearnedReward:
    """The control: the shaped objective the demonstrations were synthesized with."""
    return LearnedReward("true_objective", lambda ev: ev["shaped"])


def in_cup_only(num_bases: int) -> LearnedReward:
    """Optional control: the sparse proxy reward (raw summed in-cup indicator)."""
    theta = torch.zeros(len(FEATURE_NAMES) * num_bases, dtype=torch.float64)
    theta.view(len(FEATURE_NAMES), num_bases)[FEATURE_NAMES.index("in_cup")] = 1.0
    return LearnedReward("in_cup_only", lambda ev: ev["counts"] @ theta, theta=theta)
