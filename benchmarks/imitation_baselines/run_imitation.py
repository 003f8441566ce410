"""One imitation 1.0.1 run (GAIL or AIRL) on Hopper-v4 or HalfCheetah-v4, inside imitation's own venv (not ours).

Started by ``benchmarks/bench_imitation.py`` with ``runs/imitation_venv/bin/python``; it reads the
demonstrations and the shipped expert as plain ``.npz`` arrays (``reirl_torch/interop.py``, loaded by
file path: this venv has no TorchRL, tensordict or reirl_torch) and writes one JSON record.

Settings: imitation's own tuned hyperparameters for the task (``imitation/scripts/config/tuned_hps/
{gail,airl}_seals_{hopper,half_cheetah}_best_hp_eval.json``, read from the installed package: reward net, its input and
output normalization, SB3 PPO kwargs and rollout batch, policy net, demo batch size, replay buffer,
discriminator updates per round) with four changes, each declared: the env is gymnasium ``Hopper-v4`` or
``HalfCheetah-v4`` (the configs name ``seals/Hopper-v1`` / ``seals/HalfCheetah-v1``, fixed-horizon variants),
``total_timesteps`` is the comparison's
budget (the config's is 10M), the 8 envs step in one process (``DummyVecEnv``; imitation's script uses
subprocesses, which 2 shared cores cannot feed), and ``allow_variable_horizon=True`` because Hopper-v4
episodes end early when the hopper falls (imitation warns that this can bias adversarial rewards).
Logging is off (no tensorboard, no stdout tables); it does not change training.

``--fixed-horizon`` (a diagnostic, not the comparison's rows): the training envs never end early; as in
seals' fixed-horizon envs, a fall leads to an absorbing state (``seals.util.AbsorbAfterDoneWrapper``: the
last observation repeated, reward 0) until the 1000-step limit, and ``allow_variable_horizon=False``.
Those absorbing steps count as env steps. Evaluation is unchanged (true Hopper-v4 episodes).

Usage (normally through bench_imitation.py):
    runs/imitation_venv/bin/python benchmarks/imitation_baselines/run_imitation.py --method gail \\
        --demos D.npz --expert E.npz --seed 0 --train-seed 1000020 --eval-seed 1000021 --budget 250000 --out R.json
    runs/imitation_venv/bin/python benchmarks/imitation_baselines/run_imitation.py --references \\
        --expert E.npz --eval-seed 1000021 --episodes 20 --out R.json
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def _interop():
    spec = importlib.util.spec_from_file_location("reirl_interop", REPO / "reirl_torch" / "interop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _resolve(obj):
    """Turn the tuned-HP JSON's ``{"py/type": "pkg.mod.Class"}`` entries into the classes."""
    if isinstance(obj, dict):
        if set(obj) == {"py/type"}:
            module, _, name = obj["py/type"].rpartition(".")
            return getattr(importlib.import_module(module), name)
        return {k: _resolve(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_resolve(v) for v in obj]
    return obj


TUNED_HPS = {"Hopper-v4": "seals_hopper", "HalfCheetah-v4": "seals_half_cheetah"}
"""The env's tuned-HP file stem in imitation's ``tuned_hps`` (the seals fixed-horizon variant of the same task)."""
TASKS = {"Hopper-v4": "hopper", "HalfCheetah-v4": "halfcheetah"}


def tuned_config(method: str, env_id: str = "Hopper-v4") -> tuple[dict, str]:
    """imitation's tuned seals config of ``env_id``'s task for ``method`` (raw JSON) and its path."""
    import imitation

    if env_id not in TUNED_HPS:
        raise ValueError(f"no tuned imitation config for {env_id!r}; known: {sorted(TUNED_HPS)}")
    path = (Path(imitation.__file__).parent / "scripts" / "config" / "tuned_hps"
            / f"{method}_{TUNED_HPS[env_id]}_best_hp_eval.json")
    return json.loads(path.read_text()), str(path)


def episode_returns(env_id: str, act, episodes: int, seed: int, lengths: list | None = None) -> list[float]:
    """True returns of ``act(obs) -> action`` (None: uniform random) over ``episodes`` episodes; episode k
    resets with seed ``seed + k`` (the action space of the random policy is seeded with ``seed``). The
    episode lengths are appended to ``lengths`` when given."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.action_space.seed(seed)
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done, steps = 0.0, False, 0
        while not done:
            a = env.action_space.sample() if act is None else act(obs)
            obs, r, terminated, truncated, _ = env.step(a)
            total += float(r)
            steps += 1
            done = terminated or truncated
        out.append(total)
        if lengths is not None:
            lengths.append(steps)
    env.close()
    return out


def references(args) -> dict:
    io = _interop()
    policy = io.load_policy_arrays(args.expert)
    expert = episode_returns(args.env, lambda o: io.deterministic_action(policy, o), args.episodes, args.eval_seed)
    random = episode_returns(args.env, None, args.episodes, args.eval_seed)
    return {"env": args.env, "episodes": args.episodes, "eval_seed": args.eval_seed,
            "expert_returns": expert, "random_returns": random,
            "expert": float(np.mean(expert)), "expert_std": float(np.std(expert, ddof=1)),
            "random": float(np.mean(random)), "random_std": float(np.std(random, ddof=1))}


def run(args) -> dict:
    import torch
    from imitation.algorithms.adversarial.airl import AIRL
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data import rollout, types
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.rewards.reward_nets import NormalizedRewardNet
    from imitation.util import logger as imit_logger
    from imitation.util.util import make_vec_env

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    io = _interop()
    raw, cfg_path = tuned_config(args.method, args.env)
    cfg = _resolve(raw)
    demos = [types.TrajectoryWithRew(obs=e["obs"], acts=e["acts"], infos=None, terminal=e["terminal"],
                                     rews=e["rews"].astype(np.float32))
             for e in io.episodes(io.load_transitions(args.demos))]
    policy = io.load_policy_arrays(args.expert)
    ref = {"expert": float(np.mean(episode_returns(args.env, lambda o: io.deterministic_action(policy, o),
                                                   args.episodes, args.eval_seed)))}
    ref["random"] = float(np.mean(episode_returns(args.env, None, args.episodes, args.eval_seed)))

    rng = np.random.default_rng(args.train_seed)
    if args.fixed_horizon:
        from gymnasium.wrappers import TimeLimit
        from seals.util import AbsorbAfterDoneWrapper, get_gym_max_episode_steps

        horizon = get_gym_max_episode_steps(args.env)
        wrap = lambda env, _: RolloutInfoWrapper(TimeLimit(AbsorbAfterDoneWrapper(env), horizon))  # noqa: E731
    else:
        wrap = lambda env, _: RolloutInfoWrapper(env)  # noqa: E731
    venv = make_vec_env(args.env, n_envs=args.n_envs, rng=rng, parallel=False, post_wrappers=[wrap])
    rl = cfg["rl"]
    if rl["batch_size"] % args.n_envs:
        raise ValueError(f"rl batch_size {rl['batch_size']} is not a multiple of n_envs={args.n_envs}.")
    gen_algo = rl["rl_cls"](policy=cfg["policy"]["policy_cls"], env=venv,
                            policy_kwargs=dict(cfg["policy"]["policy_kwargs"]), seed=args.train_seed,
                            n_steps=rl["batch_size"] // args.n_envs, device="cpu", verbose=0, **rl["rl_kwargs"])
    rw = cfg["reward"]
    reward_net = rw["net_cls"](venv.observation_space, venv.action_space, **rw["net_kwargs"])
    if rw.get("normalize_output_layer") is not None:
        reward_net = NormalizedRewardNet(reward_net, rw["normalize_output_layer"])
    algo = {"gail": GAIL, "airl": AIRL}[args.method]
    trainer = algo(demonstrations=demos, venv=venv, gen_algo=gen_algo, reward_net=reward_net,
                   allow_variable_horizon=not args.fixed_horizon, init_tensorboard=False,
                   custom_logger=imit_logger.configure(format_strs=[]), **cfg["algorithm_kwargs"])

    eval_every = max(1, args.budget // args.eval_points)
    curve: list[dict] = []
    next_eval = [eval_every]

    def evaluate() -> None:
        steps = int(trainer.gen_algo.num_timesteps)
        lengths: list[int] = []
        rets = episode_returns(args.env, lambda o: trainer.gen_algo.predict(o, deterministic=True)[0],
                               args.episodes, args.eval_seed, lengths)
        mean = float(np.mean(rets))
        curve.append({"env_steps": steps, "return": mean, "return_std": float(np.std(rets, ddof=1)),
                      "normalized": (mean - ref["random"]) / (ref["expert"] - ref["random"]),
                      "episode_length": float(np.mean(lengths))})
        print(f"[{args.method} seed {args.seed}] {steps} env steps: return {mean:.1f} "
              f"(normalized {curve[-1]['normalized']:.3f}, episode length {curve[-1]['episode_length']:.0f}), "
              f"{time.perf_counter() - t0:.0f} s", flush=True)

    def callback(round_num: int) -> None:
        if trainer.gen_algo.num_timesteps >= next_eval[0]:
            evaluate()
            while next_eval[0] <= trainer.gen_algo.num_timesteps:
                next_eval[0] += eval_every

    trainer.train(args.budget, callback=callback)
    if not curve or curve[-1]["env_steps"] != trainer.gen_algo.num_timesteps:
        evaluate()
    settings = {
        "env": args.env, "n_envs": args.n_envs, "vec_env": "DummyVecEnv", "budget": args.budget,
        "allow_variable_horizon": not args.fixed_horizon, "fixed_horizon": args.fixed_horizon, "tuned_hps_file": os.path.relpath(cfg_path, sys.prefix),
        "algorithm_kwargs": raw["algorithm_kwargs"], "rl": raw["rl"], "reward": raw["reward"],
        "policy": raw["policy"], "num_demos": len(demos),
        "demo_lengths": [int(len(d.acts)) for d in demos],
    }
    method = f"imitation_{args.method}" + ("_fixed_horizon" if args.fixed_horizon else "")
    return {"task": TASKS[args.env], "method": method, "seed": args.seed,
            "num_demos": len(demos), **ref, "curve": curve, "final": curve[-1]["normalized"],
            "env_steps": curve[-1]["env_steps"], "train_seed": args.train_seed, "eval_seed": args.eval_seed,
            "settings": settings, "wall_time_s": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--method", choices=["gail", "airl"])
    p.add_argument("--references", action="store_true", help="only the expert and random returns")
    p.add_argument("--demos")
    p.add_argument("--expert", required=True)
    p.add_argument("--env", default="Hopper-v4")
    p.add_argument("--seed", type=int, default=0, help="the run seed (recorded)")
    p.add_argument("--train-seed", type=int, default=0)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--budget", type=int, default=200_000)
    p.add_argument("--eval-points", type=int, default=8)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--n-envs", type=int, default=8)
    p.add_argument("--fixed-horizon", action="store_true", help="diagnostic: absorbing state after a fall")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if not args.references and (args.method is None or args.demos is None):
        p.error("--method and --demos are needed (or --references)")
    rec = references(args) if args.references else run(args)
    tmp = Path(args.out).with_suffix(".tmp")
    tmp.write_text(json.dumps(rec, indent=1))
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
