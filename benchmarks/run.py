"""Run every ``benchmarks/bench_*.py``, print each figure beside its anchor, write JSON.

Usage:
    python benchmarks/run.py [--quick] [--only core,tabular] [--out benchmarks/results.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
import traceback
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small sizes (smoke run), targets scaled or skipped")
    p.add_argument("--only", default="", help="comma-separated benchmark names (bench_<name>.py)")
    p.add_argument("--out", default=str(HERE / "results.json"))
    args = p.parse_args(argv)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    files = sorted(HERE.glob("bench_*.py"))
    records, failed = [], 0
    for f in files:
        name = f.stem.removeprefix("bench_")
        if only and name not in only:
            continue
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        try:
            recs = _load(f).run(quick=args.quick)
        except Exception:  # noqa: BLE001 - report and continue with the other benchmarks
            traceback.print_exc()
            recs = [{"name": f"{name}: crashed", "value": None, "unit": "", "anchor": "", "target": None, "passed": False}]
        for r in recs:
            r["benchmark"] = name
            verdict = {True: "PASS", False: "FAIL", None: "info"}[r.get("passed")]
            value = "n/a" if r.get("value") is None else f"{r['value']:.4g}"
            print(f"  [{verdict:4}] {r['name']}: {value} {r.get('unit', '')}   | anchor: {r.get('anchor', '')}")
            failed += r.get("passed") is False
        records.extend(recs)
        print(f"   ({time.perf_counter() - t0:.1f} s)")
    meta = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "quick": args.quick,
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    Path(args.out).write_text(json.dumps({"meta": meta, "records": records}, indent=2))
    print(f"wrote {args.out}: {len(records)} figures, {failed} below target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
