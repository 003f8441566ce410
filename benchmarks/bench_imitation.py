"""Benchmark: imitation 1.0.1's GAIL and AIRL on Hopper-v4 from our Hopper demonstrations.

imitation pins gymnasium 0.29 and stable-baselines3 2.2, so it runs in its own venv (``runs/imitation_venv``,
built by ``--setup``; never the project venv). This script runs in the project venv: it exports each seed's
demonstrations and the shipped expert as plain ``.npz`` arrays (:mod:`reirl_torch.interop`), then starts
``benchmarks/imitation_baselines/run_imitation.py`` in the other venv once per (method, seed), GAIL for all
seeds first, then AIRL, and merges each finished record into ``benchmarks/locomotion/imitation_results.json``
(a rerun skips records already there with the same budget). It is a benchmark only; no test calls it.

Protocol (declared before the runs):

* **Demonstrations**: per run seed, the same draw as the locomotion harness's rows:
  :data:`NUM_DEMOS` (10) of the 20 shipped ones, by the seed's ``demos`` stream
  (:func:`~reirl_torch.reproduce.control.load_demos`, :func:`~reirl_torch.reproduce.control.run_seeds`).
  They were recorded on Hopper-v5 (our env); imitation runs Hopper-v4 (the version gymnasium 0.29 has).
  ``--check-versions`` measures what that changes (see below).
* **Budget**: :data:`BUDGET` (250k) generator env steps, the harness's ``TASKS["hopper"]["budget"]``
  (imitation stops at its last full round below it: GAIL 61 x 4096, AIRL 30 x 8192). The run refuses a
  budget or demonstration count that differs from the harness's when that is installed. Generators start
  from scratch (imitation's default), not from BC.
* **Hyperparameters**: imitation's tuned seals/Hopper-v1 configs (read from the installed package; see
  ``run_imitation.py`` for the three declared changes).
* **Evaluation**: every ``BUDGET / 8`` env steps (at the first round past it) and at the end: 10
  deterministic episodes of the true Hopper-v4 reward, episode k reset with the seed's ``eval`` stream + k;
  normalized with the shipped expert's and the uniform random policy's mean returns on the same 10
  Hopper-v4 episodes in imitation's venv.
* **Version check** (``--check-versions``, project venv, gymnasium 1.4): the shipped expert
  (deterministic) and the uniform random policy on Hopper-v4 and Hopper-v5, :data:`CHECK_EPISODES`
  episodes each with the same seeds, plus the same references on Hopper-v4 in imitation's venv.

Run (from the repository root, ``PYTHONPATH=.``, ``OMP_NUM_THREADS=1``):
    python benchmarks/bench_imitation.py --setup            # build runs/imitation_venv (once)
    python benchmarks/bench_imitation.py --check-versions   # v4 vs v5 references
    python benchmarks/bench_imitation.py --seeds 5          # GAIL then AIRL, seeds 0-4
    python benchmarks/bench_imitation.py --table            # the README rows
    python benchmarks/bench_imitation.py --long-horizon hopper,halfcheetah   # LONG_HORIZON's rows (500k env steps)
    python benchmarks/bench_imitation.py --long-horizon-table                # their table
    python benchmarks/bench_imitation.py --fixed-horizon --methods airl --first-seed 100 --seeds 1
        # diagnostic (calibration seed): absorbing state after a fall in training, into
        # benchmarks/locomotion/imitation_fixed_horizon_diagnostic.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "runs" / "imitation_venv"
HELPER = ROOT / "benchmarks" / "imitation_baselines" / "run_imitation.py"
OUT = ROOT / "benchmarks" / "locomotion" / "imitation_results.json"
DIAGNOSTIC_OUT = ROOT / "benchmarks" / "locomotion" / "imitation_fixed_horizon_diagnostic.json"
WORK = ROOT / "runs" / "imitation"
BUDGET = 250_000  # the locomotion harness's budget for its PPO-based rows (TASKS["hopper"]["budget"])
NUM_DEMOS = 10  # per seed, drawn as the harness draws them (TASKS["hopper"]["num_demos"])
METHODS = ("gail", "airl")
ENV_ID = "Hopper-v4"
EVAL_EPISODES = 10
EVAL_POINTS = 8
CHECK_EPISODES = 20
CHECK_SEED = 123_457
LABELS = {"imitation_gail": "imitation 1.0.1 GAIL", "imitation_airl": "imitation 1.0.1 AIRL",
          "imitation_gail_fixed_horizon": "imitation 1.0.1 GAIL, fixed horizon (diagnostic)",
          "imitation_airl_fixed_horizon": "imitation 1.0.1 AIRL, fixed horizon (diagnostic)"}
# imitation 1.0.1 and what its Hopper-v4 needs; numpy < 2 because gymnasium 0.29 and SB3 2.2 predate numpy 2.
REQUIREMENTS = ["imitation==1.0.1", "mujoco<3", "imageio", "numpy<2"]


def _python() -> Path:
    return VENV / "bin" / "python"


def setup_venv() -> Path:
    """Build ``runs/imitation_venv``: our exact torch first (so pip does not fetch a CUDA build), then imitation.

    A dry run with ``--report`` is checked before installing: it must not replace torch nor bring ``nvidia-*``
    packages.
    """
    from side_venv import build_side_venv

    return build_side_venv(VENV, REQUIREMENTS, "import imitation, torch", WORK / "pip_report.json")


def _check_protocol(budget: int) -> None:
    """Refuse a budget or demonstration count that differs from the locomotion harness's (when it is installed)."""
    import reirl_torch.reproduce.control as control

    try:  # the locomotion harness registers "hopper" into TASKS
        import reirl_torch.reproduce.locomotion  # noqa: F401
    except ImportError:
        return
    task = control.TASKS.get("hopper", {})
    for name, ours in (("num_demos", NUM_DEMOS), ("budget", budget)):
        if name in task and task[name] != ours:
            raise ValueError(f"bench_imitation: {name} = {ours} differs from the locomotion harness's "
                             f"TASKS['hopper'][{name!r}] = {task[name]}; the rows would not be comparable.")


def export_inputs(seed: int, demos_path: Path | None, expert_path: Path | None) -> dict:
    """Write seed ``seed``'s demonstrations and the expert as ``.npz``; return paths, seeds and counts."""
    from reirl_torch import interop
    from reirl_torch.data import Trajectories
    from reirl_torch.reproduce.control import DATA, load_demos, run_seeds

    sd = run_seeds(seed)
    if demos_path is None:
        demos = load_demos("hopper", NUM_DEMOS, seed=sd["demos"])
    else:
        demos = Trajectories.load(demos_path)
    d = interop.save_transitions(demos, WORK / f"demos_seed{seed}.npz", source=str(demos_path or "shipped"))
    return {"demos": d, "expert": _export_expert(expert_path or DATA / "hopper_expert.pt"),
            "train_seed": sd["ppo"], "eval_seed": sd["eval"], "num_demos": len(demos)}


def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


def _helper(args: list[str], log: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "TQDM_DISABLE": "1",
           "PYTHONWARNINGS": "ignore"}
    env.pop("PYTHONPATH", None)  # the other venv must not see our packages
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        rc = subprocess.run([str(_python()), str(HELPER), *args], env=env, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise RuntimeError(f"{HELPER.name} {' '.join(args)} failed (exit {rc}); see {log}")


def summarize(records: list[dict]) -> list[dict]:
    """Per method: seeds, mean / std of the final normalized return, per-seed finals, env steps."""
    out = []
    order = list(LABELS)
    for method in sorted({r["method"] for r in records}, key=lambda m: (order.index(m) if m in order else len(order), m)):
        rs = sorted((r for r in records if r["method"] == method), key=lambda r: r["seed"])
        finals = [r["final"] for r in rs]
        out.append({"method": method, "seeds": [r["seed"] for r in rs], "final_mean": statistics.fmean(finals),
                    "final_std": statistics.stdev(finals) if len(rs) > 1 else 0.0,
                    "final_per_seed": [round(f, 3) for f in finals],
                    "final_return_mean": statistics.fmean(r["curve"][-1]["return"] for r in rs),
                    "env_steps": max(r["env_steps"] for r in rs),
                    "wall_time_s_mean": statistics.fmean(r["wall_time_s"] for r in rs)})
    return out


def markdown_rows(records: list[dict]) -> list[str]:
    """README table rows: method, final normalized return (per seed), final true return, env steps, wall time."""
    rows = []
    for s in summarize(records):
        label = LABELS.get(s["method"], s["method"])
        per_seed = ", ".join(f"{f:.2f}" for f in s["final_per_seed"])
        rows.append(f"| Hopper-v4 | {label} | {s['final_mean']:.3f} +- {s['final_std']:.3f} ({per_seed}) | "
                    f"{s['final_return_mean']:.0f} | {s['env_steps'] / 1000:.0f}k | {s['wall_time_s_mean']:.0f} s |")
    return rows


def run(seeds: list[int], methods: list[str], budget: int, out: Path, demos: Path | None, expert: Path | None,
        force: bool = False, fixed_horizon: bool = False) -> list[dict]:
    """Every (method, seed), GAIL for all seeds first; each finished record is merged into ``out`` at once.

    ``fixed_horizon``: the diagnostic of ``run_imitation.py --fixed-horizon`` (methods ``*_fixed_horizon``).
    """
    suffix = "_fixed_horizon" if fixed_horizon else ""
    if demos is None:
        _check_protocol(budget)
    data = _load(out)
    if data.get("settings", {}).get("budget") != budget:
        data["records"] = []  # records of another budget are not comparable
    data["settings"] = {"budget": budget, "env": ENV_ID, "eval_episodes": EVAL_EPISODES, "eval_points": EVAL_POINTS,
                        "methods": [f"imitation_{m}{suffix}" for m in methods], "demos": str(demos or "shipped"),
                        "fixed_horizon": fixed_horizon,
                        "num_demos": NUM_DEMOS if demos is None else "all in --demos"}
    records = data.setdefault("records", [])
    for method in methods:
        for seed in seeds:
            name = f"imitation_{method}{suffix}"
            if not force and any(r["method"] == name and r["seed"] == seed for r in records):
                continue
            inputs = export_inputs(seed, demos, expert)
            res = WORK / f"{method}{suffix}_seed{seed}.json"
            t0 = time.perf_counter()
            _helper(["--method", method, "--demos", str(inputs["demos"]), "--expert", str(inputs["expert"]),
                     "--seed", str(seed), "--train-seed", str(inputs["train_seed"]),
                     "--eval-seed", str(inputs["eval_seed"]), "--budget", str(budget), "--env", ENV_ID,
                     "--episodes", str(EVAL_EPISODES), "--eval-points", str(EVAL_POINTS), "--out", str(res),
                     *(["--fixed-horizon"] if fixed_horizon else [])],
                    WORK / "logs" / f"{method}{suffix}_seed{seed}.log")
            rec = json.loads(res.read_text())
            records[:] = [r for r in records if not (r["method"] == name and r["seed"] == seed)] + [rec]
            records.sort(key=lambda r: (r["method"], r["seed"]))
            data["summary"] = summarize(records)
            _write(out, data)
            print(f"[imitation] {name} seed {seed}: final normalized {rec['final']:.3f} (return "
                  f"{rec['curve'][-1]['return']:.1f}; expert {rec['expert']:.1f}, random {rec['random']:.1f}; "
                  f"{rec['env_steps']} env steps, {time.perf_counter() - t0:.0f} s)", flush=True)
    return records


LONG_HORIZON: dict = {"envs": {"hopper": "Hopper-v4", "halfcheetah": "HalfCheetah-v4"}, "budget": 500_000,
                      "seeds": [0, 1, 2], "eval_episodes": 10}
"""The imitation rows of the locomotion protocol (``reirl reproduce locomotion``; declared before their runs): per env
and run seed, GAIL and AIRL from the seed's 10 fit demonstrations (the protocol's ``demo_split`` with the run's
``"demos"`` stream, the demonstrations RE-IRL's f_hat, BC and GAIL use; the 10 held-out ones are used by nothing), for the frozen-reward rows' 500k env steps, with imitation's tuned seals
config of the task (``run_imitation.py``), PPO seeded with the run seed, evaluated on 10 deterministic episodes reset
with seed + 10000 + k (the long-horizon rows' evaluation seeds) and normalized with the env's expert and the uniform
policy on the same episodes. imitation runs the v4 envs (gymnasium 0.29); the demonstrations were recorded on v5.
HalfCheetah-v4 and -v5 share the model, the reward and the observation; for Hopper ``--check-versions`` measures
the difference. Records go to ``benchmarks/locomotion/imitation_protocol_<env>.json`` (resumable); the rows of the
pre-protocol split (its code at commit 05d0a74) are archived in ``benchmarks/records/long_horizon/``."""


def run_long_horizon(envs: list[str], methods: list[str], seeds: list[int] | None = None) -> dict[str, list[dict]]:
    """:data:`LONG_HORIZON` for ``envs`` and ``methods``: every finished record is written at once, resumable."""
    from reirl_torch import interop
    from reirl_torch.ppo import load_policy
    from reirl_torch.reproduce import locomotion_estimator as est
    from reirl_torch.reproduce.locomotion import protocol_settings, run_seeds

    num_fit = int(protocol_settings()["data"]["num_demos_fit"])

    cfg = LONG_HORIZON
    files: dict[str, tuple[Path, dict, Path]] = {}
    for env in envs:
        path = ROOT / "benchmarks" / "locomotion" / f"imitation_protocol_{env}.json"
        data = _load(path)
        settings = {**{k: v for k, v in cfg.items() if k != "envs"}, "env": cfg["envs"][env]}
        if data.get("settings") != settings:
            data = {"settings": settings, "records": []}
        expert = est._file(est.ENV_DATA[env]["expert"])
        files[env] = (path, data, interop.save_policy_arrays(load_policy(expert)[0], WORK / f"expert_{env}.npz"))
    for seed in seeds or cfg["seeds"]:  # seed-major: a partial run covers every (env, method) alike
        for env in envs:
            path, data, expert_npz = files[env]
            records = data["records"]
            for method in methods:
                name = f"imitation_{method}"
                if any(r["method"] == name and r["seed"] == seed for r in records):
                    continue
                demos, fit_idx, _ = est.demo_split(env, run_seeds(env, seed)["demos"], num_fit)
                d = interop.save_transitions(demos[fit_idx], WORK / f"lh_demos_{env}_seed{seed}.npz", source="long_horizon split")
                res = WORK / f"lh_{env}_{method}_seed{seed}.json"
                _helper(["--method", method, "--demos", str(d), "--expert", str(expert_npz), "--seed", str(seed),
                         "--train-seed", str(seed), "--eval-seed", str(seed + 10_000), "--budget", str(cfg["budget"]),
                         "--env", cfg["envs"][env], "--episodes", str(cfg["eval_episodes"]), "--eval-points",
                         str(EVAL_POINTS), "--out", str(res)], WORK / "logs" / f"lh_{env}_{method}_seed{seed}.log")
                rec = {**json.loads(res.read_text()), "demo_fit_index": fit_idx.tolist()}
                records[:] = [r for r in records if not (r["method"] == name and r["seed"] == seed)] + [rec]
                records.sort(key=lambda r: (r["method"], r["seed"]))
                data["summary"] = summarize(records)
                _write(path, data)
                print(f"[imitation] long-horizon {env} {name} seed {seed}: final normalized {rec['final']:.3f} "
                      f"({rec['wall_time_s']:.0f} s)", flush=True)
    out = {env: files[env][1]["records"] for env in envs}
    return out


def long_horizon_table(envs: tuple[str, ...] = ("hopper", "halfcheetah")) -> str:
    """The long-horizon imitation rows: per env and method, the final normalized return per seed, mean ± std,
    the best evaluation on the curve, and the wall time per run."""
    lines = ["| env | method | seeds | final normalized per seed | mean ± std | best point of each curve | wall per run |",
             "|---|---|---|---|---|---|---|"]
    for env in envs:
        live = ROOT / "benchmarks" / "locomotion" / f"imitation_protocol_{env}.json"
        path = live if live.exists() else ROOT / "benchmarks" / "records" / "long_horizon" / f"imitation_{env}.json"
        for s in summarize(_load(path).get("records", [])):
            recs = sorted((r for r in _load(path)["records"] if r["method"] == s["method"]), key=lambda r: r["seed"])
            best = ", ".join(f"{max(c['normalized'] for c in r['curve']):.2f}" for r in recs)
            walls = [r["wall_time_s"] for r in recs]
            spread = f"{s['final_mean']:.2f} ± {s['final_std']:.2f}" if len(recs) > 1 else f"{s['final_mean']:.2f} (one seed)"
            lines.append(f"| {env} | {LABELS.get(s['method'], s['method'])} | {', '.join(map(str, s['seeds']))} | "
                         f"{', '.join(f'{f:.2f}' for f in s['final_per_seed'])} | {spread} | {best} | "
                         f"{min(walls):.0f}-{max(walls):.0f} s |")
    return "\n".join(lines)


def check_versions(out: Path, expert: Path | None, episodes: int = CHECK_EPISODES, seed: int = CHECK_SEED) -> dict:
    """Shipped expert (deterministic) and uniform random policy on Hopper-v4 and Hopper-v5 in our venv
    (same seeds), and on Hopper-v4 in imitation's venv; mean +- std over ``episodes`` episodes each."""
    from reirl_torch import envs
    from reirl_torch.ppo import evaluate_policy, load_policy, random_policy_return
    from reirl_torch.reproduce.control import DATA

    expert_path = expert or DATA / "hopper_expert.pt"
    actor, _ = load_policy(expert_path)
    result: dict = {"episodes": episodes, "seed": seed, "expert_file": os.path.relpath(expert_path, ROOT)}
    for env_id in ("Hopper-v4", "Hopper-v5"):
        env = envs.make(f"gym:{env_id}", batch_size=[episodes])
        ex = evaluate_policy(env, actor, episodes, seed=seed)
        rnd = random_policy_return(env, episodes, seed=seed)
        result[f"ours_{env_id}"] = {
            "venv": "project (gymnasium 1.4, TorchRL GymEnv)",
            "expert": [ex["mean"], ex["std"]], "expert_episode_length": ex["episode_length"],
            "random": [rnd["mean"], rnd["std"]], "random_episode_length": rnd["episode_length"]}
    expert_npz = _export_expert(expert_path)
    ref_path = WORK / "references_v4.json"
    _helper(["--references", "--expert", str(expert_npz), "--eval-seed", str(seed), "--episodes", str(episodes),
             "--env", ENV_ID, "--out", str(ref_path)], WORK / "logs" / "references_v4.log")
    ref = json.loads(ref_path.read_text())
    result["imitation_venv_Hopper-v4"] = {"venv": "imitation (gymnasium 0.29, mujoco 2.3.7)",
                                          "expert": [ref["expert"], ref["expert_std"]],
                                          "random": [ref["random"], ref["random_std"]]}
    data = _load(out)
    data["version_check"] = result
    _write(out, data)
    for k, v in result.items():
        if isinstance(v, dict):
            print(f"{k:28s} expert {v['expert'][0]:8.1f} +- {v['expert'][1]:6.1f}   random {v['random'][0]:6.1f} "
                  f"+- {v['random'][1]:5.1f}")
    return result


def _export_expert(expert_path: Path) -> Path:
    from reirl_torch import interop
    from reirl_torch.ppo import load_policy

    actor, _ = load_policy(expert_path)
    WORK.mkdir(parents=True, exist_ok=True)
    return interop.save_policy_arrays(actor, WORK / "expert.npz")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="imitation 1.0.1 GAIL / AIRL on Hopper-v4 (own venv)")
    p.add_argument("--setup", action="store_true", help="build runs/imitation_venv and stop")
    p.add_argument("--check-versions", action="store_true", help="Hopper-v4 vs v5 references and stop")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--budget", type=int, default=BUDGET)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--demos", type=Path, default=None, help="a Trajectories file instead of the shipped demos")
    p.add_argument("--expert", type=Path, default=None, help="a policy file instead of the shipped expert")
    p.add_argument("--force", action="store_true", help="rerun records already in --out")
    p.add_argument("--table", action="store_true", help="print the README table rows of --out and stop")
    p.add_argument("--long-horizon", default=None, metavar="ENVS",
                   help="the long-horizon protocol's rows (LONG_HORIZON) for these envs, e.g. hopper,halfcheetah")
    p.add_argument("--long-horizon-table", action="store_true", help="print the long-horizon imitation rows and stop")
    p.add_argument("--fixed-horizon", action="store_true",
                   help="diagnostic: absorbing state after a fall in training (writes the diagnostic file)")
    a = p.parse_args(argv)
    if a.fixed_horizon and a.out == OUT:
        a.out = DIAGNOSTIC_OUT
    if a.table:
        print("\n".join(markdown_rows(_load(a.out).get("records", []))))
        return
    if a.long_horizon_table:
        print(long_horizon_table())
        return
    if (a.demos or a.expert) and a.out == OUT:
        p.error("--demos/--expert are for plumbing checks: give --out elsewhere (never the benchmark file)")
    setup_venv()
    if a.setup:
        return
    if a.check_versions:
        check_versions(a.out, a.expert)
        return
    if a.long_horizon:
        run_long_horizon(a.long_horizon.split(","), a.methods.split(","))
        return
    t0 = time.perf_counter()
    records = run(list(range(a.first_seed, a.first_seed + a.seeds)), a.methods.split(","), a.budget, a.out,
                  a.demos, a.expert, force=a.force, fixed_horizon=a.fixed_horizon)
    for s in summarize(records):
        print(f"{s['method']:16s} seeds {s['seeds']}: final normalized {s['final_mean']:.3f} +- {s['final_std']:.3f} "
              f"(per seed {s['final_per_seed']}), {s['env_steps']} env steps")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
