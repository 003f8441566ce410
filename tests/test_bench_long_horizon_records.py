"""The long-horizon benchmark's records survive being run as one process per seed.

The benchmark's modes are run in parts (``--seeds=<s>``, one process per seed on one results file). A mode that
writes its records without the shared writer keeps only the last writer's records; this once lost a finished 1M
GAIL record. Every mode goes through one function, ``_run_shared``, so that property is tested once here.
"""

from __future__ import annotations

import ast
import importlib
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_long_horizon.py"


@pytest.fixture
def bench(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    module = importlib.import_module("bench_long_horizon")
    yield module
    sys.modules.pop("bench_long_horizon", None)


def test_every_mode_writes_through_the_shared_runner():
    tree = ast.parse(SCRIPT.read_text())
    owners = []
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef):
            for node in ast.walk(fn):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "run_grid":
                    owners.append(fn.name)
    assert owners == ["_run_shared"], (
        f"harness.run_grid is called from {owners}; call _run_shared instead, so that one process per seed keeps the "
        "other processes' records")


def test_processes_of_different_seeds_keep_each_others_records(bench, tmp_path, monkeypatch):
    out = tmp_path / "records.json"
    kw = {"key_of": lambda r: r["seed"], "summarize": len, "header": {"demo": {"frames": 10}}}

    def seed_2_process():  # another process: it starts after seed 0's read the file and writes before seed 0 does
        monkeypatch.setattr(bench, "SEEDS", (2,))
        bench._run_shared([2], lambda s: {"seed": s, "by": "second"}, out, **kw)
        monkeypatch.setattr(bench, "SEEDS", (0, 1))

    def one(s):
        if s == 0:
            seed_2_process()
        return {"seed": s, "by": "first"}

    monkeypatch.setattr(bench, "SEEDS", (0, 1))
    bench._run_shared([0, 1], one, out, **kw)
    recs = json.loads(out.read_text())["records"]
    assert [(r["seed"], r["by"]) for r in recs] == [(0, "first"), (1, "first"), (2, "second")]


def test_a_resumed_seed_is_not_run_again_and_other_settings_are_not_resumed(bench, tmp_path, monkeypatch):
    out = tmp_path / "records.json"
    calls = []

    def one(s):
        calls.append(s)
        return {"seed": s}

    monkeypatch.setattr(bench, "SEEDS", (0,))
    bench._run_shared([0], one, out, key_of=lambda r: r["seed"], summarize=len, header={"demo": 1})
    bench._run_shared([0], one, out, key_of=lambda r: r["seed"], summarize=len, header={"demo": 1})
    assert calls == [0]
    bench._run_shared([0], one, out, key_of=lambda r: r["seed"], summarize=len, header={"demo": 2})
    assert calls == [0, 0]  # a record written under other settings is not a finished record of these
