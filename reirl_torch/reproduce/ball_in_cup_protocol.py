"""The declared protocol of the ball-in-a-cup reproduction (:mod:`reirl_torch.reproduce.ball_in_cup`, whose
docstring is its outline): every setting with its reason, the synthesized movements and demonstrations, the
task (movement parameters -> rollouts, 290 feature counts, outcomes) and the exploration distribution pi,
and the seeding of every draw by its purpose.

Example:
    >>> REGIMES, SAMPLES
    ({'slight': 2.0, 'hard': 8.0}, (100, 1000))
"""

from __future__ import annotations

import zlib
from pathlib import Path

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup import (
    HORIZON,
    BallInCupFeatures,
    BallInCupSimulator,
    MovementPrimitive,
    ParameterMixture,
    shaped_objective,
    trajectory_outcome,
)

__all__ = ["SAMPLE_SCALES", "REGIMES", "PERTURBATION_NORM", "SEARCH", "MMP", "HOEFFDING_DELTA", "ESS_FLOOR", "METHODS",
           "CONTROLS", "OPTIONAL", "SAMPLES", "AUTO_GRID", "SEEDS", "DEMOS_PATH", "TRAJECTORIES_PATH", "load_demos",
           "save_demo_trajectories", "BallInCupTask", "ExplorationMixture"]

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
# Exploration distribution pi and baseline U
# ----------------------------------------------------------------------------------------------------


ExplorationMixture = ParameterMixture
"""The exploration distribution pi over movement parameters: an equal mixture of ``N(c_m, s_j^2 I)`` over the
demonstrations' parameters and the scales (the class of the env package, which the collector's sampling
policy :class:`~reirl_torch.envs.ball_in_cup.MovementPrimitivePolicy` draws from too)."""


def _generator(*parts: object) -> torch.Generator:
    """A generator seeded by its purpose only (run seed, stream name, N, ...): records depend on their own key."""
    return torch.Generator().manual_seed(zlib.crc32(repr(parts).encode()))
