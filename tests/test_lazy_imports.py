"""``import reirl_torch`` and ``reirl --help`` load none of the heavy frameworks; the public names still
resolve on first use (the timing itself is benchmarks/bench_import_time.py, not a test)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("torch", "tensordict", "torchrl", "lightning", "mujoco", "gymnasium", "matplotlib")


def _loaded_after(code: str) -> list[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_reirl_torch_loads_no_framework():
    assert _loaded_after("import reirl_torch") == []


def test_reirl_help_loads_no_framework():
    code = "import contextlib, io\nfrom reirl_torch.cli import main\nwith contextlib.redirect_stdout(io.StringIO()):\n    main(['--help'])"
    assert _loaded_after(code) == []


def test_public_names_resolve_on_first_use():
    import reirl_torch
    from reirl_torch.data import Trajectories

    assert reirl_torch.Trajectories is Trajectories
    assert callable(reirl_torch.negative_dual) and set(reirl_torch.__all__) <= set(dir(reirl_torch))
    assert reirl_torch.envs.make  # subpackages, as attributes
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        reirl_torch.nope  # noqa: B018
