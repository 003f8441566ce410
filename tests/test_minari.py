"""Bring your own data in Farama's Minari format: demonstrations written to and read back from a local Minari
dataset (a folder this test makes; nothing is downloaded), and fitted from through ``demos_path``."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("minari")

from reirl_torch import interop, keys  # noqa: E402
from reirl_torch.data import Trajectories  # noqa: E402
from reirl_torch.resources import resolve_path  # noqa: E402


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari_datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _shipped(task: str, n: int) -> Trajectories:
    return Trajectories.load(resolve_path(f"package://reirl_torch/data/{task}_demos.pt"))[:n]


def test_discrete_demonstrations_round_trip(minari_root):
    demos = _shipped("cartpole", 3)
    ds = interop.save_minari_dataset(demos, "cartpole/mine-v0", env="CartPole-v1", author="test")
    assert ds.total_episodes == 3 and ds.total_steps == int(demos.mask.sum())
    assert (minari_root / "cartpole" / "mine-v0").is_dir()  # under MINARI_DATASETS_PATH
    back = interop.load_minari_dataset("cartpole/mine-v0")
    m = demos.mask
    assert torch.equal(back.lengths, demos.lengths)
    assert back.td.get(keys.ACTION).dtype == torch.int64
    for key in (keys.OBSERVATION, keys.ACTION, (keys.NEXT, keys.OBSERVATION), (keys.NEXT, keys.REWARD)):
        assert torch.equal(back.td.get(key)[back.mask], demos.td.get(key)[m]), key
    term = demos.td.get((keys.NEXT, keys.TERMINATED))[m].reshape(-1)
    assert torch.equal(back.td.get((keys.NEXT, keys.TERMINATED))[back.mask].reshape(-1), term)


def test_continuous_episodes_of_different_lengths_round_trip(minari_root):
    demos = _shipped("pendulum", 2)
    td = demos.td.clone()
    td.get(keys.MASK)[1, 150:] = False  # a shorter second episode, ended by a terminal state
    td.get((keys.NEXT, keys.TERMINATED))[1, 149] = True
    demos = Trajectories(td)
    interop.save_minari_dataset(demos, "pendulum-mine-v0")
    back = interop.load_minari_dataset("minari:pendulum-mine-v0")
    assert back.lengths.tolist() == [200, 150] and back.td.get(keys.ACTION).shape == (2, 200, 1)
    assert torch.equal(back.td.get(keys.ACTION)[back.mask], demos.td.get(keys.ACTION)[demos.mask])
    assert bool(back.td.get((keys.NEXT, keys.TERMINATED))[1, 149]) and bool(back.td.get((keys.NEXT, keys.TRUNCATED))[0, 199])
    assert interop.load_minari_dataset("pendulum-mine-v0", num_episodes=1).num_trajectories == 1


def test_missing_or_existing_dataset_is_named(minari_root):
    with pytest.raises(ValueError, match=r"'nowhere/none-v0' is not in the local datasets folder.*Nothing is downloaded"):
        interop.load_minari_dataset("nowhere/none-v0")
    demos = _shipped("cartpole", 1)
    interop.save_minari_dataset(demos, "cartpole/once-v0", env="CartPole-v1")
    with pytest.raises(ValueError, match="already exists"):
        interop.save_minari_dataset(demos, "cartpole/once-v0", env="CartPole-v1")


def test_fit_from_a_minari_dataset(minari_root):
    """``demos_path: minari:<id>`` feeds exactly the dataset's demonstrations to the DataModule."""
    from reirl_torch.lightning import REIRLDataModule

    demos = _shipped("cartpole", 4)
    interop.save_minari_dataset(demos, "cartpole/fit-v0", env="CartPole-v1")
    dm = REIRLDataModule(env="cartpole", demos_path="minari:cartpole/fit-v0", num_samples=4, num_envs=4, seed=0)
    dm.setup("fit")
    assert torch.equal(dm.expert.td.get(keys.OBSERVATION)[dm.expert.mask], demos.td.get(keys.OBSERVATION)[demos.mask])
    dm3 = REIRLDataModule(env="cartpole", demos_path="minari:cartpole/fit-v0", num_demos=3, num_samples=4, num_envs=4, seed=0)
    assert dm3._demonstrations(0).num_trajectories == 3
