"""The control benchmarks (CartPole, Pendulum) beside their no-fit controls: did the fit recover a reward?

The rows of :mod:`reirl_torch.reproduce.control` are returns after PPO. This module runs, with the same policy
stage, seeds and budget as the ``reirl`` row (:func:`reirl_torch.reproduce.control.run_one`: the same demos,
uniform samples, features, PPO settings, standardization, evaluation episodes and PPO seed), PPO on each no-fit
control of :mod:`reirl_torch.controls` that applies to the task (:data:`CONTROL_ROWS`), then the EPIC distance of
every linear reward to the true one, and the verdict of :data:`reirl_torch.reward_verdict.VERDICT_RULE`.

Declared before any run (2026-12-25), with the reasons:

* **Rows** (:data:`CONTROL_ROWS`): ``no_fit`` (theta = f_hat - E_U f over the ``reirl`` row's features and its
  uniform samples, weights 1), ``random_theta`` (unit-norm Gaussian theta, seeded by the run seed alone) and, on
  CartPole only, ``survival`` (+1 per step: CartPole ends early; Pendulum never does). The ``true`` row is the
  control benchmark's ``ppo_true`` record (PPO on the env's reward, same settings and PPO seed), not rerun.
  ``progress`` is for locomotion and applies to neither task.
* **The score** is the ``final`` normalized return of each record (10 deterministic evaluation episodes after the
  PPO budget), the control benchmark's own score; the verdict compares the ``reirl`` row (the paper's setting)
  with the best no-fit control by 95 % percentile bootstrap intervals over seeds 0-4.
* **Seeds** (declared 2026-12-25 at 15:47 UTC, when seed 0 alone had finished: on the shared 2-core machine one
  PPO run took 230-560 s, not the records' 50-150 s): seeds run in order 0, 1, 2, ...; the table reports the seeds
  whose every control row finished by 16:35 UTC, and never picks among them.
* **EPIC coverage** (:data:`EPIC_COVERAGE`): D = up to 4000 transitions drawn uniformly (seeded) from the seed's
  10 demonstrations and the ``reirl`` row's uniform samples (their valid steps); D_S = 1000 states drawn from the
  same steps' observations; D_A = the uniform policy's actions (CartPole {0, 1}, Pendulum U[-2, 2]); gamma 0.99
  (the counts' discount). The true reward as a function of the transition: Pendulum ``-(angle^2 + 0.1 thdot^2 +
  0.001 u^2)`` of the state before the step (checked against the recorded rewards); CartPole +1 on every step,
  which is constant on every transition: its EPIC distance to anything is undefined and printed as such.

Run: ``python -m reirl_torch.reproduce.control_recovery [--out DIR] [--seeds 5] [--tasks cartpole pendulum]``.

Example:
    >>> CONTROL_ROWS["cartpole"]
    ('no_fit', 'survival', 'random_theta')
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict import TensorDict

from reirl_torch import envs, keys
from reirl_torch.reproduce import harness

__all__ = ["CONTROL_ROWS", "EPIC_COVERAGE", "RECORDS", "run_control", "epic_row", "true_reward", "verdict_of",
           "recovery_table", "reproduce_control_recovery"]

CONTROL_ROWS: dict[str, tuple[str, ...]] = {"cartpole": ("no_fit", "survival", "random_theta"),
                                            "pendulum": ("no_fit", "random_theta")}
EPIC_COVERAGE = {"max_transitions": 4000, "num_state_samples": 1000, "gamma": 0.99}
RECORDS = Path(__file__).resolve().parents[2] / "benchmarks" / "control" / "results.json"
"""The control benchmark's records (its ``reirl`` and ``ppo_true`` rows are read, not rerun)."""


def _random_seed(seed: int) -> int:
    from reirl_torch.seeding import derive

    return derive(1_000_003 * int(seed) + 17, 7)  # the root of control.run_seeds, a stream of its own


def _data(task: str, seed: int) -> tuple[Any, Any]:
    from reirl_torch.reproduce import control

    cfg, sd = control.TASKS[task], control.run_seeds(seed)
    return (control.load_demos(task, cfg["num_demos"], seed=sd["demos"]),
            control.uniform_samples(task, cfg["num_samples"], seed=sd["samples"]))


def _control_reward(task: str, name: str, seed: int) -> tuple[Any, list[float] | None]:
    from reirl_torch.controls import control_reward
    from reirl_torch.reproduce import control

    fm = control.feature_map(task)
    if name == "survival":
        return control_reward("survival", task), None
    if name == "random_theta":
        r = control_reward("random_theta", task, feature_map=fm, seed=_random_seed(seed))
    else:
        demos, samples = _data(task, seed)
        g = control.TASKS[task]["gamma_counts"]
        with torch.no_grad():
            r = control_reward("no_fit", task, feature_map=fm, expert_counts=demos.feature_counts(fm, g),
                               sample_counts=samples.feature_counts(fm, g), log_weights=None)
    return r, [round(float(t), 6) for t in r.theta]


def run_control(task: str, name: str, seed: int, *, frames: int | None = None, progress: bool = False) -> dict:
    """One record: PPO on control ``name`` of ``task`` with the ``reirl`` row's stage for run seed ``seed``."""
    from reirl_torch.ppo import train_ppo
    from reirl_torch.reproduce import control

    cfg, sd = control.TASKS[task], control.run_seeds(seed)
    ref = control.references(task, seed)
    ppo = {**control.ppo_settings(task, cfg.get("ppo_overrides", {})), "total_frames": int(frames or cfg["ppo_frames"])}
    B, standardize = ppo.pop("num_envs"), ppo.pop("standardize")
    eval_fn = control._eval_fn(task, sd["eval"], ref["expert"], ref["random"])
    t0 = time.perf_counter()
    reward, theta = _control_reward(task, name, seed)
    res = train_ppo(envs.make(cfg["env"], batch_size=[B], seed=sd["ppo"]), reward, seed=sd["ppo"],
                    standardize=standardize, eval_fn=eval_fn, eval_every=max(1, ppo["total_frames"] // 8),
                    progress=progress, **ppo)
    curve = [{"env_steps": e["frames"], **{k: v for k, v in e.items() if k != "frames"}} for e in res.evaluations]
    return {"task": task, "method": f"control_{name}", "seed": seed, **ref, "theta": theta, "curve": curve,
            "final": curve[-1]["normalized"], "ppo_frames": res.frames, "status": "ok",
            "wall_time_s": round(time.perf_counter() - t0, 1)}


def _angle(obs: torch.Tensor) -> torch.Tensor:
    return torch.atan2(obs[..., 1], obs[..., 0])


def true_reward(task: str) -> Any | None:
    """The task's true reward as ``R(s, a, s')`` on state tensordicts, or None where it is constant (CartPole)."""
    if task != "pendulum":
        return None

    def R(s: Any, a: torch.Tensor, s2: Any) -> torch.Tensor:
        obs = s.get(keys.OBSERVATION).to(torch.float64)
        u = a.reshape(a.shape[0], -1)[:, 0].to(torch.float64)
        return -(_angle(obs) ** 2 + 0.1 * obs[:, 2] ** 2 + 0.001 * u ** 2)

    return R


def _coverage(task: str, seed: int) -> tuple[tuple[Any, Any, Any], Any, torch.Tensor, torch.Tensor]:
    demos, samples = _data(task, seed)
    parts = []
    for t in (demos, samples):
        td = t.td if hasattr(t, "td") else t
        m = td.get(keys.MASK)
        parts.append(td[m].select(keys.OBSERVATION, keys.ACTION, (keys.NEXT, keys.OBSERVATION), (keys.NEXT, keys.REWARD)))
    steps = torch.cat(parts, 0)
    g = torch.Generator().manual_seed(_random_seed(seed) + 1)
    idx = torch.randperm(steps.shape[0], generator=g)[: EPIC_COVERAGE["max_transitions"]]
    cov = steps[idx]
    st = lambda x: TensorDict({keys.OBSERVATION: x}, [x.shape[0]])
    s, s2 = st(cov.get(keys.OBSERVATION)), st(cov.get((keys.NEXT, keys.OBSERVATION)))
    j = torch.randint(0, steps.shape[0], (EPIC_COVERAGE["num_state_samples"],), generator=g)
    states = st(steps.get(keys.OBSERVATION)[j])
    spec = envs.make(task, batch_size=[1]).action_spec
    n = EPIC_COVERAGE["num_state_samples"]
    if spec.dtype.is_floating_point:
        lo, hi = spec.space.low.reshape(-1), spec.space.high.reshape(-1)
        actions = lo + (hi - lo) * torch.rand(n, lo.numel(), generator=g)
    else:
        actions = torch.randint(0, int(spec.space.n), (n,), generator=g)
    return (s, cov.get(keys.ACTION), s2), states, actions, cov.get((keys.NEXT, keys.REWARD)).reshape(-1)


def epic_row(task: str, seed: int, thetas: dict[str, Sequence[float]]) -> dict[str, float]:
    """EPIC distance to the true reward of each named linear reward (theta over the task's features); NaN
    where the true reward is constant on the coverage (CartPole)."""
    from reirl_torch.features import LinearReward
    from reirl_torch.reproduce import control
    from reirl_torch.reward_metrics import canonicalize, epic_from_canonical, module_reward

    R_true = true_reward(task)
    if R_true is None:
        return {name: float("nan") for name in thetas}
    cov, states, actions, recorded = _coverage(task, seed)
    if not torch.allclose(R_true(*cov).float(), recorded.float(), atol=1e-3):
        raise RuntimeError(f"{task}: the true reward R(s, a, s') disagrees with the recorded rewards of the coverage.")
    g = EPIC_COVERAGE["gamma"]
    c_true = canonicalize(R_true, cov, states, actions, g, name="true")
    fm = control.feature_map(task)
    out = {}
    for name, theta in thetas.items():
        r = module_reward(LinearReward(fm, torch.as_tensor(theta, dtype=torch.get_default_dtype())))
        out[name] = epic_from_canonical(canonicalize(r, cov, states, actions, g, name=name), c_true)
    return out


def verdict_of(records: list[dict], task: str) -> Any:
    """The declared verdict (:func:`reirl_torch.reward_verdict.verdict`) of the ``reirl`` row on ``task``."""
    from reirl_torch.reward_verdict import verdict

    def finals(method: str) -> list[float]:
        return [r["final"] for r in sorted(records, key=lambda r: r["seed"])
                if r["task"] == task and r["method"] == method and harness.is_result(r)]

    ctrl = {m[len("control_"):]: finals(m) for m in sorted({r["method"] for r in records if r["task"] == task})
            if m.startswith("control_") and finals(m)}
    epic = [r for r in records if r["task"] == task and r["method"] == "epic"]
    kw = {}
    if epic and all(math.isfinite(e["reirl"]) for e in epic):
        kw = {"method_epic": [e["reirl"] for e in epic],
              "control_epic": {k: [e[k] for e in epic] for k in ctrl if k in epic[0]}}
    return verdict(finals("reirl"), ctrl, **kw)


def _cell(v: tuple[float, float, float]) -> str:
    return f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"


def recovery_table(records: list[dict]) -> str:
    """Markdown: per task, RE-IRL and every control (final normalized return, mean [95 % bootstrap interval]
    over seeds; mean EPIC to the true reward), then the verdict by the declared rule."""
    from reirl_torch.reward_verdict import VERDICT_RULE, bootstrap_interval

    lines = [f"Verdict rule (declared before the runs): {VERDICT_RULE}", ""]
    for task in sorted({r["task"] for r in records}):
        v = verdict_of(records, task)
        epic = [r for r in records if r["task"] == task and r["method"] == "epic"]
        lines += [f"**{task}** (seeds {sorted({r['seed'] for r in records if r['task'] == task and r['method'] == 'reirl'})})",
                  "", *harness.markdown_table(["row", "final normalized return", "EPIC to true"], [])]
        rows = [("reirl", "RE-IRL (`reirl`)")] + [(f"control_{c}", c) for c in CONTROL_ROWS.get(task, ())] + \
               [("ppo_true", "true (`ppo_true`)")]
        for method, label in rows:
            fin = [r["final"] for r in records if r["task"] == task and r["method"] == method and harness.is_result(r)]
            if not fin:
                continue
            key = "reirl" if method == "reirl" else method[len("control_"):]
            e = [x[key] for x in epic if key in x]
            e_cell = "0 (itself)" if method == "ppo_true" else (
                "undefined (true reward constant)" if not e or not all(math.isfinite(x) for x in e) else
                f"{sum(e) / len(e):.3f}")
            lines.append(harness.markdown_row([label, _cell(bootstrap_interval(fin)), e_cell]))
        lines += ["", f"Verdict: **{v.outcome}** (best no-fit control: {v.best_control}; intervals separate: "
                      f"{v.intervals_separate}; EPIC below every control: {v.epic_below_controls})", ""]
    return "\n".join(lines)


def reproduce_control_recovery(out: str | Path = "benchmarks/control/recovery", *, seeds: int = 5,
                               tasks: Sequence[str] = ("cartpole", "pendulum"), frames: int | None = None,
                               progress: bool = False) -> list[dict]:
    """Run every control row of :data:`CONTROL_ROWS` on seeds ``0 .. seeds-1`` (resuming ``out/results.json``),
    add the EPIC rows, write ``out/table.md`` beside the control benchmark's ``reirl`` and ``ppo_true`` rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    done = harness.read_results(path) if path.is_file() else []
    done = done.get("records", []) if isinstance(done, dict) else list(done)
    have = {(r["task"], r["method"], r["seed"]) for r in done}
    for task in tasks:
        for seed in range(seeds):
            for name in CONTROL_ROWS[task]:
                if (task, f"control_{name}", seed) not in have:
                    done.append(run_control(task, name, seed, frames=frames, progress=progress))
                    harness.write_records(path, done, settings={"frames": frames, "epic": EPIC_COVERAGE})
    base = harness.read_results(RECORDS)["records"]
    rows = [r for r in base if r["task"] in tasks and r["method"] in ("reirl", "ppo_true") and r["seed"] < seeds]
    epic = []
    for task in tasks:
        for seed in range(seeds):
            from reirl_torch.reproduce import control

            demos, samples = _data(task, seed)
            reward, _ = control.fit_reward(task, demos, samples)
            thetas = {"reirl": reward.theta.tolist()}
            thetas.update({r["method"][len("control_"):]: r["theta"] for r in done
                           if r["task"] == task and r["seed"] == seed and r.get("theta") is not None})
            epic.append({"task": task, "method": "epic", "seed": seed, **epic_row(task, seed, thetas)})
    records = [r for r in done if r["task"] in tasks] + rows + epic
    harness.write_records(path, [r for r in done], settings={"frames": frames, "epic": EPIC_COVERAGE})
    harness.write_json(out / "epic.json", epic, indent=1)
    table = recovery_table(records)
    harness.write_table(out / "table.md", "# Control benchmarks beside their no-fit controls\n\n" + table)
    print(table)
    return records


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="benchmarks/control/recovery")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--tasks", nargs="+", default=["cartpole", "pendulum"], choices=sorted(CONTROL_ROWS))
    p.add_argument("--frames", type=int, default=None, help="PPO frames (default: the task's budget)")
    a = p.parse_args(argv)
    reproduce_control_recovery(a.out, seeds=a.seeds, tasks=a.tasks, frames=a.frames)


if __name__ == "__main__":
    main()
