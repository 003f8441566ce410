"""Loaders name the file and what is wrong, and refuse data they would otherwise drop or pad; the user's
files are never modified by a load."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.interop import load_transitions, save_transitions
from reirl_torch.validation import MissingFileError, UserError


def _traj(n: int = 3, t: int = 4) -> Trajectories:
    td = TensorDict({keys.OBSERVATION: torch.randn(n, t, 2), keys.ACTION: torch.zeros(n, t, dtype=torch.long),
                     keys.MASK: torch.ones(n, t, dtype=torch.bool),
                     keys.NEXT: {keys.OBSERVATION: torch.randn(n, t, 2), keys.DONE: torch.zeros(n, t, 1, dtype=torch.bool),
                                 keys.TERMINATED: torch.zeros(n, t, 1, dtype=torch.bool)}}, [n, t])
    td[keys.NEXT, keys.DONE][:, -1] = True
    return Trajectories(td)


def _ted_folder(tmp_path: Path) -> Path:
    steps = 6
    td = TensorDict({keys.OBSERVATION: torch.randn(steps, 2), keys.ACTION: torch.zeros(steps, dtype=torch.long),
                     keys.NEXT: {keys.OBSERVATION: torch.randn(steps, 2),
                                 keys.DONE: torch.tensor([0, 0, 1, 0, 0, 1], dtype=torch.bool)[:, None]}}, [steps])
    folder = tmp_path / "ted"
    td.memmap(folder, num_threads=0)
    return folder


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_intact_folders_load(tmp_path):
    assert len(Trajectories.load(_ted_folder(tmp_path))) == 2
    _traj().memmap(tmp_path / "nt")
    assert len(Trajectories.load(tmp_path / "nt")) == 3


@pytest.mark.parametrize("damage", ["delete", "truncate", "extend", "empty", "delete-nested", "no-meta", "bad-meta", "stray"])
def test_damaged_memmap_folder_is_refused_untouched(tmp_path, damage):
    folder = _ted_folder(tmp_path)
    target = {"delete-nested": folder / keys.NEXT / f"{keys.OBSERVATION}.memmap"}.get(damage, folder / f"{keys.OBSERVATION}.memmap")
    if damage.startswith("delete"):
        target.unlink()
    elif damage == "truncate":
        target.write_bytes(target.read_bytes()[:7])
    elif damage == "extend":
        target.write_bytes(target.read_bytes() + b"\0" * 8)
    elif damage == "empty":
        target.write_bytes(b"")
    elif damage == "no-meta":
        (folder / "meta.json").unlink()
    elif damage == "bad-meta":
        (folder / "meta.json").write_text("{not json")
    elif damage == "stray":
        (folder / "reward.memmap").write_bytes(b"\0" * 24)
    before = _digest(folder)
    with pytest.raises(UserError) as e:
        Trajectories.load(folder)
    assert str(folder) in str(e.value)
    assert _digest(folder) == before  # nothing extended, created or rewritten


def test_missing_file_names_it(tmp_path):
    with pytest.raises(MissingFileError, match="missing.pt does not exist"):
        Trajectories.load(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError):  # still a FileNotFoundError for code that catches those
        Trajectories.load(tmp_path / "missing.pt")


@pytest.mark.parametrize("mutate", [
    lambda o: o.pop("data"), lambda o: o.pop("batch_size"), lambda o: o.update(batch_size=[3]),
    lambda o: o.update(batch_size="3x4"), lambda o: o.update(data=[1, 2]), lambda o: o["data"].pop(keys.ACTION),
    lambda o: o["data"].update({keys.OBSERVATION: torch.randn(2, 4, 2)}),
    lambda o: o["data"].update({keys.OBSERVATION: torch.full((3, 4, 2), float("nan"))}),
    lambda o: o.update(format="other"),
], ids=["no-data", "no-batch", "1d-batch", "str-batch", "list-data", "no-action", "wrong-rows", "nan", "format"])
def test_malformed_trajectory_file_names_it(tmp_path, mutate):
    path = tmp_path / "demos.pt"
    _traj().save(path)
    obj = torch.load(path, weights_only=True)
    mutate(obj)
    torch.save(obj, path)
    with pytest.raises(UserError) as e:
        Trajectories.load(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("cut", [0, 10, 100, -20])
def test_truncated_files_name_it(tmp_path, cut):
    pt = tmp_path / "demos.pt"
    _traj().save(pt)
    pt.write_bytes(pt.read_bytes()[:cut])
    with pytest.raises(UserError, match="demos.pt"):
        Trajectories.load(pt)
    npz = tmp_path / "t.npz"
    save_transitions(_traj(), npz)
    npz.write_bytes(npz.read_bytes()[:cut])
    with pytest.raises(UserError, match="t.npz"):
        load_transitions(npz)


@pytest.mark.parametrize("mutate", [lambda a: a.pop("acts"), lambda a: a.update(lengths=np.array([2.5])),
                                    lambda a: a.update(obs=a["obs"][:-1]), lambda a: a.update(obs=np.full_like(a["obs"], np.nan)),
                                    lambda a: a.update(lengths=np.array([], dtype=np.int64))],
                         ids=["no-acts", "float-lengths", "short-obs", "nan-obs", "empty-lengths"])
def test_malformed_npz_names_it(tmp_path, mutate):
    npz = tmp_path / "t.npz"
    save_transitions(_traj(), npz)
    arrays = dict(np.load(npz))
    mutate(arrays)
    np.savez(npz, **arrays)
    with pytest.raises(UserError, match="t.npz"):
        load_transitions(npz)


def _transitions(tmp_path, name, **changes):
    import numpy as np

    from reirl_torch.interop import TRANSITIONS_FORMAT

    dones = np.zeros(10, bool)
    dones[[4, 9]] = True
    arrays = dict(format=np.asarray(TRANSITIONS_FORMAT), obs=np.zeros((10, 3), np.float32),
                  next_obs=np.zeros((10, 3), np.float32), acts=np.zeros((10, 1), np.float32), dones=dones,
                  terminated=dones, lengths=np.array([5, 5]))
    arrays.update(changes)
    path = tmp_path / f"{name}.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("name, change, needle", [
    ("obs_str", lambda np: dict(obs=np.array([["a"] * 3] * 10)), "real numbers"),
    ("obs_complex", lambda np: dict(obs=np.zeros((10, 3), np.complex64)), "real numbers"),
    ("acts_complex_nan", lambda np: dict(acts=np.full((10, 1), np.nan + 0j, np.complex64)), "real numbers"),
    ("rews_str", lambda np: dict(rews=np.array(["a"] * 10)), "real numbers"),
    ("obs_1d", lambda np: dict(obs=np.zeros(10, np.float32)), "[steps, obs_dim]"),
    ("next_obs_width", lambda np: dict(next_obs=np.zeros((10, 4), np.float32)), "same shape"),
    ("lengths_wrap", lambda np: dict(lengths=np.array([2**63 - 1, 2**63 - 1, 12], dtype=np.int64)), "expected"),
])
def test_transition_files_with_bad_dtypes_shapes_or_wrapping_lengths_are_named(tmp_path, name, change, needle):
    """Each was accepted (or ended in a numpy error without the file name) before."""
    import numpy as np

    from reirl_torch.interop import episodes, load_transitions

    load_transitions(_transitions(tmp_path, "valid"))  # the unchanged file loads
    path = _transitions(tmp_path, name, **change(np))
    with pytest.raises(ValueError, match=re.escape(needle)) as e:
        episodes(load_transitions(path))
    assert str(path) in str(e.value)
