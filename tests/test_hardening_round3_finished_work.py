"""Class 2 of the third hardening round: nothing finished is lost.

A ``reproduce --out`` folder of other settings is refused (naming both) unless ``--fresh`` moves its files
aside; the shared writer's lock is opened without following links or truncating, and never drops records
of another header; a requested size is checked against memory before anything is allocated.
"""

from __future__ import annotations

import json
import os

import pytest

from reirl_torch import cli
from reirl_torch.errors import UserError
from reirl_torch.reproduce import harness

QUICK = ["reproduce", "racetrack", "--quick", "--seeds", "1", "--samples", "5", "--methods", "reirl"]


def _reproduce(out, *extra):
    return cli.main([*QUICK, "--out", str(out), *extra])


def test_rerun_with_other_settings_is_refused_and_keeps_the_records(tmp_path, capsys):
    out = tmp_path / "O"
    assert _reproduce(out) in (0, None)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    records = json.loads((out / "results.json").read_text())
    assert records
    with pytest.raises(SystemExit) as e:
        _reproduce(out, "--seed", "1")
    msg = str(e.value.code).strip()
    assert "\n" not in msg and "base_seed: 0 there, 1 now" in msg and "--fresh" in msg and "--resume" in msg
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # nothing was touched


def test_rerun_with_the_same_settings_resumes(tmp_path, capsys):
    out = tmp_path / "O"
    assert _reproduce(out) in (0, None)
    records = json.loads((out / "results.json").read_text())
    assert _reproduce(out, "--resume") in (0, None)
    assert json.loads((out / "results.json").read_text()) == records


def test_fresh_moves_the_old_run_aside(tmp_path, capsys):
    out = tmp_path / "O"
    assert _reproduce(out) in (0, None)
    old = (out / "results.json").read_bytes()
    assert _reproduce(out, "--seed", "1", "--fresh") in (0, None)
    assert (out / "replaced_0" / "results.json").read_bytes() == old
    assert json.loads((out / "meta.json").read_text())["base_seed"] == 1


def test_resume_of_an_empty_folder_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _reproduce(tmp_path / "empty", "--resume")
    assert "no run to resume" in str(e.value.code)


def test_claim_out_names_every_differing_setting(tmp_path):
    harness.write_json(tmp_path / "meta.json", {"seed": 0, "frames": 10, "tasks": {"a": 1}})
    assert harness.claim_out(tmp_path, {"seed": 0, "frames": 10, "tasks": {"a": 1}})
    with pytest.raises(UserError, match=r"frames: 10 there, 20 now; tasks: \{\"a\": 1\} there, \{\"a\": 2\} now"):
        harness.claim_out(tmp_path, {"seed": 0, "frames": 20, "tasks": {"a": 2}})
    with harness.out_choice("resume"), pytest.raises(UserError, match="only under its own settings"):
        harness.claim_out(tmp_path, {"seed": 1})
    (tmp_path / "meta.json").unlink()
    (tmp_path / "results.json").write_text("[]")
    with pytest.raises(UserError, match="without the meta.json"):  # records of unknown settings are kept too
        harness.claim_out(tmp_path, {"seed": 0})


def test_truncated_or_foreign_results_are_named(tmp_path):
    p = tmp_path / "results.json"
    p.write_text('{"frames": 1, "records": [{"a"')
    with pytest.raises(UserError, match=rf"{p} is not readable JSON"):
        harness.finished_records(p, frames=1)
    p.write_text("[1, 2]")  # a list-form results.json where a header object is expected (reproduce control)
    with pytest.raises(UserError, match=rf"{p} holds a JSON list"):
        harness.finished_records(p, frames=1)


# ------------------------------------------------------------------------------------- shared writer
def _writer(path, **header):
    return harness.shared_writer(path, key_of=lambda r: r["seed"], summarize=len, **header)


def test_lock_file_link_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("do not truncate me")
    path = tmp_path / "results.json"
    os.symlink(target, tmp_path / "results.json.lock")
    with pytest.raises(UserError, match="symbolic link"):
        _writer(path, budget=1)([{"seed": 0}])
    assert target.read_text() == "do not truncate me" and not path.exists()


def test_lock_file_is_not_truncated(tmp_path):
    path = tmp_path / "results.json"
    lock = tmp_path / "results.json.lock"
    lock.write_text("owner 123")
    _writer(path, budget=1)([{"seed": 0}])
    assert lock.read_text() == "owner 123"
    assert [r["seed"] for r in harness.finished_records(path, budget=1)] == [0]


def test_records_of_another_header_are_refused_not_dropped(tmp_path):
    path = tmp_path / "results.json"
    _writer(path, budget=1)([{"seed": 0}, {"seed": 1}])
    before = path.read_bytes()
    with pytest.raises(UserError, match=r"another header.*budget.*1.*there.*2.*now"):
        _writer(path, budget=2)([{"seed": 2}])
    assert path.read_bytes() == before


# ------------------------------------------------------------------------------------ sizes vs memory
def test_num_demos_beyond_memory_is_refused_before_any_work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", "racetrack", "--data.num_demos", "1000000000"])
    msg = str(e.value.code).strip()
    assert "\n" not in msg and "1000000000 trajectories x horizon 40" in msg and "bytes of memory" in msg
    assert not (tmp_path / "runs").exists()


def test_collection_is_sized_by_what_a_step_of_the_env_records(monkeypatch):
    """10 million 40-step racetrack demonstrations pass the 8-byte floor but not the env's own step size."""
    from reirl_torch.lightning import REIRLDataModule

    dm = REIRLDataModule(env="racetrack", num_demos=10_000_000, num_samples=10)
    monkeypatch.setattr(dm, "_demonstrations", lambda seed: pytest.fail("collection started before the memory check"))
    with pytest.raises(ValueError, match=r"10000000 trajectories x horizon 40 .* \(\d{2,} per step\), more than the \d+ bytes"):
        dm.setup()


def test_locomotion_folder_of_other_settings_is_refused_before_any_run(tmp_path, monkeypatch):
    from reirl_torch.reproduce import locomotion

    harness.write_records(tmp_path / "results.json", [{"env": "hopper", "seed": 0, "method": "reirl"}], None,
                          protocol={"envs": ["hopper"]}, quick=False)
    before = (tmp_path / "results.json").read_bytes()
    monkeypatch.setattr(locomotion, "run_one", lambda *a, **k: pytest.fail("a run started"))
    with pytest.raises(UserError, match="quick: false there, true now"):
        locomotion.reproduce_locomotion(quick=True, out=tmp_path, verbose=False)
    assert (tmp_path / "results.json").read_bytes() == before


def test_control_folder_of_other_settings_or_shape_is_refused_before_any_run(tmp_path, monkeypatch):
    from reirl_torch.reproduce import control

    monkeypatch.setattr(control, "run_one", lambda *a, **k: pytest.fail("a run started"))
    harness.write_records(tmp_path / "results.json", [{"task": "cartpole", "method": "reirl", "seed": 0}], None,
                          frames=4096, tasks=json.loads(json.dumps(control.task_settings(), default=str)))
    before = (tmp_path / "results.json").read_bytes()
    with pytest.raises(UserError, match="frames: 4096 there, 8192 now"):
        control.reproduce_control(out=tmp_path, frames=8192, verbose=False)
    assert (tmp_path / "results.json").read_bytes() == before
    (tmp_path / "results.json").write_text("[]")  # a list-form results.json (another benchmark's) is named
    with pytest.raises(UserError, match="holds a JSON list"):
        control.reproduce_control(out=tmp_path, frames=8192, verbose=False)
