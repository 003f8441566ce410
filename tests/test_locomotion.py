"""Hopper (gymnasium Hopper-v5 as a batched TorchRL env, reirl_torch.envs.locomotion) and its recipe."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reirl_torch import envs, keys

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")


@pytest.mark.parametrize("name,gym_id", [("hopper", "Hopper-v5"), ("hopper_v4", "Hopper-v4")])
def test_hopper_matches_gymnasium_step_by_step(name, gym_id):
    B, T = 3, 40
    env = envs.make(name, batch_size=[B], seed=7)
    td = env.reset()
    gyms = [gym.make(gym_id) for _ in range(B)]
    first = [g.reset(seed=7 + b)[0] for b, g in enumerate(gyms)]
    np.testing.assert_allclose(td[keys.OBSERVATION].numpy(), np.stack(first), rtol=1e-6, atol=1e-6)
    rng = torch.Generator().manual_seed(1)
    alive = torch.ones(B, dtype=torch.bool)
    for _ in range(T):
        a = torch.rand(B, 3, generator=rng) * 2 - 1
        td.set(keys.ACTION, a)
        out = env.step(td)["next"]
        for b in range(B):
            if not alive[b]:
                continue
            obs, r, term, trunc, _ = gyms[b].step(a[b].numpy().astype(np.float64))
            np.testing.assert_allclose(out[keys.OBSERVATION][b].numpy(), obs, rtol=1e-5, atol=1e-5)
            assert float(out[keys.REWARD][b]) == pytest.approx(float(r), rel=1e-5, abs=1e-5)
            assert bool(out[keys.TERMINATED][b]) == bool(term)
            alive[b] &= not term
        td = out.exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
    assert not alive.all(), "random torques should make at least one hopper fall in 40 steps"


def test_halfcheetah_matches_gymnasium_step_by_step_and_never_terminates():
    B, T = 2, 30
    env = envs.make("halfcheetah", batch_size=[B], seed=3)
    td = env.reset()
    gyms = [gym.make("HalfCheetah-v5") for _ in range(B)]
    first = [g.reset(seed=3 + b)[0] for b, g in enumerate(gyms)]
    np.testing.assert_allclose(td[keys.OBSERVATION].numpy(), np.stack(first), rtol=1e-6, atol=1e-6)
    rng = torch.Generator().manual_seed(2)
    for _ in range(T):
        a = torch.rand(B, 6, generator=rng) * 2 - 1
        td.set(keys.ACTION, a)
        out = env.step(td)["next"]
        for b in range(B):
            obs, r, term, _, _ = gyms[b].step(a[b].numpy().astype(np.float64))
            np.testing.assert_allclose(out[keys.OBSERVATION][b].numpy(), obs, rtol=1e-5, atol=1e-5)
            assert float(out[keys.REWARD][b]) == pytest.approx(float(r), rel=1e-5, abs=1e-5)
            assert not term and not bool(out[keys.TERMINATED][b])
        td = out.exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)


def test_hopper_partial_reset_truncation_and_specs():
    from tensordict import TensorDict
    from torchrl.envs.utils import check_env_specs, step_mdp

    env = envs.make("hopper", batch_size=[2], seed=0, max_steps=3)
    check_env_specs(env)
    td = env.reset()
    truncated = []
    for _ in range(3):  # zero torques: the hopper stays up for 3 steps
        td.set(keys.ACTION, torch.zeros(2, 3))
        td = env.step(td)
        truncated.append(td["next", keys.TRUNCATED].squeeze(-1).tolist())
        td = step_mdp(td)
    assert truncated == [[False, False], [False, False], [True, True]]
    assert td[keys.STEP_COUNT].tolist() == [3, 3]
    before = env._obs.copy()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert env._steps.tolist() == [0, 3]
    np.testing.assert_array_equal(env._obs[1], before[1])  # the unflagged env keeps its state
    assert not np.array_equal(env._obs[0], before[0])


def test_hopper_rejects_actions_outside_the_box():
    env = envs.make("hopper", batch_size=[2], seed=0)
    td = env.reset()
    td.set(keys.ACTION, torch.tensor([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="outside the box"):
        env.step(td)
    td.set(keys.ACTION, torch.tensor([[0.0, float("nan"), 0.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN"):
        env.step(td)


def test_hopper_v4_is_registered_and_steps():
    env = envs.make("hopper_v4", batch_size=[2], seed=0)
    td = env.rollout(5, break_when_any_done=False)
    assert td["next", keys.OBSERVATION].shape == (2, 5, 11)


def _tiny_recipe(tmp_path, epochs, recipe="hopper"):
    """recipes/<recipe>.yaml with a few thousand frames: the same keys, smaller numbers, output under tmp_path."""
    import yaml

    from reirl_torch.data import Trajectories

    root = Path(__file__).resolve().parent.parent
    cfg = yaml.safe_load((root / "recipes" / f"{recipe}.yaml").read_text())
    from reirl_torch.resources import resolve_path

    demos = Trajectories.load(resolve_path(cfg["data"]["demos_path"]))
    demos[:2].save(tmp_path / "demos.pt")
    cfg["trainer"].update(max_epochs=epochs, default_root_dir=str(tmp_path), logger=False, enable_progress_bar=False)
    cfg["data"].pop("num_demos", None)
    cfg["data"].update(demos_path=str(tmp_path / "demos.pt"), num_samples=4, num_envs=4, resample_every=1, resample_size=2)
    if cfg["data"].get("max_rounds") is not None:  # one round, so that the last of 2 epochs fits on every round
        cfg["data"]["max_rounds"] = 1
    if cfg["data"].get("sampling_policy") is not None:  # round 0 of the segments recipe: fewer, shorter episodes
        cfg["data"]["sampling_policy"]["init_args"]["scale"] = 1.0
        cfg["data"]["num_shards"] = 1
    if cfg["data"].get("horizon_handling") != "absorbing":  # absorbing episodes must be whole: the demos' 1000 steps
        cfg["data"]["sample_horizon"] = 100
    cfg["data"]["round_kwargs"].update(total_frames=256, num_envs=2, frames_per_batch=128, minibatch_size=64, num_epochs=1,
                                       init_policy=cfg["data"]["round_kwargs"]["init_policy"])  # package://, as shipped
    path = tmp_path / f"{recipe}_{epochs}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_hopper_recipe_fits_and_resumes(tmp_path):
    """`reirl fit --config recipes/hopper.yaml` at a few thousand frames: MLP reward, PPO rounds, exact resume."""
    from reirl_torch.cli import main as cli_main
    from reirl_torch.lightning import load_reirl_checkpoint

    full = tmp_path / "full"
    full.mkdir()
    assert cli_main(["fit", "--config", str(_tiny_recipe(full, 2))]) == 0
    fitted = load_reirl_checkpoint(full / "fit" / "hopper_2" / "last.ckpt")  # reirl fit's run layout under default_root_dir
    assert fitted.theta.shape == (16,) and torch.isfinite(fitted.theta).all()
    part = tmp_path / "part"
    part.mkdir()
    assert cli_main(["fit", "--config", str(_tiny_recipe(part, 1))]) == 0
    assert cli_main(["fit", "--config", str(_tiny_recipe(part, 2)), "--ckpt_path", str(part / "fit" / "hopper_1" / "last.ckpt")]) == 0
    resumed = load_reirl_checkpoint(part / "fit" / "hopper_2" / "last.ckpt")
    assert torch.equal(resumed.theta, fitted.theta)


def test_hopper_segments_recipe_fits_rounds_of_segments(tmp_path):
    """`reirl fit --config recipes/hopper_segments.yaml` at a few thousand frames: absorbing 20-step segments of every
    round, U = the rounds' mixture (every weight 1), the fit-trust diagnostics in the checkpoint. (The exact resume
    of mixture-baseline rounds of segments: tests/test_any_env.py.)"""
    from reirl_torch.cli import main as cli_main
    from reirl_torch.lightning import load_reirl_checkpoint

    assert cli_main(["fit", "--config", str(_tiny_recipe(tmp_path, 2, "hopper_segments"))]) == 0
    fitted = load_reirl_checkpoint(tmp_path / "fit" / "hopper_segments_2" / "last.ckpt")
    assert fitted.theta.shape == (13,) and torch.isfinite(fitted.theta).all()  # 11 entries, the constant, absorbing
    d = fitted.fit_diagnostics
    assert d is not None and d.num_samples == (4 + 2) * (1000 // 20)  # rounds 0-1, completed to the demos' 1000 steps
    assert d.bounded  # l2 = 1


@pytest.mark.slow
def test_hopper_recipe_then_reirl_recover(tmp_path):
    """`reirl recover` on the recipe's fitted reward (slow: it evaluates 1000-step episodes of three policies)."""
    import json

    from reirl_torch.cli import main as cli_main

    assert cli_main(["fit", "--config", str(_tiny_recipe(tmp_path, 1))]) == 0
    out = tmp_path / "recover"
    assert cli_main(["recover", "--ckpt", str(tmp_path / "fit" / "hopper_1" / "last.ckpt"), "--out", str(out), "--frames", "256",
                     "--episodes", "1", "--quiet", "--json"]) == 0
    summary = json.loads((out / "recover.json").read_text())["summary"]
    assert (out / "policy.pt").is_file() and summary["frames"] >= 256  # whole PPO batches (the preset's 2048)


def test_model_scale_changes_only_the_named_entries_and_the_dynamics():
    import mujoco

    from reirl_torch.envs.locomotion import WEAK_BACK_LEG

    base, weak = envs.make("halfcheetah", batch_size=[1], seed=5), envs.make("halfcheetah_weak_back_leg", batch_size=[1], seed=5)
    g0, g1 = base._envs[0].model.actuator_gear[:, 0], weak._envs[0].model.actuator_gear[:, 0]
    np.testing.assert_allclose(g1, g0 * np.array([0.5, 0.5, 0.5, 1, 1, 1]))
    assert weak.model_scale == WEAK_BACK_LEG
    np.testing.assert_array_equal(base._envs[0].model.body_mass, weak._envs[0].model.body_mass)
    ta, tb = base.reset(), weak.reset()
    np.testing.assert_allclose(ta[keys.OBSERVATION].numpy(), tb[keys.OBSERVATION].numpy())  # same reset noise
    back = torch.tensor([[1.0, 1.0, 1.0, 0.0, 0.0, 0.0]])
    for _ in range(5):  # the back motors pull half as hard: the joint velocities differ at once
        ta.set(keys.ACTION, back), tb.set(keys.ACTION, back)
        ta, tb = env_step(base, ta), env_step(weak, tb)
    assert not np.allclose(ta[keys.OBSERVATION].numpy(), tb[keys.OBSERVATION].numpy(), atol=1e-3)
    heavy = envs.make("halfcheetah", batch_size=[1], model_scale={"body_mass": {"torso": 2.0}})
    i = 1  # the torso is body 1 (0 is the world)
    assert heavy._envs[0].model.body_mass[i] == pytest.approx(2 * base._envs[0].model.body_mass[i])
    assert heavy._envs[0].model.body_subtreemass[0] > base._envs[0].model.body_subtreemass[0]  # derived masses follow
    other = envs.make("halfcheetah", batch_size=[1], model_scale={"dof_damping": {"bthigh": 2.0}, "geom_friction": {"floor": 0.5}})
    m, m0 = other._envs[0].model, base._envs[0].model
    changed = np.nonzero(m.dof_damping != m0.dof_damping)[0].tolist()
    bthigh = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "bthigh")
    assert changed == [int(m.jnt_dofadr[bthigh])] and m.dof_damping[changed[0]] == 2 * m0.dof_damping[changed[0]]
    assert m.geom_friction[0, 0] == pytest.approx(0.5 * m0.geom_friction[0, 0]) and m.geom_friction[0, 1] == m0.geom_friction[0, 1]


def env_step(env, td):
    return env.step(td)["next"].exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)


@pytest.mark.parametrize("spec, match", [
    ({"actuator_gear": {"leg": 0.5}}, "names 'leg'.*'bthigh'"),
    ({"actuator_gear": {"bthigh": 0.0}}, r"must be a finite number in \(0.0, inf\]"),
    ({"actuator_gear": {"bthigh": float("nan")}}, "finite"),
    ({"gear": {"bthigh": 0.5}}, "unknown field 'gear'"),
    ({"actuator_gear": {}}, "non-empty dict"),
    ([("actuator_gear", 0.5)], "must be a dict"),
])
def test_model_scale_refuses_bad_specs_naming_them(spec, match):
    with pytest.raises((ValueError, TypeError), match=match):
        envs.make("halfcheetah", batch_size=[1], model_scale=spec)
