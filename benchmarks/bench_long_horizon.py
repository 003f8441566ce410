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

Run: ``PYTHONPATH=. OMP_NUM_THREADS=1 nice python benchmarks/bench_long_horizon.py [--summary]``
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
}


class NoisyActor(torch.nn.Module):
    """A TanhNormal policy on [-1, 1]^a with the BC actor's mean (pre-tanh loc) and a fixed pre-tanh scale sigma.

    Writes ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``; ``log_prob_td(td)`` scores recorded actions.
    """

    def __init__(self, actor: Any, sigma: float) -> None:
        super().__init__()
        self.actor, self.sigma = actor, float(sigma)

    def dist(self, td: Any) -> Any:
        from torchrl.modules import TanhNormal

        loc = self.actor.module[0](td.select(*self.actor.in_keys).copy()).get("loc")
        return TanhNormal(loc, torch.full_like(loc, self.sigma), low=-1.0, high=1.0)

    def forward(self, td: Any) -> Any:
        from reirl_torch import keys

        with torch.no_grad():
            d = self.dist(td)
            a = d.sample()
            td.set(keys.ACTION, a)
            td.set(keys.SAMPLING_LOG_PROB, d.log_prob(a))
        return td

    def log_prob_td(self, td: Any) -> torch.Tensor:
        from reirl_torch import keys

        with torch.no_grad():
            return self.dist(td).log_prob(td.get(keys.ACTION))


class ZeroActor(torch.nn.Module):
    """Zero torques ("standing still"): a deterministic policy, ln pi = 0 of its action."""

    def forward(self, td: Any) -> Any:
        from reirl_torch import keys

        obs = td.get(keys.OBSERVATION)
        td.set(keys.ACTION, torch.zeros(*obs.shape[:-1], 3))
        td.set(keys.SAMPLING_LOG_PROB, torch.zeros(obs.shape[:-1]))
        return td


def seed_data(seed: int) -> dict[str, Any]:
    """Demonstration split, samples of every component (pooled with per-step log-probs), evaluation states."""
    from reirl_torch import envs, keys
    from reirl_torch.collection import collect_episodes, mixture_components
    from reirl_torch.data import Trajectories
    from reirl_torch.policies import UniformActionPolicy
    from reirl_torch.ppo import load_policy
    from reirl_torch.reproduce.control import DATA
    from reirl_torch.seeding import derive

    H = SETTINGS["horizon"]
    demos = Trajectories.load(DATA / "hopper_demos.pt")
    perm = torch.randperm(len(demos), generator=torch.Generator().manual_seed(derive(seed, 1)))
    fit_idx, held_idx = perm[: SETTINGS["num_demos_fit"]].sort().values, perm[SETTINGS["num_demos_fit"]:].sort().values
    bc, _ = load_policy(DATA / "hopper_bc.pt", log_prob_key=keys.SAMPLING_LOG_PROB)
    env_fn = functools.partial(envs.make, SETTINGS["env"], batch_size=[25])
    uniform = UniformActionPolicy(env_fn().action_spec, batch_dims=1)
    noisy = [NoisyActor(bc, s) for s in SETTINGS["bc_sigmas"]]
    parts = [collect_episodes(env_fn, uniform, SETTINGS["uniform_episodes"], H, seed=derive(seed, 2))]
    for i, pi in enumerate(noisy):
        parts.append(collect_episodes(env_fn, pi, SETTINGS["bc_episodes"], H, seed=derive(seed, 10 + i)))
    still = collect_episodes(functools.partial(envs.make, SETTINGS["env"], batch_size=[SETTINGS["still_episodes"]]),
                             ZeroActor(), SETTINGS["still_episodes"], H, seed=derive(seed, 3))
    demo_pi = NoisyActor(bc, SETTINGS["demo_sigma"])
    samples, sizes = mixture_components(parts, [uniform, *noisy], uniform)
    fit_demos = demos[fit_idx]
    with_demos, sizes_d = mixture_components([*parts, fit_demos], [uniform, *noisy, demo_pi], uniform)
    return {"fit_demos": fit_demos, "held_demos": demos[held_idx], "samples": samples, "sizes": sizes,
            "samples_with_demos": with_demos, "sizes_with_demos": sizes_d, "still": still, "uniform": parts[0],
            "lengths": {"uniform": float(parts[0].lengths.double().mean()),
                        **{f"bc_sigma{s}": float(p.lengths.double().mean()) for s, p in zip(SETTINGS["bc_sigmas"], parts[1:])},
                        "still": float(still.lengths.double().mean())},
            "demo_fit_index": fit_idx.tolist()}


def base_features() -> Any:
    from reirl_torch import keys
    from reirl_torch.data import Trajectories
    from reirl_torch.features import PolynomialFeatures
    from reirl_torch.reproduce.control import DATA

    demos = Trajectories.load(DATA / "hopper_demos.pt")
    std = demos.td.get((keys.NEXT, keys.OBSERVATION))[demos.mask].std(0).clamp(min=1e-6)
    return PolynomialFeatures([(keys.NEXT, keys.OBSERVATION)], [11], degree=1, scale=std.tolist(), bias=True)


def _prepare(traj: Any, row: dict) -> Any:
    if row["horizon_handling"] == "absorbing":
        traj = traj.to_absorbing(SETTINGS["horizon"])
    if row["segment"]:
        traj = traj.segments(row["segment"])
    return traj


def fit_row(name: str, row: dict, data: dict, base: Any, l2: float) -> dict:
    from scipy import stats

    from reirl_torch import keys
    from reirl_torch.features import AbsorbingFeatures
    from reirl_torch.fit import fit_reirl

    fm = AbsorbingFeatures(base) if row["horizon_handling"] == "absorbing" else base
    t0 = time.perf_counter()
    expert = _prepare(data["fit_demos"], row)
    pool, sizes = (data["samples_with_demos"], data["sizes_with_demos"]) if row["demos"] else (data["samples"], data["sizes"])
    samples, source = _prepare(pool, row), None
    with torch.no_grad():
        f_hat = expert.feature_counts(fm, row["gamma"]).to(torch.float64).mean(0)
        F = samples.feature_counts(fm, row["gamma"]).to(torch.float64)
    log_w = samples.mixture_log_importance_weights(sizes)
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
    # per-step learned reward of lived steps: theta_base . f_base(s'), and the absorbing state's theta_abs
    k = base.num_features
    theta_base = theta[:k]
    r_abs = float(theta[k]) if row["horizon_handling"] == "absorbing" else 0.0

    def rewards(traj: Any) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            f = base(traj.td).to(torch.float64)
        live = traj.lived
        return f[live] @ theta_base, traj.td.get((keys.NEXT, keys.REWARD)).reshape(*live.shape)[live].to(torch.float64)

    r_exp, true_exp = rewards(data["held_demos"])
    r_still, _ = rewards(data["still"])
    r_fall, _ = rewards(data["uniform"])
    scale = float(r_exp.std()) or 1.0
    rec.update({
        "theta": theta.tolist(), "reward_absorbing": r_abs,
        "reward_expert": float(r_exp.mean()), "reward_still": float(r_still.mean()), "reward_falling": float(r_fall.mean()),
        "reward_expert_std": scale,
        "spearman_expert": float(stats.spearmanr(r_exp.numpy(), true_exp.numpy())[0]),
        "pearson_expert": float(stats.pearsonr(r_exp.numpy(), true_exp.numpy())[0]),
    })
    return rec


def _load() -> dict:
    if OUT.is_file():
        obj = json.loads(OUT.read_text())
        if obj.get("settings") == SETTINGS and obj.get("rows") == ROWS:
            return obj
        print("[long_horizon] settings changed: starting a new results file", flush=True)
    return {"settings": SETTINGS, "rows": ROWS, "seeds": list(SEEDS), "records": [], "data": {}}


def run() -> dict:
    torch.set_num_threads(1)
    obj = _load()
    done = {(r["row"], r["seed"], r["l2"]) for r in obj["records"]}
    base = base_features()
    for seed in SEEDS:
        todo = [(n, l2) for n in ROWS for l2 in SETTINGS["l2s"] if (n, seed, l2) not in done]
        if not todo:
            continue
        t0 = time.perf_counter()
        data = seed_data(seed)
        obj["data"][str(seed)] = {"lengths": data["lengths"], "demo_fit_index": data["demo_fit_index"],
                                  "collect_s": round(time.perf_counter() - t0, 1)}
        print(f"[long_horizon] seed {seed}: data in {time.perf_counter() - t0:.1f} s, mean lengths {data['lengths']}", flush=True)
        for name, l2 in todo:
            rec = {"seed": seed, **fit_row(name, ROWS[name], data, base, l2)}
            obj["records"].append(rec)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            OUT.write_text(json.dumps(obj, indent=1))
            print(f"[long_horizon] seed {seed} {name} l2={l2}: {rec['status']} ESS {rec['tilted_ess']:.2f} "
                  f"residual {rec['optimality_residual']:.2g} theta.f spread {rec['theta_f_spread']:.3g} "
                  f"({rec['fit_s']} s)", flush=True)
    return obj


def _fmt(values: list[float], digits: int = 2) -> str:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-"
    t = torch.tensor(vals, dtype=torch.float64)
    return f"{t.mean():.{digits}f} ± {t.std():.{digits}f}" if len(vals) > 1 else f"{vals[0]:.{digits}f}"


def summary(obj: dict) -> str:
    """A markdown table: per row and l2, the statuses over seeds and the means ± std of the measures."""
    lines = ["| row | l2 | status (per seed) | tilted ESS | theta.f spread (nats) | ln w spread (nats) | r expert | r still | "
             "r falling | r absorbing | Spearman | Pearson |", "|" + "---|" * 12]
    for name in ROWS:
        for l2 in SETTINGS["l2s"]:
            recs = sorted((r for r in obj["records"] if r["row"] == name and r["l2"] == l2), key=lambda r: r["seed"])
            if not recs:
                continue
            col = lambda key: [r.get(key) for r in recs]  # noqa: E731
            lines.append(f"| {name} | {l2:g} | {', '.join(r['status'] for r in recs)} | {_fmt(col('tilted_ess'))} | "
                         f"{_fmt(col('theta_f_spread'), 1)} | {_fmt(col('log_weight_spread'), 0)} | {_fmt(col('reward_expert'))} | "
                         f"{_fmt(col('reward_still'))} | {_fmt(col('reward_falling'))} | {_fmt(col('reward_absorbing'))} | "
                         f"{_fmt(col('spearman_expert'))} | {_fmt(col('pearson_expert'))} |")
    return "\n".join(lines)


if __name__ == "__main__":
    if "--summary" in sys.argv:
        print(summary(json.loads(OUT.read_text())))
    else:
        print(summary(run()))
