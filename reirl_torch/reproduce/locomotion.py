"""MuJoCo locomotion: one declared protocol for RE-IRL, its no-fit controls and its baselines (``reirl reproduce locomotion``).

Every method is one record per (env, method, seed), run by the shared harness
(:func:`reirl_torch.reproduce.harness.run_grid`: resumable ``results.json``, seeds from the key alone), and is
judged by one number: the normalized true return of its final policy, 0 = the uniform policy, 1 = the shipped
expert, on evaluation episodes seeded apart from training. The table is the IQM over seeds with a 95 %
stratified-bootstrap interval (:func:`reirl_torch.reproduce.harness.iqm_interval`); the figure draws it as bars.

The protocol (:data:`PROTOCOL`, declared before its runs; every entry's reason is beside it):

* **envs**: Hopper-v5 and HalfCheetah-v5 (``reirl_torch.envs.locomotion``). Walker2d-v5 is not in it: there is no
  expert for it yet.
* **estimator variants** (:data:`VARIANTS`): section 4.3's dual on 20-step segments of episodes completed to the
  1000-step horizon by an absorbing state, counted undiscounted, with U = the samplers' mixture (every weight 1),
  l2 = 1; one variant per reward class (``linear``, ``rbf``: :mod:`reirl_torch.reproduce.locomotion_estimator`).
  The fitted reward is frozen and a fresh PPO learns on it.
* **controls** (:data:`CONTROLS`): rewards that need no fit, through the same PPO, seeds and budget.
* **baselines** (:data:`BASELINES`): BC on the fit demonstrations; GAIL with the same PPO and budget.
* **budget**: every env step a method takes counts, its samplers' included; BC takes none.

Example:
    >>> sorted(VARIANTS), CONTROLS[:2], BASELINES
    (['reirl_linear', 'reirl_rbf'], ('no_fit', 'survival'), ('bc', 'gail'))
    >>> check_methods(["reirl_linear", "gail"])
    ('reirl_linear', 'gail')
"""

from __future__ import annotations

import copy
import functools
import json
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from reirl_torch import envs
from reirl_torch.reproduce import harness
from reirl_torch.reproduce import locomotion_estimator as est

__all__ = ["PROTOCOL", "QUICK", "VARIANTS", "CONTROLS", "BASELINES", "METHODS", "protocol_settings", "methods_for", "check_methods", "run_seeds", "ppo_settings", "run_one", "summarize", "format_table", "plot",
           "reproduce_locomotion", "make_bc_policy"]

VARIANTS: dict[str, dict[str, Any]] = {
    # linear: the reward class in which every fit is convex and its boundedness / attainment certifiable
    "reirl_linear": {"features": "linear"},
    # rbf: bounded features (a linear reward grows without bound off the data; Gaussian bases tend to the constant)
    "reirl_rbf": {"features": "rbf"},
}
CONTROLS: tuple[str, ...] = ("no_fit", "survival", "progress", "random_theta", "true")
"""The no-fit controls of :mod:`reirl_torch.controls`; an env runs those that apply to it
(:func:`reirl_torch.controls.controls_for`: no ``survival`` on HalfCheetah, which never ends early)."""
BASELINES: tuple[str, ...] = ("bc", "gail")
METHODS: tuple[str, ...] = (*VARIANTS, *CONTROLS, *BASELINES)

PROTOCOL: dict[str, Any] = {
    # the envs with a shipped expert and 20 demonstrations; Walker2d-v5 waits for an expert
    "envs": ["hopper", "halfcheetah"],
    # IQM with a 95 % interval needs at least 3 runs per cell
    "seeds": 3,
    # the standard MuJoCo PPO budget, counted for every method with every sampler step included
    "budget": 1_000_000,
    # deterministic episodes of the true reward per evaluation, and evaluations per run (the curve's points)
    "eval_episodes": 10,
    "evaluations": 10,
    "data": {
        # 10 of the 20 demonstrations per seed give f_hat and train BC and GAIL; the other 10 touch nothing
        "num_demos_fit": 10,
        # the envs' own horizon: the absorbing state completes shorter episodes to it
        "horizon": 1000,
        # uniform episodes (U itself; on Hopper ~22 steps each): the samples of a falling policy
        "uniform_episodes": 100,
        # noisy copies of the seed's BC actor, near-expert (0.1) to near-random (1.0): the samples' spread
        "bc_sigmas": [0.1, 0.3, 1.0],
        "bc_episodes": 25,
        # BC epochs over the fit demonstrations (the BC row and the samplers' mean)
        "bc_epochs": 200,
    },
    "estimator": {
        "horizon": 1000,
        # 20-step segments keep the tilted ESS a sizeable share of N where whole episodes give ~1
        "segment_length": 20,
        # the library's default prior: on Hopper the l2 = 0 maximum is not attained (f_hat on the hull's boundary)
        "l2": 1.0,
        # the fit-trust residual tolerance and L-BFGS's iteration cap
        "tol": 1e-6,
        "max_iter": 5000,
        # Gaussian bases of the rbf class: about five times the linear map's features, not tuned
        "rbf_centers": 64,
    },
    # GAIL tuned before its runs: 10 discriminator updates per PPO batch (one is too few to keep up with PPO) and
    # WGAN-GP's gradient penalty at its published lambda = 10
    "gail": {"disc_steps": 10, "grad_penalty": 10.0},
    # PPO: reirl_torch.ppo.RECOVERY_PRESETS[env] for every method (these entries override it; none in the protocol)
    "ppo": {},
}
QUICK: dict[str, Any] = {
    "seeds": 1, "budget": 8192, "eval_episodes": 2, "evaluations": 1,
    "data": {"uniform_episodes": 2, "bc_sigmas": [0.3], "bc_episodes": 2, "bc_epochs": 5},
    "estimator": {"max_iter": 500, "rbf_centers": 8},
    "gail": {"disc_steps": 2},
    "ppo": {"frames_per_batch": 1024, "num_epochs": 2, "minibatch_size": 256},
}
"""``--quick``: every path of the protocol at a few thousand env steps per run (a smoke run: it measures nothing)."""


def protocol_settings(quick: bool = False, overrides: dict | None = None) -> dict[str, Any]:
    """:data:`PROTOCOL`, with :data:`QUICK` merged in for ``quick`` and then ``overrides`` (blocks one level deep).

    Example:
        >>> protocol_settings(quick=True)["data"]["num_demos_fit"], protocol_settings(quick=True)["budget"]
        (10, 8192)
    """
    cfg = copy.deepcopy(PROTOCOL)
    for extra in ((QUICK if quick else {}), overrides or {}):
        for k, v in extra.items():
            if k not in cfg:
                raise ValueError(f"locomotion protocol: unknown setting {k!r}; the settings are {sorted(cfg)}.")
            cfg[k] = {**cfg[k], **v} if isinstance(cfg[k], dict) else copy.deepcopy(v)
    return cfg


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """The methods, checked before any work: each a variant, a control or a baseline of the protocol.

    Raises:
        ValueError: naming the unknown methods and the known ones.
    """
    methods = tuple(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"locomotion: unknown methods {unknown or list(methods)}; the protocol's are: variants "
                         f"{list(VARIANTS)}, controls {list(CONTROLS)}, baselines {list(BASELINES)}.")
    return methods


def methods_for(env: str, methods: Sequence[str]) -> list[str]:
    """The methods of ``methods`` that apply to ``env`` (a control that does not apply is left out).

    Example:
        >>> methods_for("halfcheetah", ["reirl_linear", "survival", "progress"])
        ['reirl_linear', 'progress']
    """
    from reirl_torch.controls import controls_for

    applies = controls_for(env)
    return [m for m in methods if m not in CONTROLS or m in applies]


def kind_of(method: str) -> str:
    """``"variant"``, ``"control"`` or ``"baseline"``."""
    return "variant" if method in VARIANTS else "control" if method in CONTROLS else "baseline"


def run_seeds(env: str, seed: int) -> dict[str, int]:
    """The seed streams of run ``seed`` on ``env``: a hash of (env, seed, stream) only, so that a record never depends
    on which other records ran (the demonstration split and the BC actor are shared by every method of a seed)."""
    return {s: harness.derive_seed(f"locomotion/{env}", 0, seed, s) % (2**31)
            for s in ("demos", "bc", "samples", "ppo", "eval", "theta")}


def ppo_settings(env: str, cfg: dict) -> tuple[dict, int]:
    """The PPO keyword arguments every PPO row of ``env`` trains with (the env's recovery preset under the
    protocol's ``ppo`` block; ``total_frames`` left to each row's budget) and the number of parallel envs."""
    from reirl_torch.ppo import RECOVERY_PRESETS

    ppo = {**RECOVERY_PRESETS[env], **cfg["ppo"]}
    ppo.pop("total_frames")
    return ppo, int(ppo.pop("num_envs"))


@functools.lru_cache(maxsize=16)
def _references(env: str, seed: int, episodes: int) -> dict[str, float]:
    """The expert's and the uniform policy's mean true return on the evaluation episodes of ``seed`` (cached: every
    method of a seed is measured against the same two numbers)."""
    from reirl_torch.ppo import evaluate_policy, load_policy, random_policy_return

    ev = envs.make(env, batch_size=[episodes], seed=seed)
    expert, _ = load_policy(est._file(est.ENV_DATA[env]["expert"]))
    return {"expert": evaluate_policy(ev, expert, episodes, seed=seed)["mean"],
            "random": random_policy_return(ev, episodes, seed=seed)["mean"]}


def run_one(env: str, method: str, seed: int, cfg: dict | None = None) -> dict[str, Any]:
    """One record of ``method`` on ``env`` with run seed ``seed`` under the protocol ``cfg`` (default :data:`PROTOCOL`).

    The record holds the references, the curve (env steps, true return, normalized), ``final_normalized``, the env
    steps the fit's samplers took (``fit_env_steps``), and for a fitted reward its fit-trust ``status``: a failed
    fit trains no PPO and is left out of the table (counted as failed).
    """
    from reirl_torch.ppo import evaluate_policy, train_ppo

    check_methods([method])
    cfg = cfg or protocol_settings()
    if env not in cfg["envs"]:
        raise ValueError(f"locomotion: env {env!r} is not in the protocol's envs {cfg['envs']}.")
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    sd = run_seeds(env, seed)
    n_eval = int(cfg["eval_episodes"])
    ref = dict(_references(env, sd["eval"], n_eval))
    ev_env = envs.make(env, batch_size=[n_eval], seed=sd["eval"])
    budget = int(cfg["budget"])

    def evaluate(actor: Any) -> dict:
        r = evaluate_policy(ev_env, actor, n_eval, seed=sd["eval"])["mean"]
        return {"return": r, "normalized": (r - ref["random"]) / (ref["expert"] - ref["random"])}

    rec: dict[str, Any] = {"env": env, "method": method, "kind": kind_of(method), "seed": seed, "budget": budget,
                           "reference": ref, "status": "ok", "fit_env_steps": 0}
    needs_samples = method in VARIANTS or method == "no_fit"
    data = None
    if needs_samples or method in BASELINES:
        data = est.seed_data(env, cfg["data"], sd, samplers=needs_samples)
        rec["demo_fit_index"] = data["demo_fit_index"]
        rec["fit_env_steps"] = data["sample_steps"]
        if rec["fit_env_steps"] >= budget:
            raise ValueError(f"locomotion {env} {method} seed {seed}: the samplers took {rec['fit_env_steps']} env steps, "
                             f"the whole budget of {budget}; declare a larger budget or fewer sampler episodes.")
    ppo, B = ppo_settings(env, cfg)
    eval_every = max(1, budget // int(cfg["evaluations"]))
    train_env = envs.make(env, batch_size=[B], seed=sd["ppo"])
    if method == "bc":
        res = None
        curve = [{"env_steps": 0, **evaluate(data["bc"])}]
    else:
        if method == "gail":
            from reirl_torch.baselines.gail import gail

            res = gail(train_env, data["fit_demos"], total_frames=budget, seed=sd["ppo"], ppo_kwargs=ppo,
                       eval_fn=evaluate, eval_every=eval_every, **cfg["gail"])
        else:
            if method in VARIANTS:
                fm = est.feature_map(VARIANTS[method]["features"], env, data, cfg["estimator"], sd["theta"])
                rec["fit"] = est.fit_segments(fm, data, cfg["estimator"])
                rec["status"] = rec["fit"]["status"]
                if rec["status"] != "ok":  # a failed fit is not a result: no PPO on it
                    rec.update(curve=[], final_normalized=None, env_steps=rec["fit_env_steps"],
                               wall_time_s=round(time.perf_counter() - t0, 1))
                    return rec
                reward = est.ppo_reward(fm, rec["fit"]["theta"])
            else:
                fm = est.feature_map("linear", env, data, cfg["estimator"], sd["theta"]) if method in ("no_fit", "random_theta") else None
                reward, extra = est.control_reward(method, env, fm=fm, data=data, est=cfg["estimator"], seed=sd["theta"])
                rec.update(extra)
            res = train_ppo(train_env, reward, total_frames=max(1, budget - rec["fit_env_steps"]), seed=sd["ppo"],
                            eval_fn=evaluate, eval_every=eval_every, **ppo)
        used = rec["fit_env_steps"]
        curve = [{"env_steps": used + e["frames"], **{k: v for k, v in e.items() if k != "frames"}}
                 for e in res.evaluations]
    rec.update(curve=curve, final_normalized=curve[-1]["normalized"], final_return=curve[-1]["return"],
               env_steps=curve[-1]["env_steps"] if res is not None else 0,
               wall_time_s=round(time.perf_counter() - t0, 1))
    return rec


def summarize(records: list[dict], *, intervals: bool = True) -> list[dict]:
    """Per (env, method), in protocol order: the runs, the failed fits, and the IQM of the final normalized returns
    with its 95 % stratified-bootstrap interval (``intervals``; the summary written after every record leaves the
    bootstrap out), and their mean and std."""
    order = {m: i for i, m in enumerate(METHODS)}
    cells: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        cells.setdefault((r["env"], r["method"]), []).append(r)
    out = []
    envs_order = {e: i for i, e in enumerate(PROTOCOL["envs"])}
    for (env, method), rs in sorted(cells.items(), key=lambda kv: (envs_order.get(kv[0][0], len(envs_order)), kv[0][0],
                                                                   order.get(kv[0][1], len(order)), kv[0][1])):
        vals = [float(r["final_normalized"]) for r in rs if harness.is_result(r) and r.get("final_normalized") is not None]
        row = {"env": env, "method": method, "kind": rs[0].get("kind", kind_of(method)), "runs": len(rs),
               "failed": len(rs) - len(vals), "budget": rs[0].get("budget"), "source": rs[0].get("source")}
        if vals:
            mean, std = harness.mean_std(vals)
            row.update(mean=mean, std=std)
            if intervals:
                point, low, high = harness.iqm_interval({env: vals})
                row.update(iqm=point, low=low, high=high)
        out.append(row)
    return out


def format_table(summary: list[dict]) -> str:
    """The markdown table of :func:`summarize`'s rows."""
    def cell(r: dict) -> str:
        if "mean" not in r:
            return "failed fit"
        return f"{r['iqm']:.2f} [{r['low']:.2f}, {r['high']:.2f}]" if "iqm" in r else "-"

    rows = [[r["env"], r["method"], r["kind"], f"{r['runs'] - r['failed']}/{r['runs']}", cell(r),
             "" if "mean" not in r else f"{r['mean']:.2f} +- {r['std']:.2f}",
             "" if r.get("budget") is None else "0" if r["method"] == "bc" else f"{int(r['budget']) // 1000}k"] + ([r["source"]] if r.get("source") else [])
            for r in summary]
    header = ["env", "method", "kind", "results/runs", "IQM [95 % CI]", "mean +- std", "budget"]
    if any(r.get("source") for r in summary):
        header.append("record")
    return "\n".join(harness.markdown_table(header, rows))


KIND_COLORS = {"variant": "tab:blue", "control": "tab:gray", "baseline": "tab:orange"}


def plot(summary: list[dict], path: str | Path, *, title: str = "") -> Path:
    """One panel per env: a bar per method at its IQM with the 95 % interval, coloured by kind (RE-IRL variants,
    no-fit controls, baselines); 0 = the uniform policy, 1 = the expert."""
    env_names = list(dict.fromkeys(r["env"] for r in summary))
    with harness.figure(Path(path), len(env_names), panel_size=(6.0, 3.6), dpi=110) as (fig, axes):
        for ax, env in zip(axes, env_names):
            rows = [r for r in summary if r["env"] == env and "iqm" in r]
            xs = range(len(rows))
            ax.bar(xs, [r["iqm"] for r in rows], color=[KIND_COLORS.get(r["kind"], "tab:green") for r in rows],
                   yerr=[[r["iqm"] - r["low"] for r in rows], [r["high"] - r["iqm"] for r in rows]], capsize=3)
            ax.set_xticks(list(xs), [r["method"] for r in rows], rotation=45, ha="right", fontsize=8)
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel("normalized return (IQM, 95 % CI)")
            ax.set_title(f"{env}{title}")
        if title == "" and summary:
            from matplotlib.patches import Patch

            axes[0].legend(handles=[Patch(color=c, label=k) for k, c in KIND_COLORS.items()], fontsize=7)
    return Path(path)


def reproduce_locomotion(
    *,
    env_names: Sequence[str] | None = None,
    methods: Sequence[str] = METHODS,
    seeds: int | None = None,
    seed: int = 0,
    quick: bool = False,
    out: str | Path = "runs/reproduce/locomotion",
    verbose: bool = True,
) -> list[dict]:
    """Run the protocol's grid (env x seed x method); write ``out/results.json``, ``out/table.md`` and
    ``out/locomotion.png``. A rerun with the same settings skips the records already there.

    Raises:
        ValueError: before any work, for an unknown method or env.
    """
    methods = check_methods(methods)
    cfg = protocol_settings(quick)
    env_names = list(env_names or cfg["envs"])
    bad = [e for e in env_names if e not in cfg["envs"]]
    if bad:
        raise ValueError(f"locomotion: envs {bad} are not in the protocol; its envs are {cfg['envs']}.")
    n_seeds = int(seeds or cfg["seeds"])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def report(key: tuple, rec: dict) -> None:
        if verbose:
            final = rec.get("final_normalized")
            print(f"[locomotion] {key[0]} {key[2]} seed {key[1]}: " + (f"{final:.3f}" if final is not None else rec["status"])
                  + f" ({rec.get('env_steps', 0)} env steps, {rec['wall_time_s']} s)", flush=True)

    header = {"protocol": cfg, "quick": quick}
    harness.claim_out(out, header, file="results.json")  # a folder of other settings: refused, nothing lost
    records = harness.run_grid(
        [(e, s, m) for e in env_names for s in range(seed, seed + n_seeds) for m in methods_for(e, methods)],
        lambda key: run_one(key[0], key[2], key[1], cfg), out / "results.json",
        key_of=lambda r: (r["env"], r["seed"], r["method"]), summarize=lambda rs: summarize(rs, intervals=False), header=header, on_record=report,
    )
    summary = summarize(records)
    harness.write_table(out / "table.md", format_table(summary), echo=verbose)
    plot(summary, out / "locomotion.png")
    return records


def make_bc_policy(task: str = "hopper", *, seed: int = 0, epochs: int = 200, out: str | Path | None = None) -> dict:
    """Behaviour-clone all 20 shipped demonstrations of ``task`` into ``<task>_bc.pt`` (the warm start and sampler mean
    of ``recipes/hopper.yaml`` and ``recipes/hopper_segments.yaml``); returns the info saved with it."""
    from reirl_torch.ppo import evaluate_policy, save_policy

    demos = est.load_demos(task)
    actor = est._bc_actor(task, demos, epochs, seed)
    ev = evaluate_policy(envs.make(task, batch_size=[20], seed=123_457), actor, 20, seed=123_457)
    info = {"task": task, "seed": seed, "num_demos": len(demos), "bc_epochs": epochs, "bc_return_20": [ev["mean"], ev["std"]]}
    target = Path(out) if out is not None else Path(__file__).resolve().parent.parent / "data"
    save_policy(target / f"{task}_bc.pt", actor, actor.policy_config, extra=info)
    return info


def _register_hopper_expert_task() -> None:
    """``recipes/hopper/make_demos.py`` regenerates the shipped Hopper expert through the control harness's
    ``make_demos``: the task entry it reads, and the PPO normalization the shipped expert was trained with (before
    :data:`reirl_torch.ppo.recover.MUJOCO_NORMALIZATION`)."""
    from reirl_torch.reproduce import control

    control.TASKS.setdefault("hopper", {"env": "hopper", "eval_episodes": 10, "bc_epochs": 200})
    control.PINNED_PPO.setdefault("hopper", {"obs_norm": "first_batch", "reward_norm": "none", "loss_critic_type": "smooth_l1"})


_register_hopper_expert_task()


def load_results(path: str | Path) -> list[dict]:
    """The records of a ``results.json`` written by :func:`reproduce_locomotion`."""
    return json.loads(Path(path).read_text()).get("records", [])
