"""What the repository ships speaks for itself on any machine: the shipped checkpoints hold only what a user
needs (no callback state with the writer's paths), and no committed file names a development machine's
absolute paths."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest
import torch

from reirl_torch.checkpoints import SHIPPED_KEYS, shippable_checkpoint

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "checkpoints").glob("*.ckpt"))
# a machine's home/work folders (spelt in pieces, so that this file does not match itself)
MACHINE_PATH = re.compile("/(" + "|".join(["wo" + "rk", "fa" + "rm", "ro" + "ot", "ho" + "me"]) + ")/")


def _strings(obj):
    if isinstance(obj, str):
        yield obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _strings(k)
            yield from _strings(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _strings(v)


def test_there_are_shipped_checkpoints():
    assert {p.stem for p in SHIPPED} >= {"racetrack", "gridworld", "cartpole", "pendulum"}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_checkpoint_holds_only_what_a_user_needs(path):
    from reirl_torch.lightning import load_reirl_checkpoint

    ckpt = torch.load(path, weights_only=True)
    assert set(ckpt) <= set(SHIPPED_KEYS), sorted(set(ckpt) - set(SHIPPED_KEYS))
    assert "callbacks" not in ckpt and "optimizer_states" not in ckpt
    for s in _strings(ckpt):
        assert not os.path.isabs(s) and not MACHINE_PATH.search(s), s
    demos = (ckpt.get("datamodule_hyper_parameters") or {}).get("demos_path")
    if demos is not None:
        from reirl_torch.resources import resolve_path

        assert demos.startswith("package://") and Path(resolve_path(demos)).is_file()
    module = load_reirl_checkpoint(path)
    assert torch.isfinite(module.theta).all()


def test_shippable_checkpoint_drops_callback_state():
    ckpt = {"state_dict": {"loss.theta": torch.ones(2)}, "hyper_parameters": {"env": "racetrack"},
            "callbacks": {"ModelCheckpoint{}": {"dirpath": "/somewhere/runs"}}, "optimizer_states": [{}], "loops": {},
            "datamodule_hyper_parameters": {"demos_path": "data/d.pt", "num_samples": 4}}
    out = shippable_checkpoint(ckpt, demos_path="package://reirl_torch/data/cartpole_demos.pt")
    assert set(out) == {"state_dict", "hyper_parameters", "datamodule_hyper_parameters"}
    assert out["datamodule_hyper_parameters"] == {"demos_path": "package://reirl_torch/data/cartpole_demos.pt", "num_samples": 4}


def test_no_committed_file_names_a_machine_path():
    try:
        files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    hits = []
    for name in filter(None, files):
        p = ROOT / name.decode()
        if not p.is_file():
            continue
        data = p.read_bytes()
        for m in MACHINE_PATH.finditer(data.decode("latin-1")):
            hits.append(f"{name.decode()}: ...{data[max(0, m.start() - 30): m.end() + 30].decode('latin-1')!r}...")
    assert not hits, "\n".join(hits[:20])
