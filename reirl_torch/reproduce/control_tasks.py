"""The declared settings of the control reproduction (:mod:`reirl_torch.reproduce.control`, whose docstring is
the protocol) and its data: the methods and tasks, the PPO settings of each task, the seed streams of a run,
the experts and their demonstrations, and the uniform samples.

Example:
    >>> sorted(TASKS), TASKS["cartpole"]["num_demos"]
    (['cartpole', 'pendulum'], 10)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from reirl_torch import envs, keys
from reirl_torch.data import Trajectories

__all__ = ["TASKS", "METHODS", "EXPERT_PPO", "PINNED_PPO", "ppo_settings", "run_seeds", "collect", "train_expert",
           "make_demos", "load_demos", "uniform_samples"]

DATA = Path(__file__).resolve().parent.parent / "data"
METHODS = ("reirl", "reirl_auto", "reirl_hoeffding", "reirl_hoeffding_confidence", "reirl_adaptive", "reirl_bc",
           "reirl_bc_adaptive", "gail", "bc", "ppo_true")
"""``reirl_auto`` (declared 2026-12-18 before any run): the ``reirl`` row's samples, features and PPO with
``l2`` chosen by the held-out rule (``fit_reirl(regularization="auto")``, :data:`reirl_torch.selection.DEFAULT_GRID`,
epsilon 0). Every RE-IRL record carries ``status`` (``"ok"``, ``"unbounded"``, ``"unconverged"``) and the
fit's diagnostics; :func:`summarize` leaves failed fits out of the means and counts them."""
HOEFFDING_DELTAS = {"reirl_hoeffding": 0.1, "reirl_hoeffding_confidence": 0.9}
"""delta of Hoeffding's bound (section 4.1) per row: the two readings of the paper (module docstring)."""
HOEFFDING_SOLVER = {"optimizer": "proximal", "max_iter": 5000}
"""How the rows with eps > 0 maximize the dual: FISTA with exact soft thresholding (module docstring)."""
ROUND_SETTINGS = {"reirl_adaptive": "adaptive", "reirl_bc": "bc_sampler", "reirl_bc_adaptive": "bc_adaptive"}
"""The TASKS entry holding each Lightning-pipeline RE-IRL row's sampling rounds."""
PLOT_LABELS = {"reirl": "RE-IRL + PPO (uniform samples)", "reirl_auto": "RE-IRL, l2 from held-out demos, + PPO",
               "reirl_hoeffding": "RE-IRL, Hoeffding eps (delta 0.1), + PPO",
               "reirl_hoeffding_confidence": "RE-IRL, Hoeffding eps (delta 0.9), + PPO", "reirl_adaptive": "RE-IRL, PPO rounds + PPO",
               "reirl_bc": "RE-IRL, uniform + BC samples, + PPO",
               "reirl_bc_adaptive": "RE-IRL, BC samples + PPO rounds, + PPO", "gail": "GAIL (same PPO)",
               "imitation_gail": "imitation 1.0.1 GAIL", "imitation_airl": "imitation 1.0.1 AIRL",
               "ppo_alive": "PPO on +1 per step (survival control)", "ppo_true": "PPO on the true reward",
               "ppo_true_scaled": "PPO on the true reward / RMS", "reirl_scratch": "RE-IRL + PPO, from scratch",
               "gail_scratch": "GAIL, from scratch", "ppo_true_scratch": "PPO on the true reward, from scratch"}
TASKS: dict[str, dict[str, Any]] = {
    "cartpole": {
        "env": "cartpole",
        "num_demos": 10,
        "num_samples": 200,
        "gamma_counts": 0.99,
        "l2": 1.0,
        "features": {
            "class_path": "reirl_torch.features.polynomial.PolynomialFeatures",
            "init_args": {"in_keys": [["next", "observation"]], "in_dims": [4], "degree": 2,
                          "scale": [2.4, 3.0, 0.21, 3.0], "bias": True},
        },
        "bc_epochs": 300,
        "eval_episodes": 10,
        "ppo_frames": 100_000,
        "adaptive": {"rounds": 3, "round_frames": 16_384, "round_samples": 10, "bc_samples": 0,
                     "lbfgs_max_iter": 200, "final_warm_start": True},
        "bc_sampler": {"rounds": 0, "round_frames": 0, "round_samples": 20, "bc_samples": 20,
                       "lbfgs_max_iter": 200, "final_warm_start": False},
        "bc_adaptive": {"rounds": 3, "round_frames": 16_384, "round_samples": 10, "bc_samples": 20,
                        "lbfgs_max_iter": 200, "final_warm_start": True},
    },
    "pendulum": {
        "env": "pendulum",
        "num_demos": 10,
        "num_samples": 100,
        "gamma_counts": 0.99,
        "l2": 1.0,
        "features": {
            "class_path": "reirl_torch.features.polynomial.PolynomialFeatures",
            "init_args": {"in_keys": [["next", "observation"], "action"], "in_dims": [3, 1], "degree": 2,
                          "scale": [1.0, 1.0, 8.0, 2.0], "bias": True},
        },
        "bc_epochs": 300,
        "eval_episodes": 10,
        "ppo_frames": 300_000,
        "adaptive": {"rounds": 3, "round_frames": 40_960, "round_samples": 10, "bc_samples": 0,
                     "lbfgs_max_iter": 200, "final_warm_start": True},
        "bc_sampler": {"rounds": 0, "round_frames": 0, "round_samples": 20, "bc_samples": 20,
                       "lbfgs_max_iter": 200, "final_warm_start": False},
        "bc_adaptive": {"rounds": 3, "round_frames": 40_960, "round_samples": 10, "bc_samples": 20,
                        "lbfgs_max_iter": 200, "final_warm_start": True},
    },
}


EXPERT_PPO: dict[str, dict[str, Any]] = {
    "cartpole": {"num_envs": 16, "frames_per_batch": 2048, "minibatch_size": 256, "num_epochs": 10, "gamma": 0.99,
                 "lmbda": 0.95, "lr": 3e-4, "entropy_coeff": 0.0},
}
"""Overrides of :data:`~reirl_torch.ppo.RECOVERY_PRESETS` that trained the shipped experts (``make_demos``
reproduces them): CartPole's expert was trained with the preset before its 2026-12-18 calibration."""


PINNED_PPO: dict[str, dict[str, Any]] = {}
"""Per task, the :func:`~reirl_torch.ppo.train_ppo` settings a reproduction keeps where its env's
:data:`~reirl_torch.ppo.RECOVERY_PRESETS` entry moved after the reproduction's records were made (the locomotion
reproduction pins Hopper's normalization from before :data:`~reirl_torch.ppo.recover.MUJOCO_NORMALIZATION`), so a
rerun regenerates the shipped records. :func:`ppo_settings` applies them."""


def ppo_settings(task: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The PPO settings of ``task``'s reproduction: its preset with :data:`PINNED_PPO`, then ``overrides`` (default:
    the task's ``ppo_overrides``)."""
    from reirl_torch.ppo import RECOVERY_PRESETS

    extra = TASKS[task].get("ppo_overrides", {}) if overrides is None else overrides
    return {**RECOVERY_PRESETS[task], **PINNED_PPO.get(task, {}), **extra}


def run_seeds(seed: int) -> dict[str, int]:
    """Distinct seed streams of run ``seed`` (a record depends only on its own (method, task, seed))."""
    from reirl_torch.seeding import derive

    root = 1_000_003 * int(seed) + 17  # (derive: in range for every seed; unchanged below seed 4291)
    return {"demos": derive(root, 1), "samples": derive(root, 2), "ppo": derive(root, 3), "eval": derive(root, 4),
            "bc": derive(root, 5), "rounds": derive(root, 6)}


def collect(env_name: str, policy: Any | None, num: int, *, seed: int, deterministic: bool = True,
            log_prob: float | None = None) -> Trajectories:
    """``num`` full episodes of ``policy`` (None: uniform) as masked :class:`Trajectories` ``[num, T_max]``.

    ``log_prob`` (uniform policy only): writes ``keys.SAMPLING_LOG_PROB`` = ``keys.BASELINE_LOG_PROB`` =
    ``log_prob`` per step (samples from U itself, weights 1).
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = envs.make(env_name, batch_size=[num], seed=seed)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(mode), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        td = env.rollout(env.max_steps, policy, break_when_any_done=False)
    done = td.get((keys.NEXT, keys.DONE)).squeeze(-1)
    after = (done.cumsum(-1) - done.long()) > 0  # steps after the first done belong to later episodes
    mask = ~after
    keep = TensorDict({
        keys.OBSERVATION: td.get(keys.OBSERVATION),
        keys.ACTION: td.get(keys.ACTION),
        keys.STEP_COUNT: td.get(keys.STEP_COUNT),
        keys.MASK: mask,
        keys.NEXT: TensorDict({
            keys.OBSERVATION: td.get((keys.NEXT, keys.OBSERVATION)),
            keys.REWARD: td.get((keys.NEXT, keys.REWARD)),
            keys.DONE: td.get((keys.NEXT, keys.DONE)),
            keys.TERMINATED: td.get((keys.NEXT, keys.TERMINATED)),
        }, td.batch_size),
    }, td.batch_size)
    if log_prob is not None:
        lp = torch.where(mask, torch.full(mask.shape, float(log_prob)), torch.zeros(mask.shape))
        keep.set(keys.SAMPLING_LOG_PROB, lp)
        keep.set(keys.BASELINE_LOG_PROB, lp.clone())
    return Trajectories(keep)


def trajectory_returns(traj: Trajectories) -> torch.Tensor:
    """``[N]`` undiscounted true returns of masked trajectories."""
    r = traj.td.get((keys.NEXT, keys.REWARD)).squeeze(-1).to(torch.float64)
    return (r * traj.mask).sum(-1)


def train_expert(task: str, *, seed: int = 0, progress: bool = False, **overrides: Any) -> Any:
    """PPO on the true reward with the settings that trained the shipped expert (:data:`EXPERT_PPO`)."""
    from reirl_torch.ppo import train_ppo

    kw = {**ppo_settings(task, EXPERT_PPO.get(task, {})), **overrides}
    B = kw.pop("num_envs")
    kw.pop("standardize", None)
    return train_ppo(envs.make(TASKS[task]["env"], batch_size=[B], seed=seed), None, seed=seed, progress=progress, **kw)


def make_demos(task: str, *, num: int = 20, seed: int = 0, progress: bool = True, out: Path | None = None) -> dict:
    """Train the expert, save it and ``num`` deterministic demonstrations under ``reirl_torch/data/``."""
    from reirl_torch.ppo import evaluate_policy, random_policy_return, save_policy

    out = Path(out) if out is not None else DATA
    res = train_expert(task, seed=seed, progress=progress)
    name = TASKS[task]["env"]
    ev_env = envs.make(name, batch_size=[100], seed=123_457)
    expert_eval = evaluate_policy(ev_env, res.actor, 100, seed=123_457)
    random_eval = random_policy_return(ev_env, 100, seed=123_457)
    demos = collect(name, res.actor, num, seed=seed + 99)
    rets = trajectory_returns(demos)
    info = {
        "task": task, "frames": res.frames, "seed": seed, "num_demos": num,
        "expert_return_100": [expert_eval["mean"], expert_eval["std"]],
        "random_return_100": [random_eval["mean"], random_eval["std"]],
        "demo_returns": [round(float(r), 3) for r in rets],
    }
    config = res.config
    config.env = name
    save_policy(out / f"{task}_expert.pt", res.actor, config, extra=info)
    demos.save(out / f"{task}_demos.pt")
    return info


def make_demos_main(task: str, argv: list[str] | None = None) -> dict:
    """Command line of ``recipes/<task>/make_demos.py``: ``[--out DIR] [--num N] [--seed S]``; prints the summary."""
    import argparse
    import json

    p = argparse.ArgumentParser(description=f"Regenerate the shipped {task} expert and demonstrations.")
    p.add_argument("--out", default=None, help="output folder (default: the package's reirl_torch/data)")
    p.add_argument("--num", type=int, default=20, help="number of demonstrations")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    summary = make_demos(task, num=a.num, seed=a.seed, out=a.out)
    print(json.dumps(summary, indent=1))
    return summary


def load_demos(task: str, num: int | None = None, *, seed: int | None = None) -> Trajectories:
    """The shipped demonstrations of ``task``; ``num`` of them drawn without replacement by ``seed``."""
    path = DATA / f"{task}_demos.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; regenerate it with `python recipes/{task}/make_demos.py`.")
    demos = Trajectories.load(path)
    if num is None:
        return demos
    if num > len(demos):
        raise ValueError(f"load_demos: asked for {num} demonstrations of {task}, the file holds {len(demos)}.")
    idx = torch.randperm(len(demos), generator=torch.Generator().manual_seed(int(seed or 0)))[:num]
    return demos[idx]


def _uniform_log_prob(task: str) -> float:
    env = envs.make(TASKS[task]["env"], batch_size=[1])
    spec = env.action_spec
    if spec.dtype.is_floating_point:
        return -float(torch.log(spec.space.high - spec.space.low).sum())
    return -math.log(int(spec.space.n))


def uniform_samples(task: str, num: int, *, seed: int) -> Trajectories:
    """``num`` episodes of the uniform policy U (with their log-probabilities; weights 1)."""
    return collect(TASKS[task]["env"], None, num, seed=seed, deterministic=False, log_prob=_uniform_log_prob(task))
