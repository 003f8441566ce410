"""Benchmark: is our PPO a valid RL stage on MuJoCo locomotion? PPO on the TRUE reward, from scratch.

What it asks: before a learned reward is judged by the PPO trained on it, that PPO must learn the task from
the env's own reward about as well as common PPO implementations do (CleanRL's ``ppo_continuous_action``
and SB3's PPO at 1M steps). This harness runs ``train_ppo`` on the true reward of ``hopper`` (Hopper-v5)
and ``halfcheetah`` (HalfCheetah-v5) from a fresh actor, for every (env, variant, seed), and records the
learning curve of deterministic evaluation returns.

Variants (declared before any run; the only difference between them is what the name says):

* ``current``: the settings ``reirl recover`` used on Hopper before this benchmark (``RECOVERY_PRESETS["hopper"]``
  without ``MUJOCO_NORMALIZATION``), i.e. input statistics of the first batch, frozen; the raw reward; a smooth-L1
  value loss.
* ``normalized``: the same, plus what CleanRL's and SB3's MuJoCo PPO do and ours did not: running
  observation statistics (``obs_norm="running"``), the reward divided by the running std of the discounted
  return (``reward_norm="return"``), and an MSE value loss (``loss_critic_type="l2"``).
* ``zoo``: rl-baselines3-zoo's published PPO hyperparameters for HalfCheetah (``hyperparams/ppo.yml``,
  ``HalfCheetah-v3``: the run behind its 5819), on ``normalized``'s normalization: 512 env steps per
  iteration, minibatches of 64, 20 epochs, a constant lr of 2.0633e-5, gamma 0.98, GAE lambda 0.92, entropy
  coefficient 4.0e-4, clip 0.1, gradient norm 0.8, value coefficient 0.581, actor and critic [256, 256] with
  ReLU, an initial action std of e^-2 (``log_std_init=-2``). Declared for HalfCheetah, where ``normalized``
  reaches 46% of the zoo's return at 1M. Kept as published; two differences remain: our 16 envs per batch
  (the zoo steps one env for 512 steps) and our policy head's initialization (last layer x 0.01, the zoo
  has ``ortho_init=False``: PyTorch's default).

Records are resumable (``results.json`` is rewritten after each run; a rerun skips finished records with
the same settings), so the benchmark can be run in parts, e.g. one env or one seed per call. Each record
carries its wall-clock seconds. On 2 cores 1M frames of Hopper take about 35 minutes.

Run::

    PYTHONPATH=. python benchmarks/bench_ppo_mujoco.py                       # 2 envs x 2 variants x 3 seeds, 1M frames
    PYTHONPATH=. python benchmarks/bench_ppo_mujoco.py --envs hopper --variants normalized --seeds 1 --frames 200000
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from reirl_torch import envs
from reirl_torch.ppo import train_ppo
from reirl_torch.ppo.evaluate import evaluate_policy
from reirl_torch.ppo.recover import MUJOCO_NORMALIZATION, RECOVERY_PRESETS
from reirl_torch.reproduce import harness

ENVS = ("hopper", "halfcheetah")
BASE = {k: v for k, v in RECOVERY_PRESETS["hopper"].items()
        if k not in ("num_envs", "total_frames", "standardize", *MUJOCO_NORMALIZATION)}
VARIANTS = {
    "current": {},
    "normalized": {"obs_norm": "running", "reward_norm": "return", "loss_critic_type": "l2"},  # = MUJOCO_NORMALIZATION
}
ZOO: dict[str, Any] = {
    "obs_norm": "running", "reward_norm": "return", "loss_critic_type": "l2", "frames_per_batch": 512,
    "minibatch_size": 64, "num_epochs": 20, "lr": 2.0633e-05, "anneal_lr": False, "gamma": 0.98, "lmbda": 0.92,
    "entropy_coeff": 0.000401762, "clip_epsilon": 0.1, "max_grad_norm": 0.8, "critic_coeff": 0.58096,
    "hidden": [256, 256], "policy_config": {"activation": "relu", "init_log_scale": -2.0}}
"""The ``zoo`` variant (module docstring). Kept out of :data:`VARIANTS`, which the headers of the earlier results
files record: a results file names it only when it ran it, so those files resume as they were."""
ALL_VARIANTS: dict[str, dict[str, Any]] = {**VARIANTS, "zoo": ZOO}
NUM_ENVS = RECOVERY_PRESETS["hopper"]["num_envs"]
EVAL_EPISODES = 10
EVALUATIONS = 10


def run_one(env_name: str, variant: str, seed: int, frames: int, policy_dir: Path | None = None,
            reward: Any = None, gail_demos: Any = None, gail_kwargs: dict | None = None, actor: Any = None,
            overrides: dict | None = None, iteration_hook: Any = None) -> dict:
    """One record: PPO on ``env_name``'s true reward with ``variant``'s settings, its curve and wall time.

    With ``policy_dir`` the final actor is saved there as ``<env>_<variant>_<seed>.pt`` (``save_policy``).
    ``reward``: train on this reward module instead of the true reward (the evaluation stays the true return).
    ``gail_demos``: train by GAIL (``reirl_torch.baselines.gail``, ``gail_kwargs``) from these demonstrations
    with exactly this PPO, seeds and evaluation (the discriminator rewrites the reward of every batch).
    ``actor``: warm-start PPO from this actor (``train_ppo(actor=...)``); ``overrides``: PPO settings that replace
    the variant's (a warm-started actor keeps its own input statistics, so it needs ``{"obs_norm": "first_batch"}``).
    ``iteration_hook``: ``train_ppo(iteration_hook=...)``, e.g. a refit of ``reward`` in place while PPO goes on.
    """
    t0 = time.perf_counter()
    eval_env = envs.make(env_name, batch_size=[EVAL_EPISODES], seed=seed + 10_000)
    train_env = envs.make(env_name, batch_size=[NUM_ENVS], seed=seed)
    common = {"total_frames": frames, "seed": seed, "eval_every": max(1, frames // EVALUATIONS),
              "eval_fn": lambda actor: {"return": evaluate_policy(eval_env, actor, EVAL_EPISODES, seed=seed + 10_000)["mean"]}}
    if gail_demos is not None:
        if reward is not None or actor is not None or iteration_hook is not None:
            raise ValueError("run_one: GAIL demonstrations take no learned reward, warm-start actor or iteration hook")
        from reirl_torch.baselines.gail import gail

        res = gail(train_env, gail_demos, ppo_kwargs={**BASE, **ALL_VARIANTS[variant], **(overrides or {})},
                   **(gail_kwargs or {}), **common)
    else:
        res = train_ppo(train_env, reward, **common, **{**BASE, **ALL_VARIANTS[variant], **(overrides or {})}, actor=actor,
                        iteration_hook=iteration_hook)
    curve = [{"frames": e["frames"], "return": e["return"]} for e in res.evaluations]
    if policy_dir is not None:
        from reirl_torch.ppo import save_policy

        save_policy(Path(policy_dir) / f"{env_name}_{variant}_{seed}.pt", res.actor,
                    extra={"final_return": curve[-1]["return"], "frames": res.frames, "variant": ALL_VARIANTS[variant]})
    return {"env": env_name, "variant": variant, "seed": seed, "frames": res.frames, "curve": curve,
            "final": curve[-1]["return"], "wall_time_s": round(time.perf_counter() - t0, 1)}


def summarize(records: list[dict]) -> dict:
    out: dict = {}
    for r in records:
        out.setdefault(f"{r['env']}/{r['variant']}", []).append(r["final"])
    return {k: {"mean": statistics.fmean(v), "std": statistics.stdev(v) if len(v) > 1 else 0.0, "n": len(v)}
            for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--out", default="benchmarks/ppo_mujoco")
    a = p.parse_args(argv)
    names, variants = a.envs.split(","), a.variants.split(",")
    bad = [n for n in names if n not in ENVS] + [v for v in variants if v not in ALL_VARIANTS]
    if bad or a.seeds < 1 or a.frames < 1:
        p.error(f"unknown env/variant {bad} (envs {ENVS}, variants {tuple(ALL_VARIANTS)}), or --seeds/--frames < 1")
    extra = {"zoo": ZOO} if "zoo" in variants else {}  # named only by the files that ran it
    torch.set_num_threads(1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = [(e, v, s) for e in names for s in range(a.seed, a.seed + a.seeds) for v in variants]
    header = {"frames": a.frames, "base": BASE, "variants": VARIANTS, "num_envs": NUM_ENVS, **extra}
    key_of = lambda r: (r["env"], r["variant"], r["seed"])  # noqa: E731
    records = harness.run_grid(  # one process per seed may share the file (--seed s --seeds 1)
        keys, lambda k: run_one(k[0], k[1], k[2], a.frames, out / "policies"), out / "results.json",
        key_of=key_of, summarize=summarize, header=header,
        write=harness.shared_writer(out / "results.json", key_of=key_of, summarize=summarize, **header),
        resume_settings={"frames": a.frames, "base": BASE, "variants": VARIANTS, **extra},
        on_record=lambda k, r: print(f"[ppo_mujoco] {k}: final return {r['final']:.1f} ({r['wall_time_s']} s)", flush=True),
    )
    for k, s in summarize(records).items():
        print(f"{k}: {s['mean']:.1f} +- {s['std']:.1f} (n={s['n']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
