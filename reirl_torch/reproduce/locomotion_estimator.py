"""The locomotion protocol's estimator: per-seed data, the segment fit of section 4.3, and the no-fit rewards.

:mod:`reirl_torch.reproduce.locomotion` declares the protocol; this module does the work of one seed:

* :func:`seed_data`: the seed's split of the demonstrations (10 give f_hat and train BC, GAIL and the samplers;
  the rest are held out and touch nothing but the reward's correlation), the BC actor cloned from the fit
  demonstrations only, and the background samples: episodes of the uniform policy and of noisy copies of the BC
  actor, pooled as a mixture (:func:`reirl_torch.collection.mixture_components`). Every env step the samplers take
  is counted against the method's budget.
* :func:`feature_map`: the declared reward class, ``linear`` (degree-1 polynomial of the entered observation,
  scaled by the demonstrations' std, plus a constant) or ``rbf`` (a constant and Gaussian bases centred by k-means
  of the seed's states), with the absorbing indicator on top.
* :func:`fit_segments`: the dual (Eq. 6) on 20-step segments of every episode completed to the horizon by the
  absorbing state, undiscounted, with U = the samplers' mixture (ln w = 0 on every segment), by
  :func:`reirl_torch.fit.fit_reirl`; the record carries the fit-trust status, and a failed fit is no result.
* :func:`ppo_reward` and :func:`control_reward`: what PPO trains on, the learned theta or a no-fit control
  (:mod:`reirl_torch.controls`).

Example:
    >>> sorted(REWARD_CLASSES)
    ['linear', 'rbf']
"""

from __future__ import annotations

import functools
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from reirl_torch import envs, keys

__all__ = ["ENV_DATA", "REWARD_CLASSES", "seed_data", "demo_split",
           "feature_map", "segment_counts", "fit_segments", "ppo_reward", "control_reward", "load_demos"]

ENV_DATA: dict[str, dict[str, Any]] = {
    "hopper": {"expert": "package://reirl_torch/data/hopper_expert.pt",
               "demos": "package://reirl_torch/data/hopper_demos.pt", "obs_dim": 11},
    "halfcheetah": {"expert": "package://reirl_torch/data/halfcheetah_expert.pt",
                    "demos": "package://reirl_torch/data/halfcheetah_demos.pt", "obs_dim": 17},
}
"""Per env: its expert and 20 deterministic demonstrations (shipped) and the observation size. Walker2d-v5 has no
expert yet."""
REWARD_CLASSES = ("linear", "rbf")


def _file(path: str) -> str:
    from reirl_torch.resources import resolve_path

    return str(resolve_path(path, "locomotion data"))


def load_demos(env: str) -> Any:
    """The 20 shipped demonstrations of ``env`` (:data:`ENV_DATA`)."""
    from reirl_torch.data import Trajectories

    if env not in ENV_DATA:
        raise ValueError(f"locomotion: no data for env {env!r}; known {sorted(ENV_DATA)}.")
    return Trajectories.load(_file(ENV_DATA[env]["demos"]))


def demo_split(env: str, demos_seed: int, num_fit: int) -> tuple[Any, torch.Tensor, torch.Tensor]:
    """The shipped demonstrations of ``env`` and their split: ``num_fit`` for f_hat, the samplers and the baselines,
    the rest held out and used by nothing (a permutation seeded by ``demos_seed``, the run's ``"demos"`` stream).

    Example:
        >>> _, fit, held = demo_split("hopper", 0, 10)
        >>> len(fit), len(held), sorted(set(fit.tolist()) & set(held.tolist()))
        (10, 10, [])
    """
    demos = load_demos(env)
    perm = torch.randperm(len(demos), generator=torch.Generator().manual_seed(demos_seed))
    return demos, perm[:num_fit].sort().values, perm[num_fit:].sort().values


def _bc_actor(env: str, demos: Any, epochs: int, seed: int) -> Any:
    from reirl_torch.baselines.bc import behavioral_cloning
    from reirl_torch.ppo import build_actor_critic

    torch.manual_seed(seed)
    actor, _ = build_actor_critic(envs.make(env, batch_size=[1]))
    behavioral_cloning(actor, demos, epochs=epochs, seed=seed)
    return actor


def seed_data(env: str, cfg: dict, seeds: dict[str, int], *, samplers: bool = True) -> dict[str, Any]:
    """The data of one seed: the demonstration split, the BC actor, and (``samplers``) the samplers' pooled episodes.

    Args:
        env: ``"hopper"`` or ``"halfcheetah"``.
        cfg: the protocol's ``data`` block (``num_demos_fit``, ``horizon``, ``uniform_episodes``, ``bc_sigmas``,
            ``bc_episodes``, ``bc_epochs``).
        seeds: the run's seed streams (``demos``, ``bc``, ``samples``).

    Returns:
        ``fit_demos``, ``held_demos``, ``bc`` (the actor), ``samples`` (pooled, with every component's
        log-probabilities; None without ``samplers``), ``sizes`` (episodes per component) and ``sample_steps``
        (the env steps they took).
    """
    from reirl_torch.collection import collect_episodes, mixture_components
    from reirl_torch.policies import UniformActionPolicy
    from reirl_torch.ppo import SavedPolicy, save_policy

    demos, fit_idx, held_idx = demo_split(env, seeds["demos"], int(cfg["num_demos_fit"]))
    fit_demos = demos[fit_idx]
    bc = _bc_actor(env, fit_demos, int(cfg["bc_epochs"]), seeds["bc"])
    out = {"fit_demos": fit_demos, "held_demos": demos[held_idx], "bc": bc, "samples": None, "sizes": [],
           "sample_steps": 0, "demo_fit_index": fit_idx.tolist()}
    if not samplers:
        return out
    def env_fn(n: int) -> Any:  # a batch of at most 25 envs (the collector steps every env to the horizon)
        return functools.partial(envs.make, env, batch_size=[min(25, int(n))])

    n_u, n_bc, H = int(cfg["uniform_episodes"]), int(cfg["bc_episodes"]), int(cfg["horizon"])
    uniform = UniformActionPolicy(env_fn(1)().action_spec, batch_dims=1)
    with tempfile.TemporaryDirectory() as tmp:
        save_policy(Path(tmp) / "bc.pt", bc, bc.policy_config)
        noisy = [SavedPolicy(str(Path(tmp) / "bc.pt"), s) for s in cfg["bc_sigmas"]]
        parts = [collect_episodes(env_fn(n_u), uniform, n_u, H, seed=seeds["samples"])]
        for i, pi in enumerate(noisy):
            parts.append(collect_episodes(env_fn(n_bc), pi, n_bc, H, seed=seeds["samples"] + 1 + i))
        samples, sizes = mixture_components(parts, [uniform, *noisy], uniform)
    return {**out, "samples": samples, "sizes": sizes, "sample_steps": int(sum(int(p.lengths.sum()) for p in parts))}


def feature_map(kind: str, env: str, data: dict, cfg: dict, seed: int) -> Any:
    """The reward class ``kind`` (:data:`REWARD_CLASSES`) with the absorbing indicator, for ``env`` and ``seed``.

    ``linear``: degree-1 polynomial of ``("next", "observation")`` divided by its std over the 20 shipped
    demonstrations, plus a constant. ``rbf``: a constant and ``cfg["rbf_centers"]`` Gaussian bases of the same
    scaled observation, centred by k-means of the seed's lived sample and fit-demonstration states, sigma by the
    median heuristic (bounded features: off the data the reward tends to its constant).
    """
    from reirl_torch.features import AbsorbingFeatures, PolynomialFeatures, RBFFeatures

    if kind not in REWARD_CLASSES:
        raise ValueError(f"locomotion: unknown reward class {kind!r}; choose from {REWARD_CLASSES}.")
    obs = (keys.NEXT, keys.OBSERVATION)
    demos = load_demos(env)
    std = demos.td.get(obs)[demos.mask].std(0).clamp(min=1e-6)
    dim = ENV_DATA[env]["obs_dim"]
    if kind == "linear":
        base = PolynomialFeatures([obs], [dim], degree=1, scale=std.tolist(), bias=True)
    else:
        states = torch.cat([t.td.get(obs)[t.lived] for t in (data["samples"], data["fit_demos"])])
        base = RBFFeatures.from_states([obs], [dim], states, int(cfg["rbf_centers"]), scale=std.tolist(), seed=seed)
    return AbsorbingFeatures(base)


def segment_counts(traj: Any, fm: Any, horizon: int, length: int) -> torch.Tensor:
    """Float64 undiscounted feature counts of ``traj``'s ``length``-step segments after completing every episode to
    ``horizon`` with absorbing steps (the estimator's trajectories)."""
    with torch.no_grad():
        return traj.to_absorbing(horizon).segments(length).feature_counts(fm, 1.0).to(torch.float64)


def fit_segments(fm: Any, data: dict, est: dict) -> dict[str, Any]:
    """The segment dual's theta and its fit-trust record.

    Args:
        fm: the feature map (:func:`feature_map`).
        data: :func:`seed_data`'s output.
        est: the variant's estimator settings (``horizon``, ``segment_length``, ``l2``, ``tol``, ``max_iter``).

    Returns:
        ``theta`` (a list), ``status`` (``"ok"`` or why the fit is no result), the diagnostics, the wall time.
    """
    from reirl_torch.fit import fit_reirl

    t0 = time.perf_counter()
    H, L = int(est["horizon"]), int(est["segment_length"])
    f_hat = segment_counts(data["fit_demos"], fm, H, L).mean(0)
    F = segment_counts(data["samples"], fm, H, L)
    # U = the samplers' mixture: every segment's ln w is 0 (the reward is relative to the samplers)
    res = fit_reirl(f_hat, F, torch.zeros(F.shape[0], dtype=torch.float64), 0.0, l2=float(est["l2"]),
                    tol=float(est["tol"]), max_iter=int(est["max_iter"]), warn=False)
    d = {k: v for k, v in res.diagnostics.as_dict().items() if k != "status"}
    return {"theta": res.theta.tolist(), "status": res.status, "iterations": res.iterations,
            "num_segments": int(F.shape[0]), "num_features": int(F.shape[1]), **d,
            "fit_s": round(time.perf_counter() - t0, 2)}


def ppo_reward(fm: Any, theta: Any) -> Any:
    """The PPO reward of a lived step, ``theta_base . f(s') - theta_abs``: the learned reward relative to the absorbing
    state (which a terminated episode earns from then on), as a ``LinearReward`` on the base map, so that no absorbing
    flag is read from a live env step.

    Example:
        >>> from reirl_torch.features import AbsorbingFeatures, PolynomialFeatures
        >>> fm = AbsorbingFeatures(PolynomialFeatures([("next", "observation")], [2], degree=1, bias=True))
        >>> r = ppo_reward(fm, [1.0, 0.5, 0.0, 0.25])
        >>> r.theta.tolist()
        [0.75, 0.5, 0.0]
    """
    from reirl_torch.features import LinearReward

    base = fm.base
    k = base.num_features
    if base.feature_names[0] != "1":
        raise ValueError(f"ppo_reward: the base features' first entry must be the constant, got {base.feature_names[0]!r}.")
    theta = torch.as_tensor(theta, dtype=torch.float64)
    if theta.numel() != k + 1:
        raise ValueError(f"ppo_reward: theta has {theta.numel()} entries, the map {k} + 1 (the absorbing indicator).")
    theta_ppo = theta[:k].clone()
    theta_ppo[0] -= theta[k]
    return LinearReward(base, theta_ppo.to(torch.get_default_dtype()))


def control_reward(name: str, env: str, *, fm: Any = None, data: dict | None = None, est: dict | None = None,
                   seed: int = 0) -> tuple[Any, dict]:
    """The no-fit control ``name`` (:func:`reirl_torch.controls.controls_for` ``env``) as a PPO reward, with what the
    record keeps of it.

    :mod:`reirl_torch.controls` defines them: ``survival`` (1 per lived step; only where episodes end early),
    ``progress`` (the forward velocity), ``true`` (here ``None``: PPO trains on the env's own reward, the budget's
    ceiling), and the linear ones over the learned reward's class ``fm``: ``no_fit`` (theta = f_hat - E_samples f
    over the estimator's segment counts: the dual's gradient at theta = 0) and ``random_theta`` (unit-norm Gaussian,
    seeded by ``seed``), paid as :func:`ppo_reward` pays a learned theta.
    """
    from reirl_torch import controls

    controls.check_control(name, env)
    if name == "true":
        return None, {}
    if name not in controls.LINEAR_CONTROLS:
        return controls.control_reward(name, env), {}
    if fm is None:
        raise ValueError(f"locomotion control {name!r} needs the feature map of the learned reward's class (fm=...).")
    if name == "random_theta":
        theta = controls.control_theta(name, env, num_features=fm.num_features, seed=seed)
    else:
        if data is None or data.get("samples") is None or est is None:
            raise ValueError("locomotion control 'no_fit' needs the seed's samples (seed_data) and the estimator settings.")
        H, L = int(est["horizon"]), int(est["segment_length"])
        theta = controls.control_theta(name, env, expert_counts=segment_counts(data["fit_demos"], fm, H, L),
                                       sample_counts=segment_counts(data["samples"], fm, H, L))
    return ppo_reward(fm, theta), {"theta": theta.tolist()}
