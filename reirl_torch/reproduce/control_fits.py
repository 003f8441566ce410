"""The reward fits of the control reproduction (:mod:`reirl_torch.reproduce.control`): the task's feature map,
Hoeffding's thresholds, the plain-torch fit of the ``reirl`` rows and the Lightning pipeline of the rows with
sampling rounds (PPO rounds, a behaviour-cloned sampler).

Example:
    >>> type(feature_map("cartpole")).__name__
    'PolynomialFeatures'
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from reirl_torch import envs
from reirl_torch.data import Trajectories
from reirl_torch.reproduce.control_tasks import HOEFFDING_SOLVER, TASKS, ppo_settings

__all__ = ["feature_map", "hoeffding_thresholds", "fit_reward", "fit_reward_adaptive"]


def feature_map(task: str) -> Any:
    """The task's reward feature map (built from its plain spec, as a YAML recipe would)."""
    from reirl_torch.features.factory import build_feature_map

    return build_feature_map(TASKS[task]["features"])


def hoeffding_thresholds(task: str, demos: Trajectories, samples: Trajectories, delta: float) -> torch.Tensor:
    """``[k]`` eps_i of constraint (3) by Hoeffding's bound (section 4.1) for ``task``'s features.

    n = ``len(demos)``, H = ``demos.horizon``, gamma = the task's ``gamma_counts``, and the per-step
    feature ranges over the valid steps of ``demos`` and ``samples`` (float64).
    """
    from reirl_torch.objectives import hoeffding_epsilon

    cfg = TASKS[task]
    fm = feature_map(task)
    with torch.no_grad():
        lo, hi = zip(demos.feature_range(fm), samples.feature_range(fm))
    fmin = torch.stack(lo).min(0).values.to(torch.float64)
    fmax = torch.stack(hi).max(0).values.to(torch.float64)
    return hoeffding_epsilon(len(demos), delta, cfg["gamma_counts"], demos.horizon, fmin, fmax).to(torch.float64)


def fit_reward(task: str, demos: Trajectories, samples: Trajectories, *,
               hoeffding_delta: float | None = None, settings: dict | None = None,
               regularization: str | None = None, seed: int = 0) -> tuple[Any, dict]:
    """RE-IRL (:func:`reirl_torch.fit.fit_reirl`, Eq. 8 with pi = U) -> ``(LinearReward, info)``.

    ``hoeffding_delta``: the slack eps of constraint (3) from :func:`hoeffding_thresholds` with this
    delta (the dual gets ``- sum_i eps_i |theta_i|``); None: eps = 0. ``settings`` overrides
    ``TASKS[task]`` (``l2``, ``gamma_counts``; sensitivity runs). ``regularization="auto"``: ``l2`` by the
    held-out rule (seeded by ``seed``). ``info`` holds the fit's ``status`` and ``fit_diagnostics``.
    """
    from reirl_torch.features import LinearReward
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives.functional import effective_sample_size

    cfg = {**TASKS[task], **(settings or {})}
    fm = feature_map(task)
    with torch.no_grad():
        per_demo = demos.feature_counts(fm, cfg["gamma_counts"]).to(torch.float64)
        expert = per_demo.mean(0)
        counts = samples.feature_counts(fm, cfg["gamma_counts"]).to(torch.float64)
    log_w = samples.log_importance_weights()
    eps = 0.0 if hoeffding_delta is None else hoeffding_thresholds(task, demos, samples, hoeffding_delta)
    auto = {} if regularization is None else {"regularization": regularization, "expert_trajectory_counts": per_demo,
                                              "seed": seed}
    res = fit_reirl(expert, counts, log_w, eps, l2=cfg["l2"], warn=False,
                    **({} if hoeffding_delta is None else HOEFFDING_SOLVER), **auto)
    logits = counts @ res.theta + (0 if log_w is None else log_w.to(torch.float64))
    info = {"theta": [round(float(t), 4) for t in res.theta], "negative_dual": res.negative_dual,
            "converged": res.converged, "ess_tilted": float(effective_sample_size(logits)),
            "status": res.status, "fit_diagnostics": res.diagnostics.as_dict(), "l2": res.l2}
    if res.selection is not None:
        info["selection"] = res.selection
    if hoeffding_delta is not None:
        from reirl_torch.objectives import theta_zero_is_optimal

        from reirl_torch.fit import optimality_residual

        info.update(solver=dict(HOEFFDING_SOLVER), optimality_residual=optimality_residual(res.theta, expert, counts, log_w, eps, l2=cfg["l2"]))
        info.update(hoeffding_delta=float(hoeffding_delta), epsilon=[round(float(e), 4) for e in eps],
                    num_zero_theta=int((res.theta.abs() < 1e-2).sum()),
                    theta_zero_optimal=theta_zero_is_optimal(expert, counts, log_w, eps))
    return LinearReward(fm, res.theta.to(torch.get_default_dtype())), info


def _bc_actor(task: str, demos: Trajectories, cfg: dict, *, seed: int) -> tuple[Any, dict, dict]:
    """Behavioural cloning on ``demos`` -> (sampling actor writing ``keys.SAMPLING_LOG_PROB``, config, weights)."""
    from reirl_torch.adaptive import _ppo_config_dict, ppo_round_rebuild
    from reirl_torch.baselines.bc import behavioral_cloning
    from reirl_torch.ppo import build_actor_critic

    torch.manual_seed(seed)
    actor, _ = build_actor_critic(envs.make(cfg["env"], batch_size=[1]))
    behavioral_cloning(actor, demos, epochs=cfg["bc_epochs"], seed=seed)
    config = _ppo_config_dict(actor.policy_config)
    weights = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    return ppo_round_rebuild({"config": config, "weights": weights}, None), config, weights


def fit_reward_adaptive(task: str, demos: Trajectories, samples: Trajectories, *, seed: int,
                        rounds: dict, settings: dict | None = None, bc_seed: int = 0) -> tuple[Any, Any, dict]:
    """RE-IRL with several sampling rounds, through the user-facing Lightning pipeline.

    ``REIRLDataModule`` reads the demonstrations and the uniform samples (round 0, the ``reirl`` row's
    own) from files, as a user's would be. Then, by ``rounds`` (a :data:`TASKS` ``"adaptive"`` /
    ``"bc_sampler"`` entry):

    * ``bc_samples > 0``: one round of that many episodes of the behaviour-cloned policy (added with
      ``REIRLDataModule.add_round``);
    * ``rounds > 0``: ``resample_every = 1`` with ``max_rounds = rounds``: after every L-BFGS epoch the
      built-in "ppo" round trainer trains PPO (warm-started from the previous round) on the current
      theta . f for ``round_frames`` frames and collects ``round_samples`` episodes.

    The last epoch fits theta on all rounds, weighted as the mixture ``ln U - ln sum_m (N_m/N) pi_m``
    (U uniform, as in the paper). ``settings`` overrides ``TASKS[task]`` (tests, calibration).

    Returns:
        ``(REIRLModule, REIRLDataModule, info)``.
    """
    import tempfile

    from reirl_torch.lightning import REIRLDataModule, REIRLModule
    from reirl_torch.lightning import fit_reward as lightning_fit
    from reirl_torch.policies import UniformActionPolicy

    cfg = {**TASKS[task], **(settings or {})}
    ad = rounds
    spec = envs.make(cfg["env"], batch_size=[1]).action_spec
    round_kwargs = {**ppo_settings(task, cfg.get("ppo_overrides", {})), "total_frames": int(ad["round_frames"])}
    with tempfile.TemporaryDirectory() as tmp:
        demos.save(Path(tmp) / "demos.pt")
        samples.save(Path(tmp) / "samples.pt")
        dm = REIRLDataModule(
            env=cfg["env"], demos_path=str(Path(tmp) / "demos.pt"), samples_path=str(Path(tmp) / "samples.pt"),
            num_demos=len(demos), num_samples=len(samples), sample_horizon=demos.horizon,
            sampling_policy=UniformActionPolicy(spec, batch_dims=1),  # pi_0 = U: round 0's weights are 1
            num_envs=int(ad["round_samples"]), seed=seed, resample_every=1 if int(ad["rounds"]) else 0,
            resample_size=int(ad["round_samples"]),
            max_rounds=int(ad["rounds"]) + (1 if int(ad.get("bc_samples", 0)) else 0),  # the BC round is one
            round_trainer="ppo", round_kwargs=round_kwargs,
        )
        if int(ad.get("bc_samples", 0)):  # round 1: episodes of the behaviour-cloned policy (0 env steps to train)
            dm.setup("fit")
            actor, config, weights = _bc_actor(task, demos, cfg, seed=bc_seed)
            dm.add_round(actor, int(ad["bc_samples"]), seed=seed + 1, state={
                "trainer": "ppo", "round_seed": seed, "config": config, "weights": weights, "frames": 0, "bc": True})
        module = REIRLModule(env=cfg["env"], features=cfg["features"], gamma=cfg["gamma_counts"], l2=cfg["l2"],
                             optimizer="lbfgs", lbfgs_max_iter=int(ad["lbfgs_max_iter"]))
        lightning_fit(module, dm, max_epochs=int(ad["rounds"]) + 1, seed=seed)
    log_w = dm.mixture_log_weights()
    info = {
        "theta": [round(float(t), 4) for t in module.theta.detach()],
        "negative_dual": module.diagnostics.get("negative_dual"),
        "ess_tilted": module.diagnostics.get("ess"),
        "min_ess_fraction": module.min_ess_fraction,
        "round_sizes": dm.round_sizes(),
        "round_lengths_mean": [round(float(t.mask.sum(-1).double().mean()), 1) for t in dm.sampled],
        "log_weights_finite": bool(torch.isfinite(log_w).all()),
        "status": module.fit_diagnostics.status if module.fit_diagnostics is not None else "ok",
        "fit_diagnostics": None if module.fit_diagnostics is None else module.fit_diagnostics.as_dict(),
        "log_weights_range": [float(log_w.min()), float(log_w.max())],
        "per_epoch": [{"epoch": h["epoch"], "num_samples": h["num_samples"], "ess": round(h["ess"], 3),
                       "negative_dual": round(h["negative_dual"], 3), "feature_gap": round(h["feature_gap"], 4),
                       "theta": [round(t, 4) for t in h["theta"]]} for h in module.history],
    }
    return module, dm, info
