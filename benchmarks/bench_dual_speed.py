"""Benchmark: ``negative_dual`` + backward at N = 10^6 trajectories x k = 290 features against two reads of the counts.

* **two reads**: ``counts @ theta`` and ``p @ counts`` (a fixed ``p``): the matrix read twice, nothing else; what
  autograd's forward + backward of ``logsumexp(counts @ theta)`` cannot go below.
* **dual**: ``negative_dual(theta, f_hat, counts).backward()`` as the library runs it by default (autograd's two
  reads; the counts' finiteness is no longer checked by a sum per call, it is seen in the logits).
* **one pass**: the same call with ``ONE_PASS_MIN_ROWS = 0``: ln Z and its gradient in one pass over the
  counts (``reirl_torch.objectives.logmeanexp``), each chunk read once.
* **before**: the dual plus the per-call ``isfinite(counts.sum())`` it ran before (one more read of the counts).

theta is float64 (as ``fit_reirl`` holds it); the counts are float32 by default (``--dtype float64`` doubles
the matrix). The four alternate within every repeat; reported: min and median, and each over two reads.
One thread (``torch.set_num_threads(1)``), on a machine shared with other jobs.

Run: ``PYTHONPATH=. python benchmarks/bench_dual_speed.py --repeats 5 --json benchmarks/dual_speed.json``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

GOAL = 1.2
"""``negative_dual`` + backward at most 1.2 x two reads of the counts."""


def _timed(fn) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run(n: int, k: int, repeats: int, dtype: torch.dtype, verbose: bool = True) -> dict:
    from reirl_torch.objectives import functional
    from reirl_torch.objectives.functional import negative_dual

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    counts = torch.rand(n, k, generator=g, dtype=dtype)
    f_hat = counts[:1000].mean(0).double()
    theta0 = torch.randn(k, generator=g, dtype=torch.float64) * 0.01
    p = torch.softmax(torch.randn(n, generator=g, dtype=dtype), 0)
    th_mm = theta0.to(dtype)

    def two_reads() -> None:
        counts @ th_mm
        p @ counts

    def dual() -> None:
        th = theta0.clone().requires_grad_()
        negative_dual(th, f_hat, counts).backward()

    def one_pass() -> None:
        old = functional.ONE_PASS_MIN_ROWS
        functional.ONE_PASS_MIN_ROWS = 0
        try:
            dual()
        finally:
            functional.ONE_PASS_MIN_ROWS = old

    def before() -> None:
        bool(torch.isfinite(counts.sum()))
        dual()

    cases = {"two_reads": two_reads, "dual": dual, "one_pass": one_pass, "before": before}
    for fn in cases.values():  # warm-up (allocator, first-touch of pages)
        fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for r in range(repeats):
        for name, fn in cases.items():
            times[name].append(_timed(fn))
        if verbose:
            print(f"[dual] repeat {r}: " + "  ".join(f"{k} {v[-1]:.3f}s" for k, v in times.items()), flush=True)
    summ = {name: {"min": min(v), "median": statistics.median(v), "all": v} for name, v in times.items()}
    ratios = {name: {"ratio_of_medians": summ[name]["median"] / summ["two_reads"]["median"],
                     "ratio_of_minima": summ[name]["min"] / summ["two_reads"]["min"]}
              for name in ("dual", "one_pass", "before")}
    return {"what": "negative_dual + backward vs two reads of the counts, seconds per call, interleaved repeats, "
                    "one thread, on a machine shared with other jobs",
            "N": n, "k": k, "counts_dtype": str(dtype).replace("torch.", ""), "theta_dtype": "float64",
            "one_pass_min_rows": functional.ONE_PASS_MIN_ROWS, **summ, "over_two_reads": ratios, "goal": GOAL,
            "passed": ratios["dual"]["ratio_of_medians"] <= GOAL,
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--k", type=int, default=290)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    out = run(a.n, a.k, a.repeats, getattr(torch, a.dtype))
    for name in ("two_reads", "dual", "one_pass", "before"):
        print(f"{name:14s} min {out[name]['min']:.3f}s  median {out[name]['median']:.3f}s")
    for name, r in out["over_two_reads"].items():
        print(f"{name:14s} / two reads: median {r['ratio_of_medians']:.2f}, min {r['ratio_of_minima']:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
