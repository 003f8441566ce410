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

Example:
    >>> from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup
    >>> recs = reproduce_ball_in_cup(quick=True, out="runs/bic")  # doctest: +SKIP
"""

from __future__ import annotations

import functools
import json
import math
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import (
    ParameterMixture,
    FEATURE_NAMES,
    HORIZON,
    BallInCupFeatures,
    BallInCupSimulator,
    MovementPrimitive,
    shaped_objective,
    trajectory_outcome,
)
from reirl_torch.features.standardized import count_scales
from reirl_torch.fit import fit_reirl, fit_reirl_proximal
from reirl_torch.objectives import effective_sample_size, hoeffding_epsilon_of_counts
from reirl_torch.reproduce import harness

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

SAMPLE_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0)
"""Exploration scales of pi (per-parameter std around each demonstration): fine to broad exploration noise
around the demonstrations, so that only a small share of pi's movements catch (declared before any run)."""

REGIMES: dict[str, float] = {"slight": 2.0, "hard": 8.0}
"""The two declared perturbation regimes (parameter norm of the held-out starts' perturbation), fixed before
any run of this protocol. ``slight``: the paper's "perturbed slightly ensuring that the ball is not directly
caught": norm 2 (i.i.d. noise of std 0.25 per parameter, norm ~1.6, still catches 18 % of the time; norm 2
is the smallest norm of the earlier calibration grid, where a random-theta search still recovered 1/7).
``hard``: norm 8, the largest norm of that grid at which a search on the true objective recovered >= 6/7
(calibration seeds 900-901, no IRL)."""

PERTURBATION_NORM = REGIMES["hard"]
"""The hard regime's norm (default of :func:`perturb_movements`)."""

SEARCH = {"population": 10, "elites": 3, "iterations": 8, "std_floor_fraction": 0.25,
          "refine_population": 10, "refine_elites": 3, "refine_iterations": 8, "refine_std_fraction": 0.25,
          "refine_floor_fraction": 0.2}
"""Local test search per start (:func:`run_search`), the same for every method and control: 160 rollouts
per start in two stages. Stage 1, broad (as in the previous protocol): CEM, population 10, 3 elites,
8 iterations, initial std = the regime's norm / sqrt(42) per parameter (the search's sphere has the
perturbation's radius), floored at 1/4 of it. Stage 2, local refinement: an elitist CEM (the elites carry
over, the score being deterministic) around stage 1's best movement, population 10, 3 elites, 8
iterations, std = 1/4 of stage 1's initial std, floored at 1/5 of that.

Why (declared before the reported run; calibrated only on the true objective and the no-fit control
``mean_difference`` at N = 1000, development seeds 100-103, never the reported seeds 0-4; evidence in
docs/ball_in_cup.md): the previous 80-rollout search (stage 1 alone) reached the held-out catch's own
score under the true objective on only 27 % / 17 % (slight / hard) of the reported starts, and on
29 % / 17 % of the development starts: the search, not the reward, limited the results. The simulator
already runs ``mujoco.rollout`` batched on both cores (~350 rollouts/s, 0.9 of raw MuJoCo), so the
budget is the lever: 5 seeds x 21 starts x 2 regimes x the searched rows (<= 13 with N = 100, 300,
1000) x 161 rollouts ~ 440,000 rollouts ~ 21 min, plus ~5 min of fits and MMP rollouts, under 30 min on
2 cores. At that budget (dev seeds 100-101, true objective, reach slight / hard): stage 1 alone for 16
iterations 0.57 / 0.29 (seed 100), population 20 x 8 iterations 0.48 / 0.29 (seed 100), broad 80 +
refine 80 0.69 / 0.52, broad 120 + refine 40 0.62 / 0.43, broad 40 + refine 120 0.60 / 0.60 (but slight
success 0.69 vs 0.86), broad + two refinements 0.69 / 0.57; seeds 102-103 broad 80 + refine 80 0.50 / 0.52.
The declared criterion was the search check (the search's strength at optimizing the reward it is
given), averaged over the true objective and the no-fit control; a stage-1 std of the hard regime's
radius in both regimes lifted the true objective's slight success to 1.00 but lowered the control's
slight reach (0.57 vs 0.76, seeds 100-101), so the search keeps the perturbation's radius. This module's
run of the declared search (``reproduce_ball_in_cup(seeds=2, seed=100, methods=("true_objective",
"mean_difference"))``, 57,435 rollouts, 374 s on the shared machine): true objective success 0.83 / 0.86,
search check 0.57 / 0.48 (slight / hard); the control at N = 1000: search check 0.69 / 0.24."""

MMP = {"max_rounds": 30, "search_iterations": 3, "regularization": 0.1, "tol": 0.01, "solve_tol": 1e-3,
       "solve_max_iter": 20_000}
"""Model-free MMP (:func:`~reirl_torch.baselines.mmp_continuous.mmp_policy_search`): rounds of N new
policy-search rollouts each (3 CEM iterations of N/3), lambda = 0.1 (as before), converged when the
round's violation (how far its search's best loss-augmented score exceeds the pool's best, if at all) plus
its hinge solve's duality gap is at most 0.01 (times max(1, hinge); the losses are O(1) in standardized
units): then theta is within 0.01 of the hinge's optimum over everything the search can find. Each solve
aims at a gap of 1e-3 within 20,000 Frank-Wolfe iterations.
The pool holds f_hat itself (loss 0): the expert's counts are feasible, so the hinge is >= 0. MMP's
features are standardized with every count it has before its fit: its first batch of N // 3 exploration
rollouts and the 10 demonstrations.

Why (declared before the reported run; development seeds 100-103 only): the previous setting (pool
without f_hat, scales from the first batch alone, at most 6 rounds) converged on 5 of 15 reported fits,
and its "converged" fits were not solutions: features that only the demonstrations exercise (the in-cup
indicator early in the movement) had standardized expert counts of up to 380, the pool's hinge fell to
-2.5e8 and |theta| reached 7e4. With f_hat in the pool and the demonstrations in the scales, |f_hat| stays
below 5 and the hinge >= 0; at N = 1000 the hinge then needed 12 rounds on development seed 100. The cap of
30 rounds is a safety net (a fit that reaches it is a failed fit). The first attempt of the reported run
required a certified solve (gap <= 1e-3) AND a violation <= 0.01; its seed 0, N = 1000 fit reached the cap
although round 28's search found no violation at all (-0.11), because that round's solve stopped at the
iteration cap. The test above is the certificate itself (gap + violation bound the suboptimality), so the
run was stopped and restarted with it; no other setting changed."""

HOEFFDING_DELTA = 0.1
"""delta of the paper's Hoeffding epsilon (section 4.1), n = 10 demonstrations."""

ESS_FLOOR = 0.05
"""``baseline="broad"``: weights whose ESS is below 5 % of N are tempered to reach it."""

METHODS = ("reirl", "reirl_auto", "mmp")
"""``reirl``: the paper's setting (Hoeffding epsilon, no l2); ``reirl_auto``: the same samples with ``l2`` and
the epsilon scale (0 or 1 x Hoeffding's) chosen by the held-out rule (``fit_reirl(regularization="auto")``,
:data:`reirl_torch.selection.DEFAULT_GRID`); ``mmp``: model-free MMP. A fit that is unbounded or
unconverged is recorded with its ``status`` and no success rate (it is not a result; no search is run)."""
CONTROLS = ("mean_difference", "random_theta", "true_objective")
"""``mean_difference`` (theta = f_hat - E_pi f, no fit; depends on N), ``random_theta`` (must fail),
``true_objective`` (the search on the shaped objective: is the test passable?)."""
OPTIONAL = ("in_cup_only",)
"""Not in the default run: the sparse proxy reward (summed in-cup indicator)."""

SAMPLES = (100, 1000)
"""Default N grid of Figure 4: 100 (fewer samples than the 290 features) and 1000 (the paper's 100 % claim);
``--samples 100,300,1000`` adds N = 300 (about as many as the features).

Why not 300 by default (declared for the budget before the reported run): an MMP that runs until its
hinge has converged costs 11-30 rounds of N rollouts at N = 1000 (11,000-30,000 rollouts, 40-200 s per fit
on 2 cores; 17 rounds on reported seed 0 in a run that was stopped for the MMP certificate fix), and the
search 6,762 rollouts per searched row and seed; the simulator runs 265-350 rollouts/s, so the three-N grid
measured ~500 s per seed (42 min for 5 seeds), above the 30-minute budget, and the two-N grid fits it. The
previous report's N = 300 rows (every row but MMP's, whose code since changed) are in docs/ball_in_cup.md."""

AUTO_GRID = {"epsilon_scale": [0.0]}
"""The held-out rule's grid here: :data:`reirl_torch.selection.DEFAULT_GRID`'s six l2 values with epsilon
scale 0 only (the Hoeffding epsilon is the ``reirl`` row). Declared for cost before the runs: with the
epsilon-scale-1 half of the grid the 60 FISTA fold fits took 487 s for one N = 1000 fit on development
seed 100 (128 s with scale 0 only, on the shared machine, with the solver of that time; 4.9 s since)."""
SEEDS = 5
"""Default number of run seeds (reported: 0-4; development used seeds 100-103)."""

DEMOS_PATH = Path(__file__).resolve().parent.parent / "data" / "ball_in_cup_demos.pt"


def load_demos(path: str | Path = DEMOS_PATH) -> dict:
    """Load the synthesized movements (plain tensors; ``torch.load(weights_only=True)``).

    Keys: ``params`` ``[M, 42]`` float64 movement parameters, ``expert_index`` ``[10]``,
    ``heldout_index`` ``[21]``, ``base`` (the base catch of each movement; held-out and demonstration
    bases are disjoint), ``angle``, ``warp``, plus the recorded ``observation``/``next_observation``/``action``
    and movement-primitive settings (``num_bases``, ``duration``).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"ball-in-cup demonstrations not found at {path}; regenerate with "
            "`python recipes/ball_in_cup/make_demos.py`."
        )
    return torch.load(path, weights_only=True)


TRAJECTORIES_PATH = Path(__file__).resolve().parent.parent / "data" / "ball_in_cup_demo_trajectories.pt"


def save_demo_trajectories(path: str | Path = TRAJECTORIES_PATH, demos: dict | None = None) -> Path:
    """Write the 10 expert demonstrations as a ``reirl_torch.data.Trajectories`` file (``[10, 200]``, the
    env's keys), the format ``REIRLDataModule(demos_path=...)`` and ``load_demonstrations`` read; the
    demonstrations' horizon (200 steps) comes from the file.

    Example:
        >>> from reirl_torch.data import load_demonstrations
        >>> load_demonstrations(TRAJECTORIES_PATH).td.batch_size  # doctest: +SKIP
        torch.Size([10, 200])
    """
    from reirl_torch.data import Trajectories

    demos = load_demos() if demos is None else demos
    td = BallInCupSimulator().rollout(MovementPrimitive().accelerations(demos["params"][demos["expert_index"]]))
    return Trajectories(td).save(path)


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
    keep_elites: bool = False,
    incumbent: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy search from S starts at once; returns the incumbents (best scored candidates).

    Each iteration samples ``population`` candidates ``N(mu_s, diag(std_s^2))`` per start (the current
    mean is re-evaluated among them), scores all ``S * population`` in one batch, refits mean/std to the
    ``elites`` best, and floors the std at ``std_floor`` (exploration floor against variance collapse).
    The result per start is the best candidate seen under ``score`` (selection uses ``score`` only).

    With ``keep_elites`` the elites are chosen among the new candidates *and* the previous iteration's
    elites (the score is deterministic: they are not re-evaluated), so the mean never leaves the best
    movements found, and only the first iteration re-evaluates its mean. ``incumbent`` = ``(z [S, P],
    score [S])`` of movements already scored (e.g. a previous stage's result): the search starts from
    them as its best (and, with ``keep_elites``, its first elites) and spends no rollout on them; a
    refinement stage is ``cem_search(score, z_best, small_std, keep_elites=True, incumbent=(z_best, s_best))``.

    Args:
        score: ``[M, P]`` parameters -> ``[M]`` scores (higher is better).
        z0: ``[S, P]`` start means.
        std0: initial per-dimension std (scalar, ``[P]`` or ``[S, 1]``/``[S, P]``).
        population: candidates per start and iteration (incl. the mean when it is re-evaluated).
        elites: candidates the mean/std are refit to.
        iterations: iterations.
        std_floor: lower bound on the std (same broadcasting as ``std0``).
        generator: torch RNG.
        smoothing: ``mu <- smoothing * mu + (1 - smoothing) * elite_mean``.
        keep_elites: carry the elites over from one iteration to the next (elitist CEM).
        incumbent: already-scored ``(z, score)`` per start (no rollout is spent on them).

    Returns:
        ``(best_z [S, P], best_score [S])``.

    Example:
        >>> f = lambda z: -(z - 1.0).pow(2).sum(1)
        >>> g = torch.Generator().manual_seed(0)
        >>> z, s = cem_search(f, torch.zeros(2, 3, dtype=torch.float64), 1.0, population=20, elites=5,
        ...                   iterations=10, generator=g)
        >>> z2, s2 = cem_search(f, z, 0.1, population=20, elites=5, iterations=10, generator=g,
        ...                     keep_elites=True, incumbent=(z, s))
        >>> bool((s2 >= s).all()), bool((s2 > -0.01).all())
        (True, True)
    """
    S, P = z0.shape
    if not 1 <= elites <= population:
        raise ValueError(f"cem_search: need 1 <= elites <= population, got elites={elites}, population={population}.")
    mu = z0.to(torch.float64).clone()
    std = torch.as_tensor(std0, dtype=torch.float64).expand(S, P).clone()
    floor = torch.as_tensor(std_floor, dtype=torch.float64).expand(S, P)
    best_z, best_s = mu.clone(), torch.full((S,), -math.inf, dtype=torch.float64)
    el_z = el_s = None
    if incumbent is not None:
        best_z, best_s = incumbent[0].to(torch.float64).clone(), incumbent[1].to(torch.float64).clone()
        if best_z.shape != (S, P) or best_s.shape != (S,):
            raise ValueError(f"cem_search: incumbent must be (z [{S}, {P}], score [{S}]), got "
                             f"({tuple(best_z.shape)}, {tuple(best_s.shape)}).")
        if keep_elites:
            el_z, el_s = best_z[:, None], best_s[:, None]
    for it in range(iterations):
        eps = torch.randn(S, population, P, generator=generator, dtype=torch.float64)
        if incumbent is None and (it == 0 or not keep_elites):
            eps[:, 0] = 0.0
        cand = mu.unsqueeze(1) + std.unsqueeze(1) * eps  # [S, pop, P]
        sc = score(cand.reshape(S * population, P)).reshape(S, population).to(torch.float64)
        top = sc.argmax(1)
        improved = sc.gather(1, top[:, None]).squeeze(1) > best_s
        best_z = torch.where(improved[:, None], cand[torch.arange(S), top], best_z)
        best_s = torch.where(improved, sc.gather(1, top[:, None]).squeeze(1), best_s)
        if keep_elites and el_z is not None:
            cand, sc = torch.cat([cand, el_z], 1), torch.cat([sc, el_s], 1)
        idx = sc.argsort(1, descending=True)[:, :elites]
        el = cand.gather(1, idx.unsqueeze(-1).expand(S, elites, P))
        if keep_elites:
            el_z, el_s = el, sc.gather(1, idx)
        mu = smoothing * mu + (1 - smoothing) * el.mean(1)
        std = torch.maximum(el.std(1), floor) if elites > 1 else floor.clone()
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


ExplorationMixture = ParameterMixture
"""The exploration distribution pi over movement parameters: an equal mixture of ``N(c_m, s_j^2 I)`` over the
demonstrations' parameters and the scales (the class of the env package, which the collector's sampling
policy :class:`~reirl_torch.envs.ball_in_cup.MovementPrimitivePolicy` draws from too)."""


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


# ----------------------------------------------------------------------------------------------------
# The metric: local search from perturbed held-out starts under the reward, and the search check
# ----------------------------------------------------------------------------------------------------


_SEARCH_KEYS = {"population", "elites", "iterations", "std_floor_fraction", "keep_elites", "refine_population",
                "refine_elites", "refine_iterations", "refine_std_fraction", "refine_floor_fraction"}


def run_search(score: Callable[[torch.Tensor], torch.Tensor], starts: torch.Tensor, norm: float,
               g: torch.Generator, search: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The test search of :data:`SEARCH` from each start under ``score`` only: ``(best_z [S, P], best_score [S])``.

    Stage 1 (broad): :func:`cem_search` from the start with the initial std ``norm / sqrt(P)`` per
    parameter (the search's sphere has the perturbation's radius), floored at ``std_floor_fraction`` of it
    (elitist when ``keep_elites``). Stage 2 (local refinement, when ``refine_iterations`` > 0): an elitist
    CEM around stage 1's best movement with the std ``refine_std_fraction`` x stage 1's initial std,
    floored at ``refine_floor_fraction`` of that, starting from stage 1's incumbents (no rollout is spent
    re-scoring them). Settings missing from ``search`` keep stage 1's population/elites and no refinement.

    Example:
        >>> f = lambda z: -(z - 1.0).pow(2).sum(1)
        >>> z, s = run_search(f, torch.zeros(2, 4, dtype=torch.float64), 2.0, torch.Generator().manual_seed(0))
        >>> tuple(z.shape), bool((s > -0.2).all()), search_rollouts()
        ((2, 4), True, 160)
    """
    search = dict(SEARCH if search is None else search)
    unknown = set(search) - _SEARCH_KEYS
    missing = {"population", "elites", "iterations", "std_floor_fraction"} - set(search)
    if unknown or missing:
        raise ValueError(f"search settings: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}; "
                         f"known: {sorted(_SEARCH_KEYS)} (see SEARCH).")
    std0 = torch.full((starts.shape[0], 1), norm / math.sqrt(starts.shape[1]), dtype=torch.float64)
    z_best, s_best = cem_search(score, starts, std0, population=search["population"], elites=search["elites"],
                                iterations=search["iterations"], std_floor=search["std_floor_fraction"] * std0,
                                generator=g, keep_elites=bool(search.get("keep_elites", False)))
    if int(search.get("refine_iterations", 0)) > 0:
        std1 = float(search["refine_std_fraction"]) * std0
        z_best, s_best = cem_search(score, z_best, std1, population=int(search.get("refine_population", search["population"])),
                                    elites=int(search.get("refine_elites", search["elites"])),
                                    iterations=int(search["refine_iterations"]),
                                    std_floor=float(search.get("refine_floor_fraction", 0.0)) * std1, generator=g,
                                    keep_elites=True, incumbent=(z_best, s_best))
    return z_best, s_best


def search_rollouts(search: dict | None = None) -> int:
    """Rollouts one start costs under the search settings (both stages; the final check of the best adds one).

    Example:
        >>> search_rollouts({"population": 10, "elites": 3, "iterations": 8, "std_floor_fraction": 0.25})
        80
    """
    search = dict(SEARCH if search is None else search)
    return (search["population"] * search["iterations"]
            + int(search.get("refine_population", search["population"])) * int(search.get("refine_iterations", 0)))


def evaluate_reward(task: "BallInCupTask", reward: LearnedReward, starts: torch.Tensor, catches: torch.Tensor,
                    norm: float, g: torch.Generator, search: dict | None = None,
                    catch_eval: dict | None = None) -> dict:
    """The test search (:func:`run_search`) from each start under ``reward.score`` only; success = the best
    movement catches.

    The search check: ``search_reaches`` is the share of starts whose best movement scores at least as high
    as the (unperturbed) held-out catch it was perturbed from, under the same reward: where it is low,
    the search, not the reward, limits the success rate. ``reward_misses`` is the share of starts whose
    best movement misses the cup and still scores at least the held-out catch: there the reward itself
    prefers a miss to a catch, whatever the search's strength (a lower bound of the reward's own share of
    the failures; the other failures are the search's or undecided).

    Returns:
        ``{"success_rate", "successes", "starts", "search_reaches", "reward_misses", "test_rollouts"}``.
    """
    score = lambda z: reward.score(task.evaluate(z))  # noqa: E731
    before = task.num_rollouts
    z_best, s_best = run_search(score, starts, norm, g, search)
    caught = task.evaluate(z_best)["caught"]
    s_catch = reward.score(catch_eval if catch_eval is not None else task.evaluate(catches))
    reached = s_best >= s_catch
    return {"success_rate": float(caught.double().mean()), "successes": int(caught.sum()),
            "starts": int(starts.shape[0]), "search_reaches": float(reached.double().mean()),
            "reward_misses": float((reached & ~caught).double().mean()), "test_rollouts": task.num_rollouts - before}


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
    """The records of an interrupted (or finished) run in ``out`` with the same settings, else none."""
    meta_p, res_p = out / "meta.json", out / "results.json"
    if not (meta_p.is_file() and res_p.is_file()):
        return []
    meta = json.loads(meta_p.read_text())
    same = json.loads(json.dumps(settings)) == {k: meta.get(k) for k in settings}
    recs = json.loads(res_p.read_text())
    return recs if same and isinstance(recs, list) else []


# ----------------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------------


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
