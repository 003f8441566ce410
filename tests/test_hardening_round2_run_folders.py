"""Run folders are reserved atomically: concurrent runs of one name get distinct version folders."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch

from reirl_torch import runs

ROOT = Path(__file__).resolve().parent.parent


def test_threads_reserve_distinct_folders(tmp_path):
    got: list[Path] = []
    barrier = threading.Barrier(16)

    def reserve():
        barrier.wait()
        for _ in range(5):
            got.append(runs.run_dir("fit", "same", root=tmp_path, create=True))

    threads = [threading.Thread(target=reserve) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 80 and len(set(got)) == 80
    assert sorted(int(p.name.removeprefix("version_")) for p in got) == list(range(80))


def test_an_existing_folder_is_never_reused(tmp_path):
    (tmp_path / "fit/same/version_0").mkdir(parents=True)
    (tmp_path / "fit/same/version_3").mkdir()
    assert runs.run_dir("fit", "same", root=tmp_path, create=True).name == "version_4"


def test_unwritable_root_is_a_clear_error(tmp_path):
    if os.geteuid() == 0:
        blocker = tmp_path / "file"  # root ignores permissions: a file where a folder must go
        blocker.write_text("")
        root = blocker
    else:
        root = tmp_path / "ro"
        root.mkdir(mode=0o500)
    with pytest.raises(ValueError, match="cannot create the run folder.*writable"):
        runs.run_dir("fit", "same", root=root, create=True)


def test_two_concurrent_fits_of_one_name(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "reirl_torch.cli", "fit", "racetrack", "--name", "same", "--trainer.max_epochs", "2",
           "--data.num_samples", "20", "--data.num_envs", "20", "--trainer.enable_progress_bar", "false",
           "--trainer.enable_model_summary", "false"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-1500:] for o in outs]
    folders = sorted(p.name for p in (tmp_path / "runs/fit/same").glob("version_*"))
    assert folders == ["version_0", "version_1"]
    for f in folders:
        d = tmp_path / "runs/fit/same" / f
        assert (d / "last.ckpt").is_file() and (d / "config.yaml").is_file()
        rows = (d / "metrics.csv").read_text().strip().splitlines()
        # header + one row per epoch this run trained (it may stop early on the residual), nothing of the other
        epochs = torch.load(d / "last.ckpt", weights_only=True)["epoch"] + 1
        assert 1 <= epochs <= 2 and len(rows) == 1 + epochs, rows
        assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(epochs))
