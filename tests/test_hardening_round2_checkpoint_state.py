"""A checkpoint sets only its own module's state: loading never writes through into a cached env model, and
a state with NaN / inf tensors is refused (load and resume)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from reirl_torch import cli
from reirl_torch.evaluation import evaluate_checkpoint
from reirl_torch.lightning import env_model, load_reirl_checkpoint

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "checkpoints/racetrack.ckpt"


def _crafted(tmp_path: Path, table: torch.Tensor, name: str = "crafted.ckpt") -> Path:
    ck = torch.load(SHIPPED, weights_only=True)
    for key in ("feature_map.table", "loss.feature_map.table"):
        ck["state_dict"][key] = table.clone()
    path = tmp_path / name
    torch.save(ck, path)
    return path


def test_loading_a_permuted_table_leaves_the_env_alone(tmp_path):
    truth = env_model("racetrack").feature_table.clone()
    before = evaluate_checkpoint(SHIPPED, num_trials=20, seed=0)
    permuted = _crafted(tmp_path, truth[[2, 0, 1]] * 10.0)
    module = load_reirl_checkpoint(permuted)
    assert torch.equal(module.feature_map.table, (truth[[2, 0, 1]] * 10.0).to(module.feature_map.table.dtype))
    assert torch.equal(env_model("racetrack").feature_table, truth)  # the ground truth is untouched
    evaluate_checkpoint(permuted, num_trials=20, seed=0)
    after = evaluate_checkpoint(SHIPPED, num_trials=20, seed=0)
    assert after["expert_expected_return"] == before["expert_expected_return"]
    assert after["random_expected_return"] == before["random_expected_return"]
    assert torch.equal(env_model("racetrack").feature_table, truth)


def test_feature_maps_never_share_the_callers_table():
    from reirl_torch.features import TabularFeatures

    table = torch.eye(3)
    fm = TabularFeatures(table, key="i")
    fm.load_state_dict({"table": torch.full((3, 3), 7.0)})
    assert torch.equal(table, torch.eye(3))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_table_is_refused(bad, tmp_path):
    table = env_model("racetrack").feature_table.clone().float()
    table[1, 0] = bad
    path = _crafted(tmp_path, table)
    with pytest.raises(ValueError, match=r"feature_map.table.*NaN/inf"):
        load_reirl_checkpoint(path)
    with pytest.raises(SystemExit, match=r"NaN/inf"):
        cli.main(["evaluate", "--ckpt", str(path), "--trials", "2"])


def test_resume_from_non_finite_state_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    table = env_model("racetrack").feature_table.clone().float()
    table[:] = float("nan")
    path = _crafted(tmp_path, table)
    with pytest.raises(SystemExit) as e:
        cli.main(["fit", "racetrack", "--ckpt_path", str(path), "--trainer.max_epochs", "30",
                  "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"])
    assert "NaN/inf" in str(e.value.code) and "\n" not in str(e.value.code)


@pytest.mark.parametrize("scale, refused", [(1e38, True), (1e5, True), (1.0, False)])
def test_theta_beyond_max_theta_norm_is_refused(tmp_path, scale, refused):
    """A finite theta no fit of the module could produce (|theta| > max_theta_norm: the fit would have stopped
    as unbounded) is refused at load; evaluate reported metrics for |theta| = 1.7e38 before."""
    ckpt = torch.load(SHIPPED, weights_only=True)
    theta = ckpt["state_dict"]["loss.theta"]
    ckpt["state_dict"]["loss.theta"] = torch.full_like(theta, scale)
    path = tmp_path / "big.ckpt"
    torch.save(ckpt, path)
    if refused:
        with pytest.raises(ValueError, match="max_theta_norm"):
            load_reirl_checkpoint(path)
        with pytest.raises(SystemExit, match="max_theta_norm"):
            cli.main(["evaluate", "--ckpt", str(path), "--trials", "2", "--out", str(tmp_path / "out")])
        assert not (tmp_path / "out").exists()
    else:
        assert torch.equal(load_reirl_checkpoint(path).loss.theta.detach(), torch.full_like(theta, scale))
