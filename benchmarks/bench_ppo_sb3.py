"""Benchmark: our PPO against Stable-Baselines3's PPO on Hopper-v5 at equal work, interleaved, one thread each.

Equal work: 2048 env steps per iteration, 10 epochs, minibatch 64, a 64x64 tanh MLP for actor and critic,
GAE (0.99, 0.95), clip 0.2, Adam 3e-4; the same frames in total. Ours is
:func:`reirl_torch.ppo.train_ppo` on ``envs.make("hopper", batch_size=[16])`` (16 envs x 128 steps) with the
env's own reward; SB3's is ``stable_baselines3.PPO("MlpPolicy", make_vec_env("Hopper-v5", 16), n_steps=128)``
in its own venv (``runs/sb3_venv``, built by ``--setup``: our exact torch first, then stable-baselines3 and
gymnasium[mujoco]; never the project venv). Each run is a fresh process with ``OMP_NUM_THREADS=1`` and
``torch.set_num_threads(1)``; the runs alternate ours / SB3 / ours / ... so that the load of a shared
machine hits both alike. Steps/s = frames / wall time of the training call (import and env building
excluded on both sides). Reported: min and median over the repeats of each, and the ratios of the medians
and of the minima (ours / SB3). ``--lean 0`` measures our TorchRL path (``Collector`` + ``ClipPPOLoss``).

Run: ``python benchmarks/bench_ppo_sb3.py --setup`` (once), then
``python benchmarks/bench_ppo_sb3.py --repeats 5 --frames 20480 --json benchmarks/ppo_sb3_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "runs" / "sb3_venv"
REQUIREMENTS = ["stable-baselines3", "gymnasium[mujoco]"]
GOAL = 2.0
"""Our steps/s at least twice SB3's at equal work."""
SETTINGS = dict(env_id="Hopper-v5", num_envs=16, frames_per_batch=2048, num_epochs=10, minibatch_size=64,
                lr=3e-4, gamma=0.99, lmbda=0.95, clip_epsilon=0.2, hidden=(64, 64))


def _sb3_python() -> Path:
    return VENV / "bin" / "python"


def setup_venv() -> Path:
    """Build ``runs/sb3_venv``: our exact torch first (a CPU build, so pip fetches no CUDA torch), then SB3.

    A dry run is checked first: it must neither replace torch nor bring ``nvidia-*`` packages.
    """
    from side_venv import build_side_venv

    return build_side_venv(VENV, REQUIREMENTS, "import stable_baselines3, torch, mujoco", VENV / "pip_report.json")


_OURS = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from reirl_torch import envs
from reirl_torch.ppo import train_ppo
s = json.loads(sys.argv[1])
env = envs.make("hopper", batch_size=[s["num_envs"]], seed=s["seed"])
t0 = time.perf_counter()
res = train_ppo(env, None, total_frames=s["frames"], frames_per_batch=s["frames_per_batch"], num_epochs=s["num_epochs"],
                minibatch_size=s["minibatch_size"], lr=s["lr"], gamma=s["gamma"], lmbda=s["lmbda"],
                clip_epsilon=s["clip_epsilon"], hidden=tuple(s["hidden"]), seed=s["seed"], lean=bool(s["lean"]))
wall = time.perf_counter() - t0
print(json.dumps({"frames": res.frames, "wall_s": res.wall_time_s, "call_s": wall}))
"""

_SB3 = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
s = json.loads(sys.argv[1])
env = make_vec_env(s["env_id"], n_envs=s["num_envs"], seed=s["seed"])
model = PPO("MlpPolicy", env, n_steps=s["frames_per_batch"] // s["num_envs"], batch_size=s["minibatch_size"],
            n_epochs=s["num_epochs"], learning_rate=s["lr"], gamma=s["gamma"], gae_lambda=s["lmbda"],
            clip_range=s["clip_epsilon"], policy_kwargs={"net_arch": list(s["hidden"])}, seed=s["seed"],
            device="cpu", verbose=0)
t0 = time.perf_counter()
model.learn(total_timesteps=s["frames"])
wall = time.perf_counter() - t0
print(json.dumps({"frames": int(model.num_timesteps), "wall_s": wall, "call_s": wall}))
"""


def _run(which: str, settings: dict) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if which == "ours":
        cmd = [sys.executable, "-c", _OURS, json.dumps(settings)]
        env["PYTHONPATH"] = str(ROOT)
    else:
        env.pop("PYTHONPATH", None)  # the other venv must not see our packages
        cmd = [str(_sb3_python()), "-c", _SB3, json.dumps(settings)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(ROOT))
    if out.returncode != 0:
        raise RuntimeError(f"{which} run failed (rc {out.returncode}):\n{out.stderr[-3000:]}")
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    rec["steps_per_s"] = rec["frames"] / rec["wall_s"]
    return rec


def _summary(values: list[float]) -> dict:
    return {"min": min(values), "median": statistics.median(values), "max": max(values), "all": values}


def run(repeats: int, frames: int, lean: bool, seed: int = 0, verbose: bool = True) -> dict:
    """``repeats`` interleaved pairs (ours, then SB3) of fresh processes; their steps/s and the ratios."""
    settings = {**SETTINGS, "frames": int(frames), "seed": int(seed), "lean": bool(lean)}
    ours, sb3 = [], []
    for r in range(repeats):
        ours.append(_run("ours", settings))
        sb3.append(_run("sb3", settings))
        if verbose:
            print(f"[ppo-sb3] repeat {r}: ours {ours[-1]['steps_per_s']:.0f}  SB3 {sb3[-1]['steps_per_s']:.0f} steps/s",
                  flush=True)
    o, s = _summary([x["steps_per_s"] for x in ours]), _summary([x["steps_per_s"] for x in sb3])
    return {
        "what": "PPO steps/s on Hopper-v5 at equal work, ours (train_ppo) vs SB3 PPO, interleaved fresh processes, "
                "one thread each, on a machine shared with other jobs",
        "settings": settings, "ours": o, "sb3": s,
        "ratio_of_medians": o["median"] / s["median"], "ratio_of_minima": o["min"] / s["min"],
        "ratio_per_repeat": [x / y for x, y in zip(o["all"], s["all"])],
        "goal": GOAL, "passed": o["median"] / s["median"] >= GOAL,
        "sb3_version": subprocess.run([str(_sb3_python()), "-c", "import stable_baselines3 as s; print(s.__version__)"],
                                      capture_output=True, text=True).stdout.strip(),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--setup", action="store_true", help="build runs/sb3_venv and stop")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--frames", type=int, default=20_480, help="env steps per run (10 PPO iterations)")
    p.add_argument("--lean", type=int, default=1, help="1: our default lean paths; 0: TorchRL's Collector + ClipPPOLoss")
    p.add_argument("--json", default=None, help="write the result here")
    a = p.parse_args(argv)
    if a.setup:
        setup_venv()
        return
    if not _sb3_python().exists():
        raise SystemExit(f"no SB3 venv at {VENV}; run `python benchmarks/bench_ppo_sb3.py --setup` first.")
    res = run(a.repeats, a.frames, bool(a.lean))
    print(f"ours  min {res['ours']['min']:.0f}  median {res['ours']['median']:.0f} steps/s")
    print(f"SB3   min {res['sb3']['min']:.0f}  median {res['sb3']['median']:.0f} steps/s")
    print(f"ratio of medians {res['ratio_of_medians']:.2f}, of minima {res['ratio_of_minima']:.2f} (goal >= {GOAL})")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
