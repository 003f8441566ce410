"""Figure 4 of the paper: ball-in-a-cup success rate vs. number of sampled trajectories (section 5.3).

Protocol (details and the reasons in docs/ball_in_cup.md):

1. 17 synthesized successful movements (``reirl_torch/data/ball_in_cup_demos.pt``, made by
   ``recipes/ball_in_cup/make_demos.py``): 10 expert demonstrations, 7 held out.
2. For each run seed and each N: N movements are sampled from ``pi`` = an equal mixture of Gaussians
   ``N(z_d, sigma_s^2 I)`` around the 10 demonstrations' parameters ``z_d`` and simulated. The baseline
   ``U`` of Eq. (2) is ``pi`` itself by default (``baseline="sampling"``: the baseline policy is "the
   demonstrator's movements with exploration noise"), so ``ln U/pi = 0``; ``baseline="gaussian"`` uses
   a broad zero-mean Gaussian ``U = N(0, sigma_U^2 I)`` over movement parameters and the exact
   ``ln U(z) - ln pi(z)`` (the open-loop dynamics are deterministic given z, so the trajectory densities
   reduce to parameter densities; D(tau) cancels).
3. RE-IRL: the 290 time-localized features (29 x 10 Gaussians) are summed over the 200 steps (gamma = 1),
   standardized with the sampled trajectories' mean/std, and ``theta`` minimizes
   ``reirl_torch.objectives.negative_dual`` (+ the L1 term eps * |theta|_1 by proximal gradient).
4. Model-free MMP (:func:`reirl_torch.baselines.mmp_continuous.mmp_subgradient`): subgradient descent on
   the structured hinge, the inner planner being the loss-augmented best of the same N sampled movements.
5. Test: from each of the 7 held-out movements, perturbed along a random direction just enough that the
   ball misses the rim centre by >= 3 cm, a local policy search (CEM with an exploration floor, scored
   ONLY by the learned reward theta . f) runs a fixed budget; success = its final movement catches the
   ball (in the cup for the last 0.2 s). ``expert_reward`` = the same search scored by the true shaped
   objective (independent of N; computed once per seed and recorded at every N).

Example:
    >>> from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup
    >>> recs = reproduce_ball_in_cup(quick=True, out="/tmp/bic")  # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import (
    HORIZON,
    BallInCupFeatures,
    BallInCupSimulator,
    MovementPrimitive,
    shaped_objective,
    trajectory_outcome,
)
from reirl_torch.fit import fit_reirl_proximal
from reirl_torch.objectives import discounted_feature_counts, negative_dual

__all__ = [
    "DEMOS_PATH",
    "load_demos",
    "BallInCupTask",
    "cem_search",
    "fit_reirl_theta",
    "perturb_movements",
    "reproduce_ball_in_cup",
    "plot_figure4",
]

DEMOS_PATH = Path(__file__).resolve().parent.parent / "data" / "ball_in_cup_demos.pt"


def load_demos(path: str | Path = DEMOS_PATH) -> dict:
    """Load the 17 synthesized movements (plain tensors; ``torch.load(weights_only=True)``).

    Keys: ``params`` ``[17, 42]`` float64 movement parameters, ``expert_index`` ``[10]``,
    ``heldout_index`` ``[7]``, plus the recorded ``observation``/``next_observation``/``action`` and
    movement-primitive settings (``num_bases``, ``duration``).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"ball-in-cup demonstrations not found at {path}; regenerate with "
            "`python recipes/ball_in_cup/make_demos.py`."
        )
    return torch.load(path, weights_only=True)


# ----------------------------------------------------------------------------------------------------
# Simulation + features of parameterized movements
# ----------------------------------------------------------------------------------------------------


class BallInCupTask:
    """Movement parameters -> rollouts, 290 feature counts, outcomes and the shaped objective.

    Args:
        nthread: mujoco.rollout threads.
        num_time_bases: Gaussians localizing the 29 features in time (10 in the paper).
        chunk: rollouts per ``mujoco.rollout`` call.

    Example:
        >>> task = BallInCupTask()
        >>> out = task.evaluate(torch.zeros(2, task.mp.num_params))
        >>> out["counts"].shape
        torch.Size([2, 290])
    """

    def __init__(self, nthread: int = 2, num_time_bases: int = 10, chunk: int = 512) -> None:
        from reirl_torch.features import TimeGaussianFeatures

        self.sim = BallInCupSimulator(nthread=nthread)
        self.mp = MovementPrimitive()
        self.feature_map = TimeGaussianFeatures(BallInCupFeatures(), num_bases=num_time_bases, horizon=HORIZON)
        self.chunk = int(chunk)
        self.num_rollouts = 0

    def rollout(self, z: torch.Tensor) -> TensorDict:
        """``[B, 42]`` parameters -> ``[B, T]`` trajectories (keys of BallInCupEnv)."""
        return self.sim.rollout(self.mp.accelerations(z))

    def counts(self, td: TensorDict) -> torch.Tensor:
        """``[B, 290]`` undiscounted feature counts (gamma = 1) of ``[B, T]`` trajectories."""
        # == discounted_feature_counts(self.feature_map(td), gamma=1) without materializing [B, T, 290]
        fm = self.feature_map
        f = fm.base(td).to(torch.float64)  # [B, T, 29]
        phi = fm.basis(td[keys.STEP_COUNT]).to(torch.float64)  # [B, T, 10]
        return torch.einsum("bti,btj->bij", f, phi).reshape(f.shape[0], fm.num_features)

    def evaluate(self, z: torch.Tensor) -> dict[str, torch.Tensor]:
        """Simulate ``[B, 42]`` movements in chunks: ``counts``, ``caught``, ``clean``, ``shaped``, ``rim_distance``."""
        parts: list[dict[str, torch.Tensor]] = []
        for i in range(0, z.shape[0], self.chunk):
            td = self.rollout(z[i : i + self.chunk])
            o = trajectory_outcome(td)
            parts.append(
                {
                    "counts": self.counts(td),
                    "caught": o["caught"],
                    "clean": o["clean"],
                    "rim_distance": o["rim_distance"],
                    "shaped": shaped_objective(td, o),
                }
            )
        self.num_rollouts += int(z.shape[0])
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


# ----------------------------------------------------------------------------------------------------
# Policy search (demonstration synthesis and the local test search)
# ----------------------------------------------------------------------------------------------------


def cem_search(
    score: Callable[[torch.Tensor], torch.Tensor],
    z0: torch.Tensor,
    std0: float | torch.Tensor,
    *,
    population: int = 30,
    elites: int = 6,
    iterations: int = 12,
    std_floor: float | torch.Tensor = 0.0,
    generator: torch.Generator | None = None,
    smoothing: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy search from S starts at once; returns the incumbents (best scored candidates).

    Each iteration samples ``population`` candidates ``N(mu_s, diag(std_s^2))`` per start (the current
    mean is re-evaluated among them), scores all ``S * population`` in one batch, refits mean/std to the
    ``elites`` best, and floors the std at ``std_floor`` (exploration floor against variance collapse).
    The result per start is the best candidate seen under ``score`` (selection uses ``score`` only).

    Args:
        score: ``[M, P]`` parameters -> ``[M]`` scores (higher is better).
        z0: ``[S, P]`` start means.
        std0: initial per-dimension std (scalar, ``[P]`` or ``[S, 1]``/``[S, P]``).
        population: candidates per start and iteration (incl. the mean).
        elites: candidates the mean/std are refit to.
        iterations: iterations.
        std_floor: lower bound on the std (same broadcasting as ``std0``).
        generator: torch RNG.
        smoothing: ``mu <- smoothing * mu + (1 - smoothing) * elite_mean``.

    Returns:
        ``(best_z [S, P], best_score [S])``.
    """
    S, P = z0.shape
    mu = z0.to(torch.float64).clone()
    std = torch.as_tensor(std0, dtype=torch.float64).expand(S, P).clone()
    floor = torch.as_tensor(std_floor, dtype=torch.float64).expand(S, P)
    best_z, best_s = mu.clone(), torch.full((S,), -math.inf, dtype=torch.float64)
    for _ in range(iterations):
        eps = torch.randn(S, population, P, generator=generator, dtype=torch.float64)
        eps[:, 0] = 0.0
        cand = mu.unsqueeze(1) + std.unsqueeze(1) * eps  # [S, pop, P]
        sc = score(cand.reshape(S * population, P)).reshape(S, population).to(torch.float64)
        top = sc.argmax(1)
        improved = sc.gather(1, top[:, None]).squeeze(1) > best_s
        best_z = torch.where(improved[:, None], cand[torch.arange(S), top], best_z)
        best_s = torch.where(improved, sc.gather(1, top[:, None]).squeeze(1), best_s)
        idx = sc.argsort(1, descending=True)[:, :elites]
        el = cand.gather(1, idx.unsqueeze(-1).expand(S, elites, P))
        mu = smoothing * mu + (1 - smoothing) * el.mean(1)
        std = torch.maximum(el.std(1), floor)
    return best_z, best_s


def perturb_movements(
    task: BallInCupTask,
    z: torch.Tensor,
    generator: torch.Generator,
    *,
    min_miss: float = 0.03,
    step: float = 0.25,
    max_norm: float = 10.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Perturb each movement along a random unit direction just enough that it misses.

    The perturbation ``delta * u`` (u uniform on the unit sphere of parameter space, delta on the grid
    ``step, 2 step, ...``) is the smallest for which the movement no longer catches and the ball passes
    the rim plane >= ``min_miss`` from the rim centre (or never comes down through it).

    Returns:
        ``(z_perturbed [S, P], delta [S])``.
    """
    S, P = z.shape
    u = torch.randn(S, P, generator=generator, dtype=torch.float64)
    u = u / u.norm(dim=1, keepdim=True)
    grid = torch.arange(1, int(max_norm / step) + 1, dtype=torch.float64) * step  # [G]
    cand = z.unsqueeze(1) + grid[None, :, None] * u.unsqueeze(1)  # [S, G, P]
    out = task.evaluate(cand.reshape(-1, P))
    miss = (~out["caught"]) & (out["rim_distance"] >= min_miss)
    miss = miss.reshape(S, -1)
    if not miss.any(1).all():
        raise RuntimeError("perturb_movements: no perturbation up to max_norm makes some movement miss.")
    first = miss.to(torch.long).argmax(1)
    delta = grid[first]
    return z + delta[:, None] * u, delta


# ----------------------------------------------------------------------------------------------------
# RE-IRL fit
# ----------------------------------------------------------------------------------------------------


# The L1 (epsilon) problem is solved by the proximal solver of the core fit module.
fit_reirl_theta = fit_reirl_proximal


def _log_mixture_density(z: torch.Tensor, centres: torch.Tensor, sigma: float) -> torch.Tensor:
    """``ln (1/M) sum_m N(z; centres_m, sigma^2 I)``, ``[N]``."""
    P = z.shape[1]
    d2 = torch.cdist(z, centres) ** 2  # [N, M]
    logn = -0.5 * d2 / sigma**2 - P * math.log(sigma) - 0.5 * P * math.log(2 * math.pi)
    return torch.logsumexp(logn, 1) - math.log(centres.shape[0])


# ----------------------------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------------------------


def _standardizer(counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean = counts.mean(0)
    std = counts.std(0)
    std = torch.where(std > 1e-8 * (1 + mean.abs()), std, torch.ones_like(std))
    return mean, std


def reproduce_ball_in_cup(
    seeds: int = 3,
    samples: Sequence[int] = (100, 200, 500, 1000, 2000),
    seed: int = 0,
    out: str | Path = "runs/ball_in_cup",
    quick: bool = False,
    *,
    sample_sigma: float = 0.25,
    baseline: str = "sampling",
    baseline_sigma: float = 10.0,
    epsilon: float | None = None,
    delta: float = 0.1,
    search_population: int = 24,
    search_elites: int = 6,
    search_iterations: int = 10,
    mmp_iterations: int = 200,
    methods: Sequence[str] = ("reirl", "mmp", "expert_reward"),
    verbose: bool = True,
) -> list[dict]:
    """Run the Figure-4 protocol; write ``out/results.json`` and ``out/figure.png``.

    Args:
        seeds: independent runs (3 in the paper); run r uses seed ``seed + r``.
        samples: numbers N of sampled trajectories.
        seed: base seed.
        out: output directory.
        quick: tiny end-to-end run for tests (1 seed, N in (30, 60), small search): < ~60 s.
        sample_sigma: std of the Gaussian noise added to demo parameters to sample movements.
        baseline: ``"sampling"`` (U = pi, log weights 0) or ``"gaussian"`` (U = N(0, baseline_sigma^2 I)).
        baseline_sigma: std of the Gaussian baseline.
        epsilon: L1 threshold eps_i of constraint (3) on standardized features; ``None`` (default) uses
            Hoeffding's bound of section 4.1, ``eps_i = sqrt(-ln(1 - delta) / (2 n)) * range_i`` with n = 10
            demonstrations and range_i the range of feature count i over the sampled trajectories.
        delta: the confidence probability of that bound.
        search_population, search_elites, search_iterations: local test search budget per start.
        mmp_iterations: subgradient steps of MMP.
        methods: which of "reirl", "mmp", "expert_reward" to run.
        verbose: print progress.

    Returns:
        List of records ``{"method", "num_samples", "seed", "success_rate", ...}``.
    """
    from reirl_torch.baselines.mmp_continuous import mmp_subgradient

    if baseline not in ("sampling", "gaussian"):
        raise ValueError(f"baseline must be 'sampling' or 'gaussian', got {baseline!r}.")
    from reirl_torch.validation import check_reproduce_args

    check_reproduce_args(seeds, samples, 1, seed)
    if quick:
        seeds, samples = 1, (30, 60)
        search_population, search_elites, search_iterations, mmp_iterations = 10, 3, 3, 50
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    demos = load_demos()
    z_all = demos["params"].to(torch.float64)
    z_exp = z_all[demos["expert_index"]]
    z_held = z_all[demos["heldout_index"]]
    task = BallInCupTask()
    P = z_all.shape[1]
    expert_counts_raw = task.evaluate(z_exp)["counts"]
    records: list[dict] = []

    def log(msg: str) -> None:
        if verbose:
            print(f"[ball_in_cup {time.time() - t_start:6.1f}s] {msg}", flush=True)

    def save() -> None:
        (out / "results.json").write_text(json.dumps(records, indent=1))

    # per run: perturbed starts, search set-up and the expert-reward search (independent of N)
    runs = []
    for r in range(seeds):
        run_seed = seed + r
        z_start, norms = perturb_movements(task, z_held, torch.Generator().manual_seed(run_seed))
        log(f"seed {run_seed}: perturbation norms {[round(float(d), 2) for d in norms]}")
        std0 = (norms / math.sqrt(P)).clamp(min=0.1)[:, None]
        runs.append({"seed": run_seed, "z_start": z_start, "std0": std0, "floor": 0.25 * std0})

    def search(run: dict, score_fn: Callable[[torch.Tensor], torch.Tensor], g: torch.Generator) -> float:
        z_best, _ = cem_search(
            score_fn,
            run["z_start"],
            run["std0"],
            population=search_population,
            elites=search_elites,
            iterations=search_iterations,
            std_floor=run["floor"],
            generator=g,
        )
        return float(task.evaluate(z_best)["caught"].to(torch.float64).mean())

    if "expert_reward" in methods:
        for run in runs:
            g = torch.Generator().manual_seed(10_000 + run["seed"])
            run["expert_rate"] = search(run, lambda z: task.evaluate(z)["shaped"], g)
            log(f"seed {run['seed']}: expert_reward success {run['expert_rate']:.3f}")

    for N in samples:  # N outer, runs inner: an interrupted run still has every seed of the small N
        for run in runs:
            run_seed = run["seed"]
            g = torch.Generator().manual_seed(1_000_000 * (run_seed + 1) + int(N))
            comp = torch.randint(0, z_exp.shape[0], (int(N),), generator=g)
            z_s = z_exp[comp] + sample_sigma * torch.randn(int(N), P, generator=g, dtype=torch.float64)
            ev = task.evaluate(z_s)
            mean, std = _standardizer(ev["counts"])
            F = (ev["counts"] - mean) / std
            fhat = ((expert_counts_raw - mean) / std).mean(0)
            if baseline == "sampling":
                log_w = None
            else:
                log_u = -0.5 * (z_s**2).sum(1) / baseline_sigma**2 - P * math.log(baseline_sigma)
                log_w = log_u - 0.5 * P * math.log(2 * math.pi) - _log_mixture_density(z_s, z_exp, sample_sigma)
            base = {"num_samples": int(N), "seed": run_seed, "sample_success": float(ev["caught"].double().mean())}

            def learned(theta: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
                return lambda z: ((task.evaluate(z)["counts"] - mean) / std) @ theta

            if "reirl" in methods:
                if epsilon is None:
                    n = z_exp.shape[0]
                    eps = math.sqrt(-math.log(1.0 - delta) / (2 * n)) * (F.max(0).values - F.min(0).values)
                else:
                    eps = torch.full((F.shape[1],), float(epsilon), dtype=torch.float64)
                theta = fit_reirl_theta(fhat, F, log_w, epsilon=eps)
                g = torch.Generator().manual_seed(20_000 + run_seed * 7919 + int(N))
                rate = search(run, learned(theta), g)
                records.append({"method": "reirl", **base, "success_rate": rate})
                log(f"seed {run_seed} N={N}: reirl success {rate:.3f} (samples catching {base['sample_success']:.2f})")
            if "mmp" in methods:
                theta_m = mmp_subgradient(fhat, F, iterations=mmp_iterations)
                g = torch.Generator().manual_seed(30_000 + run_seed * 7919 + int(N))
                rate = search(run, learned(theta_m), g)
                records.append({"method": "mmp", **base, "success_rate": rate})
                log(f"seed {run_seed} N={N}: mmp success {rate:.3f}")
            if "expert_rate" in run:
                records.append({"method": "expert_reward", **base, "success_rate": run["expert_rate"]})
            save()
    elapsed = time.time() - t_start
    for rec in records:
        rec["elapsed_s"] = round(elapsed, 1)
    save()
    plot_figure4(records, out / "figure.png")
    log(f"done: {task.num_rollouts} rollouts, {elapsed:.1f}s; wrote {out / 'results.json'} and {out / 'figure.png'}")
    return records


def summarize(records: list[dict]) -> dict[tuple[str, int], tuple[float, float, int]]:
    """``{(method, N): (mean, std, runs)}`` of the success rates (std over runs, ddof 0)."""
    groups: dict[tuple[str, int], list[float]] = {}
    for r in records:
        groups.setdefault((r["method"], int(r["num_samples"])), []).append(float(r["success_rate"]))
    out = {}
    for key, v in sorted(groups.items()):
        t = torch.tensor(v, dtype=torch.float64)
        out[key] = (float(t.mean()), float(t.std(unbiased=False)), len(v))
    return out


def plot_figure4(records: list[dict], path: str | Path) -> None:
    """Figure 4: success rate vs. sampled trajectories (log x), mean +- std over runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = summarize(records)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    labels = {"reirl": "RE IRL", "mmp": "MMP (model-free)", "expert_reward": "search on the true reward"}
    styles = {"reirl": "o-", "mmp": "s-", "expert_reward": "k:"}
    for m in ("reirl", "mmp", "expert_reward"):
        pts = sorted((n, mu, sd) for (mm, n), (mu, sd, _) in stats.items() if mm == m)
        if not pts:
            continue
        n, mu, sd = zip(*pts)
        ax.errorbar(n, mu, yerr=sd, fmt=styles[m], capsize=3, label=labels[m])
    ax.set_xscale("log")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("sampled trajectories")
    ax.set_ylabel("success rate (7 perturbed starts)")
    ax.set_title("Ball-in-a-cup (Figure 4)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
