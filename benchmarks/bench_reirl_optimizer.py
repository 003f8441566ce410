"""RE-IRL on Figure 2's domains against the optimizer's stopping rule (docs/reproduction.md, "RE-IRL vs
steps and l2").

Settings, declared before the run (the paper states none of them):

* ``subgradient``: the paper's Eq. (8) ascent from theta = 0 (``fit_reirl(optimizer="subgradient")``),
  alpha_i = +1 at theta_i = 0, fixed step size 0.01, K in {1, 10, 100, 1000} steps, epsilon from
  Hoeffding's bound as the paper writes it with delta = 0.05, n = 10 demonstrations, H = the demo horizon.
* ``lbfgs``: the converged maximizer of the dual plus ``l2/2 |theta|^2``, l2 in {0.01, 1, 100}, epsilon 0
  (l2 = 1 is the figure's default, ``FIGURE2_REIRL``).

Everything else is the figure's protocol (``reproduce_tabular(methods=("reirl",))``: 10 demonstrations,
N in {10, 100} uniform samples, 5 seeds). Reported: the share of the expert's
exact expected return (per seed, then mean +- std; exact, so 50 sampled evaluation trials suffice). Run ``python benchmarks/bench_reirl_optimizer.py``
for the markdown table (about 5 minutes of CPU on one core).
"""

from __future__ import annotations

import statistics
import tempfile

from reirl_torch.reproduce.tabular import reproduce_tabular

SUBGRADIENT = [{"optimizer": "subgradient", "steps": k, "step_size": 0.01, "hoeffding_delta": 0.05, "l2": 0.0}
               for k in (1, 10, 100, 1000)]
LBFGS = [{"optimizer": "lbfgs", "l2": l2} for l2 in (0.01, 1.0, 100.0)]
DOMAINS = ("racetrack", "gridworld")


def _label(opts: dict) -> str:
    if opts["optimizer"] == "subgradient":
        return f"subgradient, {opts['steps']} steps (step 0.01, Hoeffding delta 0.05)"
    return f"L-BFGS, l2 = {opts['l2']:g}"


def table(seeds: int = 5, samples=(10, 100), domains=DOMAINS, eval_trials: int | None = None) -> dict:
    """``{(domain, label, N): (mean, std)}`` of the learned / expert expected return."""
    out = {}
    for domain in domains:
        for opts in SUBGRADIENT + LBFGS:
            with tempfile.TemporaryDirectory() as tmp:
                recs = reproduce_tabular(domain, seeds=seeds, samples=samples, methods=("reirl",), out=tmp,
                                         progress=False, reirl=opts, eval_trials=eval_trials or 50)
            expert = {r["seed"]: r["expected_return"] for r in recs if r["method"] == "expert"}
            for n in samples:
                ratios = [r["expected_return"] / expert[r["seed"]] for r in recs
                          if r["method"] == "reirl" and r["num_samples"] == n]
                out[(domain, _label(opts), n)] = (statistics.mean(ratios),
                                                  statistics.stdev(ratios) if len(ratios) > 1 else 0.0)
    return out


def run(quick: bool = False) -> list[dict]:
    res = table(seeds=2 if quick else 5, samples=(10,) if quick else (10, 100),
                domains=("racetrack",) if quick else DOMAINS, eval_trials=100 if quick else None)
    return [{"name": f"{d}: {lab}, N = {n}: RE-IRL / expert expected return", "value": m, "std": s, "unit": "",
             "anchor": "paper: near-optimal from few samples", "target": None, "passed": None}
            for (d, lab, n), (m, s) in res.items()]


if __name__ == "__main__":
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        res = table()
    labels = [_label(o) for o in SUBGRADIENT + LBFGS]
    cols = [(d, n) for d in DOMAINS for n in (10, 100)]
    print("| setting | " + " | ".join(f"{d} N={n}" for d, n in cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for lab in labels:
        print(f"| {lab} | " + " | ".join("{:.3f} ± {:.3f}".format(*res[(d, lab, n)]) for d, n in cols) + " |")
