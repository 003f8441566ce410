"""The RE-IRL dual sharded over processes, and its Lightning DDP wiring."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from reirl_torch.objectives import negative_dual, sharded_negative_dual
from reirl_torch.objectives.distributed import (
    global_mean,
    shard_bounds,
    shard_seed,
    shards_of_rank,
    sharded_dual_diagnostics,
)

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(__file__).resolve().parent / "ddp_fit_script.py"


def test_shard_bounds_cover_every_row_once():
    for n in (2, 5, 101):
        for size in (1, 2, 3):
            if n < size:
                continue
            bounds = [shard_bounds(n, r, size) for r in range(size)]
            rows = [i for a, b in bounds for i in range(a, b)]
            assert rows == list(range(n))
            assert max(b - a for a, b in bounds) - min(b - a for a, b in bounds) <= 1
    with pytest.raises(ValueError, match="at least one"):
        shard_bounds(1, 0, 2)
    with pytest.raises(ValueError, match="rank"):
        shard_bounds(4, 2, 2)


def test_shards_of_rank_and_seeds():
    assert [list(shards_of_rank(4, r, 2)) for r in range(2)] == [[0, 1], [2, 3]]
    assert [list(shards_of_rank(4, r, 3)) for r in range(3)] == [[0, 1], [2], [3]]  # every chunk, once
    assert [list(shards_of_rank(3, r, 2)) for r in range(2)] == [[0, 1], [2]]
    with pytest.raises(ValueError, match="at least 3"):
        shards_of_rank(2, 0, 3)
    assert shard_seed(5, 0) == 5 and len({shard_seed(5, i) for i in range(100)}) == 100


def test_sharded_dual_without_a_process_group_is_the_dual():
    g = torch.Generator().manual_seed(1)
    counts, log_w = torch.randn(30, 4, generator=g, dtype=torch.float64), torch.randn(30, generator=g, dtype=torch.float64)
    expert = counts[:5].mean(0)
    a = torch.tensor([0.2, -0.1, 0.3, 0.0], dtype=torch.float64, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    negative_dual(a, expert, counts, log_w, 0.1).backward()
    sharded_negative_dual(b, global_mean(counts[:5]), counts, log_w, 0.1).backward()
    assert torch.equal(a.grad, b.grad)
    d = sharded_dual_diagnostics(b, expert, counts, log_w)
    p = torch.softmax(counts @ b.detach() + log_w, 0)
    assert torch.allclose(d["ess"], 1 / (p * p).sum())
    assert torch.allclose(d["max_weight"], p.max())
    assert torch.allclose(d["feature_gap"], (expert - p @ counts).abs().max())


def test_datamodule_shards_are_seeded_per_shard_and_shard0_is_the_unsharded_data():
    from reirl_torch.lightning import REIRLDataModule
    from reirl_torch.objectives.distributed import DEFAULT_NUM_SHARDS

    kw = dict(env="gridworld", env_kwargs={"size": 5}, num_demos=2, num_samples=9, demo_horizon=6, num_envs=9)
    plain, one, two, default = (REIRLDataModule(**kw, num_shards=s) for s in (None, 1, 2, DEFAULT_NUM_SHARDS))
    for dm in (plain, one, two, default):
        dm.setup("fit")
    a, b, c, d = (torch.cat([t.td["action"] for t in dm.sampled]) for dm in (plain, one, two, default))
    assert plain.num_chunks(9) == DEFAULT_NUM_SHARDS and torch.equal(a, d)  # the default: fixed chunks
    assert plain.num_chunks(2) == 2  # never more chunks than trajectories
    assert not torch.equal(a, b)  # chunked draws are not one draw of all 9
    assert c.shape == a.shape == b.shape  # 5 + 4 trajectories from two differently seeded shards
    assert not torch.equal(c[5:], c[:4])  # shard 1 has its own seed, not a copy of shard 0's draws
    one5 = REIRLDataModule(**{**kw, "num_samples": 5}, num_shards=1)
    one5.setup("fit")
    assert torch.equal(c[:5], one5.sampled[0].td["action"])  # shard 0 keeps the seed: the 1-shard draw of its 5
    with pytest.raises(ValueError, match="num_shards"):
        REIRLDataModule(**kw, num_shards=10)


def test_two_process_ddp_fit_equals_the_one_process_fit(tmp_path):
    """2 processes, Trainer(strategy="ddp", accelerator="cpu", devices=2), gloo, against 1 process, with no
    shard setting: the default chunks make the data the same; float64 so that the comparison is of the math,
    not of float32 rounding (see docs: L-BFGS amplifies 1e-7 differences)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    procs = {}
    for devices in (2, 1):  # both in fresh processes (the env models are cached per process and dtype)
        out = tmp_path / f"devices{devices}"
        out.mkdir()
        procs[devices] = subprocess.Popen(
            [sys.executable, str(SCRIPT), str(out), str(devices), "float64"], env=env, cwd=str(out),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
    for p in procs.values():
        log, _ = p.communicate(timeout=300)
        assert p.returncode == 0, log[-4000:]
    single = json.loads((tmp_path / "devices1" / "rank0.json").read_text())
    ranks = [json.loads((tmp_path / "devices2" / f"rank{r}.json").read_text()) for r in range(2)]
    assert ranks[0]["world_size"] == 2
    for name in ("lbfgs", "adam", "subgradient", "mlp"):
        r0, r1, one = ranks[0][name], ranks[1][name], single[name]
        # 50 trajectories in 4 chunks of 13, 13, 12, 12: rank 0 takes chunks 0-1, rank 1 chunks 2-3
        assert one["local_samples"] == 50 and (r0["local_samples"], r1["local_samples"]) == (26, 24)
        assert r0["theta"] == r1["theta"], "theta differs across ranks"
        assert r0["losses"] == r1["losses"]
        # lbfgs on fixed features solves theta exactly in its first epoch, on the gathered counts under DDP
        assert len(r0["losses"]) == len(one["losses"]) >= (1 if name == "lbfgs" else 4), name
        assert max(abs(x - y) for x, y in zip(r0["theta"], one["theta"])) < 1e-6, (name, r0["theta"], one["theta"])
        assert max(abs(x - y) for x, y in zip(r0["losses"], one["losses"])) < 1e-6
        assert r0["epsilon"] == pytest.approx(one["epsilon"], abs=1e-12)  # Hoeffding ranges over all ranks
        assert r0["feature_params"] == r1["feature_params"]
        # the trust line of a DDP fit is the one-process fit's: diagnostics from every rank's samples, on every rank
        assert one["trust_line"].startswith("fit: ") and r0["trust_line"] == r1["trust_line"] == one["trust_line"], name
        assert r0["feature_params"] == pytest.approx(one["feature_params"], rel=1e-9)
    assert single["lbfgs"]["epsilon"][0] > 0 and single["subgradient"]["epsilon"][0] > 0  # Hoeffding exercised
    for r in ranks:  # plain torch: value and averaged gradient of the sharded dual on random data
        assert r["functional"]["value_error"] < 1e-12 and r["functional"]["grad_error"] < 1e-12
        # plain-torch L-BFGS, fit_reirl(distributed=True): both stop once the Eq. (7) residual is <= 1e-6 of the
        # counts' unit, possibly at different iterations; with l2 = 0.5 both are then within ~1e-6 of the optimum
        assert r["functional"]["fit_reirl_theta_error"] < 1e-5
        assert r["functional"]["subgradient_theta_error"] < 1e-9  # and the paper's Eq. (8) ascent
    assert ranks[0]["functional"]["fit_reirl_theta"] == ranks[1]["functional"]["fit_reirl_theta"]


def test_datamodule_takes_its_shards_from_the_trainer_and_refuses_adaptive_sampling_on_many_ranks():
    from types import SimpleNamespace

    from reirl_torch.lightning import REIRLDataModule

    kw = dict(env="gridworld", env_kwargs={"size": 5}, num_demos=2, num_samples=9, demo_horizon=6, num_envs=9)
    single = REIRLDataModule(**kw)  # no num_shards: 4 chunks of 3, 2, 2, 2 trajectories
    single.setup("fit")
    actions = single.sampled[0].td["action"]
    for world_size, rows in ((2, [(0, 5), (5, 9)]), (3, [(0, 5), (5, 7), (7, 9)])):
        for rank, (start, stop) in enumerate(rows):
            dm = REIRLDataModule(**kw)
            dm.trainer = SimpleNamespace(global_rank=rank, world_size=world_size)  # what a DDP Trainer attaches
            dm.setup("fit")
            assert len(dm.sampled[0]) == stop - start, (world_size, rank)
            torch.testing.assert_close(dm.sampled[0].td["action"], actions[start:stop])  # the same trajectories
            torch.testing.assert_close(dm.sampled[0].td["state"], single.sampled[0].td["state"][start:stop])
    five = REIRLDataModule(**kw)
    five.trainer = SimpleNamespace(global_rank=0, world_size=5)
    with pytest.raises(ValueError, match="num_shards to at least 5"):
        five.setup("fit")
    adaptive = REIRLDataModule(**kw, resample_every=2)
    adaptive.trainer = SimpleNamespace(global_rank=0, world_size=2)
    with pytest.raises(ValueError, match="resample_every=2"):
        adaptive.setup("fit")


@pytest.mark.slow  # kept out of the default suite for its time; `pytest -m slow` runs it
def test_cli_fit_under_ddp_writes_one_run_folder_and_reports_once(tmp_path):
    """`reirl fit racetrack --trainer.strategy ddp --trainer.devices 2` end to end (the run layout under
    DDP): one version folder, a `last` link, a loadable checkpoint, and one report (rank 0), not one per rank."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "reirl_torch.cli", "fit", "racetrack", "--trainer.strategy", "ddp",
           "--trainer.devices", "2", "--trainer.accelerator", "cpu", "--trainer.max_epochs", "2",
           "--trainer.enable_progress_bar", "false"]
    p = subprocess.run(cmd, env=env, cwd=str(tmp_path), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    assert p.stdout.count("theta = [") == 1, p.stdout
    # the trust line, from rank 0 only, is the one a one-process fit of the same recipe prints
    single = subprocess.run([*cmd[:5], *cmd[9:], "--name", "single"], env=env, cwd=str(tmp_path), capture_output=True,
                            text=True, timeout=300)
    assert single.returncode == 0, (single.stdout + single.stderr)[-4000:]
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("fit: ")]
    assert len(lines) == 1 and lines == [ln for ln in single.stdout.splitlines() if ln.startswith("fit: ")], p.stdout
    run = tmp_path / "runs" / "fit" / "racetrack"
    assert sorted(x.name for x in run.iterdir() if x.name.startswith("version_")) == ["version_0"]
    assert (run / "last.ckpt").resolve() == (run / "version_0" / "last.ckpt").resolve()
    from reirl_torch.lightning import load_reirl_checkpoint

    module = load_reirl_checkpoint(run / "last.ckpt")
    assert module.theta.shape == (3,) and float(module.theta[0]) > 0  # the finish feature is rewarded
