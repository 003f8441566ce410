"""Figure 4 of the paper: ball-in-a-cup success rate vs. number of sampled trajectories (section 5.3).

Protocol (the settings are module constants, declared with their reasons; details in docs/ball_in_cup.md):

1. 17 synthesized successful movements (``reirl_torch/data/ball_in_cup_demos.pt``, made by
   ``recipes/ball_in_cup/make_demos.py``): 10 expert demonstrations, 7 held out.
2. Exploration distribution ``pi`` (:class:`ExplorationMixture`): an equal mixture over the 10
   demonstrations and the scales :data:`SAMPLE_SCALES` of ``N(z_d, s^2 I)`` in movement-parameter space,
   i.e. the demonstrations with exploration noise from fine to broad; only ~1-2 % of its movements catch
   (``sample_success`` is recorded per N). The open-loop dynamics are deterministic given z (nominal
   start), so trajectory densities are parameter densities and D(tau) cancels in Eq. (8): the log
   importance weights are exactly ``ln U(z) - ln pi(z)``. Baselines U (``baseline=``):
   ``"sampling"`` (default): U = pi, weights 1 (the baseline policy is the user's exploration policy);
   ``"broad"``: U = the broadest component ``(1/10) sum_d N(z_d, s_max^2 I)``, exact log-mixture weights
   (bounded by ``len(SAMPLE_SCALES)`` because U is a component of pi), tempered (``ln w <- tau ln w``, the
   largest tau with ESS >= :data:`ESS_FLOOR` N) if they collapse. The ESS is recorded for every fit.
3. RE-IRL: N movements from pi; the 290 time-localized features (29 x 10 Gaussians) summed over the 200
   steps (gamma = 1) and standardized with the N samples' mean/std; theta minimizes
   ``reirl_torch.objectives.negative_dual`` + ``sum_i eps_i |theta_i|`` (FISTA), Hoeffding eps (section 4.1).
   Features constant over the N samples get theta_i = 0 (the samples say nothing about them).
4. Model-free MMP (:func:`reirl_torch.baselines.mmp_continuous.mmp_policy_search`): :data:`MMP_STEPS`
   subgradient steps; at each, a cross-entropy policy search started from pi consumes N NEW rollouts on the
   loss-augmented reward (N = the x-axis, as SARSA's trials in Figure 2), so MMP uses ``MMP_STEPS * N``.
5. Test: each of the 7 held-out movements is perturbed by the fixed parameter norm
   :data:`PERTURBATION_NORM` in a random direction (re-drawn until it misses the rim centre by >= 3 cm);
   a local CEM search (:data:`SEARCH`) scored ONLY by the learned reward theta . f runs from each start;
   success = its best movement catches the ball. Controls (per run seed, independent of N):
   ``expert_reward`` (the same search on the true shaped objective), ``random_theta`` (a reward with
   theta ~ N(0, I) on the standardized features: must fail) and ``in_cup_only`` (the sparse proxy
   reward, the summed in-cup indicator: does the test need shaping?).
6. Every record also has ``spearman``: the rank correlation of its reward with the true shaped objective
   over 210 held-out movements (the 7 held-out movements perturbed by norms in [0, 2 * PERTURBATION_NORM]).

Example:
    >>> from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup
    >>> recs = reproduce_ball_in_cup(quick=True, out="/tmp/bic")  # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import (
    FEATURE_NAMES,
    HORIZON,
    BallInCupFeatures,
    BallInCupSimulator,
    MovementPrimitive,
    shaped_objective,
    trajectory_outcome,
)
from reirl_torch.fit import fit_reirl, fit_reirl_proximal
from reirl_torch.objectives import effective_sample_size

__all__ = [
    "DEMOS_PATH",
    "SAMPLE_SCALES",
    "PERTURBATION_NORM",
    "SEARCH",
    "MMP_STEPS",
    "ESS_FLOOR",
    "METHODS",
    "CONTROLS",
    "load_demos",
    "BallInCupTask",
    "ExplorationMixture",
    "cem_search",
    "fit_reirl_theta",
    "perturb_movements",
    "spearman",
    "calibrate_perturbation",
    "reproduce_ball_in_cup",
    "summarize",
    "format_table",
    "plot_figure4",
    "plot_weights",
]

SAMPLE_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0)
"""Exploration scales of pi (per-parameter std around each demonstration). Declared before any RE-IRL run:
measured catch rates of N(z_d, s^2 I) are 4.5 % (s = 0.5), 0-0.7 % (1.0) and 0 % (2.0), so the mixture
catches ~2 % of the time ("only a small share may already catch") while still covering near-misses
(0.5), broad variations (2.0, parameter norm ~13 = the distance to the held-out movements) and between."""

PERTURBATION_NORM = 8.0
"""Parameter norm of the held-out starts' perturbation, declared before the runs by the rule of
:func:`calibrate_perturbation` (calibration seeds 900-901, true and random-theta rewards only, no IRL):
the largest norm of the grid (2, 4, 6, 8) for which the search on the true shaped objective recovers
>= 6/7 on average while the random-theta search recovers <= 1/7. Measured (true / random theta, mean of
the 2 seeds): norm 2: 1.00 / 0.14; 4: 1.00 / 0.00; 6: 0.86 / 0.00; 8: 0.93 / 0.00 -> 8. The previous
protocol perturbed by the smallest multiple of 0.25 that missed (norms 0.5-4)."""

SEARCH = {"population": 20, "elites": 5, "iterations": 10, "std_floor_fraction": 0.25}
"""Local test search (CEM) per start: 200 rollouts; initial std PERTURBATION_NORM / sqrt(42) per parameter
(the search's sphere has the perturbation's radius), floored at 1/4 of it (exploration floor)."""

MMP_STEPS = 5
"""Subgradient steps of model-free MMP; each runs a policy search with N rollouts (3 CEM iterations of N/3).
Set by the compute budget (MMP uses 5 N rollouts per fit; the whole reproduction must stay <= 15 min on
2 cores), not by results."""

ESS_FLOOR = 0.05
"""``baseline="broad"``: weights whose ESS is below 5 % of N are tempered to reach it."""

METHODS = ("reirl", "reirl_auto", "mmp")
"""``reirl``: the paper's setting (Hoeffding epsilon, no l2); ``reirl_auto``: the same samples with ``l2`` and
the epsilon scale (0 or 1 x Hoeffding's) chosen by the held-out rule (``fit_reirl(regularization="auto")``,
:data:`reirl_torch.selection.DEFAULT_GRID`), declared before any run. A fit whose dual is unbounded or that
did not converge is recorded with its ``status`` and no success rate (it is not a result; no search is run)."""
CONTROLS = ("expert_reward", "random_theta", "in_cup_only")
SAMPLES = (100, 300, 1000)
"""Default N grid: 100 (the point that must be below the best), 1000 (the paper's 100 % claim), and
300 between; three runs (the paper's) of this grid fit the 15-minute budget."""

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


def _generator(*parts: object) -> torch.Generator:
    """A generator seeded by its purpose only (run seed, stream name, N, ...): records depend on their own key."""
    return torch.Generator().manual_seed(zlib.crc32(repr(parts).encode()))


def _unit_directions(n: int, p: int, g: torch.Generator) -> torch.Tensor:
    u = torch.randn(n, p, generator=g, dtype=torch.float64)
    return u / u.norm(dim=1, keepdim=True)


def perturb_movements(
    task: BallInCupTask,
    z: torch.Tensor,
    generator: torch.Generator,
    *,
    norm: float = PERTURBATION_NORM,
    min_miss: float = 0.03,
    max_tries: int = 50,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Perturb each movement by the fixed parameter ``norm`` along a random direction that makes it miss.

    ``z + norm * u`` with u uniform on the unit sphere, re-drawn (per movement) until the movement no
    longer catches and the ball passes the rim plane >= ``min_miss`` from the rim centre (or never comes
    down through it): the paper's "perturbed ... ensuring that the ball is not directly caught".

    Returns:
        ``(z_perturbed [S, P], tries [S])``.

    Example:
        >>> task = BallInCupTask()
        >>> zp, tries = perturb_movements(task, load_demos()["params"][:2], torch.Generator().manual_seed(0))
        >>> [round(float(x), 6) for x in (zp - load_demos()["params"][:2]).norm(dim=1)]
        [8.0, 8.0]
    """
    if not (norm > 0 and math.isfinite(norm)):
        raise ValueError(f"perturb_movements: norm must be a positive finite number, got {norm!r}.")
    S, P = z.shape
    out = z.to(torch.float64).clone()
    tries = torch.zeros(S, dtype=torch.long)
    todo = torch.arange(S)
    for _ in range(max_tries):
        cand = z[todo].to(torch.float64) + norm * _unit_directions(len(todo), P, generator)
        ev = task.evaluate(cand)
        ok = (~ev["caught"]) & (ev["rim_distance"] >= min_miss)
        out[todo[ok]] = cand[ok]
        tries[todo] += 1
        todo = todo[~ok]
        if len(todo) == 0:
            return out, tries
    raise RuntimeError(
        f"perturb_movements: movements {todo.tolist()} still catch (or pass < {min_miss} m from the rim centre) "
        f"after {max_tries} random directions of norm {norm}; use a larger norm."
    )


# ----------------------------------------------------------------------------------------------------
# Exploration distribution pi and baseline U
# ----------------------------------------------------------------------------------------------------


class ExplorationMixture:
    """``pi(z) = 1/(M J) sum_m sum_j N(z; c_m, s_j^2 I)``: Gaussian exploration around M centres at J scales.

    Args:
        centres: ``[M, P]`` centres (the demonstrations' movement parameters).
        scales: per-parameter standard deviations ``s_j``.

    Example:
        >>> pi = ExplorationMixture(torch.zeros(2, 3, dtype=torch.float64), (0.5, 2.0))
        >>> z = pi.sample(5, torch.Generator().manual_seed(0))
        >>> z.shape, pi.log_prob(z).shape
        (torch.Size([5, 3]), torch.Size([5]))
    """

    def __init__(self, centres: torch.Tensor, scales: Sequence[float]) -> None:
        if centres.ndim != 2 or centres.shape[0] == 0:
            raise ValueError(f"centres must be a non-empty [M, P] tensor, got shape {tuple(centres.shape)}.")
        scales = tuple(float(s) for s in scales)
        if not scales or any(not (s > 0 and math.isfinite(s)) for s in scales):
            raise ValueError(f"scales must be positive finite numbers, got {scales!r}.")
        self.centres = centres.to(torch.float64)
        self.scales = scales

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``[n, P]`` draws (component = uniform centre x uniform scale)."""
        M, P = self.centres.shape
        m = torch.randint(0, M, (n,), generator=generator)
        j = torch.randint(0, len(self.scales), (n,), generator=generator)
        s = torch.tensor(self.scales, dtype=torch.float64)[j]
        return self.centres[m] + s[:, None] * torch.randn(n, P, generator=generator, dtype=torch.float64)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """Exact ``ln pi(z)``, ``[n]`` (logsumexp over the M J components)."""
        P = z.shape[1]
        d2 = torch.cdist(z.to(torch.float64), self.centres) ** 2  # [n, M]
        parts = [
            -0.5 * d2 / s**2 - P * math.log(s) - 0.5 * P * math.log(2 * math.pi) for s in self.scales
        ]
        return torch.logsumexp(torch.cat(parts, 1), 1) - math.log(self.centres.shape[0] * len(self.scales))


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
    mean = counts.mean(0)
    std = counts.std(0)
    std = torch.where(std > 1e-8 * (1 + mean.abs()), std, torch.ones_like(std))
    return mean, std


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


def _run_search(task: BallInCupTask, run: dict, score: Callable[[torch.Tensor], torch.Tensor],
                g: torch.Generator, search: dict) -> tuple[float, int]:
    """CEM from the run's 7 perturbed starts under ``score``; ``(success rate, rollouts used)``."""
    before = task.num_rollouts
    z_best, _ = cem_search(
        score,
        run["z_start"],
        run["std0"],
        population=search["population"],
        elites=search["elites"],
        iterations=search["iterations"],
        std_floor=search["std_floor_fraction"] * run["std0"],
        generator=g,
    )
    rate = float(task.evaluate(z_best)["caught"].to(torch.float64).mean())
    return rate, task.num_rollouts - before


def _linear_reward(task: BallInCupTask, theta: torch.Tensor, mean: torch.Tensor, std: torch.Tensor):
    return lambda z: ((task.evaluate(z)["counts"] - mean) / std) @ theta


def calibrate_perturbation(
    norms: Sequence[float] = (2.0, 4.0, 6.0, 8.0),
    seeds: Sequence[int] = (900, 901),
    search: dict | None = None,
    verbose: bool = True,
) -> list[dict]:
    """The rule that declares :data:`PERTURBATION_NORM`, run once, BEFORE the reproduction (no IRL involved).

    For each norm and calibration seed: perturb the 7 held-out movements (:func:`perturb_movements`), run
    the test search on (a) the true shaped objective and (b) a random-theta reward (theta ~ N(0, I) on
    standardized features; standardizer from 300 draws of pi). The declared norm is the largest one whose
    mean true-reward success is >= 6/7 and random-theta success <= 1/7.

    Returns:
        One record per (norm, seed): ``{"norm", "seed", "true", "random_theta"}`` success rates.
    """
    search = dict(SEARCH if search is None else search)
    task = BallInCupTask()
    demos = load_demos()
    z_all = demos["params"].to(torch.float64)
    z_exp, z_held = z_all[demos["expert_index"]], z_all[demos["heldout_index"]]
    pi = ExplorationMixture(z_exp, SAMPLE_SCALES)
    out = []
    for norm in norms:
        for s in seeds:
            z_start, _ = perturb_movements(task, z_held, _generator(s, "perturb"), norm=norm)
            std0 = torch.full((z_held.shape[0], 1), norm / math.sqrt(z_all.shape[1]), dtype=torch.float64)
            run = {"z_start": z_start, "std0": std0}
            true_rate, _ = _run_search(task, run, lambda z: task.evaluate(z)["shaped"], _generator(s, "expert"), search)
            mean, std = _standardizer(task.evaluate(pi.sample(300, _generator(s, "control")))["counts"])
            theta_r = torch.randn(mean.shape[0], generator=_generator(s, "random_theta"), dtype=torch.float64)
            rnd, _ = _run_search(task, run, _linear_reward(task, theta_r, mean, std), _generator(s, "random"), search)
            out.append({"norm": float(norm), "seed": int(s), "true": true_rate, "random_theta": rnd})
            if verbose:
                print(f"[calibrate] norm {norm} seed {s}: true {true_rate:.3f} random_theta {rnd:.3f}", flush=True)
    return out


# ----------------------------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------------------------


def _key_weights(theta: torch.Tensor, num_bases: int) -> dict[str, list[float]]:
    th = theta.reshape(len(FEATURE_NAMES), num_bases)
    return {n: [round(float(x), 6) for x in th[FEATURE_NAMES.index(n)]] for n in ("in_cup", "distance")}


def reproduce_ball_in_cup(
    seeds: int = 3,
    samples: Sequence[int] = SAMPLES,
    seed: int = 0,
    out: str | Path = "runs/ball_in_cup",
    quick: bool = False,
    *,
    sample_scales: Sequence[float] = SAMPLE_SCALES,
    baseline: str = "sampling",
    perturbation_norm: float = PERTURBATION_NORM,
    epsilon: float | None = None,
    delta: float = 0.1,
    search: dict | None = None,
    mmp_steps: int = MMP_STEPS,
    methods: Sequence[str] = METHODS + CONTROLS,
    verbose: bool = True,
) -> list[dict]:
    """Run the Figure-4 protocol; write ``out/results.json``, ``out/figure.png`` and ``out/weights.png``.

    Args:
        seeds: independent runs (3 in the paper); run r uses seed ``seed + r``.
        samples: numbers N of sampled trajectories (MMP: rollouts of its policy search per step).
        seed: base seed.
        out: output directory.
        quick: tiny end-to-end run for tests (1 seed, N in (30, 60), tiny search, 2 MMP steps): seconds.
        sample_scales: exploration scales of pi (:data:`SAMPLE_SCALES`).
        baseline: ``"sampling"`` (U = pi, log weights 0) or ``"broad"`` (U = the broadest component of pi,
            exact weights, tempered below :data:`ESS_FLOOR`).
        perturbation_norm: parameter norm of the held-out starts' perturbation (:data:`PERTURBATION_NORM`).
        epsilon: L1 threshold eps_i of constraint (3) on standardized features; ``None`` (default) uses
            Hoeffding's bound of section 4.1, ``eps_i = sqrt(-ln(1 - delta) / (2 n)) * range_i`` with n = 10
            demonstrations and range_i the range of feature count i over the sampled trajectories.
        delta: the confidence probability of that bound.
        search: test search settings (default :data:`SEARCH`).
        mmp_steps: subgradient steps of MMP (:data:`MMP_STEPS`).
        methods: which of "reirl", "mmp", "expert_reward", "random_theta", "in_cup_only" to run.
        verbose: print progress and the summary table.

    Returns:
        Records ``{"method", "num_samples", "seed", "success_rate", "rollouts", "test_rollouts",
        "sample_success", "spearman", ...}`` (RE-IRL adds ``ess``, ``ess_fit``, ``temper``).
    """
    from reirl_torch.baselines.mmp_continuous import mmp_policy_search

    from reirl_torch.validation import check_reproduce_args

    check_reproduce_args(seeds, samples, 1, seed)
    if baseline not in ("sampling", "broad"):
        raise ValueError(f"baseline must be 'sampling' or 'broad', got {baseline!r}.")
    unknown = set(methods) - set(METHODS + CONTROLS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; known: {METHODS + CONTROLS}.")
    samples = tuple(int(n) for n in samples)
    if min(samples) < 6:
        raise ValueError(f"every N must be >= 6 (MMP's policy search needs >= 2 rollouts per iteration); got samples={samples}.")
    search = dict(SEARCH if search is None else search)
    if quick:
        seeds, samples, mmp_steps = 1, (30, 60), 2
        search = {"population": 6, "elites": 2, "iterations": 2, "std_floor_fraction": 0.25}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start, c_start = time.time(), time.process_time()
    demos = load_demos()
    z_all = demos["params"].to(torch.float64)
    z_exp = z_all[demos["expert_index"]]
    z_held = z_all[demos["heldout_index"]]
    task = BallInCupTask()
    P = z_all.shape[1]
    num_bases = task.feature_map.num_features // len(FEATURE_NAMES)
    pi = ExplorationMixture(z_exp, sample_scales)
    U = ExplorationMixture(z_exp, (max(sample_scales),))
    expert_counts_raw = task.evaluate(z_exp)["counts"]
    n_demos = z_exp.shape[0]
    records: list[dict] = []

    def log(msg: str) -> None:
        if verbose:
            print(f"[ball_in_cup {time.time() - t_start:6.1f}s] {msg}", flush=True)

    def save() -> None:
        (out / "results.json").write_text(json.dumps(records, indent=1))

    # per run: perturbed starts and the held-out evaluation set of the rank correlation (both N-independent)
    runs = []
    for r in range(seeds):
        run_seed = seed + r
        z_start, tries = perturb_movements(task, z_held, _generator(run_seed, "perturb"), norm=perturbation_norm)
        g = _generator(run_seed, "spearman")
        k = 5 if quick else 30  # movements per held-out start in the rank-correlation set
        radii = torch.rand(z_held.shape[0], k, 1, generator=g, dtype=torch.float64) * 2 * perturbation_norm
        z_eval = (z_held[:, None] + radii * _unit_directions(z_held.shape[0] * k, P, g).reshape(-1, k, P)).reshape(-1, P)
        ev = task.evaluate(z_eval)
        std0 = torch.full((z_held.shape[0], 1), perturbation_norm / math.sqrt(P), dtype=torch.float64)
        runs.append({"seed": run_seed, "z_start": z_start, "std0": std0, "eval": ev})
        log(f"seed {run_seed}: starts perturbed by norm {perturbation_norm} (direction draws {tries.tolist()})")

    def record(method: str, n: int | None, run: dict, rate: float, test_rollouts: int, rollouts: int,
               sample_success: float | None, reward_on_eval: torch.Tensor, **extra) -> dict:
        rec = {
            "method": method,
            "num_samples": n,
            "seed": run["seed"],
            "status": "ok",
            "success_rate": rate,
            "rollouts": rollouts,
            "test_rollouts": test_rollouts,
            "sample_success": sample_success,
            "spearman": spearman(reward_on_eval, run["eval"]["shaped"]),
            "perturbation_norm": perturbation_norm,
            **extra,
        }
        records.append(rec)
        save()
        log(
            f"seed {run['seed']} N={n}: {method} "
            + (f"success {rate:.3f}" if rate is not None else f"FAILED FIT ({rec['status']})") + f" spearman {rec['spearman']:+.3f} "
            f"rollouts {rollouts}" + ("" if sample_success is None else f" (samples catching {sample_success:.3f})")
            + "".join(f" {k}={v}" for k, v in extra.items() if k in ("ess", "ess_fit", "temper"))
        )
        return rec

    # controls: independent of N (num_samples = None)
    for run in runs:
        rs = run["seed"]
        if "expert_reward" in methods:
            rate, tr = _run_search(task, run, lambda z: task.evaluate(z)["shaped"], _generator(rs, "expert"), search)
            record("expert_reward", None, run, rate, tr, 0, None, run["eval"]["shaped"])
        if "random_theta" in methods or "in_cup_only" in methods:
            z_c = pi.sample(300 if not quick else 30, _generator(rs, "control"))
            mean, std = _standardizer(task.evaluate(z_c)["counts"])
        if "random_theta" in methods:
            theta_r = torch.randn(mean.shape[0], generator=_generator(rs, "random_theta"), dtype=torch.float64)
            rate, tr = _run_search(task, run, _linear_reward(task, theta_r, mean, std), _generator(rs, "random"), search)
            record("random_theta", None, run, rate, tr, len(z_c), None,
                   ((run["eval"]["counts"] - mean) / std) @ theta_r)
        if "in_cup_only" in methods:
            theta_c = torch.zeros(mean.shape[0], dtype=torch.float64)
            theta_c.view(len(FEATURE_NAMES), num_bases)[FEATURE_NAMES.index("in_cup")] = 1.0
            cup = lambda z: task.evaluate(z)["counts"] @ theta_c  # noqa: E731 (raw counts: summed in-cup steps)
            rate, tr = _run_search(task, run, cup, _generator(rs, "in_cup_only"), search)
            record("in_cup_only", None, run, rate, tr, 0, None, run["eval"]["counts"] @ theta_c)

    for N in samples:  # N outer, runs inner: an interrupted run still has every seed of the small N
        for run in runs:
            rs = run["seed"]
            for method in [m for m in ("reirl", "reirl_auto") if m in methods]:
                z_s = pi.sample(N, _generator(rs, "reirl", N))  # the same samples for both rows
                ev = task.evaluate(z_s)
                mean, std = _standardizer(ev["counts"])
                F = (ev["counts"] - mean) / std
                fhat = ((expert_counts_raw - mean) / std).mean(0)
                if baseline == "sampling":
                    log_w, temper = torch.zeros(N, dtype=torch.float64), 1.0
                else:
                    log_w, temper = _tempered(U.log_prob(z_s) - pi.log_prob(z_s), ESS_FLOOR)
                ess = float(effective_sample_size(log_w))
                if epsilon is None:
                    eps = math.sqrt(-math.log(1.0 - delta) / (2 * n_demos)) * (F.max(0).values - F.min(0).values)
                else:
                    eps = torch.full((F.shape[1],), float(epsilon), dtype=torch.float64)
                varied = (F.max(0).values - F.min(0).values) > 0
                theta = torch.zeros(F.shape[1], dtype=torch.float64)
                auto = {} if method == "reirl" else {
                    "regularization": "auto", "seed": rs,
                    "expert_trajectory_counts": ((expert_counts_raw - mean) / std)[:, varied]}
                fit = fit_reirl(fhat[varied], F[:, varied], None if baseline == "sampling" else log_w, eps[varied],
                                optimizer="proximal", l2=0.0, warn=False, **auto)
                theta[varied] = fit.theta
                ess_fit = float(effective_sample_size(F @ theta + log_w))
                trust = {"status": fit.status, "fit_diagnostics": fit.diagnostics.as_dict(), "l2": fit.l2,
                         **({"selection": fit.selection} if fit.selection is not None else {})}
                if fit.status == "ok":
                    rate, tr = _run_search(task, run, _linear_reward(task, theta, mean, std),
                                           _generator(rs, f"{method}-search", N) if method != "reirl"
                                           else _generator(rs, "reirl-search", N), search)
                else:  # not a result: no success rate is reported for it
                    rate, tr = None, 0
                record(method, N, run, rate, tr, N, float(ev["caught"].double().mean()),
                       ((run["eval"]["counts"] - mean) / std) @ theta,
                       ess=round(ess, 1), ess_fit=round(ess_fit, 1), temper=round(temper, 4),
                       nonzero=int((theta != 0).sum()), theta_norm=round(float(theta.norm()), 3),
                       key_weights=_key_weights(theta, num_bases), **trust)
            if "mmp" in methods:
                g = _generator(rs, "mmp", N)
                state: dict = {"caught": 0, "seen": 0}

                def counts_of(z: torch.Tensor, state=state) -> torch.Tensor:
                    e = task.evaluate(z)
                    state["caught"] += int(e["caught"].sum())
                    state["seen"] += z.shape[0]
                    if "mean" not in state:  # MMP's own standardizer: its first batch of exploration rollouts
                        state["mean"], state["std"] = _standardizer(e["counts"])
                    return (e["counts"] - state["mean"]) / state["std"]

                # MMP's standardizer (and so its f_hat) comes from a first batch of its own exploration rollouts
                F0 = counts_of(pi.sample(max(N // 3, 2), g))
                fhat_m = ((expert_counts_raw - state["mean"]) / state["std"]).mean(0)
                res = mmp_policy_search(
                    fhat_m, counts_of, pi.sample, rollouts_per_step=N, steps=mmp_steps, search_iterations=3,
                    generator=g,
                )
                theta_m = res.theta
                rate, tr = _run_search(task, run, _linear_reward(task, theta_m, state["mean"], state["std"]),
                                       _generator(rs, "mmp-search", N), search)
                record("mmp", N, run, rate, tr, res.rollouts + F0.shape[0], state["caught"] / state["seen"],
                       ((run["eval"]["counts"] - state["mean"]) / state["std"]) @ theta_m,
                       steps=mmp_steps, nonzero=int((theta_m != 0).sum()),
                       theta_norm=round(float(theta_m.norm()), 3), key_weights=_key_weights(theta_m, num_bases))
    elapsed, cpu = time.time() - t_start, time.process_time() - c_start
    for rec in records:
        rec["elapsed_s"] = round(elapsed, 1)
        rec["cpu_s"] = round(cpu, 1)
    save()
    plot_figure4(records, out / "figure.png")
    plot_weights(records, out / "weights.png")
    if verbose:
        print(format_table(records))
    log(f"done: {task.num_rollouts} rollouts, {elapsed:.1f}s wall, {cpu:.1f}s CPU of this process; "
        f"wrote {out / 'results.json'}, {out / 'figure.png'}, {out / 'weights.png'}")
    return records


def summarize(records: list[dict], metric: str = "success_rate") -> dict[tuple[str, int | None], tuple[float, float, int]]:
    """``{(method, N): (mean, std, runs)}`` of ``metric`` (std over runs, ddof 0; controls have N = None) over
    the fits that are results (``status == "ok"``)."""
    groups: dict[tuple[str, int | None], list[float]] = {}
    for r in records:
        if r.get(metric) is None or r.get("status", "ok") != "ok":  # a failed fit is not a result
            continue
        n = None if r["num_samples"] is None else int(r["num_samples"])
        groups.setdefault((r["method"], n), []).append(float(r[metric]))
    out = {}
    order = list(METHODS + CONTROLS)
    for key in sorted(groups, key=lambda k: (order.index(k[0]) if k[0] in order else 99, k[1] or 0)):
        t = torch.tensor(groups[key], dtype=torch.float64)
        out[key] = (float(t.mean()), float(t.std(unbiased=False)), len(groups[key]))
    return out


def format_table(records: list[dict]) -> str:
    """Plain-text summary: one row per (method, N), mean +- std over runs of success, sample success,
    rank correlation with the true objective, and the mean rollouts each method used to learn.

    Example:
        >>> recs = [{"method": "reirl", "num_samples": 100, "seed": 0, "success_rate": 0.5,
        ...          "sample_success": 0.01, "spearman": 0.4, "rollouts": 100}]
        >>> print(format_table(recs).splitlines()[-1])
        reirl           100     0.500 +- 0.000     0.010 +- 0.000    +0.400 +- 0.000       100     1
    """
    cols = ("success_rate", "sample_success", "spearman")
    sums = {c: summarize(records, c) for c in cols + ("rollouts",)}
    failed: dict[tuple[str, int | None], list[int]] = {}
    for r in records:
        f = failed.setdefault((r["method"], r["num_samples"]), [0, 0])
        f[0] += int(r.get("status", "ok") != "ok")
        f[1] += 1
    head = (f"{'method':13s} {'N':>5s} {'success (7 starts)':>18s} {'samples catching':>18s} "
            f"{'Spearman vs true':>17s} {'rollouts':>9s}  runs" + ("  failed" if any(v[0] for v in failed.values()) else ""))
    lines = ["Figure 4 (ball-in-a-cup); N = sampled trajectories (MMP: policy-search rollouts per step)", head,
             "-" * len(head)]
    for key, (_, _, n_runs) in sums["success_rate"].items():
        cells = []
        for c in cols:
            v = sums[c].get(key)
            fmt = "{:+.3f} +- {:.3f}" if c == "spearman" else "{:.3f} +- {:.3f}"
            cells.append(f"{fmt.format(v[0], v[1]):>18s}" if v else f"{'-':>18s}")
        ro = sums["rollouts"].get(key)
        n = "-" if key[1] is None else str(key[1])
        f = failed.get(key, [0, 0])
        lines.append(f"{key[0]:13s} {n:>5s} " + " ".join(cells) + f" {ro[0] if ro else 0:>9.0f} {n_runs:>5d}"
                     + (f"  {f[0]}/{f[1]}" if f[0] else ""))
    for key, (nf, nall) in failed.items():  # every fit of this row failed: the row says so
        if nf and key not in sums["success_rate"]:
            n = "-" if key[1] is None else str(key[1])
            lines.append(f"{key[0]:13s} {n:>5s} {'failed':>18s} {'-':>18s} {'-':>18s} {0:>9d} {0:>5d}  {nf}/{nall}")
    return "\n".join(lines)


def plot_figure4(records: list[dict], path: str | Path) -> None:
    """Figure 4: success rate vs. N (log x), mean +- std over runs; controls as horizontal bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = summarize(records)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    labels = {"reirl": "RE IRL", "reirl_auto": "RE IRL, l2 from held-out demos", "mmp": "MMP (model-free, policy search)"}
    styles = {"reirl": "o-", "reirl_auto": "P-", "mmp": "s-"}
    xs = sorted({n for (_, n) in stats if n is not None}) or [1]
    for m in METHODS:
        pts = sorted((n, mu, sd) for (mm, n), (mu, sd, _) in stats.items() if mm == m and n is not None)
        if pts:
            n, mu, sd = zip(*pts)
            ax.errorbar(n, mu, yerr=sd, fmt=styles[m], capsize=3, label=labels[m])
    ctl = {"expert_reward": ("k:", "search on the true reward"), "random_theta": ("r--", "random theta (control)"),
           "in_cup_only": ("g-.", "in-cup indicator only")}
    for m, (st, lab) in ctl.items():
        v = stats.get((m, None))
        if v is not None:
            ax.plot([xs[0], xs[-1]], [v[0], v[0]], st, label=f"{lab}: {v[0]:.2f}")
    ax.set_xscale("log")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("sampled trajectories N (MMP: rollouts per subgradient step)")
    ax.set_ylabel("success rate (7 perturbed starts)")
    ax.set_title("Ball-in-a-cup (Figure 4), mean +- std over runs")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_weights(records: list[dict], path: str | Path, num_samples: int | None = None) -> None:
    """Learned time-localized weights of ``in_cup`` and ``distance`` (ball-rim) over the time bases.

    RE-IRL next to MMP at ``num_samples`` (default: the largest N <= 1000 in the records), mean +- std over
    runs; theta acts on standardized counts, so weights are comparable across features.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    have = sorted({r["num_samples"] for r in records if r["method"] in METHODS and "key_weights" in r})
    if not have:
        return
    if num_samples is None:
        small = [n for n in have if n <= 1000]
        num_samples = small[-1] if small else have[0]
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), sharey=False)
    for ax, feat in zip(axes, ("in_cup", "distance")):
        for m, st in (("reirl", "o-"), ("mmp", "s-")):
            w = [r["key_weights"][feat] for r in records
                 if r["method"] == m and r["num_samples"] == num_samples and "key_weights" in r
                 and r.get("status", "ok") == "ok"]
            if not w:
                continue
            t = torch.tensor(w, dtype=torch.float64)
            x = torch.arange(t.shape[1]) + 1
            mu, sd = t.mean(0), t.std(0, unbiased=False)
            ax.errorbar(x.tolist(), mu.tolist(), yerr=sd.tolist(), fmt=st, capsize=2,
                        label=f"{'RE IRL' if m == 'reirl' else 'MMP'} ({len(w)} runs)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"theta of '{feat}' (N = {num_samples})" + (" (ball-rim distance)" if feat == "distance" else ""),
                     fontsize=9)
        ax.set_xlabel("time basis (centres 0 ... 2 s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("weight on standardized counts")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
