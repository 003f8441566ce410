"""Benchmark: negative_dual + backward for N sampled trajectories x k = 290 features (issue: core).

Target: N = 10^6, k = 290, float32, 2 cores: <= 0.5 s per evaluation. The memory-bandwidth floor is
reading the 1.16 GB count matrix once (~0.1 s); forward (theta . f) and backward (weights^T f) read it
once each.
"""

from __future__ import annotations

import time

import torch

from reirl_torch.objectives import negative_dual


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(quick: bool = False) -> list[dict]:
    N, k = (100_000 if quick else 1_000_000), 290
    g = torch.Generator().manual_seed(0)
    counts = torch.rand(N, k, generator=g)
    expert = counts[:10].mean(0)
    log_w = torch.randn(N, generator=g) * 0.1
    theta = (torch.randn(k, generator=g) * 0.01).requires_grad_(True)

    def step():
        theta.grad = None
        negative_dual(theta, expert, counts, log_w, 0.01).backward()

    t_dual = _time(step, 5)
    t_read = _time(lambda: counts.sum(), 5)
    target = 0.5 * N / 1_000_000
    return [
        {
            "name": f"negative_dual+backward N={N} k={k} float32 ({torch.get_num_threads()} threads)",
            "value": t_dual,
            "unit": "s",
            "anchor": "<= 0.5 s at N=1e6, k=290 on 2 cores" + (" (scaled to N)" if quick else ""),
            "target": target,
            "passed": t_dual <= target,
        },
        {
            "name": f"one read of the {counts.numel() * 4 / 1e9:.2f} GB count matrix (counts.sum())",
            "value": t_read,
            "unit": "s",
            "anchor": "memory-bandwidth floor, ~0.1 s at N=1e6",
            "target": None,
            "passed": None,
        },
    ]
