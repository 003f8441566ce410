"""Ablation: which RE-IRL estimator is valid on Hopper-v5's 1000-step horizon (fits only, no PPO).

The question is the estimator of section 4.3 on a long horizon, not policy recovery: every row fits theta on
the same demonstrations and the same background samples and is judged by the project's fit-trust
diagnostics (``reirl_torch.objectives.diagnostics.fit_diagnostics`` through ``fit_reirl``) and by the reward
it learns.

Settings (declared here before any run, with their reason; nothing below was chosen from results):

* **Seeds** 0, 1, 2 (:data:`SEEDS`): three independent draws of the demonstration split and of every sample;
  means and spreads are over them.
* **Demonstrations**: the 20 shipped expert episodes (``reirl_torch/data/hopper_demos.pt``, 1000 steps each);
  per seed 10 (drawn by the seed) give f_hat, the other 10 are held out for the reward evaluation.
* **Background samples** (the mixture of section 4.3 / guided cost learning): 100 episodes of the uniform
  policy on the torque box (U itself; a uniform episode lasts ~22 steps), and 25 episodes for each of three
  noise levels sigma = 0.1, 0.3, 1.0 of the BC actor (``hopper_bc.pt``'s mean action, a TanhNormal with a
  fixed pre-tanh scale sigma): a spread from near-expert (0.1) to near-random (1.0) samplers, cheap to draw.
  The shipped BC actor's own scale (~0.03) is not used as a sampler: its trajectories weigh ~e^-12000
  against U and would carry no mass in any row.
* **U**: the uniform density on the torque box [-1, 1]^3 (ln U = -3 ln 2 per step), as the project's Hopper fit.
* **Weights**: ``ln U(tau) - ln sum_m (N_m/N) pi_m(tau)`` over the components' per-step log-probabilities
  (``reirl_torch.collection.mixture_components``), summed over exactly the steps the counts sum.
* **Features**: degree-1 polynomial features of the entered observation (``("next", "observation")``, 11
  dims, each divided by its std over all 20 demonstrations' states) plus a constant: 12 base features,
  linear in theta, so every fit is convex and its convergence and boundedness certifiable. The absorbing
  rows add the absorbing indicator (:class:`reirl_torch.features.AbsorbingFeatures`): 13.
* **Rows** (:data:`ROWS`): ``pad_g0.99_full`` is the current estimator (zero padding, counts discounted with
  gamma = 0.99, ln w summed over all 1000 steps); ``abs_g0.99_full`` isolates the absorbing state;
  ``abs_g1_full`` adds gamma = 1 (counts and weights sum the same steps alike); ``abs_g1_seg100`` /
  ``abs_g1_seg20`` fit on 100- / 20-step segments (every sample and demonstration cut into T/L segments);
  ``*_demos`` put the 10 f_hat demonstrations among the samples as one more component whose density is
  taken to be the sigma = 0.1 noisy BC actor's (a known proposal; the expert's density is unknown: see
  ``mixture_components`` for the bias).
* **Fits**: ``fit_reirl`` (L-BFGS, float64, residual tolerance 1e-6, at most 5000 iterations), epsilon = 0,
  for l2 in (0, 1): l2 = 0 is the dual itself (bounded only if f_hat is inside the sampled hull; then
  certifiable), l2 = 1 is the project's default prior (always bounded).
* **Reward evaluation** (per-step learned reward r(s) = theta_base . f_base(s) on lived steps; the absorbing
  state's is theta_abs, and 0 for ``pad``, whose dead steps have zero features): mean over held-out expert
  states, over the states of a zero-torque ("standing still") policy (5 episodes), over the uniform policy's
  states (falling); Spearman and Pearson correlation of r with the true reward over the held-out expert states.

Output: ``benchmarks/long_horizon/results.json`` (one record per row, seed and l2; resumable: a rerun skips the
records already there with the same settings) and a summary table printed (``--summary`` prints it only).

``--iterated`` runs iterated RE-IRL with a trust region instead (:data:`ITERATED`), into
``benchmarks/long_horizon/iterated.json``; ``--iterated-control`` its projection-only control
(:data:`ITERATED_CONTROL`, ``iterated_control.json``); ``--iterated-warm`` the warm-started projection and its
control (:data:`ITERATED_WARM`, ``iterated_warm.json``, ``iterated_warm_control.json``).

The frozen-reward PPO rows, the projection steps, GAIL (500k and 1M), the demonstration sweep and its RE-IRL + PPO
cell, the transfer test, the online loops, the argmax and policy-rank probes, the 1M curves and their tables are
further modes (:data:`MODES`); ``--env=<env>`` picks the env and ``--seeds=<s,s>`` runs only these
seeds now (one process per seed may share a results file). An unknown argument is refused before any work.

Run: ``PYTHONPATH=. OMP_NUM_THREADS=1 nice python benchmarks/bench_long_horizon.py [--summary | --iterated | ...]``
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import torch

OUT = Path(__file__).resolve().parent / "long_horizon" / "results.json"
SEEDS = (0, 1, 2)
SETTINGS: dict[str, Any] = {
    "env": "hopper", "horizon": 1000, "num_demos_fit": 10, "uniform_episodes": 100,
    "bc_sigmas": [0.1, 0.3, 1.0], "bc_episodes": 25, "demo_sigma": 0.1, "still_episodes": 5,
    "l2s": [0.0, 1.0], "epsilon": 0.0, "features": "degree-1 polynomial of next observation / demo std + constant",
    "tol": 1e-6, "max_iter": 5000,
}
ROWS: dict[str, dict[str, Any]] = {
    "pad_g0.99_full": {"horizon_handling": "pad", "gamma": 0.99, "segment": None, "demos": False},
    "abs_g0.99_full": {"horizon_handling": "absorbing", "gamma": 0.99, "segment": None, "demos": False},
    "abs_g1_full": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": None, "demos": False},
    "abs_g1_seg100": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 100, "demos": False},
    "abs_g1_seg20": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 20, "demos": False},
    "abs_g1_full_demos": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": None, "demos": True},
    "abs_g1_seg100_demos": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 100, "demos": True},
    "abs_g1_seg20_demos": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 20, "demos": True},
    # added after the table of the rows above had been seen (declared here before their own runs): with U uniform,
    # even the 20-step segments keep a tilted ESS of ~8 of 8750, and the demonstrations get ~0 of the mass (their
    # ln U/pi is ~ -100 nats per segment). These rows take U = the mixture of the known samplers (the project's
    # baseline="sampling" generalized to a mixture: ln w = 0 on every sample, P(tau) ∝ mix(tau) exp(theta . f)),
    # to separate what the weights cost from what the tilt costs. The reward is then relative to the samplers.
    "mixU_pad_g0.99_full": {"horizon_handling": "pad", "gamma": 0.99, "segment": None, "demos": False, "baseline": "mixture"},
    "mixU_abs_g1_full": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": None, "demos": False, "baseline": "mixture"},
    "mixU_abs_g1_seg20": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 20, "demos": False, "baseline": "mixture"},
    "mixU_abs_g1_full_demos": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": None, "demos": True, "baseline": "mixture"},
    "mixU_abs_g1_seg20_demos": {"horizon_handling": "absorbing", "gamma": 1.0, "segment": 20, "demos": True, "baseline": "mixture"},
}


class ZeroActor(torch.nn.Module):
    """Zero torques ("standing still"): a deterministic policy, ln pi = 0 of its action."""

    def __init__(self, action_dim: int = 3) -> None:
        super().__init__()
        self.action_dim = int(action_dim)

    def forward(self, td: Any) -> Any:
        from reirl_torch import keys

        obs = td.get(keys.OBSERVATION)
        td.set(keys.ACTION, torch.zeros(*obs.shape[:-1], self.action_dim))
        td.set(keys.SAMPLING_LOG_PROB, torch.zeros(obs.shape[:-1]))
        return td


HALFCHEETAH_DIR = OUT.parent / "halfcheetah"
ENV_FILES: dict[str, dict[str, Any]] = {
    "hopper": {"demos": "package://reirl_torch/data/hopper_demos.pt", "bc": "package://reirl_torch/data/hopper_bc.pt",
               "obs_dim": 11, "out": OUT},
    "halfcheetah": {"demos": HALFCHEETAH_DIR / "demos.pt", "bc": HALFCHEETAH_DIR / "bc.pt", "obs_dim": 17,
                    "out": OUT.parent / "halfcheetah.json"},
}
"""Per env: its demonstrations, its behaviour-cloned actor (the noisy samplers' mean), the observation size and
the results file. HalfCheetah's expert, demonstrations and BC actor are made by ``--halfcheetah-data``
(:func:`make_halfcheetah_data`); Hopper's are the shipped ones."""
HALFCHEETAH_ROWS = ("mixU_abs_g1_seg20",)
"""The rows run on HalfCheetah (declared after the Hopper table, before any HalfCheetah run): only the row whose
fit was bounded and converged without a prior on every Hopper seed with the largest tilted ESS; HalfCheetah
never terminates, so its absorbing indicator is never on and the row is the plain 20-step segment estimator."""


def _file(path: Any) -> Path:
    from reirl_torch.resources import resolve_path

    return Path(resolve_path(path, "path"))


def env_settings(env: str) -> dict[str, Any]:
    """:data:`SETTINGS` for ``env`` (Hopper's are :data:`SETTINGS` itself, so its results file resumes)."""
    if env not in ENV_FILES:
        raise ValueError(f"unknown env {env!r}; known {tuple(ENV_FILES)}")
    return {**SETTINGS, "env": env}


def demo_split(seed: int, env: str = "hopper") -> tuple[Any, torch.Tensor, torch.Tensor]:
    """The env's demonstrations and the seed's split: ``(demos, fit_index, held_out_index)``."""
    from reirl_torch.data import Trajectories
    from reirl_torch.seeding import derive

    demos = Trajectories.load(_file(ENV_FILES[env]["demos"]))
    perm = torch.randperm(len(demos), generator=torch.Generator().manual_seed(derive(seed, 1)))
    n = SETTINGS["num_demos_fit"]
    return demos, perm[:n].sort().values, perm[n:].sort().values


def seed_data(seed: int, env: str = "hopper") -> dict[str, Any]:
    """Demonstration split, samples of every component (pooled with per-step log-probs), evaluation states."""
    from reirl_torch import envs
    from reirl_torch.collection import collect_episodes, mixture_components
    from reirl_torch.policies import UniformActionPolicy
    from reirl_torch.ppo import SavedPolicy
    from reirl_torch.seeding import derive

    H = SETTINGS["horizon"]
    files = ENV_FILES[env]
    demos, fit_idx, held_idx = demo_split(seed, env)
    env_fn = functools.partial(envs.make, env, batch_size=[25])
    uniform = UniformActionPolicy(env_fn().action_spec, batch_dims=1)
    noisy = [SavedPolicy(str(files["bc"]), s) for s in SETTINGS["bc_sigmas"]]  # the BC actor's mean, pre-tanh scale s
    parts = [collect_episodes(env_fn, uniform, SETTINGS["uniform_episodes"], H, seed=derive(seed, 2))]
    for i, pi in enumerate(noisy):
        parts.append(collect_episodes(env_fn, pi, SETTINGS["bc_episodes"], H, seed=derive(seed, 10 + i)))
    still = collect_episodes(functools.partial(envs.make, env, batch_size=[SETTINGS["still_episodes"]]),
                             ZeroActor(env_fn().action_spec.shape[-1]), SETTINGS["still_episodes"], H, seed=derive(seed, 3))
    demo_pi = SavedPolicy(str(files["bc"]), SETTINGS["demo_sigma"])
    samples, sizes = mixture_components(parts, [uniform, *noisy], uniform)
    fit_demos = demos[fit_idx]
    with_demos, sizes_d = mixture_components([*parts, fit_demos], [uniform, *noisy, demo_pi], uniform)
    return {"fit_demos": fit_demos, "held_demos": demos[held_idx], "samples": samples, "sizes": sizes,
            "samples_with_demos": with_demos, "sizes_with_demos": sizes_d, "still": still, "uniform": parts[0],
            "lengths": {"uniform": float(parts[0].lengths.double().mean()),
                        **{f"bc_sigma{s}": float(p.lengths.double().mean()) for s, p in zip(SETTINGS["bc_sigmas"], parts[1:])},
                        "still": float(still.lengths.double().mean())},
            "demo_fit_index": fit_idx.tolist()}


def base_features(env: str = "hopper") -> Any:
    from reirl_torch import keys
    from reirl_torch.data import Trajectories
    from reirl_torch.features import PolynomialFeatures

    demos = Trajectories.load(_file(ENV_FILES[env]["demos"]))
    std = demos.td.get((keys.NEXT, keys.OBSERVATION))[demos.mask].std(0).clamp(min=1e-6)
    return PolynomialFeatures([(keys.NEXT, keys.OBSERVATION)], [ENV_FILES[env]["obs_dim"]], degree=1,
                              scale=std.tolist(), bias=True)


def _segment_counts(traj: Any, fm: Any, L: int) -> torch.Tensor:
    """Float64 feature counts of ``traj``'s ``L``-step segments, gamma = 1, after completing each episode to the
    horizon with absorbing steps (the ``mixU_abs_g1_seg20`` estimator's counts)."""
    return traj.to_absorbing(SETTINGS["horizon"]).segments(L).feature_counts(fm, 1.0).to(torch.float64)


def _prepare(traj: Any, row: dict) -> Any:
    if row["horizon_handling"] == "absorbing":
        traj = traj.to_absorbing(SETTINGS["horizon"])
    if row["segment"]:
        traj = traj.segments(row["segment"])
    return traj


def fit_row(name: str, row: dict, data: dict, base: Any, l2: float) -> dict:
    from reirl_torch import keys
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl

    fm = AbsorbingFeatures(base) if row["horizon_handling"] == "absorbing" else base
    t0 = time.perf_counter()
    expert = _prepare(data["fit_demos"], row)
    pool, sizes = (data["samples_with_demos"], data["sizes_with_demos"]) if row["demos"] else (data["samples"], data["sizes"])
    samples = _prepare(pool, row)
    with torch.no_grad():
        f_hat = expert.feature_counts(fm, row["gamma"]).to(torch.float64).mean(0)
        F = samples.feature_counts(fm, row["gamma"]).to(torch.float64)
    if row.get("baseline", "uniform") == "uniform":
        log_w = samples.mixture_log_importance_weights(sizes)
    else:  # U = the mixture of the known samplers: ln w = ln mix_known - ln mix_all (0 without the demonstrations)
        from reirl_torch.objectives import mixture_log_importance_weights

        comp, zero = samples.td.get(keys.COMPONENT_LOG_PROBS), torch.zeros(samples.mask.shape)
        known = len(data["sizes"])
        log_w = (mixture_log_importance_weights(zero, comp, sizes, samples.mask, densities=True)
                 - mixture_log_importance_weights(zero, comp[..., :known], sizes[:known], samples.mask, densities=True))
    res = fit_reirl(f_hat, F, log_w, SETTINGS["epsilon"], l2=l2, tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
    d = res.diagnostics
    theta = res.theta
    rec: dict[str, Any] = {"row": name, **row, "l2": l2, "num_samples": int(F.shape[0]), "num_expert": len(expert),
                           "num_features": int(F.shape[1]), "status": res.status, "iterations": res.iterations,
                           **{k: v for k, v in d.as_dict().items() if k != "status"},
                           "log_weight_spread": float(log_w.max() - log_w.min()), "fit_s": round(time.perf_counter() - t0, 2)}
    # where the fitted distribution's mass sits, per component (samples are segmented in component order)
    p = torch.softmax(F @ theta + log_w, 0)
    comp_names = ["uniform", *[f"bc_sigma{s}" for s in SETTINGS["bc_sigmas"]]] + (["demos"] if row["demos"] else [])
    per = len(samples) // sum(sizes)
    bounds = [0]
    for n in sizes:
        bounds.append(bounds[-1] + n * per)
    if bounds[-1] == len(samples):
        rec["mass_per_component"] = {c: float(p[a:b].sum()) for c, a, b in zip(comp_names, bounds, bounds[1:])}
    theta_f = F @ theta
    rec["theta_f_spread"] = float(theta_f.max() - theta_f.min())
    rec["theta_f_std"] = float(theta_f.std())
    if res.status == "unbounded":
        return rec
    rec.update(reward_metrics(theta, base, data, row["horizon_handling"] == "absorbing"))
    return rec


def reward_metrics(theta: torch.Tensor, base: Any, data: dict, absorbing: bool) -> dict:
    """Per-step learned reward theta_base . f_base(s') of lived steps on held-out expert / still / falling
    states, the absorbing state's theta_abs (0 for padding), and the correlations with the true reward."""
    from scipy import stats

    from reirl_torch import keys

    k = base.num_features
    theta_base = theta[:k]
    r_abs = float(theta[k]) if absorbing else 0.0

    def rewards(traj: Any) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            f = base(traj.td).to(torch.float64)
        live = traj.lived
        return f[live] @ theta_base, traj.td.get((keys.NEXT, keys.REWARD)).reshape(*live.shape)[live].to(torch.float64)

    r_exp, true_exp = rewards(data["held_demos"])
    r_still, _ = rewards(data["still"])
    r_fall, _ = rewards(data["uniform"])
    return {
        "theta": theta.tolist(), "reward_absorbing": r_abs,
        "reward_expert": float(r_exp.mean()), "reward_still": float(r_still.mean()), "reward_falling": float(r_fall.mean()),
        "reward_expert_std": float(r_exp.std()),
        "spearman_expert": float(stats.spearmanr(r_exp.numpy(), true_exp.numpy())[0]),
        "pearson_expert": float(stats.pearsonr(r_exp.numpy(), true_exp.numpy())[0]),
    }


def _load(env: str = "hopper") -> dict:
    """The results so far: records of rows whose definition (and the shared settings) are unchanged are kept."""
    out, settings = ENV_FILES[env]["out"], env_settings(env)
    if out.is_file():
        obj = json.loads(out.read_text())
        if obj.get("settings") == settings:
            old = obj.get("rows", {})
            obj["records"] = [r for r in obj["records"] if old.get(r["row"]) == ROWS.get(r["row"])]
            obj["rows"] = ROWS
            return obj
        print("[long_horizon] settings changed: starting a new results file", flush=True)
    return {"settings": settings, "rows": ROWS, "seeds": list(SEEDS), "records": [], "data": {}}


def run(env: str = "hopper") -> dict:
    torch.set_num_threads(1)
    obj = _load(env)
    out = ENV_FILES[env]["out"]
    rows = list(ROWS) if env == "hopper" else list(HALFCHEETAH_ROWS)
    done = {(r["row"], r["seed"], r["l2"]) for r in obj["records"]}
    base = base_features(env)
    for seed in SEEDS:
        todo = [(n, l2) for n in rows for l2 in SETTINGS["l2s"] if (n, seed, l2) not in done]
        if not todo:
            continue
        t0 = time.perf_counter()
        data = seed_data(seed, env)
        obj["data"][str(seed)] = {"lengths": data["lengths"], "demo_fit_index": data["demo_fit_index"],
                                  "collect_s": round(time.perf_counter() - t0, 1)}
        print(f"[long_horizon] seed {seed}: data in {time.perf_counter() - t0:.1f} s, mean lengths {data['lengths']}", flush=True)
        for name, l2 in todo:
            rec = {"seed": seed, **fit_row(name, ROWS[name], data, base, l2)}
            obj["records"].append(rec)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(obj, indent=1))
            print(f"[long_horizon] {env} seed {seed} {name} l2={l2}: {rec['status']} ESS {rec['tilted_ess']:.2f} "
                  f"residual {rec['optimality_residual']:.2g} theta.f spread {rec['theta_f_spread']:.3g} "
                  f"({rec['fit_s']} s)", flush=True)
    return obj


ITERATED_OUT = OUT.parent / "iterated.json"
ITERATED: dict[str, Any] = {
    "steps": 4, "max_kl": 1.0, "segment": 20, "gamma": 1.0, "l2": 1.0, "episodes": 50, "bc_epochs": 30, "bc_lr": 1e-3,
}
"""Iterated RE-IRL with a trust region (declared before its runs, after the ablation table): step k fits theta on
pi_k's own 20-step segments with Q = pi_k (ln w = 0; one sampler, so the segments' start states are Q's own and the
segment estimator is exact), takes the l2 = 1 fit as the direction (always bounded: a later sampler need not
surround f_hat) scaled back to KL(P_k || pi_k) <= 1 nat (``trust_region_scale``), accumulates theta = sum_k theta_k,
and projects P_k onto the policies (the M-projection, by behaviour cloning a fresh TanhNormal actor for 30 epochs on
the lived steps of N segments resampled from P_k) to get pi_{k+1}; 50 episodes of pi_{k+1} are its samples. Step 0's
sampler is the ablation's mixture (Q_0 = the mixture, as the mixU rows). 4 steps, seeds 0-2."""


ITERATED_CONTROL_OUT = OUT.parent / "iterated_control.json"
ITERATED_CONTROL: dict[str, Any] = {**ITERATED, "max_kl": 0.0}
"""The projection-only control of :data:`ITERATED` (declared after its runs, before this one's): the same loop with
a trust region of 0 nats, so theta_k = 0 and every pi_{k+1} is behaviour-cloned from segments resampled uniformly
from pi_k's. Whatever the sampler loses here is lost by the projection step, not by the learned reward."""


ITERATED_WARM_OUT = OUT.parent / "iterated_warm.json"
ITERATED_WARM: dict[str, Any] = {**ITERATED, "warm_start": True}
ITERATED_WARM_CONTROL_OUT = OUT.parent / "iterated_warm_control.json"
ITERATED_WARM_CONTROL: dict[str, Any] = {**ITERATED_WARM, "max_kl": 0.0}
"""A variant declared after :data:`ITERATED` and its control had been seen, before its own runs: the control showed
that cloning a fresh actor loses most of a sampler's competence at every step, so here the projection starts from
the previous sampler's actor (step 0: the shipped BC actor ``hopper_bc.pt``) and keeps its input standardization;
everything else is :data:`ITERATED`. Its own 0-nat control is :data:`ITERATED_WARM_CONTROL`."""


def run_iterated(settings: dict | None = None, out: Path | None = None) -> dict:
    """Iterated RE-IRL (:data:`ITERATED`, or ``settings``), seeds :data:`SEEDS`; writes ``long_horizon/iterated.json``
    (or ``out``)."""
    import functools as ft

    from reirl_torch import envs, keys
    from reirl_torch.baselines.bc import behavioral_cloning
    from reirl_torch.collection import collect_episodes
    from reirl_torch.data import Trajectories
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import effective_sample_size, tilt_kl, trust_region_scale
    from reirl_torch.ppo import build_actor_critic
    from reirl_torch.seeding import derive

    torch.set_num_threads(1)
    cfg, out = settings or ITERATED, out or ITERATED_OUT
    obj = json.loads(out.read_text()) if out.is_file() else {}
    if obj.get("settings") != cfg or obj.get("ablation_settings") != SETTINGS:
        obj = {"settings": cfg, "ablation_settings": SETTINGS, "records": []}
    done = {r["seed"] for r in obj["records"]}
    base = base_features()
    fm = AbsorbingFeatures(base)
    L, H, gamma = cfg["segment"], SETTINGS["horizon"], cfg["gamma"]
    for seed in SEEDS:
        if seed in done:
            continue
        t0 = time.perf_counter()
        data = seed_data(seed)
        with torch.no_grad():
            f_hat = data["fit_demos"].to_absorbing(H).segments(L).feature_counts(fm, gamma).to(torch.float64).mean(0)
        samples = data["samples"].to_absorbing(H).segments(L)  # Q_0 = the samplers' mixture: ln w = 0
        theta = torch.zeros(fm.num_features, dtype=torch.float64)
        steps = []
        env_fn = ft.partial(envs.make, SETTINGS["env"], batch_size=[25])
        actor: Any = None  # the previous step's sampler (warm start)
        for k in range(cfg["steps"]):
            with torch.no_grad():
                F = samples.feature_counts(fm, gamma).to(torch.float64)
            res = fit_reirl(f_hat, F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
            alpha = trust_region_scale(res.theta, F, max_kl=cfg["max_kl"])
            theta_k = alpha * res.theta
            theta = theta + theta_k
            logp = torch.log_softmax(F @ theta_k, 0)
            unit = float((F - f_hat).abs().max())
            step = {"k": k, "status": res.status, "alpha": alpha, "kl": float(tilt_kl(theta_k, F)),
                    "ess": float(effective_sample_size(F @ theta_k)), "num_segments": len(samples),
                    "feature_gap_sampler": float((F.mean(0) - f_hat).abs().max()) / unit,
                    "feature_gap_tilted": float((logp.exp() @ F - f_hat).abs().max()) / unit,
                    "theta_k_norm": float(theta_k.norm())}
            # M-projection of P_k onto the policies: behaviour cloning on segments resampled from P_k
            g = torch.Generator().manual_seed(derive(seed, 100 + k))
            pick = torch.multinomial(logp.exp(), len(samples), replacement=True, generator=g)
            chosen = samples[pick]
            live = chosen.lived
            if live.sum() == 0:
                step["stopped"] = "the resampled segments are all absorbing: no action to clone"
                steps.append(step)
                break
            td = chosen.td.exclude(keys.ABSORBING)
            td.set(keys.MASK, live)
            keep = live.any(-1)
            bc_data = Trajectories(td[keep], validate=False)
            torch.manual_seed(derive(seed, 200 + k))
            if cfg.get("warm_start"):  # from the previous sampler's actor (step 0: the shipped BC actor)
                import copy

                from reirl_torch.ppo import load_policy
                from reirl_torch.reproduce.control import DATA

                actor = copy.deepcopy(actor) if k else load_policy(DATA / "hopper_bc.pt", log_prob_key=keys.SAMPLING_LOG_PROB)[0]
            else:
                actor, _ = build_actor_critic(envs.make(SETTINGS["env"], batch_size=[1]), log_prob_key=keys.SAMPLING_LOG_PROB)
            behavioral_cloning(actor, bc_data, epochs=cfg["bc_epochs"], lr=cfg["bc_lr"], seed=derive(seed, 300 + k),
                               set_input_stats=not cfg.get("warm_start"))
            episodes = collect_episodes(env_fn, actor, cfg["episodes"], H, seed=derive(seed, 400 + k))
            step["next_sampler_length"] = float(episodes.lengths.double().mean())
            step["next_sampler_return"] = float((episodes.td.get((keys.NEXT, keys.REWARD)).reshape(episodes.mask.shape)
                                                 * episodes.mask).sum(-1).double().mean())
            step.update({f"total_{m}": v for m, v in reward_metrics(theta, base, data, True).items() if m != "theta"})
            steps.append(step)
            print(f"[iterated] seed {seed} step {k}: alpha {alpha:.3g} KL {step['kl']:.3f} ESS {step['ess']:.0f}/{len(samples)} "
                  f"gap {step['feature_gap_sampler']:.3f} -> tilted {step['feature_gap_tilted']:.3f}; next sampler length "
                  f"{step['next_sampler_length']:.0f}, return {step['next_sampler_return']:.0f}", flush=True)
            samples = episodes.to_absorbing(H).segments(L)  # Q_{k+1} = pi_{k+1}: ln w = 0
        rec = {"seed": seed, "steps": steps, "theta": theta.tolist(), **reward_metrics(theta, base, data, True),
               "wall_s": round(time.perf_counter() - t0, 1)}
        obj["records"].append(rec)
        out.write_text(json.dumps(obj, indent=1))
    return obj


HALFCHEETAH_DATA: dict[str, Any] = {
    "expert": "benchmarks/ppo_mujoco/1m_halfcheetah/policies/halfcheetah_normalized_0.pt",
    "num_demos": 20, "demo_seed": 99, "bc_epochs": 200, "bc_seed": 0, "eval_episodes": 100, "eval_seed": 123_457,
}
"""HalfCheetah's expert and demonstrations (declared before they were made): the expert is PPO on the true reward,
1M frames, the ``normalized`` variant, seed 0: the record ``halfcheetah/normalized/0`` of
``benchmarks/bench_ppo_mujoco.py --frames 1000000`` (its saved final actor); 20 deterministic episodes of it are the
demonstrations (as ``recipes/<task>/make_demos.py`` makes Hopper's) and their behaviour clone (200 epochs, seed 0, as
``hopper_bc.pt``) is the noisy samplers' mean."""


def make_halfcheetah_data() -> dict:
    """Write ``long_horizon/halfcheetah/{expert.pt, demos.pt, bc.pt, info.json}`` from :data:`HALFCHEETAH_DATA`."""
    import shutil

    from reirl_torch import envs
    from reirl_torch.baselines.bc import behavioral_cloning
    from reirl_torch.ppo import build_actor_critic, evaluate_policy, load_policy, random_policy_return, save_policy
    from reirl_torch.reproduce.control import collect, trajectory_returns

    cfg = HALFCHEETAH_DATA
    src = Path(__file__).resolve().parent.parent / cfg["expert"]
    if not src.is_file():
        raise FileNotFoundError(f"{src} is missing: run `PYTHONPATH=. python benchmarks/bench_ppo_mujoco.py --envs "
                                "halfcheetah --variants normalized --frames 1000000 --seeds 1 --out "
                                "benchmarks/ppo_mujoco/1m_halfcheetah` first.")
    torch.set_num_threads(1)
    HALFCHEETAH_DIR.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, HALFCHEETAH_DIR / "expert.pt")
    expert, _ = load_policy(HALFCHEETAH_DIR / "expert.pt")
    ev_env = envs.make("halfcheetah", batch_size=[cfg["eval_episodes"]], seed=cfg["eval_seed"])
    expert_eval = evaluate_policy(ev_env, expert, cfg["eval_episodes"], seed=cfg["eval_seed"])
    random_eval = random_policy_return(ev_env, cfg["eval_episodes"], seed=cfg["eval_seed"])
    demos = collect("halfcheetah", expert, cfg["num_demos"], seed=cfg["demo_seed"])
    demos.save(HALFCHEETAH_DIR / "demos.pt")
    torch.manual_seed(cfg["bc_seed"])
    bc, _ = build_actor_critic(envs.make("halfcheetah", batch_size=[1]))
    nll = behavioral_cloning(bc, demos, epochs=cfg["bc_epochs"], seed=cfg["bc_seed"])
    bc_eval = evaluate_policy(ev_env, bc, cfg["eval_episodes"], seed=cfg["eval_seed"])
    info = {**cfg, "expert_return_100": [expert_eval["mean"], expert_eval["std"]],
            "random_return_100": [random_eval["mean"], random_eval["std"]],
            "bc_return_100": [bc_eval["mean"], bc_eval["std"]], "bc_final_nll": float(nll[-1]),
            "demo_returns": [round(float(r), 3) for r in trajectory_returns(demos)]}
    save_policy(HALFCHEETAH_DIR / "bc.pt", bc, extra={k: v for k, v in info.items() if k != "demo_returns"})
    (HALFCHEETAH_DIR / "info.json").write_text(json.dumps(info, indent=1))
    return info


RECOVER: dict[str, Any] = {"row": "mixU_abs_g1_seg20", "l2": 0.0, "frames": 500_000, "ppo_variant": "normalized",
                           "eval_episodes": 10}
"""Frozen-reward PPO from scratch (a ``reirl_frozen`` row: the final learned reward trains a fresh PPO; declared after the
ablation table and before any PPO run on a learned reward): per env and seed, the theta of the row
:data:`RECOVER` names (``mixU_abs_g1_seg20`` at l2 = 0: bounded and converged without a prior on every Hopper seed,
the largest tilted ESS) trains a fresh PPO for 500k env steps with exactly the settings, seeds and evaluation episodes
of ``bench_ppo_mujoco.py``'s ``normalized`` variant on the true reward, so the two rows differ only in the reward; the
true-reward row is read off its 1M-step curve at the same number of frames (its evaluation at 501,760 frames). 500k,
not 1M: a budget cut (6 runs of 1M do not fit beside the 1M true-reward runs on 2 cores), declared before any run.
The PPO reward of a lived step is ``theta_base . f(s') - theta_abs``: the learned reward relative to the absorbing
state, which the env's termination gives 0 from then on (on HalfCheetah, which never terminates, a constant shift)."""


def _reference_returns(env: str, seed: int, episodes: int, expert_of: str | None = None) -> dict[str, float]:
    """The expert's and the uniform policy's mean true return on ``bench_ppo_mujoco``'s evaluation episodes of ``seed``
    in env ``env``; the expert is ``expert_of``'s (default: ``env``'s own; another for a transfer test)."""
    from reirl_torch import envs
    from reirl_torch.ppo import evaluate_policy, load_policy, random_policy_return

    ev_seed = seed + 10_000
    expert_path = (_file("package://reirl_torch/data/hopper_expert.pt") if (expert_of or env) == "hopper"
                   else HALFCHEETAH_DIR / "expert.pt")
    expert, _ = load_policy(expert_path)
    ev_env = envs.make(env, batch_size=[episodes], seed=ev_seed)
    return {"expert": evaluate_policy(ev_env, expert, episodes, seed=ev_seed)["mean"],
            "random": random_policy_return(ev_env, episodes, seed=ev_seed)["mean"]}


def _normalized(ret: float, ref: dict[str, float]) -> float:
    """A true return as a share of the expert's: 0 = the uniform policy, 1 = the expert (``ref`` of :func:`_reference_returns`)."""
    return (ret - ref["random"]) / (ref["expert"] - ref["random"])


def ppo_reward(theta: torch.Tensor, base: Any) -> Any:
    """The PPO reward of a lived step, ``theta_base . f(s') - theta_abs`` (:data:`RECOVER`), as a ``LinearReward`` on the
    base map: what ``LinearReward(AbsorbingFeatures(base), theta)`` pays on a live step, without reading an absorbing
    flag that a live env step does not carry."""
    from reirl_torch.features import LinearReward

    k = base.num_features
    if base.feature_names[0] != "1":
        raise ValueError(f"the base features' first entry must be the constant, got {base.feature_names[0]!r}")
    theta = torch.as_tensor(theta, dtype=torch.float64)
    theta_ppo = theta[:k].clone()
    if theta.numel() == k + 1:  # the absorbing indicator's weight: relative to dying
        theta_ppo[0] -= theta[k]
    return LinearReward(base, theta_ppo.to(torch.get_default_dtype()))


RECOVER_PRIOR: dict[str, Any] = {**RECOVER, "l2": 1.0}
"""The ``reirl_frozen`` row again, from the l2 = 1 fit of the same row (declared after the l2 = 0 runs had been seen,
before its own). The reason is a property of the l2 = 0 fit, not its PPO result: on Hopper its optimum is not
attained. f_hat lies on the boundary of the sampled hull (every expert segment lives: its constant count is the
sampled maximum, 20, and its absorbing count the minimum, 0; the relative-interior LP of ``fit_diagnostics`` gives
t* = 0), so the dual's supremum is approached only as theta_1 - theta_abs -> infinity, and its 16.9 nats per step of
survival are where L-BFGS met the 1e-6 tolerance, not a quantity of the data. l2 = 1 is the project's default prior,
the smallest change in the ablation that makes the maximizer finite; its fits were in the ablation before any PPO
run. The final actors are saved (``long_horizon/policies/``)."""


def _by_seed(record: dict) -> int:
    """The grid key of a per-seed mode's record."""
    return record["seed"]


def _final_normalized(records: list[dict]) -> dict:
    """The summary a PPO mode writes with its records: the normalized final returns, in record order."""
    return {"final_normalized": [r.get("final_normalized") for r in records]}


def _run_shared(keys: list, one: Any, out: Path, *, summarize: Any, header: dict, key_of: Any = _by_seed,
                on_record: Any = None) -> list[dict]:
    """``harness.run_grid`` of ``keys`` into ``out`` as every mode runs it: resuming only the records of seeds
    :data:`SEEDS`, and writing through ``harness.shared_writer``, so one process per seed may share ``out`` (each
    write keeps the records the other processes wrote). ``key_of`` defaults to the record's seed."""
    from reirl_torch.reproduce import harness

    return harness.run_grid(
        keys, one, out, key_of=key_of, summarize=summarize, header=header, on_record=on_record,
        records=[r for r in harness.finished_records(out, **header) if r["seed"] in SEEDS],
        write=harness.shared_writer(out, key_of=key_of, summarize=summarize, **header),
    )


def _fresh_ppo(env: str, seed: int, theta: Any, base: Any, cfg: dict, policy_dir: Path) -> dict:
    """A fresh PPO from scratch on the frozen reward ``theta`` (:func:`ppo_reward`) with ``bench_ppo_mujoco``'s
    ``cfg["ppo_variant"]`` for ``cfg["frames"]``, its actor saved in ``policy_dir``: the run's record plus the
    seed's references and the normalized final return and curve."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_ppo_mujoco

    run = bench_ppo_mujoco.run_one(env, cfg["ppo_variant"], seed, cfg["frames"], policy_dir,
                                   reward=ppo_reward(torch.as_tensor(theta), base))
    ref = _reference_returns(env, seed, cfg["eval_episodes"])
    return {**run, "reference": ref, "final_normalized": _normalized(run["final"], ref),
            "curve_normalized": [_normalized(c["return"], ref) for c in run["curve"]]}


RECOVER_PRIOR_1M: dict[str, Any] = {**RECOVER_PRIOR, "frames": 1_000_000}
""":data:`RECOVER_PRIOR` again with the issue's full budget, 1M env steps (declared before its runs, after the 500k
rows were seen; the reason is the protocol's "curves up to 1M env steps", not their values). Same fits, PPO, seeds and
evaluation; PPO's evaluation every 100k frames then falls on the true-reward validation's own points, so the two
curves compare point by point. Into ``recover_<env>_l2_1_1m.json``, actors in ``policies/recover_l2_1_1m``."""


def _recover_tag(cfg: dict) -> str:
    """The file/actor-directory suffix of a :func:`run_recover` setting: ``""`` for :data:`RECOVER`, ``"_l2_1"`` for
    :data:`RECOVER_PRIOR`, ``"_l2_1_1m"`` for :data:`RECOVER_PRIOR_1M` (another budget than 500k adds its size)."""
    tag = "" if cfg["l2"] == RECOVER["l2"] else f"_l2_{cfg['l2']:g}"
    return tag if cfg["frames"] == RECOVER["frames"] else f"{tag}_{cfg['frames'] // 1000}k".replace("_1000k", "_1m")


def run_recover(env: str = "hopper", cfg: dict | None = None) -> list[dict]:
    """:data:`RECOVER` (or ``cfg``, e.g. :data:`RECOVER_PRIOR`) for ``env`` and seeds :data:`SEEDS`, into
    ``long_horizon/recover_<env>.json`` (``recover_<env>_l2_<l2>.json`` for another l2; resumable)."""
    cfg = cfg or RECOVER

    fits = json.loads(ENV_FILES[env]["out"].read_text())["records"]
    base = base_features(env)
    torch.set_num_threads(1)

    def one(seed: int) -> dict:
        fit = next((r for r in fits if r["row"] == cfg["row"] and r["l2"] == cfg["l2"] and r["seed"] == seed), None)
        if fit is None or fit["status"] != "ok" or not fit.get("converged", False):
            return {"env": env, "seed": seed, "status": "no fit" if fit is None else f"failed fit ({fit['status']})"}
        policy_dir = OUT.parent / "policies" / (f"recover_l2_{cfg['l2']:g}" + _recover_tag(cfg).removeprefix(f"_l2_{cfg['l2']:g}"))
        return {**_fresh_ppo(env, seed, fit["theta"], base, cfg, policy_dir), "status": "ok", "row": cfg["row"], "l2": cfg["l2"]}

    out = OUT.parent / f"recover_{env}{_recover_tag(cfg)}.json"
    header = {"recover": cfg, "settings": env_settings(env)}
    return _run_shared(
        list(SEEDS), one, out,
        summarize=_final_normalized,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] recover {env} seed {k}: {r.get('final', r['status'])}", flush=True),
    )


ITERATED_PPO: dict[str, Any] = {"row": "mixU_abs_g1_seg20", "l2": 1.0, "start": "recover_l2_1", "episodes": 25,
                                "frames": 500_000, "ppo_variant": "normalized", "eval_episodes": 10}
"""One more step of iterated RE-IRL with an RL projection (guided cost learning's loop; declared before any result of
:data:`RECOVER_PRIOR`'s PPO runs was seen). The projection of step 0 is :data:`RECOVER_PRIOR`'s PPO run: pi_1 = its
final actor (``policies/recover_l2_1``), trained from scratch on the l2 = 1 reward theta_1. Step 1 draws 25 episodes of
pi_1 (its own stochastic policy), adds their 20-step segments to the background samples as one more component of U
(U = the mixture of every sampler so far, so ln w = 0 on every segment, as in the ``mixU`` rows), and refits theta on
all of them with the same f_hat, l2 = 1 and tolerance. A sampler that stands on the learned reward puts long-lived,
slow segments among the samples, which the first fit never saw; the refit must tell them from the expert's by
something other than survival. theta_2 then trains a fresh PPO from scratch for 500k env steps with the frozen-reward
row's PPO, seeds and evaluation (a ``reirl_frozen`` row of the second reward); its final actors are saved
(``policies/iterated_ppo``)."""


def run_iterated_ppo(env: str = "hopper") -> list[dict]:
    """:data:`ITERATED_PPO` for ``env`` and seeds :data:`SEEDS`, into ``long_horizon/iterated_ppo_<env>.json`` (resumable)."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import effective_sample_size
    from reirl_torch.ppo import load_policy
    from reirl_torch.seeding import derive

    torch.set_num_threads(1)
    cfg, row = ITERATED_PPO, ROWS[ITERATED_PPO["row"]]
    H, L = SETTINGS["horizon"], row["segment"]
    base = base_features(env)
    fm = AbsorbingFeatures(base)

    def one(seed: int) -> dict:
        t0 = time.perf_counter()
        data = seed_data(seed, env)
        with torch.no_grad():
            f_hat = _segment_counts(data["fit_demos"], fm, L).mean(0)
            F0 = _segment_counts(data["samples"], fm, L)
        actor, _ = load_policy(OUT.parent / "policies" / cfg["start"] / f"{env}_{cfg['ppo_variant']}_{seed}.pt",
                               log_prob_key=keys.SAMPLING_LOG_PROB)
        env_fn = functools.partial(envs.make, env, batch_size=[25])
        pi1 = collect_episodes(env_fn, actor, cfg["episodes"], H, seed=derive(seed, 500))
        with torch.no_grad():
            F1 = _segment_counts(pi1, fm, L)
            r_pi1 = base(pi1.td).to(torch.float64)[pi1.lived]
        F = torch.cat([F0, F1])
        res = fit_reirl(f_hat, F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
        p = torch.softmax(F @ res.theta, 0)
        rec: dict[str, Any] = {
            "env": env, "seed": seed, "row": cfg["row"], "l2": cfg["l2"], "status": res.status,
            **{f"fit_{k}": v for k, v in res.diagnostics.as_dict().items()}, "iterations": res.iterations,
            "num_samples": int(F.shape[0]), "num_sampler1": int(F1.shape[0]), "mass_sampler1": float(p[F0.shape[0]:].sum()),
            "share_sampler1": F1.shape[0] / F.shape[0], "tilted_ess": float(effective_sample_size(F @ res.theta)),
            "theta_f_spread": float((F @ res.theta).max() - (F @ res.theta).min()),
            "sampler1_length": float(pi1.lengths.double().mean()),
            "sampler1_return": float((pi1.td.get((keys.NEXT, keys.REWARD)).reshape(pi1.mask.shape) * pi1.mask).sum(-1).double().mean()),
            **reward_metrics(res.theta, base, data, True),
        }
        rec["reward_sampler1"] = float((r_pi1 @ res.theta[: base.num_features]).mean())
        rec["fit_wall_s"] = round(time.perf_counter() - t0, 1)
        if res.status != "ok":
            return rec
        run = _fresh_ppo(env, seed, res.theta, base, cfg, OUT.parent / "policies" / "iterated_ppo")
        rec.update({k: v for k, v in run.items() if k not in ("env", "seed")})
        return rec

    return _run_shared(
        list(SEEDS), one, OUT.parent / f"iterated_ppo_{env}.json",
        summarize=_final_normalized,
        header={"iterated_ppo": cfg, "settings": env_settings(env)},
        on_record=lambda k, r: print(f"[long_horizon] iterated_ppo {env} seed {k}: {r.get('final', r['status'])}", flush=True),
    )


ITERATED_PPO_STEPS: dict[str, Any] = {**ITERATED_PPO, "steps": [2, 3], "env": "hopper"}
"""Two more PPO projection steps of :data:`ITERATED_PPO`, on Hopper (declared before any of their runs, after
:data:`ITERATED_PPO`'s results were seen: they are the reason). Step 1's fresh PPO on theta_2 stands (0.27 on every
seed): the refit had demoted pi_1's own standing states, but other upright postures (zero torque's among them) still
paid nearly the expert's level, and PPO from scratch found one. The iteration's own answer is to go on, so step k
(k = 2, 3) does exactly what step 1 did, with one more sampler each time:

* sampler pi_k = step k-1's fresh PPO actor on theta_k (pi_1 = ``policies/recover_l2_1``, pi_2 =
  ``policies/iterated_ppo``, pi_3 = ``policies/iterated_ppo_2``); 25 episodes of every pi_j (j <= k), pi_j's drawn with
  seed ``derive(seed, 500 + j - 1)`` (so pi_1's are step 1's episodes, checked against its record);
* U = the mixture of every sampler so far (ln w = 0 on every segment), the same f_hat, l2 = 1 and tolerance; the
  refit gives theta_{k+1};
* theta_{k+1} trains a fresh PPO from scratch for 500k env steps with the frozen-reward row's PPO, seeds and
  evaluation (a ``reirl_frozen`` row of the (k+1)-th reward); its final actor is saved
  (``policies/iterated_ppo_<k>``) and is step k+1's sampler.

Declared for Hopper: it is where the target is missed and where the reason for more steps was stated. HalfCheetah
gets one more step by :data:`ITERATED_PPO_STEPS_HALFCHEETAH`, declared later (before any step-2 result on either env).
A record is one (seed, step); a step whose fit fails, or whose sampler was never trained, is recorded as such and ends
that seed's chain."""


ITERATED_PPO_STEPS_HALFCHEETAH: dict[str, Any] = {**ITERATED_PPO, "steps": [2], "env": "halfcheetah"}
""":data:`ITERATED_PPO_STEPS`'s step 2 on HalfCheetah (declared while the Hopper steps ran, before any of their
results). There step 1's sampler pi_1 outran the expert, the refit demoted its faster states, and the fresh PPO on
theta_2 fell to 0.62 +- 0.17: below the expert. Step 2 asks whether the iteration turns back: pi_2 (that slower
actor, ``policies/iterated_ppo``) joins the samples, and theta_3 trains a fresh PPO as before. One step, not two:
the compute left beside the other runs."""


def run_iterated_ppo_steps(env: str = "hopper") -> list[dict]:
    """:data:`ITERATED_PPO_STEPS` (:data:`ITERATED_PPO_STEPS_HALFCHEETAH` for ``env="halfcheetah"``) for seeds
    :data:`SEEDS`, into ``long_horizon/iterated_ppo_steps_<env>.json``
    (resumable; one process per seed may share the file)."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import effective_sample_size
    from reirl_torch.ppo import load_policy
    from reirl_torch.seeding import derive

    declared = {c["env"]: c for c in (ITERATED_PPO_STEPS, ITERATED_PPO_STEPS_HALFCHEETAH)}
    if env not in declared:
        raise ValueError(f"the PPO projection steps were declared for envs {sorted(declared)}, got {env!r}")
    cfg = declared[env]
    row = ROWS[cfg["row"]]
    torch.set_num_threads(1)
    H, L = SETTINGS["horizon"], row["segment"]
    base = base_features(env)
    fm = AbsorbingFeatures(base)
    pol = OUT.parent / "policies"
    actor_dir = {1: pol / cfg["start"], 2: pol / "iterated_ppo", **{k + 1: pol / f"iterated_ppo_{k}" for k in cfg["steps"]}}
    out = OUT.parent / f"iterated_ppo_steps_{env}.json"
    step1 = {r["seed"]: r for r in json.loads((OUT.parent / f"iterated_ppo_{env}.json").read_text())["records"]}
    env_fn = functools.partial(envs.make, env, batch_size=[cfg["episodes"]])

    def sampler(seed: int, j: int) -> dict:
        path = actor_dir[j] / f"{env}_{cfg['ppo_variant']}_{seed}.pt"
        actor, _ = load_policy(path, log_prob_key=keys.SAMPLING_LOG_PROB)
        tr = collect_episodes(env_fn, actor, cfg["episodes"], H, seed=derive(seed, 500 + j - 1))
        with torch.no_grad():
            F = _segment_counts(tr, fm, L)
            r = base(tr.td).to(torch.float64)[tr.lived]
        ret = float((tr.td.get((keys.NEXT, keys.REWARD)).reshape(tr.mask.shape) * tr.mask).sum(-1).double().mean())
        return {"F": F, "states": r, "length": float(tr.lengths.double().mean()), "return": ret}

    def one(key: tuple[int, int]) -> dict:
        seed, k = key
        t0 = time.perf_counter()
        rec: dict[str, Any] = {"env": env, "seed": seed, "step": k, "row": cfg["row"], "l2": cfg["l2"]}
        missing = [j for j in range(1, k + 1) if not (actor_dir[j] / f"{env}_{cfg['ppo_variant']}_{seed}.pt").is_file()]
        if missing:
            return {**rec, "status": f"no sampler (pi_{missing[0]} was never trained)"}
        data = seed_data(seed, env)
        with torch.no_grad():
            f_hat = _segment_counts(data["fit_demos"], fm, L).mean(0)
            F0 = _segment_counts(data["samples"], fm, L)
        samplers = [sampler(seed, j) for j in range(1, k + 1)]
        if seed in step1 and abs(samplers[0]["return"] - step1[seed]["sampler1_return"]) > 1e-3 * max(1.0, abs(step1[seed]["sampler1_return"])):
            raise RuntimeError(f"seed {seed}: pi_1's episodes return {samplers[0]['return']:.3f}, step 1's record "
                               f"{step1[seed]['sampler1_return']:.3f}: not the same samples")
        F = torch.cat([F0] + [s["F"] for s in samplers])
        res = fit_reirl(f_hat, F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
        p = torch.softmax(F @ res.theta, 0)
        theta_base = res.theta[: base.num_features]
        bounds = torch.tensor([0] + [s["F"].shape[0] for s in [{"F": F0}] + samplers]).cumsum(0)
        rec.update({
            "status": res.status, **{f"fit_{a}": v for a, v in res.diagnostics.as_dict().items()},
            "iterations": res.iterations, "num_samples": int(F.shape[0]),
            "tilted_ess": float(effective_sample_size(F @ res.theta)),
            "theta_f_spread": float((F @ res.theta).max() - (F @ res.theta).min()),
            "samplers": [{"j": j + 1, "length": s["length"], "return": s["return"], "num_segments": int(s["F"].shape[0]),
                          "share": s["F"].shape[0] / F.shape[0], "mass": float(p[bounds[j + 1]:bounds[j + 2]].sum()),
                          "reward": float((s["states"] @ theta_base).mean())} for j, s in enumerate(samplers)],
            **reward_metrics(res.theta, base, data, True),
        })
        rec["fit_wall_s"] = round(time.perf_counter() - t0, 1)
        if res.status != "ok":
            return rec
        run = _fresh_ppo(env, seed, res.theta, base, cfg, actor_dir[k + 1])
        rec.update({a: v for a, v in run.items() if a not in ("env", "seed")})
        return rec

    return _run_steps("iterated_ppo_steps", env, cfg["steps"], one, out, {"iterated_ppo_steps": cfg, "settings": env_settings(env)})


def _run_steps(label: str, env: str, steps: list[int], one: Any, out: Path, header: dict) -> list[dict]:
    """``run_grid`` over (seed, step) for seeds :data:`SEEDS`, resumable, one process per seed sharing ``out``."""
    key_of = lambda r: (r["seed"], r["step"])  # noqa: E731
    summarize = lambda recs: {f"{r['seed']}/{r['step']}": r.get("final_normalized", r["status"]) for r in recs}  # noqa: E731
    return _run_shared(
        [(s, k) for s in SEEDS for k in steps], one, out,
        key_of=key_of,
        summarize=summarize,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] {label} {env} seed/step {k}: {r.get('final', r['status'])}", flush=True),
    )


DEMO_SWEEP: dict[str, Any] = {"num_demos": [1, 4, 10], "subsample": [1, 20], "bc_updates": 2000, "bc_batch": 1024,
                              "bc_lr": 1e-3, "l2s": [0.0, 1.0], "row": "mixU_abs_g1_seg20", "eval_episodes": 10}
"""How the demonstrations' number and density move BC and the RE-IRL fit (no RL; declared before its runs). Per env,
seed and (n, k): the first n of the seed's 10 fit demonstrations, keeping every k-th step (k = 20: 50 state-action
pairs per 1000-step demonstration, the subsampled setting where BC is known to fail). BC: a fresh actor trained for
:data:`DEMO_SWEEP`'s 2000 Adam updates whatever the data size (the shipped BC's 200 epochs of 10 full demonstrations),
evaluated on the seed's 10 evaluation episodes. RE-IRL: the ``mixU_abs_g1_seg20`` row's samples, with
f_hat = L * (the mean of f over the kept states) (the demonstrations never end early, so their absorbing count is 0;
for k = 1 this is exactly the segments' mean count), at l2 = 0 and 1; its fit diagnostics and the reward's measures on
the held-out demonstrations. Into ``long_horizon/demo_sweep_<env>.json``."""


def _sweep_steps(data: dict, n: int, k: int) -> Any:
    """The state-action pairs of a :data:`DEMO_SWEEP` cell: the first ``n`` fit demonstrations of ``data``, every
    ``k``-th step (offset 0), as one flat TensorDict."""
    demos = data["fit_demos"][:n]
    keep = demos.mask.clone()
    keep[:, torch.arange(keep.shape[1]) % k != 0] = False
    return demos.td[keep]


def _sweep_f_hat(steps: Any, base: Any, L: int) -> torch.Tensor:
    """f_hat of a :data:`DEMO_SWEEP` cell: ``L`` times the mean base features of ``steps``, and 0 for the absorbing
    feature (the demonstrations never end early)."""
    with torch.no_grad():
        f_states = base(steps).to(torch.float64)
    return torch.cat([L * f_states.mean(0), torch.zeros(1, dtype=torch.float64)])


def run_demo_sweep(env: str = "hopper") -> list[dict]:
    """:data:`DEMO_SWEEP` for ``env`` and seeds :data:`SEEDS` (resumable per seed)."""
    import math as _math

    from reirl_torch import envs
    from reirl_torch.baselines.bc import behavioral_cloning
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import effective_sample_size
    from reirl_torch.ppo import build_actor_critic, evaluate_policy
    from reirl_torch.seeding import derive

    torch.set_num_threads(1)
    cfg, row = DEMO_SWEEP, ROWS[DEMO_SWEEP["row"]]
    L = row["segment"]
    base = base_features(env)
    fm = AbsorbingFeatures(base)

    def one(seed: int) -> list[dict]:
        data = seed_data(seed, env)
        with torch.no_grad():
            F = _segment_counts(data["samples"], fm, L)
        ref = _reference_returns(env, seed, cfg["eval_episodes"])
        ev_env = envs.make(env, batch_size=[cfg["eval_episodes"]], seed=seed + 10_000)
        out = []
        for n in cfg["num_demos"]:
            for k in cfg["subsample"]:
                t0 = time.perf_counter()
                steps = _sweep_steps(data, n, k)
                torch.manual_seed(derive(seed, 600 + n * 100 + k))
                actor, _ = build_actor_critic(envs.make(env, batch_size=[1]))
                epochs = _math.ceil(cfg["bc_updates"] / _math.ceil(steps.shape[0] / cfg["bc_batch"]))
                behavioral_cloning(actor, steps, epochs=epochs, lr=cfg["bc_lr"], batch_size=cfg["bc_batch"],
                                   seed=derive(seed, 700 + n * 100 + k))
                bc = evaluate_policy(ev_env, actor, cfg["eval_episodes"], seed=seed + 10_000)["mean"]
                f_hat = _sweep_f_hat(steps, base, L)
                rec = {"env": env, "seed": seed, "num_demos": n, "subsample": k, "num_pairs": int(steps.shape[0]),
                       "bc_epochs": epochs, "bc_return": bc, "bc_normalized": _normalized(bc, ref), "reference": ref}
                for l2 in cfg["l2s"]:
                    res = fit_reirl(f_hat, F, None, 0.0, l2=l2, tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
                    fit = {"status": res.status, "attained": res.diagnostics.attained,
                           "tilted_ess_pct": 100 * float(effective_sample_size(F @ res.theta)) / F.shape[0]}
                    if res.status != "unbounded":
                        m = reward_metrics(res.theta, base, data, True)
                        fit.update({"expert_minus_still": m["reward_expert"] - m["reward_still"],
                                    "expert_minus_absorbing": m["reward_expert"] - m["reward_absorbing"],
                                    "pearson_expert": m["pearson_expert"], "spearman_expert": m["spearman_expert"]})
                    rec[f"fit_l2_{l2:g}"] = fit
                rec["wall_s"] = round(time.perf_counter() - t0, 1)
                print(f"[demo_sweep] {env} seed {seed} n={n} k={k}: BC {rec['bc_normalized']:.2f}, "
                      f"fit l2=1 {rec['fit_l2_1']['status']} Pearson {rec['fit_l2_1'].get('pearson_expert', float('nan')):.2f}",
                      flush=True)
                out.append(rec)
        return out

    return _run_shared(
        list(SEEDS), one, OUT.parent / f"demo_sweep_{env}.json",
        summarize=lambda recs: {f"n{n}_k{k}": {"bc_normalized": [r["bc_normalized"] for r in recs
                                                                 if (r["num_demos"], r["subsample"]) == (n, k)]}
                                for n in cfg["num_demos"] for k in cfg["subsample"]},
        header={"demo_sweep": cfg, "settings": env_settings(env)},
    )


DEMO_SWEEP_PPO: dict[str, Any] = {"num_demos": 1, "subsample": 20, "l2": 1.0, "frames": 500_000,
                                  "ppo_variant": "normalized", "eval_episodes": 10}
"""RE-IRL + PPO where BC fails (declared before any PPO run on a sweep reward). The cell is the one of
:data:`DEMO_SWEEP` where BC fails on both envs, read off BC's rows alone: 1 demonstration, every 20th step (50
state-action pairs; BC 0.01 +- 0.02 on Hopper, 0.11 +- 0.23 on HalfCheetah; every other HalfCheetah cell is at
0.98-1.01). Where BC reaches the expert the comparison cannot show a benefit of IRL. One cell, not the four where BC
fails on Hopper, for the compute left beside the 1M GAIL runs. Per env and seed: the sweep's l2 = 1 fit of that cell
(the same f_hat, samples, tolerance; refitted here, and its tilted ESS compared with the sweep's record), then a fresh
PPO from scratch on its frozen reward with exactly :data:`RECOVER_PRIOR`'s PPO, budget and evaluation. A fit that is
not ``ok`` and converged is recorded as a failed fit, and trains nothing. Into ``demo_sweep_ppo_<env>.json``, actors
in ``policies/demo_sweep_ppo``."""


def run_demo_sweep_ppo(env: str = "hopper") -> list[dict]:
    """:data:`DEMO_SWEEP_PPO` for ``env`` and seeds :data:`SEEDS` (resumable per seed; one process per seed may share
    the file)."""
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.objectives import effective_sample_size

    torch.set_num_threads(1)
    cfg, row = DEMO_SWEEP_PPO, ROWS[DEMO_SWEEP["row"]]
    L = row["segment"]
    base = base_features(env)
    sweep_path = OUT.parent / f"demo_sweep_{env}.json"
    sweep = json.loads(sweep_path.read_text())["records"] if sweep_path.is_file() else []

    def one(seed: int) -> dict:
        t0 = time.perf_counter()
        data = seed_data(seed, env)
        with torch.no_grad():
            F = _segment_counts(data["samples"], AbsorbingFeatures(base), L)
        steps = _sweep_steps(data, cfg["num_demos"], cfg["subsample"])
        res = fit_reirl(_sweep_f_hat(steps, base, L), F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"],
                        max_iter=SETTINGS["max_iter"], warn=False)
        bc = next((r for r in sweep if (r["seed"], r["num_demos"], r["subsample"]) == (seed, cfg["num_demos"], cfg["subsample"])), None)
        rec = {"env": env, "seed": seed, "num_demos": cfg["num_demos"], "subsample": cfg["subsample"],
               "num_pairs": int(steps.shape[0]), "status": res.status, "converged": res.converged,
               **{f"fit_{a}": v for a, v in res.diagnostics.as_dict().items()},
               "tilted_ess_pct": 100 * float(effective_sample_size(F @ res.theta)) / F.shape[0],
               "sweep_tilted_ess_pct": None if bc is None else bc[f"fit_l2_{cfg['l2']:g}"]["tilted_ess_pct"],
               "bc_normalized": None if bc is None else bc["bc_normalized"], "theta": res.theta.tolist(),
               "fit_wall_s": round(time.perf_counter() - t0, 1)}
        if res.status != "ok" or not res.converged:
            return {**rec, "status": f"failed fit ({res.status}{'' if res.converged else ', not converged'})"}
        rec.update(reward_metrics(res.theta, base, data, True))
        return {**rec, **_fresh_ppo(env, seed, res.theta, base, cfg, OUT.parent / "policies" / "demo_sweep_ppo")}

    out = OUT.parent / f"demo_sweep_ppo_{env}.json"
    header = {"demo_sweep_ppo": cfg, "settings": env_settings(env)}
    return _run_shared(
        list(SEEDS), one, out,
        summarize=_final_normalized,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] demo_sweep_ppo {env} seed {k}: {r['status']} "
                                     f"{r.get('final_normalized', float('nan')):.2f}", flush=True),
    )


def demo_sweep_ppo_summary() -> str:
    """Per env, :data:`DEMO_SWEEP_PPO`'s cell: BC (the sweep's record) against RE-IRL + PPO on the cell's frozen
    reward, per seed and mean ± std, with the fits' statuses, tilted ESS and the reward's Pearson within expert states."""
    lines = ["| env | demos n | every k-th step | state-action pairs | fits | tilted ESS: samples (% of N) | Pearson | "
             "BC per seed | BC mean ± std | RE-IRL + PPO per seed | RE-IRL + PPO mean ± std | RE-IRL above BC | wall per run |",
             "|" + "---|" * 13]
    for env in ENV_FILES:
        path = OUT.parent / f"demo_sweep_ppo_{env}.json"
        rs = sorted(json.loads(path.read_text())["records"], key=lambda r: r["seed"]) if path.is_file() else []
        if not rs:
            continue
        ok = [r for r in rs if r["status"] == "ok"]
        per = lambda key: ", ".join("-" if r.get(key) is None else f"{r[key]:.2f}" for r in rs)  # noqa: E731
        walls = [r["wall_time_s"] for r in ok]
        lines.append(
            f"| {env} | {rs[0]['num_demos']} | {rs[0]['subsample']} | {rs[0]['num_pairs']} | {', '.join(r['status'] for r in rs)} | "
            f"{_fmt([r['fit_tilted_ess'] for r in rs], 1)} ({_fmt([r['tilted_ess_pct'] for r in rs], 2)} %) | "
            f"{_fmt([r.get('pearson_expert') for r in ok])} | {per('bc_normalized')} | {_fmt([r['bc_normalized'] for r in rs])} | "
            f"{per('final_normalized')} | {_fmt([r['final_normalized'] for r in ok])} | "
            f"{sum(r['final_normalized'] > r['bc_normalized'] for r in ok)} of {len(rs)} | "
            + (f"{min(walls):.0f}-{max(walls):.0f} s |" if walls else "- |"))
    return "\n".join(lines)


GAIL_SCRATCH: dict[str, Any] = {"frames": 500_000, "ppo_variant": "normalized", "eval_episodes": 10,
                                "disc_steps": 10, "grad_penalty": 10.0}
"""Tuned GAIL from scratch (the baseline of the ``reirl_frozen`` row; declared before its runs): per env and seed, GAIL
(``reirl_torch.baselines.gail``) from the seed's 10 fit demonstrations (the f_hat demonstrations of
:func:`demo_split`), for :data:`RECOVER`'s 500k env steps, with exactly ``bench_ppo_mujoco.py``'s ``normalized`` PPO,
seeds and evaluation, so GAIL, the frozen learned reward and the true reward differ only in the reward PPO trains
on. The tuning is the locomotion reproduction's ``gail_tuned``, chosen there before these runs: 10 discriminator
updates per PPO batch (one per 2048 frames is too few for the discriminator to keep up) and WGAN-GP's gradient
penalty at its published lambda = 10. The return normalization of the PPO preset scales GAIL's reward
``-ln(1 - D)`` like any other."""


GAIL_SCRATCH_1M: dict[str, Any] = {**GAIL_SCRATCH, "frames": 1_000_000}
""":data:`GAIL_SCRATCH` again with the issue's full budget, 1M env steps (declared before its runs; the reason is the
protocol's "curves up to 1M env steps" for every headline row, which tuned GAIL lacked, not the 500k values). Same
GAIL, tuning, PPO, seeds, demonstrations and evaluation; PPO's evaluation every 100k frames falls on the points of the
true-reward validation and of :data:`RECOVER_PRIOR_1M`, so the curves compare point by point. Into
``gail_<env>_1m.json``."""


def _gail_tag(cfg: dict) -> str:
    """The file suffix of a :func:`run_gail` setting: ``""`` for :data:`GAIL_SCRATCH`'s 500k, ``"_1m"`` for 1M,
    ``"_<k>k"`` for another budget."""
    if cfg["frames"] == GAIL_SCRATCH["frames"]:
        return ""
    return f"_{cfg['frames'] // 1000}k".replace("_1000k", "_1m")


def run_gail(env: str = "hopper", cfg: dict | None = None) -> list[dict]:
    """:data:`GAIL_SCRATCH` (or ``cfg``, e.g. :data:`GAIL_SCRATCH_1M`) for ``env`` and seeds :data:`SEEDS`, into
    ``long_horizon/gail_<env><tag>.json`` (resumable; the tag of :func:`_gail_tag`; one process per seed may share
    the file)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_ppo_mujoco


    torch.set_num_threads(1)
    cfg = cfg or GAIL_SCRATCH

    def one(seed: int) -> dict:
        demos, fit_idx, _ = demo_split(seed, env)
        rec = bench_ppo_mujoco.run_one(env, cfg["ppo_variant"], seed, cfg["frames"], gail_demos=demos[fit_idx],
                                       gail_kwargs={"disc_steps": cfg["disc_steps"], "grad_penalty": cfg["grad_penalty"]})
        ref = _reference_returns(env, seed, cfg["eval_episodes"])
        return {**rec, "status": "ok", "row": "gail_tuned", "demo_fit_index": fit_idx.tolist(), "reference": ref,
                "final_normalized": _normalized(rec["final"], ref),
                "curve_normalized": [_normalized(c["return"], ref) for c in rec["curve"]]}

    out = OUT.parent / f"gail_{env}{_gail_tag(cfg)}.json"
    header = {"gail": cfg, "settings": env_settings(env)}
    return _run_shared(
        list(SEEDS), one, out,
        summarize=_final_normalized,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] gail {env} seed {k}: {r['final']:.1f} ({r['wall_time_s']} s)", flush=True),
    )


TRANSFER: dict[str, Any] = {"source": "halfcheetah", "target": "halfcheetah_weak_back_leg", "row": "mixU_abs_g1_seg20",
                            "l2": 1.0, "frames": 500_000, "ppo_variant": "normalized", "eval_episodes": 10,
                            "probe_episodes": 5}
"""The transfer test (declared before any of its runs): the reward learned in one dynamics reused under changed ones.

* **Where**: HalfCheetah only, the env where the frozen learned reward retrains a fresh PPO to the expert's level in
  its own dynamics (:data:`RECOVER_PRIOR`: 1.33 ± 0.06); on Hopper it retrains only to standing (0.33), so a transfer
  test there would say nothing about transfer.
* **Changed dynamics**: ``"halfcheetah_weak_back_leg"`` (``reirl_torch.envs.locomotion.WEAK_BACK_LEG``): the back
  leg's three motors at half gear, body, task and reward unchanged (AIRL's disabled-ant test in spirit).
* **Reward**: per seed, the theta of :data:`RECOVER_PRIOR`'s fit (``mixU_abs_g1_seg20``, l2 = 1), learned from the
  original dynamics' samples and demonstrations, never refit.
* **Rows** (per seed, each its own record): ``frozen_transfer``, a fresh PPO on that reward in the changed dynamics;
  ``true_target``, the same PPO on the true reward in the changed dynamics (the ceiling at this budget); and, without
  training, the *policies* transferred: the expert, the BC actor and :data:`RECOVER_PRIOR`'s final actor (trained on
  the learned reward in the original dynamics), evaluated in the changed dynamics.
* **PPO**: exactly :data:`RECOVER_PRIOR`'s (``bench_ppo_mujoco.py``'s ``normalized`` variant, 500k env steps, the
  run seed), evaluation on the same 10 episodes per seed (reset seed + 10000) in the changed dynamics.
* **Normalization**: 0 = the uniform policy in the changed dynamics, 1 = the expert in the original dynamics (the
  demonstrated level, :func:`_reference_returns`), on the seed's evaluation episodes; the returns are reported too.
  The scale first declared here (1 = the expert measured in the changed dynamics) was dropped after a plumbing run
  (2 episodes, 4096 PPO steps, no result of a row) showed the transferred expert below the uniform policy there
  (-390 against -270): its denominator would be negative.
* **Reward probe**: Pearson correlation of the learned per-step reward with the true one, over the states of
  :data:`TRANSFER` ``probe_episodes`` stochastic episodes of the transferred expert and of ``true_target``'s final
  actor in the changed dynamics (within each behaviour group).

Output: ``benchmarks/long_horizon/transfer_halfcheetah.json`` (resumable; ``--transfer-summary`` prints the table);
the final actors go to ``long_horizon/policies/transfer/``."""


def _reward_probe(env: str, actor_path: Path, theta: torch.Tensor, base: Any, episodes: int, seed: int) -> dict:
    """The learned reward against the true one on ``episodes`` stochastic episodes of the actor in ``env``."""
    from scipy import stats

    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.ppo import load_policy

    actor, _ = load_policy(actor_path, log_prob_key=keys.SAMPLING_LOG_PROB)
    traj = collect_episodes(functools.partial(envs.make, env, batch_size=[episodes]), actor, episodes,
                            SETTINGS["horizon"], seed=seed)
    with torch.no_grad():
        r = ppo_reward(theta, base).reward(traj.td).to(torch.float64).reshape(*traj.lived.shape)
    true = traj.td.get((keys.NEXT, keys.REWARD)).reshape(*traj.lived.shape).to(torch.float64)
    live = traj.lived
    return {"pearson": float(stats.pearsonr(r[live].numpy(), true[live].numpy())[0]),
            "spearman": float(stats.spearmanr(r[live].numpy(), true[live].numpy())[0]),
            "learned_mean": float(r[live].mean()), "true_mean": float(true[live].mean())}


def run_transfer(cfg: dict | None = None, out: Path | None = None) -> list[dict]:
    """:data:`TRANSFER` for seeds :data:`SEEDS`, into ``long_horizon/transfer_<source>.json`` (resumable)."""
    cfg = cfg or TRANSFER
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_ppo_mujoco

    from reirl_torch import envs
    from reirl_torch.ppo import evaluate_policy, load_policy
    from reirl_torch.seeding import derive

    src, tgt = cfg["source"], cfg["target"]
    fits = json.loads(ENV_FILES[src]["out"].read_text())["records"]
    base = base_features(src)
    out = out or OUT.parent / f"transfer_{src}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    policy_dir = out.parent / "policies" / "transfer"
    torch.set_num_threads(1)

    def theta_of(seed: int) -> torch.Tensor | None:
        fit = next((r for r in fits if r["row"] == cfg["row"] and r["l2"] == cfg["l2"] and r["seed"] == seed), None)
        ok = fit is not None and fit["status"] == "ok" and fit.get("converged", False)
        return torch.tensor(fit["theta"]) if ok else None

    def one(key: tuple[str, int]) -> dict:
        kind, seed = key
        t0 = time.perf_counter()
        in_target = _reference_returns(tgt, seed, cfg["eval_episodes"], expert_of=src)
        ref = {"random": in_target["random"], "expert": _reference_returns(src, seed, cfg["eval_episodes"])["expert"]}
        head = {"kind": kind, "seed": seed, "source": src, "target": tgt, "reference": ref,
                "expert_in_target": in_target["expert"]}
        theta = theta_of(seed)
        if kind == "policies":  # the trained policies carried over unchanged
            ev_env = envs.make(tgt, batch_size=[cfg["eval_episodes"]], seed=seed + 10_000)
            paths = {"expert": HALFCHEETAH_DIR / "expert.pt", "bc": _file(ENV_FILES[src]["bc"]),
                     "recover_l2_1": OUT.parent / "policies" / "recover_l2_1" / f"{src}_{cfg['ppo_variant']}_{seed}.pt"}
            out = {}
            for name, path in paths.items():
                ret = evaluate_policy(ev_env, load_policy(path)[0], cfg["eval_episodes"], seed=seed + 10_000)["mean"]
                out[name] = {"return": ret, "normalized": _normalized(ret, ref)}
            probe = None if theta is None else _reward_probe(tgt, paths["expert"], theta, base, cfg["probe_episodes"],
                                                             derive(seed, 40))
            return {**head, "status": "ok", "policies": out, "probe_expert": probe,
                    "wall_time_s": round(time.perf_counter() - t0, 1)}
        reward = None
        if kind == "frozen_transfer":
            if theta is None:
                return {**head, "status": "failed fit"}
            reward = ppo_reward(theta, base)
        rec = bench_ppo_mujoco.run_one(tgt, cfg["ppo_variant"], seed, cfg["frames"], policy_dir / kind, reward=reward)
        probe = None
        if theta is not None:
            probe = _reward_probe(tgt, policy_dir / kind / f"{tgt}_{cfg['ppo_variant']}_{seed}.pt", theta, base,
                                  cfg["probe_episodes"], derive(seed, 41))
        return {**head, **rec, "status": "ok", "final_normalized": _normalized(rec["final"], ref),
                "curve_normalized": [_normalized(c["return"], ref) for c in rec["curve"]], "probe_actor": probe}

    keys = [(k, s) for s in SEEDS for k in ("policies", "frozen_transfer", "true_target")]
    return _run_shared(
        keys, one, out,
        key_of=lambda r: (r["kind"], r["seed"]),
        summarize=lambda recs: {f"{r['kind']}/{r['seed']}": r.get("final_normalized") for r in recs},
        header={"transfer": cfg, "settings": env_settings(src)},
        on_record=lambda k, r: print(f"[long_horizon] transfer {k}: {r.get('final_normalized', r.get('policies', r['status']))}",
                                     flush=True),
    )


def transfer_summary() -> str:
    """The transfer table: per row, per-seed normalized returns in the changed dynamics, mean ± std, returns, wall time."""
    import statistics

    path = OUT.parent / f"transfer_{TRANSFER['source']}.json"
    if not path.is_file():
        return "(no transfer records)"
    recs = sorted(json.loads(path.read_text())["records"], key=lambda r: r["seed"])
    lines = [f"| row (in {TRANSFER['target']}) | normalized per seed | normalized mean ± std | return mean | "
             "Pearson learned vs true reward (its states) | wall per run |", "|---|---|---|---|---|---|"]

    def row(label: str, norms: list, rets: list, pearsons: list, walls: list) -> None:
        wall = f"{min(walls):.0f}-{max(walls):.0f} s" if walls else "-"
        lines.append(f"| {label} | {', '.join(f'{x:.2f}' for x in norms)} | {_fmt(norms)} | "
                     f"{statistics.fmean(rets):.0f} | {_fmt([p for p in pearsons if p is not None])} | {wall} |")

    pol = [r for r in recs if r["kind"] == "policies"]
    for name, label in (("expert", "expert policy, transferred"), ("bc", "BC actor, transferred"),
                        ("recover_l2_1", "RE-IRL l2 = 1 frozen-reward PPO actor (original dynamics), transferred")):
        if pol:
            row(label, [r["policies"][name]["normalized"] for r in pol], [r["policies"][name]["return"] for r in pol],
                [(r["probe_expert"] or {}).get("pearson") for r in pol] if name == "expert" else [], [])
    for kind, label in (("frozen_transfer", "fresh PPO on the frozen learned reward (reward transferred)"),
                        ("true_target", "fresh PPO on the true reward")):
        rs = [r for r in recs if r["kind"] == kind and r["status"] == "ok"]
        if rs:
            row(label, [r["final_normalized"] for r in rs], [r["final"] for r in rs],
                [(r["probe_actor"] or {}).get("pearson") for r in rs], [r["wall_time_s"] for r in rs])
    return "\n".join(lines)


def recover_summary() -> str:
    """Per env and seed: the frozen reward's PPO against PPO on the true reward at the same frames (true return,
    and normalized: 0 = uniform policy, 1 = expert, on the seed's own evaluation episodes), with wall times."""
    root = Path(__file__).resolve().parent
    lines = ["| env | seed | frames | frozen learned reward: return (normalized) | true reward, same PPO: return (normalized) | "
             "wall: frozen / true-reward run |", "|" + "---|" * 6]
    for env in ENV_FILES:
        path = OUT.parent / f"recover_{env}.json"
        true_path = root / "ppo_mujoco" / f"1m_{env}" / "results.json"
        if not path.is_file() or not true_path.is_file():
            continue
        true = {r["seed"]: r for r in json.loads(true_path.read_text())["records"] if r["variant"] == RECOVER["ppo_variant"]}
        norm_f, norm_t = [], []
        for r in sorted(json.loads(path.read_text())["records"], key=lambda r: r["seed"]):
            if r["status"] != "ok":
                lines.append(f"| {env} | {r['seed']} | - | {r['status']} | - | - |")
                continue
            ref, t = r["reference"], true.get(r["seed"])
            at = None if t is None else next((c for c in t["curve"] if c["frames"] >= r["frames"]), None)
            norm_f.append(r["final_normalized"])
            if at is not None:
                norm_t.append(_normalized(at["return"], ref))
            true_cell = "-" if at is None else f"{at['return']:.0f} ({_normalized(at['return'], ref):.2f})"
            lines.append(f"| {env} | {r['seed']} | {r['frames']} | {r['final']:.0f} ({r['final_normalized']:.2f}) | {true_cell} | "
                         f"{r['wall_time_s']:.0f} s / {'-' if t is None else format(t['wall_time_s'], '.0f') + ' s (1M)'} |")
        lines.append(f"| {env} | mean ± std | | ({_fmt(norm_f)}) | ({_fmt(norm_t)}) | |")
    return "\n".join(lines)


FROZEN_ROWS: dict[str, str] = {
    "ppo_true": "PPO on the true reward (its 1M run read at 500k; wall: the 1M run)",
    "reirl_frozen_l2_0": "RE-IRL frozen reward, l2 = 0 (RECOVER)",
    "reirl_frozen_l2_1": "RE-IRL frozen reward, l2 = 1 (RECOVER_PRIOR)",
    "reirl_frozen_iterated": "RE-IRL frozen reward after one PPO projection step (ITERATED_PPO)",
    "reirl_frozen_iterated_2": "RE-IRL frozen reward after two PPO projection steps (ITERATED_PPO_STEPS, _HALFCHEETAH)",
    "reirl_frozen_iterated_3": "RE-IRL frozen reward after three PPO projection steps (ITERATED_PPO_STEPS, Hopper only)",
    "gail_tuned": "tuned GAIL (GAIL_SCRATCH)",
}


def frozen_records(env: str) -> dict[str, list[dict]]:
    """Per :data:`FROZEN_ROWS` row, ``{"seed", "normalized", "return", "wall_s", "status"}`` per seed of ``env`` (what exists).

    A row whose reward came from a fit that is not a result (``status`` of the fit record in the ablation file, as
    the current diagnostics decide it) keeps its numbers but carries that status: it is left out of the means."""
    root = Path(__file__).resolve().parent
    out: dict[str, list[dict]] = {k: [] for k in FROZEN_ROWS}
    fits_path = ENV_FILES[env]["out"]
    fits = json.loads(fits_path.read_text())["records"] if fits_path.is_file() else []

    def fit_status(l2: float, seed: int) -> str:
        fit = next((r for r in fits if r["row"] == RECOVER["row"] and r["l2"] == l2 and r["seed"] == seed), None)
        return "no fit record" if fit is None else fit["status"]

    def load(name: str) -> list[dict]:
        path = OUT.parent / name
        return json.loads(path.read_text())["records"] if path.is_file() else []

    refs = {}
    for key, name, l2 in (("reirl_frozen_l2_0", f"recover_{env}.json", 0.0), ("reirl_frozen_l2_1", f"recover_{env}_l2_1.json", 1.0)):
        for r in load(name):
            if "final" in r:
                refs[r["seed"]] = r["reference"]
                out[key].append({"seed": r["seed"], "normalized": r["final_normalized"], "return": r["final"],
                                 "wall_s": r["wall_time_s"], "status": fit_status(l2, r["seed"])})
    for r in load(f"iterated_ppo_{env}.json"):
        out["reirl_frozen_iterated"].append({"seed": r["seed"], "normalized": r.get("final_normalized"), "return": r.get("final"),
                                             "wall_s": (r.get("wall_time_s") or 0) + r["fit_wall_s"], "status": r["status"]})
        refs.setdefault(r["seed"], r.get("reference"))
    for r in load(f"iterated_ppo_steps_{env}.json"):
        out[f"reirl_frozen_iterated_{r['step']}"].append({
            "seed": r["seed"], "normalized": r.get("final_normalized"), "return": r.get("final"),
            "wall_s": (r.get("wall_time_s") or 0) + r.get("fit_wall_s", 0), "status": r["status"]})
    for r in load(f"gail_{env}.json"):
        out["gail_tuned"].append({"seed": r["seed"], "normalized": r["final_normalized"], "return": r["final"],
                                  "wall_s": r["wall_time_s"], "status": "ok"})
        refs.setdefault(r["seed"], r["reference"])
    true_path = root / "ppo_mujoco" / f"1m_{env}" / "results.json"
    if true_path.is_file():
        for t in json.loads(true_path.read_text())["records"]:
            if t["variant"] != RECOVER["ppo_variant"] or refs.get(t["seed"]) is None:
                continue
            at = next(c for c in t["curve"] if c["frames"] >= RECOVER["frames"])
            out["ppo_true"].append({"seed": t["seed"], "normalized": _normalized(at["return"], refs[t["seed"]]),
                                    "return": at["return"], "wall_s": t["wall_time_s"], "status": "ok"})
    return out


def frozen_summary() -> str:
    """The from-scratch table: per row and env, per-seed normalized returns, mean ± std over the results, the IQM over
    both envs' (env, seed) scores with its 95% stratified-bootstrap interval (``harness.iqm_interval``, 2000
    resamples, seed 0), and the wall time per run."""
    from reirl_torch.reproduce import harness

    per_env = {env: frozen_records(env) for env in ENV_FILES}
    lines = ["| row | " + " | ".join(f"{e}: per seed" for e in ENV_FILES) + " | " + " | ".join(f"{e}: mean ± std" for e in ENV_FILES)
             + " | IQM over both envs [95% CI] | wall per run |", "|" + "---|" * (2 * len(ENV_FILES) + 3)]
    for key, label in FROZEN_ROWS.items():
        cells, means, scores, walls = [], [], {}, []
        for env in ENV_FILES:
            recs = sorted(per_env[env][key], key=lambda r: r["seed"])
            cells.append(", ".join(f"{r['normalized']:.2f}" + ("" if r["status"] == "ok" else f" ({r['status']})")
                                   if r["normalized"] is not None else r["status"] for r in recs) or "-")
            ok = [r["normalized"] for r in recs if r["status"] == "ok" and r["normalized"] is not None]
            means.append(_fmt(ok))
            if ok:
                scores[env] = ok
            walls += [r["wall_s"] for r in recs if r["wall_s"]]
        if len(scores) == len(ENV_FILES):
            point, low, high = harness.iqm_interval(scores, reps=2000, seed=0)
            iqm = f"{point:.2f} [{low:.2f}, {high:.2f}]"
        else:
            iqm = "-"
        wall = f"{min(walls):.0f}-{max(walls):.0f} s" if walls else "-"
        lines.append(f"| {label} | " + " | ".join(cells) + " | " + " | ".join(means) + f" | {iqm} | {wall} |")
    return "\n".join(lines)


def iterated_ppo_steps_summary(env: str = "hopper") -> str:
    """Per PPO projection step k (1: :data:`ITERATED_PPO`; 2, 3: :data:`ITERATED_PPO_STEPS`): the refit's status and
    tilted ESS, what the refit pays the newest sampler pi_k against its share of the samples, the reward measures,
    pi_k's own episodes, and the fresh PPO's normalized return on theta_{k+1}; mean ± std over the seeds."""
    recs: dict[int, list[dict]] = {}
    path1 = OUT.parent / f"iterated_ppo_{env}.json"
    for r in json.loads(path1.read_text())["records"] if path1.is_file() else []:
        recs.setdefault(1, []).append({**r, "newest": {"mass": r["mass_sampler1"], "share": r["share_sampler1"],
                                                       "reward": r["reward_sampler1"], "length": r["sampler1_length"],
                                                       "return": r["sampler1_return"]}})
    path = OUT.parent / f"iterated_ppo_steps_{env}.json"
    for r in json.loads(path.read_text())["records"] if path.is_file() else []:
        if r.get("samplers"):
            recs.setdefault(r["step"], []).append({**r, "newest": r["samplers"][-1]})
    lines = ["| step k | status per seed | tilted ESS (% of N) | pi_k: mass / share of the samples | pi_k: reward per step | "
             "r expert - r still | r expert | Pearson | pi_k: episode length | pi_k: true return | fresh PPO on theta_(k+1): "
             "normalized per seed | mean ± std |", "|" + "---|" * 12]
    for k in sorted(recs):
        rs = sorted(recs[k], key=lambda r: r["seed"])
        new = [r["newest"] for r in rs]
        finals = ["-" if r.get("final_normalized") is None else f"{r['final_normalized']:.2f}" for r in rs]
        lines.append(
            f"| {k} | {', '.join(r['status'] for r in rs)} | {_fmt([100 * r['tilted_ess'] / r['num_samples'] for r in rs], 1)} | "
            f"{_fmt([100 * n['mass'] for n in new], 1)} % / {_fmt([100 * n['share'] for n in new], 1)} % | "
            f"{_fmt([n['reward'] for n in new], 3)} | {_fmt(_diff(rs, 'reward_expert', 'reward_still'), 3)} | "
            f"{_fmt([r.get('reward_expert') for r in rs], 3)} | {_fmt([r.get('pearson_expert') for r in rs])} | "
            f"{_fmt([n['length'] for n in new], 0)} | {_fmt([n['return'] for n in new], 0)} | "
            f"{', '.join(finals)} | "
            f"{_fmt([r.get('final_normalized') for r in rs])} |")
    return "\n".join(lines)

ARGMAX_PROBE: dict[str, Any] = {"episodes": 10, "seed_offset": 700}
"""Whether each frozen-reward PPO policy is worse or better than the expert *under the reward it was trained on*
(a diagnostic of saved actors and fitted thetas; no training, no setting chosen from a result). Per env, seed and
reward theta_k of the projection chain (theta_1 = the l2 = 1 fit of ``mixU_abs_g1_seg20``, theta_(k+1) = step k's
refit), pi_k is the fresh PPO actor trained on theta_k (``policies/recover_l2_1``, ``iterated_ppo``,
``iterated_ppo_<k>``). On 10 stochastic episodes of pi_k (seed ``seed + 700``) and on the seed's 10 held-out
demonstrations: the learned return PPO was paid, ``sum_t (theta_base . f(s_t) - theta_abs)`` over lived steps (the
absorbing state earns 0 from then on), the true return and the episode length. pi_k below the expert under theta_k
means PPO did not find the learned reward's optimum (an optimization failure); pi_k above it means the learned
reward prefers something that is not the expert (a reward failure). HalfCheetah also records the share of steps
with the torso pitched past 90 degrees (on its back)."""


def _learned_return_measures(traj: Any, theta: torch.Tensor, base: Any, env: str) -> dict:
    """What PPO was paid on ``traj`` under ``theta``, ``sum_t (theta_base . f(s_t) - theta_abs)`` over lived steps,
    its true return and length (and on HalfCheetah the share of steps on its back), per-episode means."""
    from reirl_torch import keys

    k = base.num_features
    live = traj.lived
    with torch.no_grad():
        f = base(traj.td).to(torch.float64)
    learned = ((f @ theta[:k] - theta[k]) * live).sum(-1)
    true = (traj.td.get((keys.NEXT, keys.REWARD)).reshape(*live.shape).to(torch.float64) * live).sum(-1)
    out = {"learned_return": float(learned.mean()), "true_return": float(true.mean()),
           "length": float(live.sum(-1).double().mean())}
    if env == "halfcheetah":  # observation 1 is the torso's pitch (rooty)
        out["on_its_back"] = float((traj.td.get((keys.NEXT, keys.OBSERVATION))[..., 1].abs() > math.pi / 2)[live].double().mean())
    return out


def run_argmax_probe(env: str = "hopper") -> list[dict]:
    """:data:`ARGMAX_PROBE` for ``env`` and seeds :data:`SEEDS`, into ``long_horizon/argmax_probe_<env>.json``."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.ppo import load_policy

    torch.set_num_threads(1)
    cfg, base = ARGMAX_PROBE, base_features(env)
    pol = OUT.parent / "policies"
    fits = json.loads(ENV_FILES[env]["out"].read_text())["records"]
    step1 = {r["seed"]: r for r in json.loads((OUT.parent / f"iterated_ppo_{env}.json").read_text())["records"]}
    steps_path = OUT.parent / f"iterated_ppo_steps_{env}.json"
    later = json.loads(steps_path.read_text())["records"] if steps_path.is_file() else []

    def chain(seed: int) -> list[tuple[int, list[float], Path]]:
        """``(k, theta_k, pi_k's file)`` for every k whose actor exists."""
        th = [next(r for r in fits if r["row"] == RECOVER_PRIOR["row"] and r["l2"] == RECOVER_PRIOR["l2"]
                   and r["seed"] == seed)["theta"], step1[seed]["theta"]]
        th += [r["theta"] for r in sorted((r for r in later if r["seed"] == seed and "theta" in r), key=lambda r: r["step"])]
        dirs = [pol / "recover_l2_1", pol / "iterated_ppo"] + [pol / f"iterated_ppo_{j}" for j in range(2, len(th))]
        files = [d / f"{env}_{RECOVER['ppo_variant']}_{seed}.pt" for d in dirs]
        return [(k + 1, t, f) for k, (t, f) in enumerate(zip(th, files)) if f.is_file()]

    def measures(traj: Any, theta: torch.Tensor) -> dict:
        return _learned_return_measures(traj, theta, base, env)

    def one(seed: int) -> list[dict]:
        data = seed_data(seed, env)
        recs = []
        for k, theta, path in chain(seed):
            theta = torch.tensor(theta, dtype=torch.float64)
            actor, _ = load_policy(path, log_prob_key=keys.SAMPLING_LOG_PROB)
            traj = collect_episodes(functools.partial(envs.make, env, batch_size=[cfg["episodes"]]), actor,
                                    cfg["episodes"], SETTINGS["horizon"], seed=seed + cfg["seed_offset"])
            recs.append({"env": env, "seed": seed, "k": k, "actor": f"{path.parent.name}/{path.name}",
                         "expert": measures(data["held_demos"], theta), "policy": measures(traj, theta)})
        return recs

    return _run_shared(
        list(SEEDS), one, OUT.parent / f"argmax_probe_{env}.json",
        summarize=lambda recs: None,
        header={"argmax_probe": cfg, "settings": env_settings(env)},
        on_record=lambda key, r: print(f"[long_horizon] argmax probe {env} seed {key}: {len(r)} rewards", flush=True),
    )


def argmax_probe_summary() -> str:
    """Per env and reward theta_k: the learned return of pi_k (trained on theta_k) and of the expert's held-out
    demonstrations under theta_k, their true returns, pi_k's episode length (and on HalfCheetah its time on its back)."""
    lines = ["| env | theta_k | seeds | learned return: pi_k | learned return: expert | pi_k above the expert (seeds) | "
             "true return: pi_k | true return: expert | pi_k: episode length | pi_k: steps on its back |", "|" + "---|" * 10]
    for env in ENV_FILES:
        path = OUT.parent / f"argmax_probe_{env}.json"
        recs = json.loads(path.read_text())["records"] if path.is_file() else []
        for k in sorted({r["k"] for r in recs}):
            rs = sorted((r for r in recs if r["k"] == k), key=lambda r: r["seed"])
            col = lambda who, m: [r[who].get(m) for r in rs]  # noqa: E731
            above = sum(r["policy"]["learned_return"] > r["expert"]["learned_return"] for r in rs)
            back = _fmt(col("policy", "on_its_back")) if env == "halfcheetah" else "-"
            lines.append(f"| {env} | {k} | {len(rs)} | {_fmt(col('policy', 'learned_return'), 0)} | "
                         f"{_fmt(col('expert', 'learned_return'), 0)} | {above} of {len(rs)} | "
                         f"{_fmt(col('policy', 'true_return'), 0)} | {_fmt(col('expert', 'true_return'), 0)} | "
                         f"{_fmt(col('policy', 'length'), 0)} | {back} |")
    return "\n".join(lines)

POLICY_RANK_PROBE: dict[str, Any] = {"episodes": 10, "seed_offset": 700,
                                     "rewards": ["frozen_l2_1", "online", "online_long", "online_wide"]}
"""Whether a learned reward ranks *behaviours* as the true reward does (a diagnostic of saved actors and fitted thetas;
no training; declared before its runs, after the online rows, to test the reading they left: that a larger margin of
the expert over standing does not say whether the behaviours between the two are paid more than standing). Hopper
only. Per seed, the behaviours are every saved Hopper actor of that seed under ``long_horizon/policies/`` (whatever
reward it was trained on: they span standing, falling early, moving forward and falling, and hopping), 10 stochastic
episodes each (seed ``seed + 700``), the seed's held-out demonstrations and its zero-torque episodes. The rewards are
the seed's linear thetas: ``frozen_l2_1`` (the l2 = 1 fit of ``mixU_abs_g1_seg20``), and the last theta of each online
run (:data:`ONLINE`, :data:`ONLINE_LONG`, :data:`ONLINE_WIDE`). Per behaviour: its true return, its length and its
learned return under each theta (:func:`_learned_return_measures`: what PPO is paid). Into
``long_horizon/policy_rank_probe_hopper.json``; table ``--policy-rank-probe-summary``."""


def _policy_rank_thetas(seed: int) -> dict[str, list[float] | None]:
    """The thetas :data:`POLICY_RANK_PROBE` names, for ``seed`` (None where that run has no valid record)."""
    fits = json.loads(ENV_FILES["hopper"]["out"].read_text())["records"]
    frozen = next((r for r in fits if r["row"] == RECOVER_PRIOR["row"] and r["l2"] == RECOVER_PRIOR["l2"]
                   and r["seed"] == seed and r["status"] == "ok"), None)
    out: dict[str, list[float] | None] = {"frozen_l2_1": None if frozen is None else frozen["theta"]}
    for name, cfg, tag in (("online", ONLINE, ""), ("online_long", ONLINE_LONG, "_long"), ("online_wide", ONLINE_WIDE, "_wide")):
        rec = next((r for r in _online_records("hopper", cfg, tag) if r["seed"] == seed and r["features"] == "linear"
                    and r["status"] == "ok"), None)
        out[name] = None if rec is None else rec["theta"]
    return out


def run_policy_rank_probe(env: str = "hopper") -> list[dict]:
    """:data:`POLICY_RANK_PROBE` for seeds :data:`SEEDS` (resumable per seed; one process per seed may share the
    file)."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.ppo import load_policy

    env = _hopper_only(env, "--policy-rank-probe")
    torch.set_num_threads(1)
    cfg, base = POLICY_RANK_PROBE, base_features(env)

    def one(seed: int) -> dict:
        data = seed_data(seed, env)
        thetas = {k: torch.tensor(v, dtype=torch.float64) for k, v in _policy_rank_thetas(seed).items() if v is not None}
        behaviours = {"demonstrations (held out)": data["held_demos"], "zero torque": data["still"]}
        for path in sorted((OUT.parent / "policies").glob(f"*/{env}_*_{seed}.pt")):
            actor, _ = load_policy(path, log_prob_key=keys.SAMPLING_LOG_PROB)
            behaviours[path.parent.name] = collect_episodes(
                functools.partial(envs.make, env, batch_size=[cfg["episodes"]]), actor, cfg["episodes"],
                SETTINGS["horizon"], seed=seed + cfg["seed_offset"])
        rows = []
        for name, traj in behaviours.items():
            m = {k: _learned_return_measures(traj, th, base, env) for k, th in thetas.items()}
            first = next(iter(m.values()))
            rows.append({"behaviour": name, "true_return": first["true_return"], "length": first["length"],
                         "learned_return": {k: v["learned_return"] for k, v in m.items()}})
        return {"env": env, "seed": seed, "rewards": sorted(thetas), "behaviours": rows}

    out = OUT.parent / f"policy_rank_probe_{env}.json"
    header = {"policy_rank_probe": cfg, "settings": env_settings(env)}
    return _run_shared(
        list(SEEDS), one, out,
        summarize=lambda recs: None,
        header=header,
        on_record=lambda key, r: print(f"[long_horizon] policy rank probe seed {key}: {len(r['behaviours'])} behaviours",
                                       flush=True),
    )


AS_IF_REWARD: dict[str, Any] = {"forward_weights": [0.2, 1.0], "alive": 1.0, "velocity_obs": 5, "frames": 500_000,
                                "ppo_variant": "normalized", "eval_episodes": 10}
"""A causal test of :data:`POLICY_RANK_PROBE`'s reading (declared after the probe, before any of its runs): that PPO
stands because the learned rewards pay too small a premium per step for moving over a standing posture. PPO from
scratch on hand-set rewards in the learned rewards' own class (a ``LinearReward`` on the same base features, paid on
lived steps, 0 after death): ``alive + w * v_x`` (v_x: observation 5, the forward velocity), i.e. Hopper's true
reward without its control cost and with the forward weight w. w = 1 is the control (the true reward's premium: the
same class and pipeline must hop, as PPO on the true reward does). w = 0.2 gives the premium the probe measured under
the online refits: a forward mover earns ~1.86 per step above the alive bonus at w = 1 (the probe's movers: 2.62
times a standing step of ~1.09), so 0.2 * 1.86 = 0.37 standing steps, against the 0.29-0.37 measured. If PPO stands
at w = 0.2 and hops at w = 1, the premium alone explains the standing policies. Seeds 0-2, the frozen-reward row's
PPO, budget and evaluation (true-reward normalized return). Into ``as_if_reward_hopper.json``, actors in
``policies/as_if_<w>``."""


def run_as_if_reward(env: str = "hopper") -> list[dict]:
    """:data:`AS_IF_REWARD` for seeds :data:`SEEDS` (resumable per (seed, w); one process per seed may share the file)."""
    env = _hopper_only(env, "--as-if-reward")
    torch.set_num_threads(1)
    cfg, base = AS_IF_REWARD, base_features(env)
    if base.feature_names[1 + cfg["velocity_obs"]] != f"x{cfg['velocity_obs']}":
        raise ValueError(f"base feature {1 + cfg['velocity_obs']} is {base.feature_names[1 + cfg['velocity_obs']]!r}, "
                         f"expected x{cfg['velocity_obs']} (the forward velocity)")
    std_v = float(torch.as_tensor(base.scale).reshape(-1)[cfg["velocity_obs"]])

    def one(key: tuple[int, float]) -> dict:
        seed, w = key
        theta = torch.zeros(base.num_features, dtype=torch.float64)
        theta[0] = cfg["alive"]
        theta[1 + cfg["velocity_obs"]] = w * std_v  # the features divide v_x by its demonstration std
        run = _fresh_ppo(env, seed, theta, base, cfg, OUT.parent / "policies" / f"as_if_{w:g}")
        return {**run, "env": env, "seed": seed, "forward_weight": w, "theta": theta.tolist(), "status": "ok"}

    return _run_shared(
        [(s, w) for s in SEEDS for w in cfg["forward_weights"]], one, OUT.parent / f"as_if_reward_{env}.json",
        key_of=lambda r: (r["seed"], r["forward_weight"]), summarize=lambda recs: None,
        header={"as_if_reward": cfg, "settings": env_settings(env)},
        on_record=lambda k, r: print(f"[long_horizon] as-if reward {k}: {r['final_normalized']:.2f}", flush=True),
    )


def as_if_reward_summary() -> str:
    """Per forward weight w of :data:`AS_IF_REWARD`: the normalized final return per seed, mean ± std, the curve's
    mean at each evaluation, and the final policies' episode lengths."""
    path = OUT.parent / "as_if_reward_hopper.json"
    recs = json.loads(path.read_text())["records"] if path.is_file() else []
    lines = ["| reward | seeds | normalized per seed | mean ± std | curve: mean at 100k ... 500k | wall per run |", "|---|---|---|---|---|---|"]
    for w in AS_IF_REWARD["forward_weights"]:
        rs = sorted((r for r in recs if r["forward_weight"] == w), key=lambda r: r["seed"])
        if not rs:
            continue
        curve = [_fmt([r["curve_normalized"][i] for r in rs]) for i in range(1, len(rs[0]["curve_normalized"]), 2)]
        walls = [r["wall_time_s"] for r in rs]
        per_seed = ", ".join(f"{r['final_normalized']:.2f}" for r in rs)
        lines.append(f"| 1 + {w:g} v_x | {', '.join(str(r['seed']) for r in rs)} | {per_seed} | "
                     f"{_fmt([r['final_normalized'] for r in rs])} | {' / '.join(curve)} | {min(walls):.0f}-{max(walls):.0f} s |")
    return "\n".join(lines)


def policy_rank_probe_summary() -> str:
    """Per learned reward of :data:`POLICY_RANK_PROBE` (and the true reward, for reference), over seeds: Spearman and
    Kendall between its returns and the true returns across the seed's behaviours; the return of the best-paid
    *standing* behaviour (alive for >= 950 steps on average with a true return below 1.1 per step, about the alive bonus
    alone); as multiples of it, the returns of the held-out demonstrations and of the *forward movers* (true return >= 2
    per lived step, the demonstrations excluded: behaviours between standing and hopping, most of which fall); and how
    many movers each reward pays more than standing; and the same multiples per lived step. A mover the true reward pays
    more than standing and the learned reward less is a step PPO must take at a loss under the learned reward to leave
    standing."""
    from scipy import stats

    path = OUT.parent / "policy_rank_probe_hopper.json"
    recs = json.loads(path.read_text())["records"] if path.is_file() else []
    lines = ["| reward | seeds | behaviours per seed | Spearman with the true return | Kendall | best standing: return | "
             "demonstrations / best standing | forward movers / best standing | movers paid more than standing | "
             "of the movers the true reward pays more than standing | per lived step: demonstrations / best standing | "
             "per lived step: movers / best standing |", "|" + "---|" * 12]

    def paid(x: dict, name: str) -> float:
        return x["true_return"] if name == "true" else x["learned_return"][name]

    for name in ["true", *POLICY_RANK_PROBE["rewards"]]:
        rs = [r for r in recs if name == "true" or name in r["rewards"]]
        if not rs:
            continue
        sp, kd, still, demo, movers, above, agree, true_above = [], [], [], [], [], 0, 0, 0
        demo_step, movers_step = [], []
        for r in rs:
            b = r["behaviours"]
            sp.append(stats.spearmanr([x["true_return"] for x in b], [paid(x, name) for x in b]).statistic)
            kd.append(stats.kendalltau([x["true_return"] for x in b], [paid(x, name) for x in b]).statistic)
            standing = [x for x in b if x["length"] >= 950 and x["true_return"] < 1.1 * x["length"]]
            best = max(standing, key=lambda x: paid(x, name))
            still.append(paid(best, name))
            demo += [paid(x, name) / paid(best, name) for x in b if x["behaviour"] == "demonstrations (held out)"]
            ms = [x for x in b if x["behaviour"] != "demonstrations (held out)" and x["true_return"] >= 2 * x["length"]]
            movers += [paid(x, name) / paid(best, name) for x in ms]
            per_step = lambda x: paid(x, name) / x["length"]  # noqa: E731
            demo_step += [per_step(x) / per_step(best) for x in b if x["behaviour"] == "demonstrations (held out)"]
            movers_step += [per_step(x) / per_step(best) for x in ms]
            above += sum(paid(x, name) > paid(best, name) for x in ms)
            best_true = max(x["true_return"] for x in standing)
            true_above += sum(x["true_return"] > best_true for x in ms)
            agree += sum(x["true_return"] > best_true and paid(x, name) > paid(best, name) for x in ms)
        lines.append(f"| {name} | {len(rs)} | {_fmt([len(r['behaviours']) for r in rs], 0)} | {_fmt(sp)} | {_fmt(kd)} | "
                     f"{_fmt(still, 0)} | {_fmt(demo)} | {_fmt(movers)} | {above} of {len(movers)} | "
                     f"{agree} of {true_above} | {_fmt(demo_step)} | {_fmt(movers_step)} |")
    return "\n".join(lines)


RBF_STEPS: dict[str, Any] = {**ITERATED_PPO, "features": "rbf", "num_centers": 64, "center_seed_offset": 700,
                             "steps": [1, 2], "probe_episodes": ARGMAX_PROBE["episodes"],
                             "probe_seed_offset": ARGMAX_PROBE["seed_offset"]}
"""The frozen-reward row and one PPO projection step with bounded features (declared before any of their runs,
after the argmax probe: its HalfCheetah result is the reason). Under every linear reward theta_k, HalfCheetah's PPO
out-earns the expert by running where the fit had no data (faster, then on its back): a reward linear in the
observations grows without bound along theta. Radial bases do not: ``RBFFeatures`` are bumps in ``[0, 1]``, so off
the data the reward tends to its constant. On Hopper the same property acts on the survival term: a long-lived
sampler whose states are far from every center is "the constant and nothing else", so demoting it demotes every
off-data upright posture at once, where a linear refit demotes one direction. (Found after step 1: the first half of
that reason was a wrong reading. HalfCheetah's demonstrator and samplers run on their back too, so the flipped
policies were on the data; see :data:`COVERAGE`.) Settings:

* features: a constant and K = 64 Gaussian bases of the entered observation, scaled by the demonstrations' std (as
  the linear features); per seed, centers = k-means (k-means++ seeding, 25 Lloyd iterations, seed
  ``derive(seed, 700)``) of every lived state of the seed's background samples and fit demonstrations; sigma = the
  median distance between two centers (the kernel median heuristic). K = 64: about five times the linear map's
  12-18 features, so that the bases can tile the samples; not tuned. Plus the absorbing indicator.
* step 1: the ``mixU_abs_g1_seg20`` row (20-step segments, U = the samplers' mixture, ln w = 0) at l2 = 1 on the
  seed's background samples gives theta_1; a fresh PPO from scratch on it for 500k env steps (the ``reirl_frozen``
  row's PPO, seeds, evaluation), actor in ``policies/rbf_1``.
* step 2: 25 episodes of that actor (seed ``derive(seed, 500)``) join the samples as one more mixture component
  (ln w = 0), the refit at l2 = 1 with the same f_hat and centers gives theta_2, and a fresh PPO from scratch on
  theta_2 (``policies/rbf_2``).
* each step ends with the argmax probe of its actor (:data:`ARGMAX_PROBE`'s 10 episodes, seed ``seed + 700``):
  the learned return under the theta it was trained on, against the held-out demonstrations'.

A record is one (env, seed, step), in ``long_horizon/rbf_steps_<env>.json``; a failed fit ends its seed's chain."""


def rbf_base(seed: int, env: str, data: dict) -> Any:
    """:data:`RBF_STEPS`'s radial-basis map for ``seed``: centers by k-means of the seed's lived sample and fit
    demonstration states (scaled as :func:`base_features`), sigma by the median heuristic."""
    from reirl_torch import keys
    from reirl_torch.features import RBFFeatures
    from reirl_torch.seeding import derive

    states = lambda tr: tr.td.get((keys.NEXT, keys.OBSERVATION))[tr.lived]  # noqa: E731
    x = torch.cat([states(data["samples"]), states(data["fit_demos"])])
    return RBFFeatures.from_states([(keys.NEXT, keys.OBSERVATION)], [ENV_FILES[env]["obs_dim"]], x,
                                   RBF_STEPS["num_centers"], scale=base_features(env).scale.tolist(),
                                   seed=derive(seed, RBF_STEPS["center_seed_offset"]))


RBF_STEP_3: dict[str, Any] = {**RBF_STEPS, "steps": [3]}
"""One more projection step of :data:`RBF_STEPS` on both envs, run whatever steps 1 and 2 show (declared while they ran,
before any of their results): the linear chain had three steps on Hopper, so the bounded chain gets as many. Step 3
adds 25 episodes of step 2's actor (seed ``derive(seed, 501)``) to the samples of step 2 (step 1's actor's episodes
drawn again with step 2's seed, checked against step 2's record), refits and trains a fresh PPO (``policies/rbf_3``).
Into ``long_horizon/rbf_step3_<env>.json``."""


RBF_STEP_4: dict[str, Any] = {**RBF_STEPS, "steps": [4], "env": "hopper"}
"""A fourth step on Hopper only (declared after step 3's results, before any run of its own). At step 3 one fresh PPO
of three hopped (seed 2, 0.88) and two stood; the iteration's own answer is one more step, whatever it shows:
25 episodes of every step-3 actor join the samples (drawn with seed ``derive(seed, 502)``; the earlier samplers'
episodes are drawn again and checked against step 3's record), refit, fresh PPO (``policies/rbf_4``). Hopper only: the
compute left, and it is where the target is missed. Into ``long_horizon/rbf_step4_hopper.json``."""


def _rbf_file(env: str, cfg: dict) -> Path:
    return OUT.parent / (f"rbf_steps_{env}.json" if cfg is RBF_STEPS else f"rbf_step{cfg['steps'][0]}_{env}.json")


def _rbf_records(env: str) -> list[dict]:
    """Every finished record of the bounded-feature chain (:data:`RBF_STEPS`, :data:`RBF_STEP_3`) for ``env``."""
    from reirl_torch.reproduce import harness

    return [r for c in (RBF_STEPS, RBF_STEP_3, RBF_STEP_4)
            for r in harness.finished_records(_rbf_file(env, c), rbf_steps=c, settings=env_settings(env))]


def _segment_fit_fields(res: Any, F: torch.Tensor, base: Any, data: dict) -> dict:
    """A segment fit's record fields: its status and diagnostics, the tilt's ESS and theta . f spread over the samples
    ``F``, and :func:`reward_metrics` (absorbing)."""
    from reirl_torch.objectives import effective_sample_size

    theta_f = F @ res.theta
    return {"status": res.status, **{f"fit_{a}": v for a, v in res.diagnostics.as_dict().items()},
            "iterations": res.iterations, "num_samples": int(F.shape[0]), "num_features": int(F.shape[1]),
            "tilted_ess": float(effective_sample_size(theta_f)), "theta_f_spread": float(theta_f.max() - theta_f.min()),
            **reward_metrics(res.theta, base, data, True)}


def _actor_probe(env: str, actor_path: Path, theta: torch.Tensor, base: Any, data: dict, cfg: dict, seed: int) -> dict:
    """The argmax probe of a saved actor: :func:`_learned_return_measures` of ``cfg["probe_episodes"]`` of its episodes
    (seed ``seed + cfg["probe_seed_offset"]``) and of the held-out demonstrations, under ``theta``."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.ppo import load_policy

    actor, _ = load_policy(actor_path, log_prob_key=keys.SAMPLING_LOG_PROB)
    traj = collect_episodes(functools.partial(envs.make, env, batch_size=[cfg["probe_episodes"]]), actor,
                            cfg["probe_episodes"], SETTINGS["horizon"], seed=seed + cfg["probe_seed_offset"])
    return {"policy": _learned_return_measures(traj, theta, base, env),
            "expert": _learned_return_measures(data["held_demos"], theta, base, env)}


def run_rbf_steps(env: str = "hopper", cfg: dict | None = None) -> list[dict]:
    """:data:`RBF_STEPS` (or ``cfg``: :data:`RBF_STEP_3`) for ``env`` and seeds :data:`SEEDS`, into
    ``long_horizon/rbf_steps_<env>.json`` (``rbf_step3_<env>.json``; resumable; one process per seed may share the
    file; a seed's step k needs its step k - 1)."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl
    from reirl_torch.ppo import load_policy
    from reirl_torch.seeding import derive

    cfg = cfg or RBF_STEPS
    if cfg.get("env", env) != env:
        raise ValueError(f"these radial-basis steps were declared for {cfg['env']!r}, got {env!r}")
    row = ROWS[cfg["row"]]
    torch.set_num_threads(1)
    H, L = SETTINGS["horizon"], row["segment"]
    out = _rbf_file(env, cfg)
    actor_dir = {k: OUT.parent / "policies" / f"rbf_{k}" for k in range(1, max(cfg["steps"]) + 1)}
    actor_file = lambda k, seed: actor_dir[k] / f"{env}_{cfg['ppo_variant']}_{seed}.pt"  # noqa: E731
    header = {"rbf_steps": cfg, "settings": env_settings(env)}

    def counts(traj: Any, fm: Any) -> torch.Tensor:
        with torch.no_grad():
            return _segment_counts(traj, fm, L)

    def one(key: tuple[int, int]) -> dict:
        seed, k = key
        t0 = time.perf_counter()
        rec: dict[str, Any] = {"env": env, "seed": seed, "step": k, "row": cfg["row"], "l2": cfg["l2"]}
        data = seed_data(seed, env)
        base = rbf_base(seed, env, data)
        fm = AbsorbingFeatures(base)
        f_hat = counts(data["fit_demos"], fm).mean(0)
        parts = [counts(data["samples"], fm)]
        earlier = {r["step"]: r for r in _rbf_records(env) if r["seed"] == seed}
        for j in range(1, k):  # the actors of steps 1 .. k-1 are the samplers of step k
            prev = earlier.get(j)
            if prev is None or "theta" not in prev or not actor_file(j, seed).is_file():
                return {**rec, "status": f"no sampler (step {j} of seed {seed} has no record or actor)"}
            if prev["rbf"]["bandwidth"] != base.bandwidth or prev["rbf"]["centers"] != base.centers.tolist():
                raise RuntimeError(f"seed {seed}: the radial bases differ from step {j}'s record: not the same data")
            actor, _ = load_policy(actor_file(j, seed), log_prob_key=keys.SAMPLING_LOG_PROB)
            tr = collect_episodes(functools.partial(envs.make, env, batch_size=[cfg["episodes"]]), actor,
                                  cfg["episodes"], H, seed=derive(seed, 500 + j - 1))
            parts.append(counts(tr, fm))
            ret = float((tr.td.get((keys.NEXT, keys.REWARD)).reshape(tr.mask.shape) * tr.mask).sum(-1).double().mean())
            if j < k - 1 and abs(ret - earlier[j + 1]["sampler"]["return"]) > 1e-3 * max(1.0, abs(ret)):
                raise RuntimeError(f"seed {seed}: step {j}'s actor's episodes return {ret:.3f}, step {j + 1}'s record "
                                   f"{earlier[j + 1]['sampler']['return']:.3f}: not the same samples")
            rec["sampler"] = {"length": float(tr.lengths.double().mean()), "num_segments": int(parts[-1].shape[0]),
                              "return": ret}
        F = torch.cat(parts)
        res = fit_reirl(f_hat, F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
        p = torch.softmax(F @ res.theta, 0)
        if k > 1:  # the newest sampler: its share of the samples, and the fitted distribution's mass on it
            rec["sampler"].update(share=parts[-1].shape[0] / F.shape[0], mass=float(p[F.shape[0] - parts[-1].shape[0]:].sum()))
        rec.update({
            **_segment_fit_fields(res, F, base, data),
            "rbf": {"centers": base.centers.tolist(), "bandwidth": base.bandwidth},
        })
        rec["fit_wall_s"] = round(time.perf_counter() - t0, 1)
        if res.status != "ok":
            return rec
        run = _fresh_ppo(env, seed, res.theta, base, cfg, actor_dir[k])
        rec.update({a: v for a, v in run.items() if a not in ("env", "seed")})
        rec["probe"] = _actor_probe(env, actor_file(k, seed), res.theta, base, data, cfg, seed)
        return rec

    return _run_steps("rbf_steps", env, cfg["steps"], one, out, header)


def rbf_steps_summary() -> str:
    """Per env and step k of the bounded-feature chain (:data:`RBF_STEPS`, :data:`RBF_STEP_3`): the fit of theta_k,
    the newest sampler's fitted mass against its share, the reward measures (the ratio is
    ``(r expert - r absorbing) / (r still - r absorbing)``, what PPO is paid per lived step for the expert's states
    over a standing one's), the fresh PPO on theta_k, and the argmax probe of its actor pi_k under theta_k."""
    lines = ["| env | step k | fits | tilted ESS (% of N) | newest sampler: mass / share | r expert - r still | "
             "expert / still, vs absorbing | Pearson | fresh PPO on theta_k: normalized per seed | mean ± std | "
             "learned return: pi_k / expert | pi_k above the expert | pi_k on its back | wall per run |", "|" + "---|" * 14]
    for env in ENV_FILES:
        recs = _rbf_records(env)
        for k in sorted({r["step"] for r in recs}):
            rs = sorted((r for r in recs if r["step"] == k), key=lambda r: r["seed"])
            ratio = [_expert_over_still(r) if r.get("reward_expert") is not None and env == "hopper" else None
                     for r in rs]  # no episode ends on HalfCheetah
            newest = [r["sampler"] for r in rs if "sampler" in r and "mass" in r["sampler"]]
            probes = [r["probe"] for r in rs if "probe" in r]
            finals = ["-" if r.get("final_normalized") is None else f"{r['final_normalized']:.2f}" for r in rs]
            walls = [r["wall_time_s"] for r in rs if "wall_time_s" in r]
            back = (_fmt([p["policy"].get("on_its_back") for p in probes]) if env == "halfcheetah" else "-")
            lines.append(
                f"| {env} | {k} | {', '.join(r['status'] for r in rs)} | "
                f"{_fmt([100 * r['tilted_ess'] / r['num_samples'] for r in rs if 'tilted_ess' in r], 1)} | "
                + (f"{_fmt([100 * n['mass'] for n in newest], 1)} % / {_fmt([100 * n['share'] for n in newest], 1)} % | "
                   if newest else "- | ")
                + f"{_fmt(_diff(rs, 'reward_expert', 'reward_still'), 3)} | {_fmt(ratio)} | "
                f"{_fmt([r.get('pearson_expert') for r in rs])} | {', '.join(finals)} | {_fmt([r.get('final_normalized') for r in rs])} | "
                f"{_fmt([p['policy']['learned_return'] for p in probes], 0)} / {_fmt([p['expert']['learned_return'] for p in probes], 0)} | "
                f"{sum(p['policy']['learned_return'] > p['expert']['learned_return'] for p in probes)} of {len(probes)} | {back} | "
                f"{f'{min(walls):.0f}-{max(walls):.0f} s' if walls else '-'} |")
    return "\n".join(lines)


WARM_PROJECTION: dict[str, Any] = {**ITERATED_PPO, "env": "hopper", "theta_step": 3, "start_actor": "iterated_ppo_2",
                                   "ppo_overrides": {"obs_norm": "first_batch"},
                                   "probe_episodes": ARGMAX_PROBE["episodes"], "probe_seed_offset": ARGMAX_PROBE["seed_offset"]}
"""A PPO projection step that continues PPO from the sampler instead of starting a fresh one (declared before its
runs, after the argmax probe; its reason is the probe's Hopper result). Under theta_4 (the refit of projection step 3,
with pi_1 .. pi_3 among the samples) the expert out-earns PPO's policy on every seed, so Hopper's failure is PPO's
search from scratch, and a warm start is where the search changes. theta_4's refit demoted the states of pi_3 (the
fresh PPO actor on theta_3, ``policies/iterated_ppo_2``); this row continues pi_3 on theta_4 for 500k env steps, with
the frozen-reward row's PPO except the one setting a warm start forces: the actor keeps the input statistics it was
trained with (``obs_norm="first_batch"``; the fresh critic takes the same statistics). Hopper only, seeds 0-2; the
comparison is the fresh PPO on theta_4 (0.28 +- 0.01). Ends with the argmax probe of the final actor under theta_4.
Into ``long_horizon/warm_projection_hopper.json``, actors in ``policies/warm_projection``."""


def run_warm_projection(env: str = "hopper") -> list[dict]:
    """:data:`WARM_PROJECTION` for seeds :data:`SEEDS` (resumable; one process per seed may share the file)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_ppo_mujoco

    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes
    from reirl_torch.ppo import load_policy

    cfg = WARM_PROJECTION
    if env != cfg["env"]:
        raise ValueError(f"the warm-started projection step was declared for {cfg['env']!r}, got {env!r}")
    torch.set_num_threads(1)
    base = base_features(env)
    steps = {(r["seed"], r["step"]): r for r in json.loads((OUT.parent / f"iterated_ppo_steps_{env}.json").read_text())["records"]}
    policy_dir = OUT.parent / "policies" / "warm_projection"
    out = OUT.parent / f"warm_projection_{env}.json"

    def one(seed: int) -> dict:
        fit = steps.get((seed, cfg["theta_step"]))
        if fit is None or fit["status"] != "ok":
            return {"env": env, "seed": seed, "status": "no fit" if fit is None else f"failed fit ({fit['status']})"}
        theta = torch.tensor(fit["theta"], dtype=torch.float64)
        start = OUT.parent / "policies" / cfg["start_actor"] / f"{env}_{cfg['ppo_variant']}_{seed}.pt"
        actor, _ = load_policy(start)
        run = bench_ppo_mujoco.run_one(env, cfg["ppo_variant"], seed, cfg["frames"], policy_dir,
                                       reward=ppo_reward(theta, base), actor=actor, overrides=cfg["ppo_overrides"])
        ref = _reference_returns(env, seed, cfg["eval_episodes"])
        final, _ = load_policy(policy_dir / f"{env}_{cfg['ppo_variant']}_{seed}.pt", log_prob_key=keys.SAMPLING_LOG_PROB)
        traj = collect_episodes(functools.partial(envs.make, env, batch_size=[cfg["probe_episodes"]]), final,
                                cfg["probe_episodes"], SETTINGS["horizon"], seed=seed + cfg["probe_seed_offset"])
        demos, _, held = demo_split(seed, env)  # the seed's held-out demonstrations, as seed_data's
        return {**run, "status": "ok", "reference": ref, "final_normalized": _normalized(run["final"], ref),
                "curve_normalized": [_normalized(c["return"], ref) for c in run["curve"]],
                "probe": {"policy": _learned_return_measures(traj, theta, base, env),
                          "expert": _learned_return_measures(demos[held], theta, base, env)}}

    header = {"warm_projection": cfg, "settings": env_settings(env)}
    return _run_shared(
        list(SEEDS), one, out,
        summarize=_final_normalized,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] warm projection {env} seed {k}: {r.get('final', r['status'])}", flush=True),
    )


def warm_projection_summary() -> str:
    """:data:`WARM_PROJECTION` beside the fresh PPO on the same reward theta_4: normalized return at the first
    evaluation, half-way and at the end, and the argmax probe of the final actor under theta_4 (the fresh actor's
    from :func:`run_argmax_probe`'s records)."""
    path = OUT.parent / f"warm_projection_{WARM_PROJECTION['env']}.json"
    rs = sorted(json.loads(path.read_text())["records"] if path.is_file() else [], key=lambda r: r["seed"])
    rs = [r for r in rs if r.get("status") == "ok"]
    fresh_path = OUT.parent / f"iterated_ppo_steps_{WARM_PROJECTION['env']}.json"
    fresh = sorted((r for r in (json.loads(fresh_path.read_text())["records"] if fresh_path.is_file() else [])
                    if r["step"] == WARM_PROJECTION["theta_step"] and "final_normalized" in r), key=lambda r: r["seed"])
    probe_path = OUT.parent / f"argmax_probe_{WARM_PROJECTION['env']}.json"
    fresh_probe = {r["seed"]: {"policy": r["policy"], "expert": r["expert"]} for r in
                   (json.loads(probe_path.read_text())["records"] if probe_path.is_file() else [])
                   if r["k"] == WARM_PROJECTION["theta_step"] + 1}  # pi_4, trained on theta_4
    fresh = [{**r, "probe": fresh_probe[r["seed"]]} if r["seed"] in fresh_probe else r for r in fresh]
    lines = ["| PPO on theta_4 | seeds | first evaluation | half-way | final, per seed | mean ± std | learned return: "
             "final actor / expert | above the expert | true return | episode length | wall per run |", "|" + "---|" * 11]
    for name, recs in (("fresh, from scratch (projection step 3)", fresh), ("continued from pi_3", rs)):
        if not recs:
            continue
        curve = [r["curve_normalized"] for r in recs]
        probes = [r["probe"] for r in recs if "probe" in r]
        finals = ", ".join(f"{r['final_normalized']:.2f}" for r in recs)
        lines.append(
            f"| {name} | {', '.join(str(r['seed']) for r in recs)} | {_fmt([c[0] for c in curve])} "
            f"({recs[0]['curve'][0]['frames'] // 1000}k) | "
            f"{_fmt([c[len(c) // 2] for c in curve])} | {finals} | "
            f"{_fmt([r['final_normalized'] for r in recs])} | "
            + (f"{_fmt([p['policy']['learned_return'] for p in probes], 0)} / {_fmt([p['expert']['learned_return'] for p in probes], 0)} | "
               f"{sum(p['policy']['learned_return'] > p['expert']['learned_return'] for p in probes)} of {len(probes)} | "
               f"{_fmt([p['policy']['true_return'] for p in probes], 0)} | {_fmt([p['policy']['length'] for p in probes], 0)} | "
               if probes else "- | - | - | - | ")
            + f"{min(r['wall_time_s'] for r in recs):.0f}-{max(r['wall_time_s'] for r in recs):.0f} s |")
    return "\n".join(lines)


COVERAGE: dict[str, Any] = {"env": "halfcheetah", "rewards": ["linear theta_1 (l2 = 1)", "rbf theta_1"]}
"""Where HalfCheetah's background samples are, and what the learned rewards pay there (a diagnostic of the stored
data and fitted thetas, no training; declared after :data:`RBF_STEPS`' step 1 put every fresh PPO on its back, which
is its reason). Per seed and sampler component: the share of lived states with the torso pitched past 90 degrees
(on its back; also after a full turn), and the mean per-step reward ``theta_base . f(s)`` of the component's on-back
and upright states under theta_1 of the linear row (``mixU_abs_g1_seg20``, l2 = 1) and of :data:`RBF_STEPS`, beside
the held-out demonstrations'. Also how many of the radial bases' centers are on its back. Into
``long_horizon/coverage_halfcheetah.json``."""


def run_coverage(env: str = "halfcheetah") -> list[dict]:
    """:data:`COVERAGE` for seeds :data:`SEEDS`."""
    from reirl_torch import keys

    if env != COVERAGE["env"]:
        raise ValueError(f"the coverage diagnostic was declared for {COVERAGE['env']!r}, got {env!r}")
    torch.set_num_threads(1)
    lin = base_features(env)
    fits = json.loads(ENV_FILES[env]["out"].read_text())["records"]
    rbf = {r["seed"]: r for r in _rbf_records(env) if r["step"] == 1}
    names = ["uniform", *[f"bc_sigma{s}" for s in SETTINGS["bc_sigmas"]]]

    def one(seed: int) -> dict:
        data = seed_data(seed, env)
        rb = rbf_base(seed, env, data)
        if seed not in rbf or rbf[seed]["rbf"]["centers"] != rb.centers.tolist():
            return {"env": env, "seed": seed, "status": "no rbf step-1 record with these centers"}
        th_lin = torch.tensor(next(r for r in fits if r["row"] == RECOVER_PRIOR["row"] and r["l2"] == RECOVER_PRIOR["l2"]
                                   and r["seed"] == seed)["theta"], dtype=torch.float64)[: lin.num_features]
        th_rbf = torch.tensor(rbf[seed]["theta"], dtype=torch.float64)[: rb.num_features]

        def per_state(traj: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
            with torch.no_grad():
                r_lin = lin(traj.td).to(torch.float64) @ th_lin
                r_rbf = rb(traj.td).to(torch.float64) @ th_rbf
            back = traj.td.get((keys.NEXT, keys.OBSERVATION))[..., 1].abs() > math.pi / 2
            return traj.lived, back, r_lin, r_rbf

        mean = lambda x, m: float(x[m].mean()) if bool(m.any()) else None  # noqa: E731
        live, back, r_lin, r_rbf = per_state(data["samples"])
        comps, start = {}, 0
        for name, n in zip(names, [int(v) for v in data["sizes"]]):
            sl = slice(start, start + n)
            start += n
            L, B = live[sl], back[sl] & live[sl]
            comps[name] = {"on_its_back": float(B.sum() / L.sum()),
                           "linear": {"on_its_back": mean(r_lin[sl], B), "upright": mean(r_lin[sl], L & ~back[sl])},
                           "rbf": {"on_its_back": mean(r_rbf[sl], B), "upright": mean(r_rbf[sl], L & ~back[sl])}}
        e_live, e_back, e_lin, e_rbf = per_state(data["held_demos"])
        pitch = data["held_demos"].td.get((keys.NEXT, keys.OBSERVATION))[..., 1][e_live]
        centers = rb.centers * rb.scale
        # the linear chain's weights (per demonstration std) on the pitch (x1) and the forward velocity (x8)
        chain = [th_lin.tolist()]
        for path, step in ((OUT.parent / f"iterated_ppo_{env}.json", None), (OUT.parent / f"iterated_ppo_steps_{env}.json", 2)):
            if path.is_file():
                chain += [r["theta"] for r in json.loads(path.read_text())["records"]
                          if r["seed"] == seed and r.get("step") == step and "theta" in r]
        idx = {n: lin.feature_names.index(n) for n in ("x1", "x8")}
        return {"env": env, "seed": seed, "status": "ok", "components": comps,
                "expert": {"on_its_back": float((e_back & e_live).sum() / e_live.sum()), "pitch_median": float(pitch.median()),
                           "linear": {"on_its_back": mean(e_lin, e_back & e_live), "upright": mean(e_lin, e_live & ~e_back)},
                           "rbf": {"on_its_back": mean(e_rbf, e_back & e_live), "upright": mean(e_rbf, e_live & ~e_back)}},
                "linear_chain_weights": [{"theta": k + 1, "pitch": t[idx["x1"]], "x_velocity": t[idx["x8"]]}
                                         for k, t in enumerate(chain)],
                "centers_on_its_back": int((centers[:, 1].abs() > math.pi / 2).sum()), "num_centers": int(centers.shape[0])}

    return _run_shared(
        list(SEEDS), one, OUT.parent / f"coverage_{env}.json",
        summarize=lambda recs: None,
        header={"coverage": COVERAGE, "rbf_steps": RBF_STEPS, "settings": env_settings(env)},
        on_record=lambda k, r: print(f"[long_horizon] coverage {env} seed {k}: {r['status']}", flush=True),
    )


def coverage_summary() -> str:
    """:data:`COVERAGE`'s table: per sampler component, the share of its states on its back and the per-step reward
    there and upright, under the linear and the radial-basis theta_1 (mean ± std over the seeds)."""
    path = OUT.parent / f"coverage_{COVERAGE['env']}.json"
    rs = [r for r in (json.loads(path.read_text())["records"] if path.is_file() else []) if r["status"] == "ok"]
    if not rs:
        return "(no coverage records)"
    lines = ["| states | seeds | share on its back | linear reward: on its back | linear: upright | rbf reward: on its back | "
             "rbf: upright |", "|" + "---|" * 7]
    rows = [(f"{name} samples", [r["components"][name] for r in rs]) for name in rs[0]["components"]]
    for name, c in rows + [("held-out demonstrations", [r["expert"] for r in rs])]:
        lines.append(f"| {name} | {len(rs)} | {_fmt([x['on_its_back'] for x in c])} | "
                     f"{_fmt([x['linear']['on_its_back'] for x in c], 3)} | {_fmt([x['linear']['upright'] for x in c], 3)} | "
                     f"{_fmt([x['rbf']['on_its_back'] for x in c], 3)} | {_fmt([x['rbf']['upright'] for x in c], 3)} |")
    e = [r["expert"] for r in rs]
    lines.append(f"\nradial-basis centers on its back: {', '.join(str(r['centers_on_its_back']) for r in rs)} "
                 f"of {rs[0]['num_centers']} (per seed); the held-out demonstrations' median pitch: "
                 f"{_fmt([x['pitch_median'] for x in e])} rad")
    lines += ["", "| linear theta_k | weight on the pitch | weight on the forward velocity |", "|---|---|---|"]
    for k in sorted({w["theta"] for r in rs for w in r["linear_chain_weights"]}):
        ws = [w for r in rs for w in r["linear_chain_weights"] if w["theta"] == k]
        lines.append(f"| {k} | {_fmt([w['pitch'] for w in ws], 3)} | {_fmt([w['x_velocity'] for w in ws], 3)} |")
    return "\n".join(lines)


CV_L2: dict[str, Any] = {**ITERATED_PPO, "features": ["linear", "rbf"], "l2_grid": [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0],
                         "folds": 5, "fold_seed_offset": 800, "probe_episodes": ARGMAX_PROBE["episodes"],
                         "probe_seed_offset": ARGMAX_PROBE["seed_offset"]}
"""The frozen-reward row with the prior chosen from held-out demonstrations instead of by hand (declared before any of
its runs, selections included). Every learned reward above used l2 = 1, the project's default, chosen because it
made the maximizer finite, not from the data; the HalfCheetah verdict (l2 = 0: 1.10, l2 = 1: 1.33) and the reward's
margin over standing on Hopper both depend on it. Settings:

* the ``mixU_abs_g1_seg20`` row on the seed's background samples (20-step segments, U = the samplers' mixture,
  ln w = 0), with each of two feature maps: the linear map of :func:`base_features` and :func:`rbf_base`'s radial
  bases (the same centers as :data:`RBF_STEPS`' step 1), each plus the absorbing indicator;
* l2 by ``select_regularization``: 5 folds (seed ``derive(seed, 800)``) over the 10 fit demonstrations and the
  sampled episodes, each fold holding out *whole episodes* (``demo_groups`` / ``sample_groups``: the segments of one
  episode are not independent), over the declared grid ``l2 in {0.01, 0.1, 1, 10, 100, 1000}`` (the library's
  default), the one-standard-error rule. The rule with folds over segments is computed beside it for comparison
  and not used;
* theta: ``fit_reirl`` at the chosen l2 on every fit segment and sample; a fresh PPO from scratch on it for 500k env
  steps (the ``reirl_frozen`` row's PPO, seeds, evaluation), actors in ``policies/cv_l2_<features>``, then the argmax
  probe's 10 episodes of the actor under that theta. Where the rule picks l2 = 1 the fit is the one already
  recorded and the PPO run repeats a recorded run with the same seed: it is run again all the same (a check that
  the record depends only on its own settings).

A record is one (env, seed, features), in ``long_horizon/cv_l2_<env>.json``; Hopper runs first (its targets are the
ones missed)."""

_SEED_DATA_CACHE: dict[tuple[int, str], dict] = {}


def _seed_features(seed: int, env: str, feats: str) -> tuple[dict, Any, Any]:
    """The seed's :func:`seed_data` (cached per process), its base map (``"linear"``: :func:`base_features`,
    ``"rbf"``: :func:`rbf_base`) and that map plus the absorbing indicator."""
    from reirl_torch.features import AbsorbingFeatures

    if (seed, env) not in _SEED_DATA_CACHE:
        _SEED_DATA_CACHE[(seed, env)] = seed_data(seed, env)
    data = _SEED_DATA_CACHE[(seed, env)]
    base = base_features(env) if feats == "linear" else rbf_base(seed, env, data)
    return data, base, AbsorbingFeatures(base)


def run_cv_l2(env: str = "hopper") -> list[dict]:
    """:data:`CV_L2` for ``env`` and seeds :data:`SEEDS` (resumable; one process per seed may share the file)."""
    from reirl_torch.fit import fit_reirl
    from reirl_torch.selection import select_regularization
    from reirl_torch.seeding import derive

    cfg = CV_L2
    torch.set_num_threads(1)
    H, L = SETTINGS["horizon"], ROWS[cfg["row"]]["segment"]
    out = OUT.parent / f"cv_l2_{env}.json"
    header = {"cv_l2": cfg, "settings": env_settings(env)}

    def counts(traj: Any, fm: Any) -> tuple[torch.Tensor, torch.Tensor]:
        seg, source = traj.to_absorbing(H).segments(L, return_source=True)
        with torch.no_grad():
            return seg.feature_counts(fm, 1.0).to(torch.float64), source

    def one(key: tuple[int, str]) -> dict:
        seed, feats = key
        t0 = time.perf_counter()
        data, base, fm = _seed_features(seed, env, feats)
        D, demo_groups = counts(data["fit_demos"], fm)
        F, sample_groups = counts(data["samples"], fm)
        grid = {"l2": cfg["l2_grid"], "epsilon_scale": [0.0]}
        kw = {"grid": grid, "folds": cfg["folds"], "seed": derive(seed, cfg["fold_seed_offset"]), "tol": SETTINGS["tol"],
              "max_iter": SETTINGS["max_iter"]}
        table = select_regularization(D, F, None, 0.0, demo_groups=demo_groups, sample_groups=sample_groups, **kw)
        plain = select_regularization(D, F, None, 0.0, **kw)
        l2 = float(table["choice"]["l2"])
        res = fit_reirl(D.mean(0), F, None, 0.0, l2=l2, tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"], warn=False)
        rec: dict[str, Any] = {
            "env": env, "seed": seed, "features": feats, "row": cfg["row"], "l2": l2, "selection": table,
            "segment_fold_choice": plain["choice"], "segment_fold_grid": plain["grid"],
            **_segment_fit_fields(res, F, base, data),
        }
        if feats == "rbf":
            rec["rbf"] = {"centers": base.centers.tolist(), "bandwidth": base.bandwidth}
        rec["fit_wall_s"] = round(time.perf_counter() - t0, 1)
        print(f"[long_horizon] cv_l2 {env} seed {seed} {feats}: l2 = {l2:g} (segment folds: "
              f"{plain['choice']['l2']:g}), fit {res.status}, {rec['fit_wall_s']} s", flush=True)
        if res.status != "ok" or not res.converged:
            return rec
        actor_dir = OUT.parent / "policies" / f"cv_l2_{feats}"
        run = _fresh_ppo(env, seed, res.theta, base, cfg, actor_dir)
        rec.update({a: v for a, v in run.items() if a not in ("env", "seed")})
        rec["probe"] = _actor_probe(env, actor_dir / f"{env}_{cfg['ppo_variant']}_{seed}.pt", res.theta, base, data, cfg, seed)
        return rec

    key_of = lambda r: (r["seed"], r["features"])  # noqa: E731
    summarize = lambda recs: {f"{r['seed']}/{r['features']}": r.get("final_normalized", r["status"]) for r in recs}  # noqa: E731
    return _run_shared(
        [(s, f) for s in SEEDS for f in cfg["features"]], one, out,
        key_of=key_of,
        summarize=summarize,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] cv_l2 {env} seed/features {k}: {r.get('final', r['status'])}", flush=True),
    )


def cv_l2_summary() -> str:
    """:data:`CV_L2`'s table: per env and feature map, the held-out rule's l2 per seed (whole-episode folds; the
    segment-fold rule's beside it), its held-out score against l2 = 1's, the fit, the reward measures, the fresh PPO
    on it and the same features' l2 = 1 row (the linear ``reirl_frozen`` row, radial-basis step 1)."""
    from reirl_torch.reproduce import harness

    lines = ["| env | features | l2 per seed (folds over episodes) | folds over segments | best at the grid's edge | "
             "held-out score per segment: chosen / l2 = 1 | fits | tilted ESS (% of N) | expert / still, vs absorbing | "
             "Pearson | fresh PPO: normalized per seed | mean ± std | learned return: policy / expert | "
             "same features at l2 = 1: per seed | wall per run |", "|" + "---|" * 15]
    for env in ENV_FILES:
        out = OUT.parent / f"cv_l2_{env}.json"
        recs = harness.finished_records(out, cv_l2=CV_L2, settings=env_settings(env)) if out.is_file() else []
        ref_lin = OUT.parent / f"recover_{env}_l2_1.json"
        at_1 = {"linear": {r["seed"]: r.get("final_normalized") for r in
                           (json.loads(ref_lin.read_text())["records"] if ref_lin.is_file() else [])},
                "rbf": {r["seed"]: r.get("final_normalized") for r in _rbf_records(env) if r["step"] == 1}}
        for feats in CV_L2["features"]:
            rs = sorted((r for r in recs if r["features"] == feats), key=lambda r: r["seed"])
            if not rs:
                continue
            score = lambda r, l2: next(g["mean"] for g in r["selection"]["grid"] if g["l2"] == l2)  # noqa: E731
            ratio = [_expert_over_still(r) if env == "hopper" else None for r in rs]
            probes = [r["probe"] for r in rs if "probe" in r]
            fin = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
            walls = [r["wall_time_s"] for r in rs if "wall_time_s" in r]
            edge = [r["selection"].get("best_at_grid_edge") or ("smallest l2" if r["selection"]["best"]["l2"] == min(CV_L2["l2_grid"])
                                                               else "largest l2" if r["selection"]["best"]["l2"] == max(CV_L2["l2_grid"]) else "no")
                    for r in rs]
            lines.append(
                f"| {env} | {feats} | {', '.join(format(r['l2'], 'g') for r in rs)} | "
                f"{', '.join(format(r['segment_fold_choice']['l2'], 'g') for r in rs)} | {', '.join(edge)} | "
                f"{_fmt([score(r, r['l2']) for r in rs], 3)} / {_fmt([score(r, 1.0) for r in rs], 3)} | "
                f"{', '.join(r['status'] for r in rs)} | {_fmt([100 * r['tilted_ess'] / r['num_samples'] for r in rs], 1)} | "
                f"{_fmt(ratio)} | {_fmt([r.get('pearson_expert') for r in rs])} | "
                f"{', '.join(fin(r.get('final_normalized')) for r in rs)} | {_fmt([r.get('final_normalized') for r in rs])} | "
                f"{_fmt([p['policy']['learned_return'] for p in probes], 0)} / {_fmt([p['expert']['learned_return'] for p in probes], 0)} | "
                f"{', '.join(fin(at_1[feats].get(r['seed'])) for r in rs)} | "
                f"{f'{min(walls):.0f}-{max(walls):.0f} s' if walls else '-'} |")
    return "\n".join(lines)


CURVE_POINTS = (200_704, 401_408, 600_064, 800_768, 1_001_472)
"""The evaluation points :func:`curves_summary` reads (the 1M runs' own, every second one)."""


ONLINE: dict[str, Any] = {"row": "mixU_abs_g1_seg20", "l2": 1.0, "features": ["linear", "rbf"], "round_iterations": 24,
                          "rounds": 10, "episodes": 25, "episode_seed_offset": 900, "frames": 500_000,
                          "ppo_variant": "normalized", "eval_episodes": 10, "frozen_frames": 500_000,
                          "probe_episodes": ARGMAX_PROBE["episodes"], "probe_seed_offset": ARGMAX_PROBE["seed_offset"]}
"""Online iterated RE-IRL: the reward is refitted on the current policy's samples while the same PPO goes on (declared
before any of its runs, after the projection chains and the held-out prior had been seen; they are the reason).

The projection chains retrain PPO from scratch after every refit: 500k env steps per refit, so three or four refits
in 2M steps, and each fresh PPO found another standing posture before the next refit could demote it. Guided cost
learning (Finn et al., 2016) and GAIL interleave instead: the reward moves while one policy learns, so a posture the
policy settles in is demoted while the policy is still in it. Settings:

* one PPO from scratch with the frozen-reward row's PPO (``normalized``, 500k env steps, the same seeds and
  evaluation); its first reward theta_0 is the l2 = 1 fit of ``mixU_abs_g1_seg20`` on the seed's background samples
  (the frozen-reward row's reward, fitted again here);
* every 24 PPO iterations (49,152 env steps; rounds m = 1..10 at iterations 24, ..., 240), 25 episodes of the current
  stochastic actor (seed ``derive(seed, 900 + m)``) join the background samples as one more component of U (the
  mixture of every sampler so far, so ln w = 0 on every segment); theta_m is the refit with the same f_hat, l2 = 1
  and tolerance, started from theta_(m-1) (with l2 > 0 the dual has one maximizer, so the start changes only the
  iterations), and it replaces PPO's reward in place (``train_ppo(iteration_hook=...)``). PPO's critic, optimizer,
  running observation statistics, running return scale and the reward's first-batch standardization go on;
* a refit that is not a valid fit (bounded, attained, converged) stops the run: the record is a failed fit;
* env steps: 500k of PPO plus 250k of sampler episodes, 750k in all (the issue allows 1M);
* two rows per run: **online** (the online PPO's final actor, the RE-IRL + PPO row) and **frozen** (a fresh PPO from
  scratch on the last theta for 500k env steps, the ``reirl_frozen`` row of this reward); the argmax probe of both
  actors under the last theta;
* features: the linear map of :func:`base_features` and :func:`rbf_base`'s radial bases (:data:`RBF_STEPS`' centers),
  each plus the absorbing indicator; linear first. Declared for Hopper, where the targets are missed; HalfCheetah
  only if the compute allows.

A record is one (env, seed, features), in ``long_horizon/online_<env>.json``; actors in ``policies/online_<features>``
and ``policies/online_frozen_<features>``."""


ONLINE_HALFCHEETAH: dict[str, Any] = {**ONLINE, "features": ["linear"], "frozen_frames": 0}
""":data:`ONLINE` on HalfCheetah, linear features, the online row only (declared after the Hopper runs had started,
before any HalfCheetah run; the reason is the compute left, not a result). The open question there is the online
row: whether the interleaved refits keep the upright, faster gait that the frozen l2 = 1 reward trains (1.33), or
follow the demonstrator's posture onto its back as the projection chain did (0.62, then 0.01). No fresh PPO on the
last theta (``frozen_frames`` 0). Into ``long_horizon/online_halfcheetah.json``."""

ONLINE_BY_ENV: dict[str, dict[str, Any]] = {"hopper": ONLINE, "halfcheetah": ONLINE_HALFCHEETAH}

ONLINE_LONG: dict[str, Any] = {**ONLINE, "features": ["linear"], "round_iterations": 12, "rounds": 32, "episodes": 6,
                               "frames": 800_000}
""":data:`ONLINE` with the rest of the issue's 1M env steps, and refits twice as often (declared after the
:data:`ONLINE` runs, before any of its own; Hopper, linear features). The reasons are two properties of those runs,
not their PPO results: the linear reward's expert / still ratio was still rising at round 10 (2.59 -> 2.66), and the
online PPO had settled in a standing posture by round 2, so a refit every 49k env steps came after PPO had converged
where the next refit demotes. Settings: one PPO of 800k env steps (391 iterations); a refit every 12 iterations
(24,576 env steps; rounds m = 1..32, the last at 786k) on 6 new episodes of the current stochastic actor (seed
``derive(seed, 900 + m)``); everything else as :data:`ONLINE` (f_hat, l2 = 1, tolerance, the sampler mixture, the
failed-fit rule, a fresh PPO of 500k env steps on the last theta, the probes). Env steps of the online row: 800,768 of
PPO plus at most 192,000 of sampler episodes, so at most 992,768. Radial bases are not run: their ratio had flattened
(2.13 -> 2.16), and the compute covers one feature map. Into ``long_horizon/online_long_hopper.json``; actors in
``policies/online_long_linear`` and ``policies/online_long_frozen_linear``."""

ONLINE_WIDE: dict[str, Any] = {**ONLINE, "features": ["linear"], "episodes": 48}
""":data:`ONLINE` with the rest of the issue's 1M env steps spent on sampler episodes instead: 48 episodes of the
current actor per refit instead of 25 (declared after the :data:`ONLINE_LONG` runs, before any of its own; Hopper,
linear features). The reason is a property of those runs' fits, not of their PPO results: the expert / still ratio
followed the number of sampler env steps of the standing policy (:data:`ONLINE` at round 7 and :data:`ONLINE_LONG`
at round 32 are level at about 175-190k of them: 2.43 and 2.47), not the number of refits. Settings: as
:data:`ONLINE` (one PPO of 500k env steps, a refit every 24 iterations, 10 refits, f_hat, l2 = 1, tolerance, the
sampler mixture, the failed-fit rule, a fresh PPO of 500k env steps on the last theta, the probes), with 48 episodes
per refit (seed ``derive(seed, 900 + m)``). Env steps of the online row: 501,760 of PPO plus at most 480,000 of
sampler episodes, so at most 981,760. Into ``long_horizon/online_wide_hopper.json``; actors in
``policies/online_wide_linear`` and ``policies/online_wide_frozen_linear``."""

ONLINE_FROZEN_HALFCHEETAH: dict[str, Any] = {**ONLINE_HALFCHEETAH, "frozen_frames": 500_000}
"""The fresh PPO from scratch on the last theta of each :data:`ONLINE_HALFCHEETAH` run: the ``reirl_frozen`` row of
HalfCheetah's online reward, left out there for the compute (declared after those runs, before its own; the reason
is the targets table's empty cell, not a result). 500k env steps of the same ``normalized`` PPO, seeds and evaluation
as every frozen row here, and the argmax probe. It reads the finished online records
(``long_horizon/online_halfcheetah.json``) and writes ``long_horizon/online_frozen_halfcheetah.json``; actors in
``policies/online_frozen_linear``, as :func:`run_online` would have put them."""


class _FailedRefit(Exception):
    """Raised by :func:`run_online`'s hook when a refit is not a valid fit: it stops the PPO run."""


def run_online(env: str = "hopper", cfg: dict | None = None, tag: str = "") -> list[dict]:
    """Online iterated RE-IRL, ``cfg`` (default :data:`ONLINE`, :data:`ONLINE_HALFCHEETAH` on HalfCheetah) for ``env``
    and seeds :data:`SEEDS` (resumable; one process per seed may share the file), into ``online<tag>_<env>.json``."""
    from dataclasses import asdict

    from reirl_torch import envs, keys
    from reirl_torch.adaptive import ppo_round_rebuild
    from reirl_torch.collection import collect_episodes
    from reirl_torch.fit import fit_reirl
    from reirl_torch.seeding import derive

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_ppo_mujoco

    cfg = cfg or ONLINE_BY_ENV[env]
    torch.set_num_threads(1)
    H, L = SETTINGS["horizon"], ROWS[cfg["row"]]["segment"]
    out = OUT.parent / f"online{tag}_{env}.json"
    header = {"online": cfg, "settings": env_settings(env)}
    env_fn = functools.partial(envs.make, env, batch_size=[cfg["episodes"]])

    def one(key: tuple[int, str]) -> dict:
        seed, feats = key
        t0 = time.perf_counter()
        data, base, fm = _seed_features(seed, env, feats)

        def counts(traj: Any) -> torch.Tensor:
            with torch.no_grad():
                return _segment_counts(traj, fm, L)

        f_hat = counts(data["fit_demos"]).mean(0)
        Fs = [counts(data["samples"])]

        def fit(F: torch.Tensor, init: torch.Tensor | None) -> Any:
            return fit_reirl(f_hat, F, None, 0.0, l2=cfg["l2"], tol=SETTINGS["tol"], max_iter=SETTINGS["max_iter"],
                             theta_init=init, warn=False)

        res = fit(Fs[0], None)
        rec: dict[str, Any] = {"env": env, "seed": seed, "features": feats, "row": cfg["row"], "l2": cfg["l2"]}
        rounds = [{"round": 0, "frames": 0, **_segment_fit_fields(res, Fs[0], base, data)}]
        rec["rounds"] = rounds
        if res.status != "ok" or not res.converged:
            return {**rec, "status": f"failed fit at round 0 ({res.status})"}
        reward = ppo_reward(res.theta, base)
        state = {"theta": res.theta}

        def hook(actor: Any, it: int, frames: int) -> None:
            m = (it + 1) // cfg["round_iterations"]
            if (it + 1) % cfg["round_iterations"] or m > cfg["rounds"]:
                return
            sampler = ppo_round_rebuild({"config": asdict(actor.policy_config), "weights": actor.state_dict()}, None)
            tr = collect_episodes(env_fn, sampler, cfg["episodes"], H, seed=derive(seed, cfg["episode_seed_offset"] + m))
            Fs.append(counts(tr))
            F = torch.cat(Fs)
            r = fit(F, state["theta"])
            with torch.no_grad():
                lived = base(tr.td).to(torch.float64)[tr.lived]
            true = (tr.td.get((keys.NEXT, keys.REWARD)).reshape(tr.mask.shape) * tr.mask).sum(-1).double()
            rounds.append({
                "round": m, "frames": frames, **_segment_fit_fields(r, F, base, data),
                "sampler_length": float(tr.lengths.double().mean()), "sampler_return": float(true.mean()),
                "sampler_share": Fs[-1].shape[0] / F.shape[0],
                "sampler_mass": float(torch.softmax(F @ r.theta, 0)[-Fs[-1].shape[0]:].sum()),
                "sampler_reward": float((lived @ r.theta[: base.num_features]).mean()),
                "fit_theta_init": "previous round"})
            print(f"[long_horizon] online {env} seed {seed} {feats} round {m} ({frames} frames): fit {r.status}, "
                  f"sampler length {rounds[-1]['sampler_length']:.0f}, return {rounds[-1]['sampler_return']:.0f}", flush=True)
            if r.status != "ok" or not r.converged:
                raise _FailedRefit(f"failed fit at round {m} ({r.status})")
            state["theta"] = r.theta
            reward.theta.copy_(ppo_reward(r.theta, base).theta)

        try:
            run = bench_ppo_mujoco.run_one(env, cfg["ppo_variant"], seed, cfg["frames"],
                                           OUT.parent / "policies" / f"online{tag}_{feats}", reward=reward, iteration_hook=hook)
        except _FailedRefit as e:
            return {**rec, "status": str(e)}
        ref = _reference_returns(env, seed, cfg["eval_episodes"])
        theta = state["theta"]
        rec.update({"status": "ok", "theta": theta.tolist(), "reference": ref,
                    "online": {**{a: v for a, v in run.items() if a not in ("env", "seed")},
                               "final_normalized": _normalized(run["final"], ref),
                               "curve_normalized": [_normalized(c["return"], ref) for c in run["curve"]]}})
        rec["online"]["probe"] = _actor_probe(env, OUT.parent / "policies" / f"online{tag}_{feats}" / f"{env}_{cfg['ppo_variant']}_{seed}.pt",
                                              theta, base, data, cfg, seed)
        if feats == "rbf":
            rec["rbf"] = {"centers": base.centers.tolist(), "bandwidth": base.bandwidth}
        rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
        if not cfg["frozen_frames"]:
            return rec
        rec["frozen"] = _online_frozen_row(env, seed, feats, theta, base, data, cfg, tag)
        rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
        return rec

    key_of = lambda r: (r["seed"], r["features"])  # noqa: E731
    summarize = lambda recs: {f"{r['seed']}/{r['features']}": [r.get(k, {}).get("final_normalized", r["status"])  # noqa: E731
                                                               for k in ("online", "frozen")] for r in recs}
    return _run_shared(
        [(s, f) for f in cfg["features"] for s in SEEDS], one, out,
        key_of=key_of,
        summarize=summarize,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] online {env} seed/features {k}: {r['status']}", flush=True),
    )


def _online_frozen_row(env: str, seed: int, feats: str, theta: torch.Tensor, base: Any, data: dict, cfg: dict,
                       tag: str) -> dict:
    """The ``reirl_frozen`` row of an online run: a fresh PPO from scratch on its last ``theta`` for
    ``cfg["frozen_frames"]`` env steps (:func:`_fresh_ppo`), its actor in ``policies/online<tag>_frozen_<feats>``, and
    its argmax probe under ``theta``."""
    frozen_dir = OUT.parent / "policies" / f"online{tag}_frozen_{feats}"
    frozen = _fresh_ppo(env, seed, theta, base, {**cfg, "frames": cfg["frozen_frames"]}, frozen_dir)
    row = {a: v for a, v in frozen.items() if a not in ("env", "seed", "reference")}
    row["probe"] = _actor_probe(env, frozen_dir / f"{env}_{cfg['ppo_variant']}_{seed}.pt", theta, base, data, cfg, seed)
    return row


def _online_records(env: str, cfg: dict, tag: str = "") -> list[dict]:
    """The finished records of ``cfg``'s online runs on ``env`` (``online<tag>_<env>.json``), none if not run."""
    from reirl_torch.reproduce import harness

    out = OUT.parent / f"online{tag}_{env}.json"
    return harness.finished_records(out, online=cfg, settings=env_settings(env)) if out.is_file() else []


def _online_frozen_file(env: str) -> Path:
    """Where :func:`run_online_frozen` writes ``env``'s records."""
    return OUT.parent / f"online_frozen_{env}.json"


def run_online_frozen(env: str = "halfcheetah") -> list[dict]:
    """:data:`ONLINE_FROZEN_HALFCHEETAH`: the fresh PPO on the last theta of each finished :data:`ONLINE_HALFCHEETAH`
    run, for seeds :data:`SEEDS` (resumable; one process per seed may share the file). A seed whose online run is
    missing is refused before any work; one whose online run failed gets a record saying so, and no PPO."""
    if env != "halfcheetah":
        raise SystemExit(f"bench_long_horizon --online-frozen: HalfCheetah only (Hopper's online runs have their "
                         f"frozen row), got --env={env}")
    cfg = ONLINE_FROZEN_HALFCHEETAH
    torch.set_num_threads(1)
    online = {(r["seed"], r["features"]): r for r in _online_records(env, ONLINE_HALFCHEETAH)}
    keys_ = [(s, f) for f in cfg["features"] for s in SEEDS]
    missing = [k for k in keys_ if k not in online]
    if missing:
        raise SystemExit(f"bench_long_horizon --online-frozen: no finished online record for (seed, features) {missing}"
                         f" in online_{env}.json; run --online --env={env} first")
    out = _online_frozen_file(env)
    header = {"online_frozen": cfg, "settings": env_settings(env)}

    def one(key: tuple[int, str]) -> dict:
        seed, feats = key
        src = online[key]
        rec = {"env": env, "seed": seed, "features": feats}
        if src["status"] != "ok":
            return {**rec, "status": f"no fresh PPO: the online run is a {src['status']}"}
        t0 = time.perf_counter()
        data, base, _ = _seed_features(seed, env, feats)
        theta = torch.tensor(src["theta"], dtype=torch.float64)
        row = _online_frozen_row(env, seed, feats, theta, base, data, cfg, "")
        return {**rec, "status": "ok", "theta": src["theta"], "frozen": row,
                "wall_time_s": round(time.perf_counter() - t0, 1)}

    key_of = lambda r: (r["seed"], r["features"])  # noqa: E731
    summarize = lambda recs: {f"{r['seed']}/{r['features']}": r.get("frozen", {}).get("final_normalized", r["status"])  # noqa: E731
                              for r in recs}
    return _run_shared(
        keys_, one, out,
        key_of=key_of,
        summarize=summarize,
        header=header,
        on_record=lambda k, r: print(f"[long_horizon] online frozen {env} seed/features {k}: {r['status']}", flush=True),
    )


def _expert_over_still(r: dict) -> float:
    """``(r expert - r absorbing) / (r still - r absorbing)`` of a fit record: what PPO is paid per lived step for the
    expert's states over a standing one's (3.6 under Hopper's true reward)."""
    return (r["reward_expert"] - r["reward_absorbing"]) / (r["reward_still"] - r["reward_absorbing"])


def online_summary(env: str = "hopper", cfg: dict | None = None, tag: str = "") -> str:
    """The tables of an online setting ``cfg`` (default :data:`ONLINE_BY_ENV`'s) on ``env``: per feature map the two
    rows (online PPO, fresh PPO on the last theta; on HalfCheetah that row comes from :func:`run_online_frozen`) with
    the last refit's measures and the argmax probe; then per round the newest sampler and the refit."""
    from reirl_torch.reproduce import harness

    cfg = cfg or ONLINE_BY_ENV[env]
    recs = _online_records(env, cfg, tag)
    frozen_file = _online_frozen_file(env)
    if not cfg["frozen_frames"] and not tag and frozen_file.is_file():  # the frozen row run after the online one
        frozen = {(r["seed"], r["features"]): r for r in harness.finished_records(
            frozen_file, online_frozen=ONLINE_FROZEN_HALFCHEETAH, settings=env_settings(env)) if r["status"] == "ok"}
        recs = [{**r, "frozen": frozen[(r["seed"], r["features"])]["frozen"]}  # only a fresh PPO on this run's theta
                if r["status"] == "ok" and frozen.get((r["seed"], r["features"]), {}).get("theta") == r["theta"] else r
                for r in recs]
    ratio = (lambda x: _expert_over_still(x)) if env == "hopper" else (lambda x: None)  # no episode ends on HalfCheetah
    fin = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    lines = ["| features | row | status per seed | last refit: tilted ESS (% of N) | expert / still, vs absorbing | "
             "Pearson | normalized per seed | mean ± std | learned return: policy / expert | policy above the expert | "
             "true return | episode length | wall per run |", "|" + "---|" * 13]
    per_round = ["| features | round m | PPO frames | fits | newest sampler: episode length | true return | "
                 "mass / share | reward per step | r expert - r still | expert / still, vs absorbing | Pearson |",
                 "|" + "---|" * 11]
    for feats in cfg["features"]:
        rs = sorted((r for r in recs if r["features"] == feats), key=lambda r: r["seed"])
        if not rs:
            continue
        ok = [r for r in rs if r["status"] == "ok"]
        last = [r["rounds"][-1] for r in ok]
        for row, label in (("online", "online PPO (RE-IRL + PPO)"), ("frozen", "fresh PPO on the last theta")):
            runs = [r[row] for r in ok if row in r]
            if not runs:
                continue
            probes = [p["probe"] for p in runs]
            above = sum(p["policy"]["learned_return"] > p["expert"]["learned_return"] for p in probes)
            walls = [p["wall_time_s"] for p in runs]
            lines.append(
                f"| {feats} | {label} | {', '.join(r['status'] for r in rs)} | "
                f"{_fmt([100 * x['tilted_ess'] / x['num_samples'] for x in last], 1)} | "
                f"{_fmt([ratio(x) for x in last])} | {_fmt([x['pearson_expert'] for x in last])} | "
                f"{', '.join(fin(p['final_normalized']) for p in runs)} | {_fmt([p['final_normalized'] for p in runs])} | "
                f"{_fmt([p['policy']['learned_return'] for p in probes], 0)} / {_fmt([p['expert']['learned_return'] for p in probes], 0)} | "
                f"{above} of {len(probes)} | {_fmt([p['policy']['true_return'] for p in probes], 0)} | "
                f"{_fmt([p['policy']['length'] for p in probes], 0)} | "
                f"{f'{min(walls):.0f}-{max(walls):.0f} s' if walls else '-'} |")
        for m in range(cfg["rounds"] + 1):
            xs = [r["rounds"][m] for r in rs if len(r["rounds"]) > m]
            if not xs:
                continue
            s = lambda k, d=2: _fmt([x.get(k) for x in xs], d)  # noqa: E731
            per_round.append(
                f"| {feats} | {m} | {xs[0]['frames']} | {', '.join(x['status'] for x in xs)} | {s('sampler_length', 0)} | "
                f"{s('sampler_return', 0)} | "
                + (f"{_fmt([100 * x['sampler_mass'] for x in xs], 1)} % / {_fmt([100 * x['sampler_share'] for x in xs], 1)} % | "
                   if m else "- | ")
                + f"{s('sampler_reward', 3)} | {_fmt([x['reward_expert'] - x['reward_still'] for x in xs], 3)} | "
                f"{_fmt([ratio(x) for x in xs])} | {s('pearson_expert')} |")
    return "\n".join(lines) + "\n\n" + "\n".join(per_round)


def curve_records(env: str) -> dict[str, list[dict]]:
    """The 1M curves of ``env``: per row (``ppo_true``: the true-reward validation; ``reirl_frozen_l2_1_1m``:
    :data:`RECOVER_PRIOR_1M`; ``gail_tuned_1m``: :data:`GAIL_SCRATCH_1M`, normalized by its own records' references),
    per seed ``{"seed", "curve": [(frames, normalized)], "wall_s"}``; a seed is normalized
    by the references the frozen-reward records carry (the expert's and the uniform policy's returns on the same
evaluation episodes, a function of (env, seed) only), so only seeds with one count."""
    root = Path(__file__).resolve().parent
    path = OUT.parent / f"recover_{env}{_recover_tag(RECOVER_PRIOR_1M)}.json"
    frozen = [r for r in json.loads(path.read_text())["records"] if "curve" in r] if path.is_file() else []
    refs = {}
    for name in (f"recover_{env}{_recover_tag(RECOVER_PRIOR)}.json", path.name):  # the same references per (env, seed)
        if (OUT.parent / name).is_file():
            refs.update({r["seed"]: r["reference"] for r in json.loads((OUT.parent / name).read_text())["records"] if "reference" in r})
    out = {"ppo_true": [], "reirl_frozen_l2_1_1m": [
        {"seed": r["seed"], "curve": [(c["frames"], _normalized(c["return"], r["reference"])) for c in r["curve"]],
         "wall_s": r["wall_time_s"]} for r in frozen]}
    true_path = root / "ppo_mujoco" / f"1m_{env}" / "results.json"
    if true_path.is_file():
        for t in json.loads(true_path.read_text())["records"]:
            if t["variant"] == RECOVER["ppo_variant"] and t["seed"] in refs:
                out["ppo_true"].append({"seed": t["seed"], "wall_s": t["wall_time_s"],
                                        "curve": [(c["frames"], _normalized(c["return"], refs[t["seed"]])) for c in t["curve"]]})
    gail_path = OUT.parent / f"gail_{env}{_gail_tag(GAIL_SCRATCH_1M)}.json"
    out["gail_tuned_1m"] = [
        {"seed": r["seed"], "wall_s": r["wall_time_s"],
         "curve": [(c["frames"], _normalized(c["return"], r["reference"])) for c in r["curve"]]}
        for r in (json.loads(gail_path.read_text())["records"] if gail_path.is_file() else []) if "curve" in r]
    return out


def curves_summary() -> str:
    """Learning curves to 1M env steps, normalized (0 = uniform, 1 = expert): per env and row, mean ± std over the
    seeds at :data:`CURVE_POINTS`, the final point's per-seed values, and per point the IQM over both envs' (env, seed)
    scores with its 95% stratified-bootstrap interval (``harness.iqm_interval``, 2000 resamples, seed 0)."""
    from reirl_torch.reproduce import harness

    recs = {env: curve_records(env) for env in ENV_FILES}
    labels = {"ppo_true": "PPO on the true reward", "reirl_frozen_l2_1_1m": "RE-IRL frozen reward, l2 = 1 (RECOVER_PRIOR_1M)",
              "gail_tuned_1m": "tuned GAIL (GAIL_SCRATCH_1M)"}
    head = [f"{f // 1000}k" for f in CURVE_POINTS]
    lines = ["| env | row | seeds | " + " | ".join(head) + " | final per seed | wall per run |", "|" + "---|" * (len(head) + 5)]

    def at(run: dict, frames: int) -> float | None:
        return next((v for f, v in run["curve"] if f == frames), None)

    for env in ENV_FILES:
        for key, label in labels.items():
            runs = sorted(recs[env][key], key=lambda r: r["seed"])
            if not runs:
                continue
            cells = [_fmt([v for v in (at(r, f) for r in runs) if v is not None]) for f in CURVE_POINTS]
            final = ", ".join(f"{r['curve'][-1][1]:.2f}" for r in runs)
            walls = [r["wall_s"] for r in runs]
            lines.append(f"| {env} | {label} | {', '.join(str(r['seed']) for r in runs)} | " + " | ".join(cells)
                         + f" | {final} | {min(walls):.0f}-{max(walls):.0f} s |")
    for key, label in labels.items():
        cells = []
        for f in CURVE_POINTS:
            scores = {env: [v for v in (at(r, f) for r in recs[env][key]) if v is not None] for env in ENV_FILES}
            if all(scores.values()):
                point, low, high = harness.iqm_interval(scores, reps=2000, seed=0)
                cells.append(f"{point:.2f} [{low:.2f}, {high:.2f}]")
            else:
                cells.append("-")
        lines.append(f"| IQM over both envs [95% CI] | {label} | | " + " | ".join(cells) + " | | |")
    return "\n".join(lines)

def demo_sweep_summary() -> str:
    """Per env and (n, k): BC's normalized return and the RE-IRL fits' statuses and reward measures, over seeds."""
    lines = ["| env | demos n | every k-th step | state-action pairs | BC (normalized) | fit l2 = 0: status per seed | "
             "fit l2 = 1: tilted ESS (% of N) | l2 = 1: r expert - r still | l2 = 1: Pearson | l2 = 1: Spearman |",
             "|" + "---|" * 10]
    for env in ENV_FILES:
        path = OUT.parent / f"demo_sweep_{env}.json"
        if not path.is_file():
            continue
        recs = json.loads(path.read_text())["records"]
        for n in DEMO_SWEEP["num_demos"]:
            for k in DEMO_SWEEP["subsample"]:
                rs = sorted((r for r in recs if r["num_demos"] == n and r["subsample"] == k), key=lambda r: r["seed"])
                if not rs:
                    continue
                f1 = [r["fit_l2_1"] for r in rs]
                lines.append(f"| {env} | {n} | {k} | {rs[0]['num_pairs']} | {_fmt([r['bc_normalized'] for r in rs])} | "
                             f"{', '.join(r['fit_l2_0']['status'] for r in rs)} | {_fmt([f['tilted_ess_pct'] for f in f1], 1)} | "
                             f"{_fmt([f.get('expert_minus_still') for f in f1], 3)} | {_fmt([f.get('pearson_expert') for f in f1])} | "
                             f"{_fmt([f.get('spearman_expert') for f in f1])} |")
    return "\n".join(lines)


def _fmt(values: list[float], digits: int = 2) -> str:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-"
    t = torch.tensor(vals, dtype=torch.float64)
    return f"{t.mean():.{digits}f} ± {t.std():.{digits}f}" if len(vals) > 1 else f"{vals[0]:.{digits}f}"


def _diff(recs: list[dict], a: str, b: str) -> list[float | None]:
    return [r[a] - r[b] if r.get(a) is not None and r.get(b) is not None else None for r in recs]


def summary(obj: dict) -> str:
    """A markdown table: per row and l2, the statuses over seeds and the means ± std (over seeds) of the measures.

    The learned rewards are per step, in nats, as differences: only they are identified (with the absorbing
    indicator and a constant feature on a fixed horizon with gamma = 1, ``theta_1 + theta_abs`` shifts every
    trajectory's theta . f by the same amount and P is unchanged).
    """
    lines = ["| row | l2 | status (per seed) | tilted ESS (% of N) | theta.f spread (nats) | ln w spread (nats) | "
             "r expert - r absorbing | r expert - r still | r still - r falling | Spearman | Pearson |", "|" + "---|" * 11]
    for name in ROWS:
        for l2 in SETTINGS["l2s"]:
            recs = sorted((r for r in obj["records"] if r["row"] == name and r["l2"] == l2), key=lambda r: r["seed"])
            if not recs:
                continue
            col = lambda key: [r.get(key) for r in recs]  # noqa: E731
            fitted = [r for r in recs if r["status"] != "unbounded"]  # an unbounded fit has no tilt to measure
            ess = "-" if not fitted else (f"{_fmt([r['tilted_ess'] for r in fitted], 1)} "
                                          f"({_fmt([100 * r['tilted_ess'] / r['num_samples'] for r in fitted], 2)})")
            lines.append(f"| {name} | {l2:g} | {', '.join(r['status'] for r in recs)} | {ess} | "
                         f"{_fmt([r['theta_f_spread'] for r in fitted], 0)} | {_fmt(col('log_weight_spread'), 0)} | "
                         f"{_fmt(_diff(recs, 'reward_expert', 'reward_absorbing'), 2)} | "
                         f"{_fmt(_diff(recs, 'reward_expert', 'reward_still'), 3)} | "
                         f"{_fmt(_diff(recs, 'reward_still', 'reward_falling'), 3)} | "
                         f"{_fmt(col('spearman_expert'))} | {_fmt(col('pearson_expert'))} |")
    return "\n".join(lines)


def iterated_summary(obj: dict) -> str:
    """Per step k of iterated RE-IRL: alpha, KL, ESS, the sampler's feature gap, and the next sampler's length and return."""
    lines = ["| step k | alpha | KL(P_k, pi_k) | ESS (% of N) | feature gap of pi_k | next sampler: mean length | next sampler: "
             "true return | r expert - r absorbing | r expert - r still | Spearman | Pearson |", "|" + "---|" * 11]
    K = max(len(r["steps"]) for r in obj["records"])
    for k in range(K):
        st = [r["steps"][k] for r in obj["records"] if len(r["steps"]) > k]
        col = lambda key: [x.get(key) for x in st]  # noqa: E731
        lines.append(f"| {k} | {_fmt(col('alpha'))} | {_fmt(col('kl'))} | {_fmt([100 * x['ess'] / x['num_segments'] for x in st], 1)} | "
                     f"{_fmt(col('feature_gap_sampler'), 3)} | {_fmt(col('next_sampler_length'), 0)} | {_fmt(col('next_sampler_return'), 0)} | "
                     f"{_fmt(_diff(st, 'total_reward_expert', 'total_reward_absorbing'), 2)} | "
                     f"{_fmt(_diff(st, 'total_reward_expert', 'total_reward_still'), 3)} | "
                     f"{_fmt(col('total_spearman_expert'))} | {_fmt(col('total_pearson_expert'))} |")
    return "\n".join(lines)


def _print_summaries() -> None:
    print(summary(json.loads(OUT.read_text())))
    for path in (ITERATED_OUT, ITERATED_CONTROL_OUT, ITERATED_WARM_OUT, ITERATED_WARM_CONTROL_OUT):
        if path.is_file():
            print(f"\n{path.name}:")
            print(iterated_summary(json.loads(path.read_text())))


def _hopper_only(env: str, mode: str) -> str:
    if env != "hopper":
        raise SystemExit(f"bench_long_horizon {mode}: declared for Hopper only, got --env={env}")
    return env


MODES: dict[str, Any] = {
    "": lambda env: print(summary(run(env))),  # no mode: the ablation
    "--halfcheetah-data": lambda env: print(json.dumps(make_halfcheetah_data(), indent=1)),
    "--recover": lambda env: run_recover(env),
    "--recover-prior": lambda env: run_recover(env, RECOVER_PRIOR),
    "--recover-prior-1m": lambda env: run_recover(env, RECOVER_PRIOR_1M),
    "--iterated-ppo": lambda env: run_iterated_ppo(env),
    "--iterated-ppo-steps": lambda env: run_iterated_ppo_steps(env),
    "--demo-sweep": lambda env: run_demo_sweep(env),
    "--gail": lambda env: run_gail(env),
    "--gail-1m": lambda env: run_gail(env, GAIL_SCRATCH_1M),
    "--demo-sweep-ppo": lambda env: run_demo_sweep_ppo(env),
    "--demo-sweep-ppo-summary": lambda env: print(demo_sweep_ppo_summary()),
    "--policy-rank-probe": lambda env: run_policy_rank_probe(env),
    "--policy-rank-probe-summary": lambda env: print(policy_rank_probe_summary()),
    "--as-if-reward": lambda env: run_as_if_reward(env),
    "--as-if-reward-summary": lambda env: print(as_if_reward_summary()),
    "--transfer": lambda env: run_transfer(),
    "--iterated": lambda env: run_iterated(),
    "--iterated-control": lambda env: run_iterated(ITERATED_CONTROL, ITERATED_CONTROL_OUT),
    "--iterated-warm": lambda env: (run_iterated(ITERATED_WARM, ITERATED_WARM_OUT),  # and its 0-nat control
                                    run_iterated(ITERATED_WARM_CONTROL, ITERATED_WARM_CONTROL_OUT)),
    "--summary": lambda env: _print_summaries(),
    "--transfer-summary": lambda env: print(transfer_summary()),
    "--demo-sweep-summary": lambda env: print(demo_sweep_summary()),
    "--frozen-summary": lambda env: print(frozen_summary()),
    "--recover-summary": lambda env: print(recover_summary()),
    "--iterated-ppo-steps-summary": lambda env: print(iterated_ppo_steps_summary(env)),
    "--curves-summary": lambda env: print(curves_summary()),
    "--argmax-probe": lambda env: run_argmax_probe(env),
    "--argmax-probe-summary": lambda env: print(argmax_probe_summary()),
    "--rbf-steps": lambda env: run_rbf_steps(env),
    "--rbf-step-3": lambda env: run_rbf_steps(env, RBF_STEP_3),
    "--rbf-step-4": lambda env: run_rbf_steps(env, RBF_STEP_4),
    "--rbf-steps-summary": lambda env: print(rbf_steps_summary()),
    "--warm-projection": lambda env: run_warm_projection(env),
    "--warm-projection-summary": lambda env: print(warm_projection_summary()),
    "--coverage": lambda env: run_coverage(env),
    "--coverage-summary": lambda env: print(coverage_summary()),
    "--cv-l2": lambda env: run_cv_l2(env),
    "--cv-l2-summary": lambda env: print(cv_l2_summary()),
    "--online": lambda env: run_online(env),
    "--online-summary": lambda env: print(online_summary(env)),
    "--online-long": lambda env: run_online(_hopper_only(env, "--online-long"), ONLINE_LONG, "_long"),
    "--online-long-summary": lambda env: print(online_summary(_hopper_only(env, "--online-long-summary"), ONLINE_LONG, "_long")),
    "--online-wide": lambda env: run_online(_hopper_only(env, "--online-wide"), ONLINE_WIDE, "_wide"),
    "--online-wide-summary": lambda env: print(online_summary(_hopper_only(env, "--online-wide-summary"), ONLINE_WIDE, "_wide")),
    "--online-frozen": lambda env: run_online_frozen(env),
}
"""The command line: at most one mode, plus ``--env=<env>`` (default hopper) and ``--seeds=<s,s>`` (run only these
seeds now; the records resume, so a benchmark may run in parts, one process per seed)."""


def parse_args(argv: list[str]) -> tuple[str, str, tuple[int, ...] | None]:
    """``(mode, env, seeds)`` of a command line, every argument checked before any work (``SystemExit`` naming the
    argument otherwise): one known mode of :data:`MODES` at most, a known env, integer seeds.

    Example:
        >>> parse_args(["--recover-prior", "--env=halfcheetah", "--seeds=0,2"])
        ('--recover-prior', 'halfcheetah', (0, 2))
    """
    modes = [a for a in argv if not a.startswith(("--env=", "--seeds="))]
    env = next((a.split("=", 1)[1] for a in argv if a.startswith("--env=")), "hopper")
    seeds = next((a.split("=", 1)[1] for a in argv if a.startswith("--seeds=")), None)
    if any(a not in MODES or not a for a in modes) or len(modes) > 1:
        raise SystemExit(f"bench_long_horizon: give at most one mode of {sorted(m for m in MODES if m)}, plus "
                         f"--env=<{'|'.join(ENV_FILES)}> and --seeds=<s,s>; got {argv}")
    if env not in ENV_FILES:
        raise SystemExit(f"bench_long_horizon: unknown --env={env!r}; the envs are {sorted(ENV_FILES)}")
    try:
        parsed = None if seeds is None else tuple(int(x) for x in seeds.split(","))
    except ValueError:
        raise SystemExit(f"bench_long_horizon: --seeds takes comma-separated integers, got {seeds!r}") from None
    return (modes[0] if modes else ""), env, parsed


def main(argv: list[str]) -> int:
    global SEEDS
    mode, env, seeds = parse_args(argv)
    if seeds is not None:
        SEEDS = seeds
    MODES[mode](env)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
