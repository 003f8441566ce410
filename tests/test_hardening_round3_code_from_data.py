"""Class 1 of the third hardening round: nothing in a data file is imported, called or unpickled.

Each attack leaves a marker file in ``tmp_path`` when its code runs; every test asserts that no marker
exists (and no attacker module was imported) after the refusal or the safe load.
"""

from __future__ import annotations

import json
import pickle
import sys

import pytest
import torch

from reirl_torch import keys, trust
from reirl_torch.data import Trajectories
from reirl_torch.resources import resolve_path
from reirl_torch.validation import UserError

EVIL = "evilmod_r3"
WRAP = "evilwrap_r3"


def _shipped(task: str, n: int) -> Trajectories:
    return Trajectories.load(resolve_path(f"package://reirl_torch/data/{task}_demos.pt"))[:n]


@pytest.fixture
def evil(tmp_path, monkeypatch):
    """Two importable modules that leave a marker when imported; the working folder is ``tmp_path``."""
    marker = tmp_path / "IMPORTED"
    for name in (EVIL, WRAP):
        (tmp_path / f"{name}.py").write_text(
            f"open({str(marker)!r}, 'w').write({name!r})\n"
            "class W:\n    def __init__(self, *a, **k):\n        pass\n")
        sys.modules.pop(name, None)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    yield marker
    for name in (EVIL, WRAP):
        sys.modules.pop(name, None)


def _nothing_ran(tmp_path, marker):
    assert not marker.exists() and not (tmp_path / "M").exists()
    assert EVIL not in sys.modules and WRAP not in sys.modules


# --------------------------------------------------------------------------------------------- Minari
minari = pytest.importorskip("minari")


@pytest.fixture
def hostile_minari(tmp_path, monkeypatch, evil):
    """A Minari dataset whose spaces were removed and whose env_spec runs a shell command and imports a
    wrapper module: what ``minari.load_dataset`` would build with ``gym.make(env_spec)``."""
    from reirl_torch import interop

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    interop.save_minari_dataset(_shipped("cartpole", 3), "cartpole/hostile-v0", env="CartPole-v1")
    meta_file = tmp_path / "minari" / "cartpole" / "hostile-v0" / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    del meta["observation_space"], meta["action_space"]
    spec = json.loads(meta["env_spec"])
    spec.update(entry_point="subprocess:run", kwargs={"args": f"touch {tmp_path / 'M'}", "shell": True},
                additional_wrappers=[{"name": "W", "entry_point": f"{WRAP}:W", "kwargs": {}}])
    meta["env_spec"] = json.dumps(spec)
    meta_file.write_text(json.dumps(meta))
    return meta_file


def test_minari_env_spec_is_never_built(hostile_minari, tmp_path, evil):
    from reirl_torch import interop

    demos = interop.load_minari_dataset("minari:cartpole/hostile-v0")
    _nothing_ran(tmp_path, evil)
    back = _shipped("cartpole", 3)  # the spaces came from the stored arrays: the same demonstrations
    assert demos.td.get(keys.ACTION).dtype == torch.int64
    assert torch.equal(demos.td.get(keys.ACTION)[demos.mask], back.td.get(keys.ACTION)[back.mask])
    assert torch.equal(demos.td.get(keys.OBSERVATION)[demos.mask], back.td.get(keys.OBSERVATION)[back.mask])


def test_minari_env_spec_is_never_built_by_the_data_module(hostile_minari, tmp_path, evil):
    from reirl_torch.lightning import REIRLDataModule

    dm = REIRLDataModule(env="cartpole", demos_path="minari:cartpole/hostile-v0", num_samples=4, num_envs=4, seed=0)
    assert dm._demonstrations(0).num_trajectories == 3
    _nothing_ran(tmp_path, evil)


def test_minari_corrupt_metadata_is_named_not_called_missing(hostile_minari):
    from reirl_torch import interop

    hostile_minari.write_text("{not json")
    with pytest.raises(UserError, match=r"'cartpole/hostile-v0'.*metadata.json is not readable JSON") as e:
        interop.load_minari_dataset("cartpole/hostile-v0")
    assert "not in the local datasets folder" not in str(e.value)


# ------------------------------------------------------------------------------------ memmap pickles
class _Payload:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _memmap_with_pickle(tmp_path) -> tuple:
    from tensordict import NonTensorData

    td = _shipped("cartpole", 2).td.clone()
    td["note"] = NonTensorData(object(), batch_size=td.batch_size)
    folder = tmp_path / "demos_mm"
    td.memmap(folder)
    pickled = folder / "note" / "other.pickle"
    pickled.write_bytes(pickle.dumps(_Payload(str(tmp_path / "M"))))
    return folder, pickled


def test_memmap_folder_with_a_pickle_is_refused_naming_it(tmp_path):
    folder, pickled = _memmap_with_pickle(tmp_path)
    with pytest.raises(UserError) as e:
        Trajectories.load(folder)
    assert str(pickled) in str(e.value) and "pickle" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "M").exists()


def test_memmap_pickle_is_refused_as_demos_and_as_samples(tmp_path, monkeypatch):
    from reirl_torch import cli

    folder, pickled = _memmap_with_pickle(tmp_path)
    monkeypatch.chdir(tmp_path)
    for option in ("--data.demos_path", "--data.samples_path"):
        with pytest.raises(SystemExit) as e:
            cli.main(["fit", "cartpole", option, str(folder), "--trainer.max_epochs", "1"])
        assert e.value.code not in (0, None) and str(pickled) in str(e.value.code), option
        assert not (tmp_path / "M").exists()


def test_tensordict_pickles_are_refused_even_past_the_folder_check(tmp_path, monkeypatch):
    """The loader itself passes ``allow_pickle=False``: the folder check is not the only guard."""
    from reirl_torch import trajectory_files

    folder, _ = _memmap_with_pickle(tmp_path)
    monkeypatch.setattr(trajectory_files, "_pickle_files", lambda root: [])
    with pytest.raises(UserError):
        Trajectories.load(folder)
    assert not (tmp_path / "M").exists()


# ------------------------------------------------------------------------------ trust by the class's home
def test_trusted_class_taking_a_gym_id_checks_it_before_gymnasium(tmp_path, evil):
    from reirl_torch.features.factory import build_component

    spec = {"class_path": "reirl_torch.envs.locomotion.GymnasiumBatchEnv", "init_args": {"env_id": f"{EVIL}:X-v0"}}
    with pytest.raises(ValueError, match=rf"would import module '{EVIL}'.*--trust {EVIL}"):
        build_component(spec, role="sampling_policy")
    _nothing_ran(tmp_path, evil)


def test_gym_id_in_a_config_spec_is_refused_through_the_cli(tmp_path, evil):
    from reirl_torch import cli

    for option in ("--data.sampling_policy", "--data.baseline"):
        value = f"{{class_path: reirl_torch.envs.locomotion.GymnasiumBatchEnv, init_args: {{env_id: '{EVIL}:X-v0'}}}}"
        with pytest.raises(SystemExit) as e:
            cli.main(["fit", "racetrack", option, value, "--trainer.max_epochs", "1"])
        assert EVIL in str(e.value.code) and "--trust" in str(e.value.code), option
        _nothing_ran(tmp_path, evil)
        assert not (tmp_path / "runs").exists()


ATTRIBUTE_WALKS = ["reirl_torch.trust.os.system", "reirl_torch.trust.importlib.import_module"]


@pytest.mark.parametrize("path", ATTRIBUTE_WALKS)
def test_class_path_through_an_imported_module_is_refused(path):
    with pytest.raises(ValueError, match="reaches module"):
        trust.import_trusted(path, ("reirl_torch",), "test")
    with pytest.raises(ValueError, match="reaches module"):
        trust.check_fit_class_paths(["--data.sampling_policy", f"{{class_path: {path}, init_args: {{command: x}}}}"],
                                    ("reirl_torch",))
    with pytest.raises(ValueError, match="reaches module"):
        trust.check_fit_class_paths(["--trainer.callbacks", f"{{class_path: lightning.pytorch.callbacks.Callback, "
                                     f"init_args: {{fn: {path}}}}}"], ("reirl_torch",))


def test_reexported_class_is_trusted_by_its_own_module():
    from reirl_torch.features.factory import build_component

    for path, home in (("reirl_torch.collection.StepCounter", "torchrl"), ("reirl_torch.ppo.transform.Transform", "torchrl")):
        with pytest.raises(ValueError, match=rf"defined in '{home}.*--trust {home}"):
            build_component({"class_path": path}, role="sampling_policy")
        with pytest.raises(ValueError, match=rf"defined in '{home}"):
            trust.check_fit_class_paths(["--data.baseline", f"{{class_path: {path}}}"], ("reirl_torch",))
    # a class defined in reirl_torch, reached through its package's re-export, stays trusted
    assert trust.import_trusted("reirl_torch.features.MLPFeatures", ("reirl_torch",), "t").__name__ == "MLPFeatures"


def test_feature_map_is_trusted_by_its_own_module():
    from reirl_torch.features.factory import build_feature_map

    with pytest.raises(ValueError, match="defined in 'tensordict"):
        build_feature_map({"class_path": "reirl_torch.features.mlp.TensorDictBase"})
    with pytest.raises(ValueError, match="reaches module 'torch.nn'"):
        build_feature_map({"class_path": "reirl_torch.features.mlp.nn.Linear"})
