"""The search of the ball-in-a-cup reproduction: the cross-entropy search (demonstration synthesis and the
local test search), the perturbed held-out starts, and the metric (:func:`evaluate_reward`: the test search
from each start under the reward under test only, and the search check).

Example:
    >>> search_rollouts({"population": 10, "elites": 3, "iterations": 8, "std_floor_fraction": 0.25})
    80
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from reirl_torch.reproduce.ball_in_cup_protocol import PERTURBATION_NORM, SEARCH, BallInCupTask, load_demos  # noqa: F401 - load_demos: the examples

if TYPE_CHECKING:
    from reirl_torch.reproduce.ball_in_cup_rewards import LearnedReward

__all__ = ["cem_core", "cem_search", "perturb_movements", "run_search", "search_rollouts", "evaluate_reward"]


def cem_core(
    score: Callable[[torch.Tensor], torch.Tensor],
    z0: torch.Tensor,
    std0: float | torch.Tensor,
    draw: Callable[[int], torch.Tensor],
    *,
    iterations: int,
    elites: int,
    std_floor: float | torch.Tensor = 0.0,
    smoothing: float = 0.0,
    keep_elites: bool = False,
    incumbent: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy search from S starts; ``draw(it)`` gives iteration ``it``'s ``[S, population, P]`` noise.

    Iteration ``it`` scores ``mu_s + std_s * draw(it)[s]`` (the first iteration re-evaluates the mean when
    there is no incumbent; without ``keep_elites`` every iteration does), refits mean/std to the ``elites``
    best (with ``keep_elites``, among the new candidates and the previous elites, which are not re-scored:
    the score is deterministic), smooths the mean (``mu <- smoothing * mu + (1 - smoothing) * elite mean``)
    and floors the std at ``std_floor``. The result per start is the best candidate seen. Where the noise
    comes from is the caller's: one generator shared by the starts
    (:func:`cem_search`), or one stream per start
    (:func:`reirl_torch.reproduce.ball_in_cup_crn.cem_with_noise`).

    Args:
        score: ``[M, P]`` parameters -> ``[M]`` scores (higher is better).
        z0: ``[S, P]`` start means.
        std0: initial std (scalar, ``[P]``, ``[S, 1]`` or ``[S, P]``).
        draw: ``it -> [S, population, P]`` standard normal noise.
        iterations: iterations.
        elites: candidates the mean/std are refit to.
        std_floor: lower bound on the std.
        smoothing: weight of the old mean in the new one.
        keep_elites: elitist CEM.
        incumbent: already-scored ``(z [S, P], score [S])`` (no rollout is spent on them).

    Returns:
        ``(best_z [S, P], best_score [S])``.

    Example:
        >>> f = lambda z: -(z - 1.0).pow(2).sum(1)
        >>> g = torch.Generator().manual_seed(0)
        >>> z, s = cem_core(f, torch.zeros(2, 3, dtype=torch.float64), 1.0,
        ...                 lambda it: torch.randn(2, 20, 3, generator=g, dtype=torch.float64), iterations=10, elites=5)
        >>> bool((s > -0.05).all())
        True
    """
    S, P = z0.shape
    mu = z0.to(torch.float64).clone()
    std = torch.as_tensor(std0, dtype=torch.float64).expand(S, P).clone()
    floor = torch.as_tensor(std_floor, dtype=torch.float64).expand(S, P)
    best_z, best_s = mu.clone(), torch.full((S,), -math.inf, dtype=torch.float64)
    el_z = el_s = None
    if incumbent is not None:
        best_z, best_s = incumbent[0].to(torch.float64).clone(), incumbent[1].to(torch.float64).clone()
        if best_z.shape != (S, P) or best_s.shape != (S,):
            raise ValueError(f"cem_core: incumbent must be (z [{S}, {P}], score [{S}]), got "
                             f"({tuple(best_z.shape)}, {tuple(best_s.shape)}).")
        if keep_elites:
            el_z, el_s = best_z[:, None], best_s[:, None]
    rows = torch.arange(S)
    for it in range(iterations):
        eps = draw(it).to(torch.float64).clone()
        if eps.ndim != 3 or eps.shape[0] != S or eps.shape[2] != P or not 1 <= elites <= eps.shape[1]:
            raise ValueError(f"cem_core: iteration {it}'s noise must be [S={S}, population >= elites={elites}, "
                             f"P={P}], got {tuple(eps.shape)}.")
        population = eps.shape[1]
        if incumbent is None and (it == 0 or not keep_elites):
            eps[:, 0] = 0.0
        cand = mu.unsqueeze(1) + std.unsqueeze(1) * eps  # [S, pop, P]
        sc = score(cand.reshape(S * population, P)).reshape(S, population).to(torch.float64)
        top = sc.argmax(1)
        top_s = sc[rows, top]
        improved = top_s > best_s
        best_z = torch.where(improved[:, None], cand[rows, top], best_z)
        best_s = torch.where(improved, top_s, best_s)
        if keep_elites and el_z is not None:
            cand, sc = torch.cat([cand, el_z], 1), torch.cat([sc, el_s], 1)
        idx = sc.argsort(1, descending=True)[:, :elites]
        el = cand.gather(1, idx.unsqueeze(-1).expand(S, elites, P))
        if keep_elites:
            el_z, el_s = el, sc.gather(1, idx)
        mu = smoothing * mu + (1 - smoothing) * el.mean(1)
        std = torch.maximum(el.std(1), floor) if elites > 1 else floor.clone()
    return best_z, best_s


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
    return cem_core(score, z0, std0, lambda it: torch.randn(S, population, P, generator=generator, dtype=torch.float64),
                    iterations=iterations, elites=elites, std_floor=std_floor, smoothing=smoothing,
                    keep_elites=keep_elites, incumbent=incumbent)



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
