"""Benchmark: the CPU time of ``import reirl_torch`` and of ``reirl --help`` against ``import torch`` alone.

Target: each costs at most 0.5 s of CPU more than ``import torch`` (tensordict, TorchRL, Lightning and MuJoCo
load only with the commands and modules that need them). Every figure is the CPU time (user + system) of a
fresh Python process (``resource.getrusage(RUSAGE_CHILDREN)`` around ``subprocess.run``), the best of
``repeats`` runs after one warm-up run (the page cache then holds the libraries, as on a second use), all in
one run of this file so that the load on the machine is the same for each.

    python benchmarks/bench_import_time.py          # prints the table
    python benchmarks/run.py --only import_time     # with the other benchmarks' format
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_EXTRA_S = 0.5
CASES = {
    "import torch": [sys.executable, "-c", "import torch"],
    "import reirl_torch": [sys.executable, "-c", "import reirl_torch"],
    "reirl --help": [sys.executable, "-c", "import sys; from reirl_torch.cli import main; sys.argv = ['reirl', '--help']; "
                                           "raise SystemExit(main())"],
    # for scale: what a real command then loads
    "import reirl_torch.lightning": [sys.executable, "-c", "import reirl_torch.lightning"],
}


def cpu_seconds(cmd: list[str]) -> float:
    """CPU time (user + system) of one run of ``cmd`` in a fresh process."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def measure(repeats: int = 5) -> dict[str, float]:
    """Best-of-``repeats`` CPU seconds of each case, the cases interleaved (one warm-up round first)."""
    for cmd in CASES.values():
        cpu_seconds(cmd)
    best = {name: float("inf") for name in CASES}
    for _ in range(repeats):
        for name, cmd in CASES.items():
            best[name] = min(best[name], cpu_seconds(cmd))
    return best


def run(quick: bool = False) -> list[dict]:
    t = measure(repeats=2 if quick else 5)
    base = t["import torch"]
    records = [{"name": "import torch (CPU time)", "value": base, "unit": "s", "anchor": "the baseline",
                "target": None, "passed": None}]
    for name in ("import reirl_torch", "reirl --help"):
        records.append({
            "name": f"{name} (CPU time)", "value": t[name], "unit": "s",
            "anchor": f"<= import torch + {TARGET_EXTRA_S} s = {base + TARGET_EXTRA_S:.2f} s",
            "target": base + TARGET_EXTRA_S, "passed": t[name] <= base + TARGET_EXTRA_S,
        })
    records.append({"name": "import reirl_torch.lightning (CPU time)", "value": t["import reirl_torch.lightning"],
                    "unit": "s", "anchor": "what `reirl fit` loads (for scale)", "target": None, "passed": None})
    return records


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        verdict = {True: "PASS", False: "FAIL", None: "info"}[r["passed"]]
        print(f"[{verdict}] {r['name']:42s} {r['value']:6.2f} s   | {r['anchor']}")
