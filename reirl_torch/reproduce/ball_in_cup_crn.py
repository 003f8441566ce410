"""Common random numbers for the ball-in-a-cup test search, its stronger budget, and the swing condition.

When two rewards are compared through a stochastic search, the difference between their rows should be the
rewards', not the streams'. Here the search noise of a start is drawn from a generator keyed by
``(run seed, condition, start index, stream)`` only (:func:`stream_generator`): two methods searched from the
same start of the same run seed see exactly the same noise, whatever their names, and the noise of a start
does not depend on which other starts are searched with it. A second ``stream`` of the same reward measures
the noise floor (how far a row moves when only the streams change).

Contents:

- :func:`crn_noise`, :func:`cem_with_noise`: the cross-entropy search of the reproduction
  (:func:`reirl_torch.reproduce.ball_in_cup_search.cem_core`) driven by pre-drawn per-start noise, where
  :func:`~reirl_torch.reproduce.ball_in_cup_search.cem_search` draws from one shared generator;
- :data:`STRONG_SEARCH`, :func:`crn_search`, :func:`crn_search_rollouts`: the broad stage of the
  reproduction's search followed by a declared number of elitist refinement stages of decaying std;
- :data:`SWING`, :class:`SwingTask`, :func:`swing_starts`: a test condition declared before its runs in
  which undoing a perturbation is not enough: the ball starts swinging, outside the support of the
  exploration distribution (whose movements all start with the ball at rest), so the held-out catch
  itself misses.

Example:
    >>> g0 = stream_generator(0, "slight", 3)
    >>> g1 = stream_generator(0, "slight", 3)
    >>> bool(torch.equal(torch.randn(4, generator=g0), torch.randn(4, generator=g1)))
    True
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence

import torch

from reirl_torch.reproduce.ball_in_cup_protocol import BallInCupTask
from reirl_torch.reproduce.ball_in_cup_search import cem_core, perturb_movements

__all__ = [
    "STRONG_SEARCH",
    "SWING",
    "stream_generator",
    "crn_noise",
    "cem_with_noise",
    "crn_search",
    "crn_search_rollouts",
    "SwingTask",
    "swing_starts",
]

STRONG_SEARCH: dict[str, float | int] = {
    "population": 30, "elites": 6, "iterations": 10, "std_floor_fraction": 0.25,
    "refine_stages": 2, "refine_population": 10, "refine_elites": 3, "refine_iterations": 8,
    "refine_std_fraction": 0.25, "refine_decay": 0.7, "refine_floor_fraction": 0.2,
}
"""The stronger test search (:func:`crn_search`), the same for every reward. Stage 1, broad: CEM, population
30, 6 elites, 10 iterations, initial std = the search radius / sqrt(42) per parameter, floored at 1/4 of it.
Then ``refine_stages`` elitist refinement stages (population 10, 3 elites, 8 iterations) around the best
movement so far, stage k with std ``refine_std_fraction * refine_decay**k`` x stage 1's initial std, floored
at ``refine_floor_fraction`` of it: 300 + 2 x 80 = 460 rollouts per start (the reproduction's search: 160).

Why (declared before the reported runs; calibrated on the true objective only, development seeds 100-101,
never the reported seeds): the criterion is that the search on the true objective reaches its held-out
catch's own score on >= 90 % of the starts of the ``slight`` regime. The reproduction's 160-rollout search
reached it on 53 % / 39 % (slight / hard) of the reported starts. Its broad stage followed by up to 11
refinement stages of decaying std saturated at 76 % (development seed 100, slight; 240 to 960 rollouts): the
refinements converge on the local optimum the broad stage chose. A broad stage of 30 x 10 followed by
refinement stages of 80, reach after 300 / 380 / 460 rollouts: seed 100 0.76 / 0.90 / 0.90, seed 101
0.62 / 0.81 / 0.90 (slight; success 1.00 on both), so the search stops at 2 stages, the first budget at
which both development seeds meet the criterion. The hard regime does not meet it at this budget (seed 101:
0.33 / 0.48 / 0.52, success 1.00): its misses are by 0.001-0.04 of the score, and the search is not made
larger for it. (Calibration with the reproduction's shared-generator search, the same algorithm.)"""

SWING: dict[str, object] = {"ball_velocity": (0.3, 0.0, 0.0), "search_norm": 8.0}
"""The declared test condition ``swing``: every movement starts with the ball swinging at 0.3 m/s along the
world x axis instead of hanging at rest; the starts are the held-out catches themselves (no perturbation),
kept where they miss under the swing; the search radius is the ``hard`` regime's (8).

Why (declared before its runs, from the construction alone, with no reward searched): the exploration
distribution's movements and the demonstrations all start with the ball at rest (the env's reset noise is
+-0.05 m/s at most), so a swinging start lies outside the sampling distribution's support. At 0.3 m/s
(6 x that noise) the ball's pendulum (0.4 m, omega = 4.95 rad/s) swings about 6 cm, more than the cup's
4 cm inner radius, so a catch made for a ball at rest misses: undoing a perturbation is not enough, the
search must find a different movement. The held-out catches are rotated in every direction, so one fixed
world direction is a different swing relative to each catch. The radius is the hard regime's because the
needed change is not a local undo."""

_STREAM = "crn-search"


def stream_generator(seed: int, condition: str, start: int, stream: int = 0, stage: int = 0) -> torch.Generator:
    """The generator of one start's search noise, keyed by ``(seed, condition, start, stream, stage)`` only.

    Never by the method: every reward searched from the same start of the same run seed draws the same
    noise (common random numbers). ``stream`` > 0 gives independent replicates (the noise floor); ``stage``
    gives each stage of the search its own independent block.

    Example:
        >>> a = torch.rand(3, generator=stream_generator(0, "hard", 1))
        >>> b = torch.rand(3, generator=stream_generator(0, "hard", 1, stream=1))
        >>> bool(torch.equal(a, b))
        False
    """
    key = (_STREAM, int(seed), str(condition), int(start), int(stream), int(stage))
    return torch.Generator().manual_seed(zlib.crc32(repr(key).encode()))


def crn_noise(seed: int, condition: str, start_ids: Sequence[int], shape: tuple[int, ...],
              stream: int = 0, stage: int = 0) -> torch.Tensor:
    """``[S, *shape]`` standard normal noise, start ``s`` from :func:`stream_generator` of ``start_ids[s]``.

    Example:
        >>> a = crn_noise(0, "slight", [0, 1], (2, 3))
        >>> b = crn_noise(0, "slight", [1], (2, 3))
        >>> bool(torch.equal(a[1], b[0]))
        True
    """
    return torch.stack([torch.randn(shape, generator=stream_generator(seed, condition, s, stream, stage),
                                    dtype=torch.float64) for s in start_ids])


def cem_with_noise(
    score: Callable[[torch.Tensor], torch.Tensor],
    z0: torch.Tensor,
    std0: float | torch.Tensor,
    noise: torch.Tensor,
    *,
    elites: int,
    std_floor: float | torch.Tensor = 0.0,
    keep_elites: bool = False,
    incumbent: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`cem_core` driven by pre-drawn per-start noise ``[S, iterations, population, P]`` (:func:`crn_noise`).

    Example:
        >>> f = lambda z: -(z - 1.0).pow(2).sum(1)
        >>> z, s = cem_with_noise(f, torch.zeros(2, 3, dtype=torch.float64), 1.0,
        ...                       crn_noise(0, "demo", [0, 1], (15, 30, 3)), elites=5)
        >>> bool((s > -0.05).all())
        True
    """
    S, P = z0.shape
    if noise.ndim != 4 or noise.shape[0] != S or noise.shape[3] != P:
        raise ValueError(f"cem_with_noise: noise must be [S={S}, iterations, population, P={P}], "
                         f"got {tuple(noise.shape)}; draw it with crn_noise(..., (iterations, population, P)).")
    return cem_core(score, z0, std0, lambda it: noise[:, it], iterations=noise.shape[1], elites=elites,
                    std_floor=std_floor, keep_elites=keep_elites, incumbent=incumbent)


_KEYS = set(STRONG_SEARCH)


def _checked(search: dict | None) -> dict:
    s = dict(STRONG_SEARCH if search is None else search)
    if set(s) != _KEYS:
        raise ValueError(f"search settings: unknown keys {sorted(set(s) - _KEYS)}, missing keys "
                         f"{sorted(_KEYS - set(s))}; the keys are those of STRONG_SEARCH: {sorted(_KEYS)}.")
    if not 1 <= int(s["elites"]) <= int(s["population"]) or int(s["iterations"]) < 1:
        raise ValueError(f"search settings need 1 <= elites <= population and iterations >= 1, got {s}.")
    if int(s["refine_stages"]) < 0 or (int(s["refine_stages"]) > 0 and (
            int(s["refine_iterations"]) < 1 or not 1 <= int(s["refine_elites"]) <= int(s["refine_population"]))):
        raise ValueError(f"search settings need refine_stages >= 0, refine_iterations >= 1 and 1 <= refine_elites "
                         f"<= refine_population, got {s}.")
    return s


def crn_search_rollouts(search: dict | None = None, stages: int | None = None) -> int:
    """Rollouts one start costs under ``search`` (:data:`STRONG_SEARCH`), after ``stages`` refinement
    stages (default: all of them); the final check of the best movement adds one.

    Example:
        >>> crn_search_rollouts(), crn_search_rollouts(stages=1)
        (460, 380)
    """
    s = _checked(search)
    k = int(s["refine_stages"]) if stages is None else min(int(stages), int(s["refine_stages"]))
    return int(s["population"]) * int(s["iterations"]) + k * int(s["refine_population"]) * int(s["refine_iterations"])


def crn_search(
    score: Callable[[torch.Tensor], torch.Tensor],
    starts: torch.Tensor,
    norm: float,
    seed: int,
    condition: str,
    start_ids: Sequence[int] | None = None,
    search: dict | None = None,
    stream: int = 0,
    on_stage: Callable[[int, torch.Tensor, torch.Tensor], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The stronger test search from each start under ``score`` only, with common random numbers.

    Stage 0 (broad) and the refinement stages of :data:`STRONG_SEARCH`; stage k's noise of start ``s`` comes
    from :func:`stream_generator` ``(seed, condition, start_ids[s], stream, k)``. No argument names the
    method: rewards searched from the same (seed, condition, start) share every draw.

    Args:
        score: ``[M, P]`` parameters -> ``[M]`` scores.
        starts: ``[S, P]`` start movements.
        norm: the search radius (stage 1's initial std is ``norm / sqrt(P)`` per parameter).
        seed: run seed.
        condition: the test condition's name (a regime, or ``"swing"``).
        start_ids: each start's index among the held-out catches (default ``0..S-1``).
        search: settings (:data:`STRONG_SEARCH`).
        stream: 0 for the reported search, 1, 2, ... for replicates (the noise floor).
        on_stage: called as ``on_stage(k, best_z, best_score)`` after stage k (0 = broad).

    Returns:
        ``(best_z [S, P], best_score [S])``.

    Example:
        >>> f = lambda z: -(z - 1.0).pow(2).sum(1)
        >>> z, s = crn_search(f, torch.zeros(2, 4, dtype=torch.float64), 2.0, 0, "demo")
        >>> bool((s > -0.1).all())
        True
    """
    s = _checked(search)
    S, P = starts.shape
    ids = list(range(S)) if start_ids is None else [int(i) for i in start_ids]
    if len(ids) != S:
        raise ValueError(f"crn_search: start_ids has {len(ids)} entries for {S} starts; give one index per start.")
    if not (norm > 0 and math.isfinite(norm)):
        raise ValueError(f"crn_search: norm (the search radius) must be positive and finite, got {norm!r}.")
    pop, el = int(s["population"]), int(s["elites"])
    std0 = torch.full((S, 1), norm / math.sqrt(P), dtype=torch.float64)
    noise = crn_noise(seed, condition, ids, (int(s["iterations"]), pop, P), stream, stage=0)
    z_best, s_best = cem_with_noise(score, starts, std0, noise, elites=el,
                                    std_floor=float(s["std_floor_fraction"]) * std0)
    if on_stage is not None:
        on_stage(0, z_best, s_best)
    for k in range(int(s["refine_stages"])):
        std_k = float(s["refine_std_fraction"]) * float(s["refine_decay"]) ** k * std0
        noise = crn_noise(seed, condition, ids, (int(s["refine_iterations"]), int(s["refine_population"]), P), stream,
                          stage=k + 1)
        z_best, s_best = cem_with_noise(score, z_best, std_k, noise, elites=int(s["refine_elites"]),
                                        std_floor=float(s["refine_floor_fraction"]) * std_k, keep_elites=True,
                                        incumbent=(z_best, s_best))
        if on_stage is not None:
            on_stage(k + 1, z_best, s_best)
    return z_best, s_best


class SwingTask(BallInCupTask):
    """:class:`~reirl_torch.reproduce.ball_in_cup.BallInCupTask` whose rollouts start with the ball swinging.

    Args:
        ball_velocity: initial ball velocity ``(vx, vy, vz)`` in m/s (:data:`SWING`).
        **kwargs: passed to ``BallInCupTask``.

    Example:
        >>> task = SwingTask((0.3, 0.0, 0.0))
        >>> float(task.rollout(torch.zeros(1, task.mp.num_params))["observation"][0, 0, 9])
        0.30000001192092896
    """

    def __init__(self, ball_velocity: Sequence[float] = SWING["ball_velocity"],  # type: ignore[assignment]
                 **kwargs) -> None:
        super().__init__(**kwargs)
        v = torch.as_tensor(ball_velocity, dtype=torch.float64)
        if v.shape != (3,) or not bool(torch.isfinite(v).all()):
            raise ValueError(f"SwingTask: ball_velocity must be 3 finite numbers (m/s), got {ball_velocity!r}.")
        self.ball_velocity = v

    def rollout(self, z: torch.Tensor):  # noqa: D102 - the base class's, from the swinging start
        return self.sim.rollout(self.mp.accelerations(z), self.sim.initial_state(z.shape[0], self.ball_velocity))


def swing_starts(task: SwingTask, z_held: torch.Tensor) -> dict[str, torch.Tensor]:
    """The swing condition's starts: the held-out catches that miss when the ball starts swinging.

    Returns:
        ``{"start_ids": [S] indices into z_held, "starts": [S, P], "still_catch": [K] indices}``: a catch
        that still catches under the swing is no test start (it needs no search) and is listed apart.

    Example:
        >>> from reirl_torch.reproduce.ball_in_cup import load_demos
        >>> d = load_demos()
        >>> out = swing_starts(SwingTask(), d["params"][d["heldout_index"]][:2])  # doctest: +SKIP
    """
    ev = task.evaluate(z_held)
    miss = ~ev["caught"]
    ids = torch.nonzero(miss).flatten()
    return {"start_ids": ids, "starts": z_held[ids].to(torch.float64), "still_catch": torch.nonzero(~miss).flatten()}


def perturbed_starts(task: BallInCupTask, z_held: torch.Tensor, seed: int, regime: str, norm: float) -> torch.Tensor:
    """A regime's starts as the reproduction draws them for run seed ``seed`` (the same starts as its records)."""
    g = torch.Generator().manual_seed(zlib.crc32(repr((seed, "perturb", regime)).encode()))
    return perturb_movements(task, z_held, g, norm=norm)[0]
