"""Continuous-state control benchmarks (beyond the paper): CartPole-v1 and Pendulum-v1.

RE-IRL + PPO against behavioural cloning and GAIL (TorchRL ``GAILLoss`` + the same PPO), on the same
demonstrations and the same env-step budget; the figure is the normalized true return
``(R - R_random) / (R_expert - R_random)`` against env steps.

This module runs the grid and makes the tables and the figure; the declared settings and the data (experts,
demonstrations, uniform samples) are :mod:`reirl_torch.reproduce.control_tasks`, the reward fits
:mod:`reirl_torch.reproduce.control_fits` (every name of both is re-exported here).

Protocol (declared before any run; :data:`TASKS` holds the numbers):

* **Expert**: PPO on the true reward (:data:`reirl_torch.ppo.RECOVERY_PRESETS`), seed 0, shipped as
  ``reirl_torch/data/<task>_expert.pt``; its 20 deterministic demonstrations as
  ``reirl_torch/data/<task>_demos.pt`` (``recipes/<task>/make_demos.py`` regenerates both).
* **Per seed**: ``num_demos`` (10) demonstrations drawn from the shipped 20 by the seed.
* **RE-IRL**: ``num_samples`` trajectories of the uniform policy U (so ln w = 0, section 4.3), fixed
  polynomial features of the next observation (and the action on Pendulum;
  :class:`~reirl_torch.features.polynomial.PolynomialFeatures`), discounted counts with gamma 0.99,
  :func:`reirl_torch.fit.fit_reirl` with ``l2 = 1`` (the library's default prior); then PPO on
  ``theta . f`` with the task's reward standardization (CartPole: scale only, it terminates; Pendulum:
  centre and scale). Its env steps are the samples' plus PPO's.
* **RE-IRL, two sampling fixes** (beyond the paper; declared before their 5-seed run, on 2026-12-18, with
  the reasons below). The ``reirl`` row stays the paper's setting. On CartPole its uniform samples last
  ~22 steps and the demonstrations 500, so the expert's counts lie outside the samples' hull: the dual
  is unbounded, theta is held only by ``l2`` (theta = (f_hat - E_P f) / l2 at the optimum), the tilted
  ESS is 1-2 of 200. Both rows run through the user-facing ``REIRLDataModule`` / ``REIRLModule``
  (Lightning, :func:`fit_reward_adaptive`), start from the ``reirl`` row's own uniform samples (round
  0), keep U uniform (ln U = -T ln 2 on CartPole), weight every round as the mixture
  ``ln w = ln U - ln sum_m (N_m / N) pi_m``, and use the same features, gamma, l2 and PPO:

  - ``reirl_adaptive`` (GCL-style, ``TASKS[task]["adaptive"]``): 3 rounds, each PPO on the current
    theta . f (``round_frames``: 16k CartPole / 41k Pendulum, warm-started from the previous round) and
    10 episodes of it; the final PPO continues from the last round's actor.
  - ``reirl_bc`` (``TASKS[task]["bc_sampler"]``): one extra round of 20 episodes of the behaviour-cloned
    policy (trained on the same 10 demonstrations, as the ``bc`` row; pi_1 = BC in section 4.3's
    importance sampling); no PPO rounds; the final PPO starts fresh (as GAIL's and ``reirl``'s).

  Why the BC round: with U uniform, a trajectory's ln U falls by ln 2 per step while its discounted
  counts saturate (gamma^300 = 0.05), so P(tau | theta) prefers a 500-step episode to a 22-step one only
  when theta_bias * (99.3 - 19.8) > (500 - 22) ln 2 = 331 nats, i.e. theta_bias > ~4.2, and it can only be fitted
  from samples that are that long: a sampler that covers the expert's length puts the expert's counts
  inside the hull. Calibration (seeds 100-102 only, never 0-4): ``reirl_adaptive`` as declared reached
  0.30 on seed 100 (its PPO rounds' episodes averaged 119 / 178 / 173 steps, the ESS stayed ~1; with
  undiscounted counts, gamma = 1, 0.38); the BC round reached 1.00 / 1.00 / 1.00 on seeds 100 / 101 /
  102 (theta_bias ~6, state terms < 1.7). Both rows are reported; their env steps count every sample of
  every round (steps of the kept episodes, as the ``reirl`` row counts its uniform samples), every
  round's PPO frames and the final PPO's, which gets what is left of the ``reirl`` row's budget
  (uniform samples + ``ppo_frames``, the budget GAIL gets too), rounded up to a PPO batch.
* **``reirl_bc_adaptive``** (``TASKS[task]["bc_adaptive"]``; declared after the two rows above had run on
  seeds 0-4 of CartPole, so it is a post-hoc row, with no setting of its own): the BC round of
  ``reirl_bc`` followed by the 3 PPO rounds of ``reirl_adaptive`` (the first warm-started from the BC
  round's policy), the final PPO continuing from the last round. The hypothesis it tests: ``reirl_bc``'s
  PPO reaches ~1.0 early and then falls to ~0.45 on the same fixed reward, whose theta is a survival
  bonus (~6) with a weak upright term (theta on angle^2 -0.5 to -1.3, against -2.5 to -3.6 in
  ``reirl_adaptive``) and a linear x term (+0.17 to +0.98 on 4 of 5 seeds; the demonstrations' mean x
  is +0.08) that PPO maximizes instead of matching; only samples of such a PPO policy (the rounds) show
  the fit that overshoot.
* **RE-IRL with the paper's epsilon** (``reirl_hoeffding``, ``reirl_hoeffding_confidence``; declared on
  2026-12-18, before their first run on any seed, with :data:`HOEFFDING_DELTAS`). The ``reirl`` row sets
  the slack epsilon of constraint (3) to 0; the paper sets it by Hoeffding's bound (section 4.1),
  ``eps_i = sqrt(-ln(1 - delta) / (2 n)) (gamma^(H+1) - 1) / (gamma - 1) (max f_i - min f_i)``, and the
  dual (6) gets ``- sum_i eps_i |theta_i|``. Everything else is the ``reirl`` row's (its uniform samples,
  features, gamma, ``l2 = 1``, PPO): n = ``num_demos``, H = the demonstrations' horizon, and
  the per-step feature ranges over the valid steps of the demonstrations and the samples
  (:meth:`~reirl_torch.data.Trajectories.feature_range`, as ``REIRLModule(hoeffding_delta=)`` does).
  The dual has kinks at theta_i = 0; it is maximized exactly by FISTA with soft thresholding
  (:data:`HOEFFDING_SOLVER`, ``fit_reirl(optimizer="proximal")``). The rows were first declared and run
  with L-BFGS (the ``reirl`` row's solver), which treats the kinks as smooth: on Pendulum seed 9 it
  stalled at theta = 0 with an optimality residual (:func:`reirl_torch.fit.optimality_residual`) of 23
  (the exact solution keeps a cos term). Those records were replaced by reruns with the exact solver
  (the L-BFGS ones stay in ``benchmarks/control/hoeffding_lbfgs/``; their optimality residuals were 0.98-103).
  The paper can be read two ways on delta, so both rows run: it calls delta "a confidence probability"
  (the formula is then a one-sided Hoeffding bound that holds with probability delta: ``delta = 0.9``,
  ``reirl_hoeffding_confidence``) and also "an upper bound on the probability that the difference ...
  is larger than 2 eps" (``delta = 0.1``, ``reirl_hoeffding``, the value the ball-in-a-cup reproduction
  already uses). Why it may matter here: with 10 demonstrations the state terms of the ``reirl`` row's
  theta are set by noise in the counts (the ``reirl`` row's theta on the pole angle is +8.7 on seed 0
  and -3.5 on seed 3), and PPO maximizes what the fit did not constrain.
* **``ppo_true``** (a control row, not an imitation method; declared on 2026-12-18 before its first run):
  PPO with the same settings, seed and evaluation on the env's true reward for ``ppo_frames`` frames
  (the expert's own recipe, no demonstrations). It measures how well this PPO holds the expert's level
  within the budget when the reward is the right one: the ceiling of every PPO-based row. The reason
  it was added: the ``reirl_hoeffding_confidence`` row's reward on calibration seed 100 was the survival
  bonus alone (every state term thresholded to ~0 by the first, L-BFGS fit, i.e. CartPole's own reward
  up to scale) and its PPO
  still moved between 0.78 and 0.97 over the run.
* **GAIL**: PPO with the same settings on ``-log(1 - D)``, for the same total env steps as RE-IRL.
* **BC**: maximum likelihood on the same demonstrations (0 env steps).
* **Budget**: PPO frames ``ppo_frames`` (CartPole 100k, Pendulum 300k: what PPO needs on the true
  reward on 2 cores, measured once on the expert's training curve); GAIL gets RE-IRL's sample steps on top.
* **PPO** (every row, every round): :data:`reirl_torch.ppo.RECOVERY_PRESETS`. CartPole's preset was
  recalibrated on 2026-12-18, on the true reward and seeds 100-104 by a rule declared before the runs
  (``benchmarks/bench_control_ppo_calibration.py``), after the ``ppo_true`` row showed the earlier one
  ending at 0.44 / 0.47 / 0.38 on seeds 2-4 *on the true reward*; every CartPole row was then rerun. The
  records with the earlier preset stay in ``benchmarks/control/cartpole_first_ppo/``; every CartPole
  number quoted above as a reason or a calibration was measured with that first preset. A results file
  stores :func:`task_settings` (the TASKS entry and the PPO preset), and a rerun reuses a record only
  while both are unchanged.
* **Evaluation**: every ``1/8`` of the PPO budget and at the end, 10 deterministic episodes of the true
  reward on an evaluation env seeded apart from training.

Example:
    >>> sorted(TASKS)
    ['cartpole', 'pendulum']
"""


from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from reirl_torch import envs
from reirl_torch.reproduce import harness
from reirl_torch.reproduce.control_fits import (  # noqa: F401  (re-exported: the control reproduction's public names)
    _bc_actor, feature_map, fit_reward, fit_reward_adaptive, hoeffding_thresholds,
)
from reirl_torch.reproduce.control_tasks import (  # noqa: F401  (re-exported)
    DATA, EXPERT_PPO, HOEFFDING_DELTAS, HOEFFDING_SOLVER, METHODS, PINNED_PPO, PLOT_LABELS, ROUND_SETTINGS, TASKS,
    _uniform_log_prob, collect, load_demos, make_demos, make_demos_main, ppo_settings, run_seeds, train_expert,
    trajectory_returns, uniform_samples,
)
from reirl_torch.reproduce.harness import finished_records  # noqa: F401  (re-exported: control.finished_records)

__all__ = [
    "TASKS",
    "METHODS",
    "collect",
    "train_expert",
    "make_demos",
    "load_demos",
    "uniform_samples",
    "feature_map",
    "fit_reward",
    "hoeffding_thresholds",
    "fit_reward_adaptive",
    "run_one",
    "reproduce_control",
]


def _eval_fn(task: str, seed: int, expert: float, random: float, episodes: int | None = None):
    from reirl_torch.ppo import evaluate_policy

    cfg = TASKS[task]
    n = int(episodes or cfg["eval_episodes"])
    env = envs.make(cfg["env"], batch_size=[n], seed=seed)

    def fn(actor: Any) -> dict:
        r = evaluate_policy(env, actor, n, seed=seed)
        return {"return": r["mean"], "return_std": r["std"], "normalized": (r["mean"] - random) / (expert - random)}

    return fn


def references(task: str, seed: int, episodes: int | None = None) -> dict[str, float]:
    """Mean true return of the shipped expert and of the uniform policy on this seed's evaluation episodes."""
    from reirl_torch.ppo import evaluate_policy, load_policy, random_policy_return

    cfg = TASKS[task]
    n = int(episodes or cfg["eval_episodes"])
    s = run_seeds(seed)["eval"]
    env = envs.make(cfg["env"], batch_size=[n], seed=s)
    expert, _ = load_policy(DATA / f"{task}_expert.pt")
    return {"expert": evaluate_policy(env, expert, n, seed=s)["mean"],
            "random": random_policy_return(env, n, seed=s)["mean"]}


def run_one(task: str, method: str, seed: int, *, frames: int | None = None, progress: bool = False,
            settings: dict | None = None) -> dict:
    """One record: ``method`` on ``task`` with run seed ``seed`` (curve of normalized return vs env steps).

    ``settings`` overrides ``TASKS[task]`` entries (tests and calibration runs; never the benchmark's).
    """
    from reirl_torch.ppo import build_actor_critic, train_ppo

    if method not in METHODS:
        raise ValueError(f"run_one: unknown method {method!r}; known {METHODS}.")
    cfg = {**TASKS[task], **(settings or {})}
    sd = run_seeds(seed)
    ref = references(task, seed)
    demos = load_demos(task, cfg["num_demos"], seed=sd["demos"])
    ppo = {**ppo_settings(task, cfg.get("ppo_overrides", {})), "total_frames": int(frames or cfg["ppo_frames"])}
    B = ppo.pop("num_envs")
    standardize = ppo.pop("standardize")
    eval_fn = _eval_fn(task, sd["eval"], ref["expert"], ref["random"])
    eval_every = max(1, ppo["total_frames"] // 8)
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"task": task, "method": method, "seed": seed, "num_demos": cfg["num_demos"], **ref}
    if method == "bc":
        from reirl_torch.baselines.bc import behavioral_cloning

        torch.manual_seed(sd["bc"])
        actor, _ = build_actor_critic(envs.make(cfg["env"], batch_size=[1]))
        nll = behavioral_cloning(actor, demos, epochs=cfg["bc_epochs"], seed=sd["bc"])
        e = eval_fn(actor)
        rec.update(curve=[{"env_steps": 0, **e}], final=e["normalized"], env_steps=0, bc_final_nll=nll[-1])
    else:
        sample_steps = 0
        before: list[dict] = []  # evaluations before the final PPO (adaptive rounds), env steps included
        if method in ("reirl", "reirl_auto") or method in HOEFFDING_DELTAS:
            samples = uniform_samples(task, cfg["num_samples"], seed=sd["samples"])
            sample_steps = int(samples.mask.sum())
            reward, info = fit_reward(task, demos, samples, hoeffding_delta=HOEFFDING_DELTAS.get(method), settings=cfg,
                                      regularization="auto" if method == "reirl_auto" else None, seed=sd["samples"])
            rec["fit"] = info
            res = train_ppo(envs.make(cfg["env"], batch_size=[B], seed=sd["ppo"]), reward, seed=sd["ppo"],
                            standardize=standardize, eval_fn=eval_fn, eval_every=eval_every, progress=progress, **ppo)
        elif method == "ppo_true":  # the control row: PPO on the env's own reward, no demonstrations
            res = train_ppo(envs.make(cfg["env"], batch_size=[B], seed=sd["ppo"]), None, seed=sd["ppo"],
                            eval_fn=eval_fn, eval_every=eval_every, progress=progress, **ppo)
        elif method in ROUND_SETTINGS:
            from reirl_torch.adaptive import ppo_round_actor

            samples = uniform_samples(task, cfg["num_samples"], seed=sd["samples"])  # round 0: the reirl row's
            budget = int(samples.mask.sum()) + ppo["total_frames"]  # = GAIL's (and the reirl row's) env steps
            ad = dict(cfg[ROUND_SETTINGS[method]])
            if frames is not None and int(ad["rounds"]):  # a shortened run (tests, --quick) shortens the rounds alike
                ad["round_frames"] = max(1, int(frames) // (int(ad["rounds"]) + 1))
            module, dm, info = fit_reward_adaptive(task, demos, samples, seed=sd["rounds"], rounds=ad,
                                                   settings=cfg, bc_seed=sd["bc"])
            used = int(samples.mask.sum())
            rounds = []
            for m in range(1, len(dm.sampled)):
                round_frames = int(dm.round_states[m]["frames"])
                e = eval_fn(dm.round_policies[m])  # the round's policy, before its samples are drawn
                if not dm.round_states[m].get("bc"):  # the curve is RE-IRL's (a BC sampler is not)
                    before.append({"env_steps": used + round_frames, **e})
                kept = int(dm.sampled[m].mask.sum())
                rounds.append({"ppo_frames": round_frames, "sample_steps": kept,
                               "sample_steps_executed": int(dm.sampled[m].mask.shape[0] * dm.sampled[m].mask.shape[1]),
                               "normalized": e["normalized"]})
                used += round_frames + kept
            info["rounds"] = rounds
            rec["fit"] = info
            sample_steps = used  # everything before the final PPO: samples of every round and the rounds' PPO
            final_frames = max(1, budget - used)
            warm = ad.get("final_warm_start", True) and len(dm.sampled) > 1
            actor0 = ppo_round_actor(dm.round_states[-1]) if warm else None
            res = train_ppo(envs.make(cfg["env"], batch_size=[B], seed=sd["ppo"]), module.reward(), seed=sd["ppo"],
                            actor=actor0, standardize=standardize, eval_fn=eval_fn, eval_every=eval_every,
                            progress=progress, **{**ppo, "total_frames": final_frames})
        else:
            from reirl_torch.baselines.gail import gail

            rs = uniform_samples(task, cfg["num_samples"], seed=sd["samples"])  # only to match RE-IRL's budget
            budget = int(rs.mask.sum()) + ppo["total_frames"]
            ppo_kw = {k: v for k, v in ppo.items() if k != "total_frames"}
            res = gail(envs.make(cfg["env"], batch_size=[B], seed=sd["ppo"]), demos, total_frames=budget,
                       seed=sd["ppo"], ppo_kwargs=ppo_kw, eval_fn=eval_fn, eval_every=eval_every, progress=progress)
        curve = before + [{"env_steps": sample_steps + e["frames"], **{k: v for k, v in e.items() if k != "frames"}}
                          for e in res.evaluations]
        rec.update(curve=curve, final=curve[-1]["normalized"], env_steps=curve[-1]["env_steps"],
                   sample_steps=sample_steps, ppo_frames=res.frames)
    rec["status"] = rec.get("fit", {}).get("status", "ok")  # a failed RE-IRL fit is not a result
    rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
    return rec


def steps_to(curve: list[dict], level: float) -> float | None:
    """First env-step count at which the normalized return reaches ``level`` (None if never)."""
    for c in curve:
        if c["normalized"] >= level:
            return c["env_steps"]
    return None


def steps_to_stay(curve: list[dict], level: float) -> float | None:
    """First env-step count from which every later evaluation stays at or above ``level`` (None if the last
    one is below): a policy that crosses ``level`` and falls back does not count until it is back for good."""
    out = None
    for c in curve:
        if c["normalized"] >= level:
            out = c["env_steps"] if out is None else out
        else:
            out = None
    return out


def _methods_of(records: list[dict]) -> list[str]:
    """:data:`METHODS` first, then any other method the records hold (e.g. imitation's rows), in order of appearance."""
    seen = list(dict.fromkeys(r["method"] for r in records))
    return [m for m in METHODS if m in seen] + [m for m in seen if m not in METHODS]


def summarize(records: list[dict], level: float = 0.9) -> list[dict]:
    """Per (task, method): mean/std of the final normalized return and the env steps to reach ``level``."""
    out = []
    for task in sorted({r["task"] for r in records}):
        for method in _methods_of(records):
            every = [r for r in records if r["task"] == task and r["method"] == method]
            rs = [r for r in every if harness.is_result(r)]  # failed fits are not results
            if not every:
                continue
            if not rs:
                out.append({"task": task, "method": method, "seeds": 0, "failed": len(every), "final_mean": None,
                            "final_std": None, "final_per_seed": [], "status": "failed"})
                continue
            finals = [r["final"] for r in rs]
            steps = [steps_to(r["curve"], level) for r in rs]
            reached = [s for s in steps if s is not None]
            stay = [s for s in (steps_to_stay(r["curve"], level) for r in rs) if s is not None]
            out.append({
                "task": task, "method": method, "seeds": len(rs), "failed": len(every) - len(rs),
                **dict(zip(("final_mean", "final_std"), harness.mean_std(finals))),
                "final_per_seed": [round(f, 3) for f in finals],
                f"seeds_reaching_{level}": len(reached),
                f"median_steps_to_{level}": statistics.median(reached) if reached else None,
                f"seeds_staying_{level}": len(stay),
                f"median_steps_to_stay_{level}": statistics.median(stay) if stay else None,
                "env_steps": max(r["env_steps"] for r in rs),
            })
    return out


def plot(records: list[dict], path: Path, labels: dict[str, str] | None = None) -> None:
    """Figure: normalized return vs env steps, mean +- std over seeds, one panel per task.

    ``labels`` overrides :data:`PLOT_LABELS` per method (a harness whose ``reirl`` row differs, e.g. Hopper's).
    """
    names = {**PLOT_LABELS, **(labels or {})}
    tasks = sorted({r["task"] for r in records})
    with harness.figure(path, len(tasks), panel_size=(5.5, 4), dpi=120) as (_, axes):
        for ax, task in zip(axes, tasks):
            _draw_task(ax, task, records, names)


def _draw_task(ax: Any, task: str, records: list[dict], names: dict[str, str]) -> None:
    """One panel of :func:`plot`: normalized return vs env steps of every method on ``task``."""
    for i, method in enumerate(_methods_of(records)):
        color = f"C{i}"
        rs = [r for r in records if r["task"] == task and r["method"] == method and harness.is_result(r)]
        if not rs:
            continue
        if method == "bc":
            v = [r["final"] for r in rs]
            m, s = harness.mean_std(v)
            ax.axhline(m, color=color, ls="--", label=f"BC (0 env steps): {m:.2f}")
            ax.axhspan(m - s, m + s, color=color, alpha=0.1)
            continue
        n = min(len(r["curve"]) for r in rs)
        x = [statistics.fmean(r["curve"][i]["env_steps"] for r in rs) for i in range(n)]
        ys = [[r["curve"][i]["normalized"] for r in rs] for i in range(n)]
        m = [statistics.fmean(y) for y in ys]
        s = [statistics.stdev(y) if len(y) > 1 else 0.0 for y in ys]
        label = names.get(method, method)
        ax.plot(x, m, color=color, marker="o", ms=3, label=label)
        ax.fill_between(x, [a - b for a, b in zip(m, s)], [a + b for a, b in zip(m, s)], color=color, alpha=0.15)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_title(f"{task}: {len({r['seed'] for r in records if r['task'] == task})} seeds, 10 demonstrations")
    ax.set_xlabel("env steps (RE-IRL: every sample + every PPO frame)")
    ax.set_ylabel("normalized true return (0 random, 1 expert)")
    ax.legend(loc="lower right", fontsize=8)


def write_records(path: Path, records: list[dict], **header: Any) -> None:
    """Write ``header`` + ``records`` + their :func:`summarize` to ``path``, atomically (temp file, replace)."""
    harness.write_records(path, records, summarize(records), **header)


def task_settings() -> dict[str, dict[str, Any]]:
    """Every setting a record of each task depends on: its :data:`TASKS` entry and its PPO preset."""
    return {t: {**cfg, "ppo_preset": ppo_settings(t, {})} for t, cfg in TASKS.items()}


def reproduce_control(
    tasks: Sequence[str] = ("cartpole", "pendulum"),
    *,
    seeds: int = 5,
    seed: int = 0,
    methods: Sequence[str] = METHODS,
    frames: int | None = None,
    out: str | Path = "runs/control",
    verbose: bool = True,
) -> list[dict]:
    """Run every (task, method, seed) record, write ``out/results.json`` and ``out/control.png``.

    Records are written after each run (an interrupted harness keeps what it finished, and a rerun skips
    records already in ``results.json`` with the same ``frames`` and :data:`TASKS`; a folder written with other
    settings is refused before any run, naming both, unless ``harness.out_choice("fresh")`` (``--fresh``)
    moves its files aside).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    current = json.loads(json.dumps(task_settings(), default=str))  # as the header stores it
    harness.claim_out(out, dict(frames=frames, tasks=current), file="results.json")  # nothing finished is lost
    old_tasks = (harness.read_results(path, expect=dict) or {}).get("tasks") or {}
    records = [r for r in finished_records(path, frames=frames) if old_tasks.get(r["task"]) == current[r["task"]]]

    def report(key: tuple, rec: dict) -> None:
        if verbose:
            print(f"[control] {key[0]} {key[1]} seed {key[2]}: final normalized {rec['final']:.3f} "
                  f"({rec['env_steps']} env steps, {rec['wall_time_s']} s)", flush=True)

    grid = [(task, method, s) for task in tasks for s in range(seed, seed + seeds) for method in methods]
    records = harness.run_grid(
        grid, lambda key: run_one(key[0], key[1], key[2], frames=frames), path,
        key_of=lambda r: (r["task"], r["method"], r["seed"]), summarize=summarize,
        header=dict(frames=frames, tasks=task_settings()), records=records, on_record=report,
    )
    plot(records, out / "control.png")
    return records
