"""Benchmark: the RE-IRL dual sharded over processes: peak memory per rank and wall time.

``negative_dual`` + backward at N sampled trajectories x k = 290 float32 features, once in one process
and once sharded over ``--world`` processes (gloo, ``sharded_negative_dual`` + ``average_gradients``),
each in a fresh process so that its peak resident set (``ru_maxrss``) is its own. The counts are
generated in fixed chunks of rows, each from its own seed, so the union of the shards is exactly the
single-process matrix: the loss and the gradient are compared too.

Target: at N = 4e6, k = 290 (4.6 GB of counts) each of 2 ranks peaks at about half of the
single process (<= 0.6 x counts as the pass mark).

Usage:
    python benchmarks/bench_sharded.py                 # N = 4e6 (needs ~5 GB free, then ~2 x 2.5 GB)
    python benchmarks/bench_sharded.py --n 400000      # smaller
    python benchmarks/run.py --only sharded [--quick]  # N = 4e6 (quick: N = 2e5)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHUNK = 1 << 14  # rows per seeded chunk of the synthetic counts (19 MB of temporaries)
K = 290


def _fill(counts, log_w, start: int, stop: int) -> None:
    """Rows ``[start, stop)`` of the synthetic data (chunk c drawn from seed c, whoever draws it)."""
    import torch

    for c in range(start // CHUNK, (stop - 1) // CHUNK + 1):
        a, b = c * CHUNK, (c + 1) * CHUNK
        g = torch.Generator().manual_seed(c)
        block = torch.rand(CHUNK, counts.shape[1], generator=g)
        lw = torch.randn(CHUNK, generator=g) * 0.1
        lo, hi = max(a, start), min(b, stop)
        counts[lo - start : hi - start] = block[lo - a : hi - a]
        log_w[lo - start : hi - start] = lw[lo - a : hi - a]


def _worker(rank: int, world: int, n: int, k: int, port: int, out: str, repeats: int) -> None:
    import torch
    import torch.distributed as dist

    from reirl_torch.objectives import average_gradients, negative_dual, sharded_negative_dual
    from reirl_torch.objectives.distributed import shard_bounds

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    if world > 1:
        dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    start, stop = shard_bounds(n, rank, world)
    counts = torch.empty(stop - start, k)
    log_w = torch.empty(stop - start)
    _fill(counts, log_w, start, stop)
    g = torch.Generator().manual_seed(12345)
    theta = (torch.randn(k, generator=g) * 0.01).requires_grad_(True)
    expert = torch.rand(k, generator=g)  # any [k] f_hat (the same on every rank)

    def step() -> float:
        theta.grad = None
        if world > 1:
            loss = sharded_negative_dual(theta, expert, counts, log_w, 0.01, num_samples=n)
            loss.backward()
            average_gradients([theta])
        else:
            loss = negative_dual(theta, expert, counts, log_w, 0.01)
            loss.backward()
        return float(loss.detach())

    times, loss = [], None
    for _ in range(repeats):
        if world > 1:
            dist.barrier()
        t0 = time.perf_counter()
        loss = step()
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    Path(out).write_text(json.dumps({
        "rank": rank, "rows": stop - start, "seconds": min(times), "peak_rss_gib": peak, "rss_after_imports_gib": rss_imports,
        "loss": loss, "grad": theta.grad.tolist(), "threads": torch.get_num_threads(),
        "counts_gib": counts.numel() * counts.element_size() / 2**30,
    }))
    if world > 1:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(n: int, world: int, k: int = K, repeats: int = 3) -> list[dict]:
    """Run the ``world``-process measurement in fresh processes; one dict per rank."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        outs = [os.path.join(tmp, f"rank{r}.json") for r in range(world)]
        procs = [
            subprocess.Popen([sys.executable, __file__, "--worker", str(r), "--world", str(world), "--n", str(n),
                              "--k", str(k), "--port", str(port), "--out", outs[r], "--repeats", str(repeats)], env=env)
            for r in range(world)
        ]
        codes = [p.wait() for p in procs]
        if any(codes):
            raise RuntimeError(f"bench_sharded workers exited with {codes} (world={world}, n={n})")
        return [json.loads(Path(o).read_text()) for o in outs]


def run(quick: bool = False, n: int | None = None, world: int = 2) -> list[dict]:
    n = n or (200_000 if quick else 4_000_000)
    single = measure(n, 1)[0]
    sharded = measure(n, world)
    per_rank = max(r["peak_rss_gib"] for r in sharded)
    # the pass mark is on the memory above the interpreter + torch baseline (0.3 GiB), which no sharding removes
    net_single = single["peak_rss_gib"] - single["rss_after_imports_gib"]
    net_rank = max(r["peak_rss_gib"] - r["rss_after_imports_gib"] for r in sharded)
    grad_err = max(abs(a - b) for a, b in zip(single["grad"], sharded[0]["grad"]))
    gb = n * K * 4 / 1e9
    label = f"N={n} k={K} float32 ({gb:.2f} GB counts)"
    return [
        {"name": f"1 process: peak RSS, {label}", "value": single["peak_rss_gib"], "unit": "GiB",
         "anchor": f"counts alone {single['counts_gib']:.2f} GiB; {single['rss_after_imports_gib']:.2f} GiB after imports",
         "target": None, "passed": None},
        {"name": f"{world} processes: peak RSS of the largest rank, {label}", "value": per_rank, "unit": "GiB",
         "anchor": f"about 1/{world} of the single process", "target": None, "passed": None},
        {"name": f"{world} processes: (peak - after-imports RSS) of the largest rank / the single process's, {label}",
         "value": net_rank / net_single, "unit": "x",
         "anchor": f"about 1/{world} (pass: <= {1.2 / world:.2f}; judged at N >= 1e6, where the counts dominate)",
         "target": 1.2 / world, "passed": (net_rank / net_single <= 1.2 / world) if n >= 1_000_000 else None},
        {"name": f"1 process: negative_dual+backward ({single['threads']} threads), {label}", "value": single["seconds"],
         "unit": "s", "anchor": "best of 3", "target": None, "passed": None},
        {"name": f"{world} processes: sharded negative_dual+backward+grad all-reduce "
                 f"({sharded[0]['threads']} threads each), {label}",
         "value": max(r["seconds"] for r in sharded), "unit": "s", "anchor": "best of 3, slowest rank",
         "target": None, "passed": None},
        {"name": f"|loss_sharded - loss_single| and max |grad diff| ({label})",
         "value": abs(single["loss"] - sharded[0]["loss"]), "unit": "",
         "anchor": f"float32 rounding only; grad diff {grad_err:.2e}",
         "target": 1e-4, "passed": abs(single["loss"] - sharded[0]["loss"]) <= 1e-4 and grad_err <= 1e-4},
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=4_000_000, help="sampled trajectories N (default 4e6)")
    p.add_argument("--k", type=int, default=K, help=argparse.SUPPRESS)
    p.add_argument("--world", type=int, default=2, help="processes of the sharded run")
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--out", default="", help=argparse.SUPPRESS)
    p.add_argument("--repeats", type=int, default=3, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker is not None:
        _worker(a.worker, a.world, a.n, a.k, a.port, a.out, a.repeats)
        return 0
    for r in run(n=a.n, world=a.world):
        print(f"{r['name']}: {r['value']:.4g} {r['unit']}   | {r['anchor']}" + ("" if r["passed"] is None else f"  [{'PASS' if r['passed'] else 'FAIL'}]"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
