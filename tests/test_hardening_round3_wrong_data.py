"""Class 4 of the third hardening round: actions and horizons are checked against the env in every loader
(a trajectory file, a memmap folder, a samples file, a Minari dataset), before any work."""

from __future__ import annotations

import json

import pytest
import torch

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.lightning import REIRLDataModule
from reirl_torch.resources import resolve_path
from reirl_torch.validation import UserError


def _racetrack_demos(n: int = 3) -> Trajectories:
    dm = REIRLDataModule(env="racetrack", num_demos=n, num_samples=4)
    return dm._demonstrations(0)


def _with_action(traj: Trajectories, value) -> Trajectories:
    td = traj.td.clone()
    td.get(keys.ACTION)[0, 3] = value
    return Trajectories(td)


@pytest.mark.parametrize("form", ["file", "memmap"])
def test_action_outside_the_env_is_refused(tmp_path, form):
    bad = _with_action(_racetrack_demos(), 9)  # a 5-action racetrack
    path = tmp_path / ("demos.pt" if form == "file" else "demos_mm")
    bad.save(path) if form == "file" else bad.memmap(path)
    dm = REIRLDataModule(env="racetrack", demos_path=str(path), num_samples=4)
    with pytest.raises(UserError, match=r"action 9 .* outside the env's actions \[0, 5\)"):
        dm.setup()


def test_samples_file_actions_are_checked(tmp_path):
    demos = _racetrack_demos()
    td = demos.td.clone()
    td.set(keys.SAMPLING_LOG_PROB, torch.zeros(td.batch_size))
    td.get(keys.ACTION)[1, 0] = -1
    Trajectories(td).save(tmp_path / "samples.pt")
    demos.save(tmp_path / "demos.pt")
    dm = REIRLDataModule(env="racetrack", demos_path=str(tmp_path / "demos.pt"), samples_path=str(tmp_path / "samples.pt"),
                         sampling_policy={"class_path": "reirl_torch.policies.UniformActionPolicy",
                                          "init_args": {"num_actions": 5}})
    with pytest.raises(UserError, match=r"samples_path .* action -1"):
        dm.setup()


def test_float_actions_for_a_discrete_env_are_refused_not_rounded(tmp_path):
    demos = _racetrack_demos()
    td = demos.td.clone()
    td.set(keys.ACTION, td.get(keys.ACTION).to(torch.float32) + 0.6)
    Trajectories(td).save(tmp_path / "demos.pt")
    dm = REIRLDataModule(env="racetrack", demos_path=str(tmp_path / "demos.pt"), num_samples=4)
    with pytest.raises(UserError, match="never rounded"):
        dm.setup()


def test_continuous_action_outside_the_box_is_refused(tmp_path):
    demos = Trajectories.load(resolve_path("package://reirl_torch/data/pendulum_demos.pt"))[:2]
    td = demos.td.clone()
    td.get(keys.ACTION)[0, 5, 0] = 7.5  # pendulum's torque box is [-2, 2]
    Trajectories(td).save(tmp_path / "demos.pt")
    dm = REIRLDataModule(env="pendulum", demos_path=str(tmp_path / "demos.pt"), num_samples=4)
    with pytest.raises(UserError, match=r"\[7.5\] .* outside the env's box"):
        dm.setup()


def test_demo_horizon_other_than_the_files_is_refused(tmp_path):
    _racetrack_demos().save(tmp_path / "demos.pt")  # 40 steps
    dm = REIRLDataModule(env="racetrack", demos_path=str(tmp_path / "demos.pt"), num_samples=4, demo_horizon=50)
    with pytest.raises(UserError, match="holds 40-step trajectories, but demo_horizon is 50"):
        dm.setup()
    ok = REIRLDataModule(env="racetrack", demos_path=str(tmp_path / "demos.pt"), num_samples=4, demo_horizon=40)
    ok._demonstrations(0)


minari = pytest.importorskip("minari")


@pytest.fixture
def cartpole_dataset(tmp_path, monkeypatch):
    from reirl_torch import interop

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    demos = Trajectories.load(resolve_path("package://reirl_torch/data/cartpole_demos.pt"))[:2]
    interop.save_minari_dataset(demos, "cartpole/wrong-v0", env="CartPole-v1")
    return tmp_path / "minari" / "cartpole" / "wrong-v0" / "data"


def _rewrite_actions(data, fn):
    import h5py

    with h5py.File(data / "main_data.hdf5", "r+") as f:
        acts = f["episode_0"]["actions"][()]
        del f["episode_0"]["actions"]
        f["episode_0"].create_dataset("actions", data=fn(acts))


def test_minari_float_actions_are_refused_not_truncated(cartpole_dataset):
    from reirl_torch import interop

    _rewrite_actions(cartpole_dataset, lambda a: a.astype("float32") + 0.6)
    with pytest.raises(UserError, match=r"'cartpole/wrong-v0' episode 0: action [0-9.]+ is not an integer.* never rounded"):
        interop.load_minari_dataset("cartpole/wrong-v0")


def test_minari_action_outside_its_space_is_refused(cartpole_dataset):
    from reirl_torch import interop

    _rewrite_actions(cartpole_dataset, lambda a: a * 0 + 3)
    with pytest.raises(UserError, match=r"action 3 is outside the action space Discrete\(2\)"):
        interop.load_minari_dataset("cartpole/wrong-v0")


def test_minari_action_outside_the_env_without_a_stored_space(cartpole_dataset):
    """Without a stored action space the dataset's own arrays are read; the env then refuses action 3."""
    meta = json.loads((cartpole_dataset / "metadata.json").read_text())
    del meta["action_space"]
    (cartpole_dataset / "metadata.json").write_text(json.dumps(meta))
    _rewrite_actions(cartpole_dataset, lambda a: a * 0 + 3)
    dm = REIRLDataModule(env="cartpole", demos_path="minari:cartpole/wrong-v0", num_samples=4, num_envs=4)
    with pytest.raises(UserError, match=r"action 3 .* outside the env's actions \[0, 2\)"):
        dm.setup()


def test_minari_episode_without_a_step_is_named(cartpole_dataset):
    import h5py

    from reirl_torch import interop

    with h5py.File(cartpole_dataset / "main_data.hdf5", "r+") as f:
        g = f["episode_0"]
        for name in ("actions", "rewards", "terminations", "truncations"):
            del g[name]
            g.create_dataset(name, data=torch.zeros(0).numpy())
        obs = g["observations"][:1]
        del g["observations"]
        g.create_dataset("observations", data=obs)
    with pytest.raises(UserError, match=r"'cartpole/wrong-v0' episode 0: 0 actions .* needs >= 1 step"):
        interop.load_minari_dataset("cartpole/wrong-v0")


def test_auto_regularization_with_learnable_features_is_refused_by_the_constructor():
    from reirl_torch.lightning import REIRLModule

    mlp = {"class_path": "reirl_torch.features.MLPFeatures",
           "init_args": {"in_keys": [["next", "observation"]], "in_dims": [4], "num_features": 3}}
    with pytest.raises(ValueError, match=r"regularization='auto'\) needs a fixed feature map.*MLPFeatures"):
        REIRLModule(env="cartpole", features=mlp, regularization="auto", optimizer="adam")
    REIRLModule(env="cartpole", features=mlp, optimizer="adam")  # the same without auto is fine
