"""The locomotion protocol's rewards judged apart from RL: the EPIC distance of each to the env's true reward.

For one (env, seed) of :mod:`reirl_torch.reproduce.locomotion`, :func:`seed_epic` builds the seed's data as the
protocol does (:func:`~reirl_torch.reproduce.locomotion_estimator.seed_data` with the protocol's ``data`` block and
:func:`~reirl_torch.reproduce.locomotion.run_seeds`), fits each RE-IRL variant as the protocol does
(:func:`~reirl_torch.reproduce.locomotion_estimator.feature_map` and
:func:`~reirl_torch.reproduce.locomotion_estimator.fit_segments`; the reward PPO would train on is
:func:`~reirl_torch.reproduce.locomotion_estimator.ppo_reward`), builds each no-fit control's reward as the
protocol does (:func:`~reirl_torch.reproduce.locomotion_estimator.control_reward`), and measures each one's Monte
Carlo EPIC distance (:func:`reirl_torch.reward_metrics.epic_distance`) to the true reward over the coverage
declared in :data:`EPIC_COVERAGE`. No PPO runs.

The true reward as a function of ``(s, a, s')`` (:func:`true_reward`): the ``true`` control trains PPO on the env's
own recorded reward, which exists only on transitions the env produced, while the canonicalization reads ``R`` on
independent ``(s, A, S')``. It is gymnasium's v5 formula on the observation (:data:`TRUE_REWARD`), with the torso's
x velocities before and after the step (``qvel[0]`` in the observations) in place of gymnasium's position difference
over ``dt`` (x is not observed); each record states how far it is from the recorded reward on the coverage.

A reward constant on the coverage (``survival`` pays +1 on every lived step) has no EPIC distance: NaN, undefined.

Example:
    >>> sorted(EPIC_COVERAGE["sources"])
    ['fit_demos', 'held_demos', 'samples']
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping

import torch
from tensordict import TensorDict

from reirl_torch import envs, keys
from reirl_torch.reproduce import harness
from reirl_torch.reproduce import locomotion as loco
from reirl_torch.reproduce import locomotion_estimator as est
from reirl_torch.reward_metrics import TransitionReward, canonicalize, epic_from_canonical, module_reward

__all__ = ["EPIC_COVERAGE", "EPIC_QUICK", "TRUE_REWARD", "true_reward", "epic_coverage", "seed_epic", "summarize", "format_table", "epic_verdicts"]

EPIC_COVERAGE: dict[str, Any] = {
    # D: equal shares of the seed's fit demonstrations, its held-out demonstrations and its sampler episodes (uniform
    # BC-noise mixture), so that neither the expert's states (20k) nor the samplers' (up to 175k on HalfCheetah)
    # dominate the correlation; the held-out third tests the reward where no fit looked
    "sources": ("fit_demos", "held_demos", "samples"),
    # transitions drawn per source, uniformly over its lived steps (all of them when it has fewer)
    "per_source": 1000,
    # D_S: this many states drawn uniformly from D's states and next states; D_A: as many uniform actions in the
    # action box. n * M = 1.5M reward evaluations per expectation keep a seed's EPIC under a minute on one core
    "num_states": 500,
    # gamma: the discount PPO optimizes (RECOVERY_PRESETS through the protocol's ppo block), the shaping removed
    "gamma": "ppo",
}
EPIC_QUICK: dict[str, Any] = {"per_source": 100, "num_states": 64}
"""The smoke setting (with the protocol's ``--quick`` data): a few thousand reward evaluations; it measures nothing."""

TRUE_REWARD: dict[str, dict[str, Any]] = {
    # gymnasium Hopper-v5's defaults: forward weight 1, healthy reward 1 (paid on healthy steps only in v5),
    # ctrl cost 1e-3; healthy: z = obs[0] > 0.7, |angle = obs[1]| < 0.2, every obs[1:] in (-100, 100)
    "hopper": {"speed_index": 5, "forward": 1.0, "ctrl": 1e-3, "healthy": 1.0, "z_min": 0.7, "angle_max": 0.2,
               "state_max": 100.0, "prev_weight": 0.5},
    # gymnasium HalfCheetah-v5's defaults: forward weight 1, ctrl cost 0.1, no healthy term
    "halfcheetah": {"speed_index": 8, "forward": 1.0, "ctrl": 0.1, "prev_weight": 0.3},
}
"""The true reward's formula per env. The speed paid is ``(1 - w) v_x(s') + w v_x(s)``, ``w = prev_weight``: the
displacement over the step's physics substeps, which the observation does not hold, read from the x velocities at
both ends. ``w`` was chosen among 0, 0.3, 0.4, 0.5 by the match to the recorded reward on 3 shipped
demonstrations, before any reward under test was measured (correlation with the recorded reward: Hopper 0.996 at
``w = 0``, 0.9999 at 0.5; HalfCheetah 0.925 at 0, 0.987 at 0.3, 0.962 at 0.5); every record states its match."""


def true_reward(env: str) -> TransitionReward:
    """The env's true reward ``R(s, a, s')`` on tensordict states ``{observation}`` and action tensors
    (:data:`TRUE_REWARD`: forward speed + healthy bonus - ctrl |a|^2).

    Example:
        >>> R = true_reward("halfcheetah")
        >>> st = TensorDict({"observation": torch.zeros(1, 17)}, [1])
        >>> R(st, torch.ones(1, 6), st).tolist()
        [-0.6000000238418579]
    """
    if env not in TRUE_REWARD:
        raise ValueError(f"locomotion_epic: no true reward declared for env {env!r}; declared: {sorted(TRUE_REWARD)}.")
    c = TRUE_REWARD[env]

    def R(s: Any, a: Any, s2: Any) -> torch.Tensor:
        o = s2.get(keys.OBSERVATION)
        i, w = c["speed_index"], c["prev_weight"]
        speed = (1.0 - w) * o[:, i] + w * s.get(keys.OBSERVATION)[:, i]
        r = c["forward"] * speed - c["ctrl"] * a.pow(2).sum(-1)
        if "healthy" in c:
            ok = ((o[:, 0] > c["z_min"]) & (o[:, 1].abs() < c["angle_max"]) & (o[:, 1:].abs() < c["state_max"]).all(-1))
            r = r + c["healthy"] * ok.to(r.dtype)
        return r

    return R


def _transitions(traj: Any) -> TensorDict:
    """``[n]`` the lived steps of ``traj`` (state, action, next state, recorded reward)."""
    td = traj.td[traj.lived]
    out = TensorDict({"s": TensorDict({keys.OBSERVATION: td.get(keys.OBSERVATION)}, [td.shape[0]]),
                      "a": td.get(keys.ACTION).to(torch.get_default_dtype()),
                      "s2": TensorDict({keys.OBSERVATION: td.get((keys.NEXT, keys.OBSERVATION))}, [td.shape[0]])},
                     [td.shape[0]])
    r = td.get((keys.NEXT, keys.REWARD), None)
    if r is not None:
        out.set("r", r.reshape(-1).to(torch.float64))
    return out


def epic_coverage(env: str, data: Mapping[str, Any], settings: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """The declared coverage of one seed: ``coverage`` (s, a, s'), ``states`` (D_S), ``actions`` (D_A), the
    recorded reward of D's transitions (``recorded``, NaN where a source has none) and the draw's sizes.

    Args:
        env: the protocol's env.
        data: :func:`~reirl_torch.reproduce.locomotion_estimator.seed_data`'s output (with samples).
        settings: :data:`EPIC_COVERAGE` (``sources``, ``per_source``, ``num_states``).
        seed: the coverage's seed (drawn from the run's key alone).
    """
    g = torch.Generator().manual_seed(int(seed) % (2**63))
    parts, sizes = [], {}
    for src in settings["sources"]:
        if data.get(src) is None:
            raise ValueError(f"locomotion_epic: the seed's data has no {src!r}; build it with seed_data(samplers=True).")
        tr = _transitions(data[src])
        k = min(int(settings["per_source"]), tr.shape[0])
        parts.append(tr[torch.randperm(tr.shape[0], generator=g)[:k]])
        sizes[src] = k
    cov = torch.cat(parts)
    pool = torch.cat([cov["s"], cov["s2"]])
    m = int(settings["num_states"])
    states = pool[torch.randint(pool.shape[0], (m,), generator=g)]
    spec = envs.make(env, batch_size=[1]).action_spec
    low, high = (torch.as_tensor(b, dtype=torch.get_default_dtype()).reshape(-1) for b in (spec.space.low, spec.space.high))
    actions = low + (high - low) * torch.rand(m, low.numel(), generator=g)
    recorded = cov.get("r") if "r" in cov.keys() else torch.full((cov.shape[0],), math.nan, dtype=torch.float64)
    return {"coverage": (cov["s"], cov["a"], cov["s2"]), "states": states, "actions": actions, "recorded": recorded,
            "sizes": sizes}


def _gamma(env: str, cfg: dict, settings: Mapping[str, Any]) -> float:
    if settings["gamma"] == "ppo":
        return float(loco.ppo_settings(env, cfg)[0]["gamma"])
    return float(settings["gamma"])


def _rewards(env: str, seed: int, cfg: dict, data: dict) -> tuple[dict[str, TransitionReward | None], dict[str, dict]]:
    """Every reward the protocol would hand to PPO on (env, seed), as transition rewards, and what a record keeps of
    each (a failed fit has no reward: None)."""
    sd = loco.run_seeds(env, seed)
    rewards: dict[str, TransitionReward | None] = {}
    info: dict[str, dict] = {}
    for method in loco.VARIANTS:
        fm = est.feature_map(loco.VARIANTS[method]["features"], env, data, cfg["estimator"], sd["theta"])
        fit = est.fit_segments(fm, data, cfg["estimator"])
        info[method] = {"kind": "variant", "status": fit["status"], "fit_s": fit["fit_s"]}
        rewards[method] = module_reward(est.ppo_reward(fm, fit["theta"])) if fit["status"] == "ok" else None
    for method in loco.methods_for(env, loco.CONTROLS):
        info[method] = {"kind": "control", "status": "ok"}
        if method == "true":
            rewards[method] = true_reward(env)
            continue
        fm = est.feature_map("linear", env, data, cfg["estimator"], sd["theta"]) if method in ("no_fit", "random_theta") else None
        reward, _ = est.control_reward(method, env, fm=fm, data=data, est=cfg["estimator"], seed=sd["theta"])
        rewards[method] = module_reward(reward)
    return rewards, info


def seed_epic(env: str, seed: int, *, quick: bool = False, settings: Mapping[str, Any] | None = None,
              extra: Mapping[str, Callable[[TransitionReward], TransitionReward]] | None = None) -> list[dict]:
    """One record per reward of the protocol on (``env``, ``seed``): its EPIC distance to :func:`true_reward` over the
    declared coverage (``epic`` None and ``epic_defined`` False when the reward is constant there, NaN in
    :mod:`reirl_torch.reward_metrics`, or for a failed fit, whose ``status`` is not ``"ok"``).

    Args:
        env: ``"hopper"`` or ``"halfcheetah"``.
        seed: the protocol's run seed (the same data, fits and controls as ``reirl reproduce locomotion``).
        quick: the protocol's ``--quick`` data and :data:`EPIC_QUICK` (a smoke run).
        settings: the coverage (default :data:`EPIC_COVERAGE`, with :data:`EPIC_QUICK` when ``quick``).
        extra: more rows, name -> a function of the true reward giving a reward (e.g. a rescaled copy, a check).

    Returns:
        Records with ``env``, ``seed``, ``method``, ``kind``, ``status``, ``epic``, and the coverage's sizes, gamma and
        the true formula's mean absolute error and correlation against the recorded reward on D
        (``true_formula_mae``, ``true_formula_corr``).

    Example:
        >>> recs = seed_epic("hopper", 0, quick=True)   # doctest: +SKIP
        >>> {r["method"]: round(r["epic"], 3) for r in recs}["true"]   # doctest: +SKIP
        0.0
    """
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    cfg = loco.protocol_settings(quick)
    if env not in cfg["envs"]:
        raise ValueError(f"locomotion_epic: env {env!r} is not in the protocol's envs {cfg['envs']}.")
    settings = dict(settings or {**EPIC_COVERAGE, **(EPIC_QUICK if quick else {})})
    sd = loco.run_seeds(env, seed)
    data = est.seed_data(env, cfg["data"], sd, samplers=True)
    rewards, info = _rewards(env, seed, cfg, data)
    R_true = true_reward(env)
    for name, make in (extra or {}).items():
        rewards[name], info[name] = make(R_true), {"kind": "check", "status": "ok"}
    cov = epic_coverage(env, data, settings, harness.derive_seed(f"locomotion_epic/{env}", 0, seed, "coverage"))
    gamma = _gamma(env, cfg, settings)
    canon = lambda R, name: canonicalize(R, cov["coverage"], cov["states"], cov["actions"], gamma, name=name)  # noqa: E731
    c_true = canon(R_true, "true")
    rec_r = cov["recorded"]
    ok = torch.isfinite(rec_r)
    formula = R_true(*cov["coverage"]).to(torch.float64)[ok]
    mae = float((formula - rec_r[ok]).abs().mean()) if ok.any() else None
    corr = float(torch.corrcoef(torch.stack([formula, rec_r[ok]]))[0, 1]) if int(ok.sum()) > 1 else None
    base = {"env": env, "seed": seed, "gamma": gamma, "coverage": cov["sizes"], "num_states": settings["num_states"],
            "true_formula_mae": mae, "true_formula_corr": corr, "sample_steps": data["sample_steps"]}
    out = []
    for name, R in rewards.items():
        epic = None if R is None else epic_from_canonical(canon(R, name), c_true)
        defined = epic is not None and math.isfinite(epic)  # NaN (constant on D) is written as null, said here
        out.append({**base, "method": name, **info[name], "epic": epic if defined else None,
                    "epic_defined": defined})
    for r in out:
        r["wall_time_s"] = round(time.perf_counter() - t0, 1)
    return out


def summarize(records: list[dict]) -> list[dict]:
    """Per (env, method): the seeds, the failed fits, the undefined distances and the mean EPIC with its 95 %
    percentile bootstrap interval over seeds (:func:`reirl_torch.reward_verdict.bootstrap_interval`)."""
    from reirl_torch.reward_verdict import bootstrap_interval

    cells: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        cells.setdefault((r["env"], r["method"]), []).append(r)
    rows = []
    for (env, method), rs in cells.items():
        vals = [float(r["epic"]) for r in rs if r["epic_defined"]]
        row = {"env": env, "method": method, "kind": rs[0]["kind"], "seeds": len(rs),
               "failed": sum(r["status"] != "ok" for r in rs),
               "undefined": sum(r["status"] == "ok" and not r["epic_defined"] for r in rs)}
        if vals:
            row["mean"], row["low"], row["high"] = bootstrap_interval(vals)
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    """The markdown table of :func:`summarize`'s rows (EPIC to the true reward: 0 = the same up to shaping and a
    positive scale, 0.707 = uncorrelated, 1 = opposite)."""
    def cell(r: dict) -> str:
        if "mean" in r:
            return f"{r['mean']:.3f} [{r['low']:.3f}, {r['high']:.3f}]"
        return "undefined (constant on D)" if r["undefined"] else "failed fit"

    body = [[r["env"], r["method"], r["kind"], cell(r), f"{r['seeds'] - r['failed'] - r['undefined']}/{r['seeds']}"]
            for r in rows]
    lines = harness.markdown_table(["env", "reward", "kind", "EPIC to true [95 % CI over seeds]", "seeds"], body)
    return "\n".join(lines + [""] + epic_verdicts(rows))


def epic_verdicts(rows: list[dict]) -> list[str]:
    """Per (env, variant), the EPIC clause of :data:`reirl_torch.reward_verdict.VERDICT_RULE`: the variant's mean EPIC
    is below every no-fit control's (undefined distances left out), "holds" or "does not hold", with the best control.

    Example:
        >>> print(*epic_verdicts([{"env": "e", "method": "reirl_linear", "mean": 0.3},
        ...                        {"env": "e", "method": "progress", "mean": 0.1}]))
        - e, reirl_linear: mean EPIC below that of every no-fit control does not hold (0.300; best control progress 0.100).
    """
    from reirl_torch.reward_verdict import DOES_NOT_HOLD, HOLDS, NO_FIT_CONTROLS

    out = []
    for v in (r for r in rows if r["method"] in loco.VARIANTS):
        rivals = [r for r in rows if r["env"] == v["env"] and r["method"] in NO_FIT_CONTROLS and "mean" in r]
        if "mean" not in v or not rivals:
            continue
        best = min(rivals, key=lambda r: r["mean"])
        ok = v["mean"] < best["mean"]
        out.append(f"- {v['env']}, {v['method']}: mean EPIC below that of every no-fit control {HOLDS if ok else DOES_NOT_HOLD} "
                   f"({v['mean']:.3f}; best control {best['method']} {best['mean']:.3f}).")
    return out
