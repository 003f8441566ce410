"""Benchmarks of the section-5 baselines.

* One MaxEnt gradient step (soft value iteration + occupancy measures + expected feature counts) on
  the 50x50 gridworld, horizon 100, sparse torch (target <= 40 ms on 2 cores), beside the same step
  with dense numpy ``[S, A, S]`` transition tensors (~2 s expected), checked to agree.
* Wall time of the default gridworld reproduction (target <= 10 min); skipped in quick mode.

Run: ``python benchmarks/run.py --only baselines`` (or ``python benchmarks/bench_baselines.py``).
The machine's 2 cores are shared: timings are noisy (the minimum over repeats is reported).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from reirl_torch import protocol  # noqa: E402
from reirl_torch.baselines import MaxEntIRL, learn_model  # noqa: E402


def _dense_step(model, theta: np.ndarray, initial: np.ndarray, H: int):
    """The same MaxEnt step with dense numpy arrays: T [S, A, S], no sparsity."""
    S, A, K = model.next_state.shape
    T = np.zeros((S, A, S))
    ns, p = model.next_state.numpy(), model.prob.double().numpy()
    for k in range(K):
        np.add.at(T, (np.arange(S)[:, None], np.arange(A)[None, :], ns[..., k]), p[..., k])
    fbar = model.expected_features().double().numpy()  # [S, A, k]
    t0 = time.perf_counter()
    r = fbar @ theta
    v = np.zeros(S)
    log_pi = np.empty((H, S, A))
    for t in range(H - 1, -1, -1):
        q = r + T @ v
        m = q.max(-1, keepdims=True)
        vv = (m + np.log(np.exp(q - m).sum(-1, keepdims=True)))
        log_pi[t] = q - vv
        v = vv[:, 0]
    d = initial.copy()
    occ = np.zeros((S, A))
    pi = np.exp(log_pi)
    for t in range(H):
        sa = d[:, None] * pi[t]
        occ += sa
        d = np.einsum("sa,sat->t", sa, T)
    expected = np.einsum("sa,sak->k", occ, fbar)
    return time.perf_counter() - t0, expected


def bench_maxent_step(quick: bool = False) -> list[dict]:
    size, H = (20, 40) if quick else (50, 100)
    model = protocol.resolve_model("gridworld") if not quick else __import__(
        "reirl_torch.envs", fromlist=["make_gridworld_model"]).make_gridworld_model(size=size)
    demos = protocol.expert_demonstrations(model, 10, H, seed=0)
    uni = protocol.uniform_samples(model, 100, H, seed=1)
    learned = learn_model(uni, model)
    irl = MaxEntIRL(learned, demos, horizon=H)
    theta = torch.tensor([1.0, -1.0, 0.0], dtype=torch.float64)
    saved = torch.get_num_threads()
    out = []
    for nt in (1, 2):
        torch.set_num_threads(nt)
        irl.forward_backward(theta)  # warm-up (CSR build, caches)
        ts = []
        for _ in range(5 if quick else 15):
            t0 = time.perf_counter()
            res = irl.forward_backward(theta)
            ts.append(time.perf_counter() - t0)
        ms = 1e3 * min(ts)
        # the target applies to the setting the reproductions run with (1 intra-op thread: on a shared
        # 2-core machine two threads contend); the 2-thread figure is informational
        main = nt == 1
        out.append({
            "name": f"maxent_gradient_step_gridworld{size}_H{H}_torch_sparse_{nt}thread",
            "value": round(ms, 2), "unit": "ms",
            "anchor": "one MaxEnt gradient step (soft VI + occupancy) on 50x50 gridworld, H=100: <= 40 ms on 2 cores"
            + ("" if main else " (informational: 2 intra-op threads)"),
            "target": 40.0 if main else None, "passed": (None if quick else bool(ms <= 40.0)) if main else None,
            "median_ms": round(1e3 * sorted(ts)[len(ts) // 2], 2),
        })
    torch.set_num_threads(saved)
    dense_s, dense_expected = _dense_step(learned, theta.numpy(), irl.initial.numpy(), H)
    agree = float(np.abs(dense_expected - res.expected_counts.numpy()).max())
    out.append({
        "name": f"maxent_gradient_step_gridworld{size}_H{H}_numpy_dense", "value": round(dense_s * 1e3, 1),
        "unit": "ms", "anchor": "dense numpy reference of the same step (~2 s expected)", "target": None,
        "passed": bool(agree < 1e-8), "max_abs_diff_expected_counts": agree,
    })
    return out


def bench_gridworld_reproduction(quick: bool = False) -> list[dict]:
    anchor = "default reproduce_tabular('gridworld') (5 seeds, N in 10..1000): <= 10 min on 2 cores"
    if quick:
        return [{"name": "reproduce_gridworld_wall", "value": None, "unit": "s", "anchor": anchor,
                 "target": 600.0, "passed": None, "note": "skipped in quick mode"}]
    from reirl_torch.reproduce.tabular import reproduce_tabular

    import tempfile

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        reproduce_tabular("gridworld", out=d, progress=False)
    wall = time.perf_counter() - t0
    return [{"name": "reproduce_gridworld_wall", "value": round(wall, 1), "unit": "s", "anchor": anchor,
             "target": 600.0, "passed": bool(wall <= 600.0)}]


def run(quick: bool = False) -> list[dict]:
    return bench_maxent_step(quick) + bench_gridworld_reproduction(quick)


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
