"""Run every ``benchmarks/bench_*.py``, print each figure beside its anchor, write JSON.

Usage:
    python benchmarks/run.py [--quick] [--only core,tabular] [--save | --out FILE]

Results go to ``runs/benchmarks/<quick|full>/version_<k>/results.json`` (a new k per run), so a run never
overwrites the committed ``benchmarks/results.json``; ``--save`` writes that file instead (do it only for a
run you mean to commit).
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


COMMITTED = HERE / "results.json"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small sizes (smoke run), targets scaled or skipped")
    p.add_argument("--only", default="", help="comma-separated benchmark names (bench_<name>.py)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--save", action="store_true", help=f"write the committed {COMMITTED.relative_to(HERE.parent)}")
    where.add_argument("--out", default=None, help="write this JSON file (default: runs/benchmarks/<quick|full>/version_<k>/results.json)")
    return p


def output_path(args: argparse.Namespace) -> Path:
    """Where the results go: ``--out``, the committed file with ``--save``, else a new runs/ version."""
    if args.out:
        return Path(args.out)
    if args.save:
        return COMMITTED
    from reirl_torch import runs

    return runs.run_dir("benchmarks", "quick" if args.quick else "full", create=True) / "results.json"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = output_path(args)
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
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "records": records}, indent=2))
    if out.parent.name.startswith("version_"):
        from reirl_torch import runs

        runs.link_latest(out.parent)
    print(f"wrote {out}: {len(records)} figures, {failed} below target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
