"""``--trust MODULE`` imports that module from the working folder, and only that one, as a user runs it: the
installed console script in a fresh folder (no ``PYTHONPATH``; pytest's own ``sys.path`` plays no part)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from reirl_torch import trust

REIRL = shutil.which("reirl", path=str(Path(sys.executable).parent))
FEATURES = '''import torch
from reirl_torch import keys
from reirl_torch.features import FeatureMap

class Speed(FeatureMap):
    def __init__(self, scale: float = 1.0) -> None:
        super().__init__()
        self.in_keys, self.num_features, self.feature_names = [(keys.NEXT, keys.OBSERVATION)], 2, ["speed", "constant"]
        self.scale = scale

    def features(self, td):
        v = td.get((keys.NEXT, keys.OBSERVATION))[..., 2:4]
        return torch.stack([v.norm(dim=-1) * self.scale, torch.ones(v.shape[:-1])], -1)
'''


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "REIRL_TRUSTED_MODULES")}
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.mark.skipif(REIRL is None, reason="the reirl console script is not installed beside this python")
def test_trust_imports_the_named_module_from_the_working_folder(tmp_path):
    (tmp_path / "my_features.py").write_text(FEATURES)
    # a file of the folder that shadows an installed module is never imported instead of it
    (tmp_path / "yaml.py").write_text(f"open({str(tmp_path / 'SHADOWED')!r}, 'w')\n")
    spec = "{class_path: my_features.Speed, init_args: {scale: 2.0}}"
    run = subprocess.run([REIRL, "fit", "racetrack", "--name", "speed", "--trust", "my_features", "--model.features", spec],
                         cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "runs" / "fit" / "speed" / "last.ckpt").exists()
    assert not (tmp_path / "SHADOWED").exists()
    ev = subprocess.run([REIRL, "evaluate", "--ckpt", "runs/fit/speed/last.ckpt", "--trust", "my_features", "--trials", "5",
                         "--json"], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr[-2000:]


def test_only_the_trusted_name_is_served(tmp_path, monkeypatch):
    (tmp_path / "trusted_r3.py").write_text("VALUE = 1\n")
    (tmp_path / "other_r3.py").write_text(f"open({str(tmp_path / 'OTHER')!r}, 'w')\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", ".", str(tmp_path))])
    for name in ("trusted_r3", "other_r3"):
        sys.modules.pop(name, None)
    try:
        trust.split_trust_values(["trusted_r3"])
        import importlib

        assert importlib.import_module("trusted_r3").VALUE == 1
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module("other_r3")
        assert not (tmp_path / "OTHER").exists()
    finally:
        for name in ("trusted_r3", "other_r3"):
            sys.modules.pop(name, None)
