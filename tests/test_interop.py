"""reirl_torch.interop: our masked trajectories and tanh-normal actors as plain numpy arrays (no other venv)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from reirl_torch import envs, interop, keys
from reirl_torch.data import Trajectories


def _trajectories() -> Trajectories:
    """3 episodes of lengths 4, 2, 3 in a [3, 4] batch; obs value = 10 * episode + step; the first and the
    last end terminated, the second by a time limit; padding holds garbage that must not be exported."""
    N, T, d = 3, 4, 2
    lengths = torch.tensor([4, 2, 3])
    mask = torch.arange(T) < lengths[:, None]
    step = torch.arange(T).expand(N, T).float()
    obs = (10 * torch.arange(N)[:, None].float() + step)[..., None].expand(N, T, d).clone()
    obs[~mask] = 999.0
    terminated = torch.zeros(N, T, 1, dtype=torch.bool)
    terminated[0, 3] = terminated[2, 2] = True
    done = terminated.clone()
    done[1, 1] = True
    td = TensorDict({
        keys.OBSERVATION: obs,
        keys.ACTION: torch.stack([step, -step, step * 0.5], -1),
        keys.MASK: mask,
        keys.NEXT: TensorDict({keys.OBSERVATION: obs + 0.5, keys.REWARD: (step + 1)[..., None],
                               keys.DONE: done, keys.TERMINATED: terminated}, [N, T]),
    }, [N, T])
    return Trajectories(td)


def test_arrays_hold_only_real_steps_in_episode_order():
    a = interop.trajectories_to_arrays(_trajectories())
    assert a["lengths"].tolist() == [4, 2, 3]
    assert a["obs"].shape == a["next_obs"].shape == (9, 2) and a["acts"].shape == (9, 3)
    assert a["obs"][:, 0].tolist() == [0, 1, 2, 3, 10, 11, 20, 21, 22]
    assert np.allclose(a["next_obs"], a["obs"] + 0.5)
    assert a["acts"][:, 1].tolist() == [0, -1, -2, -3, 0, -1, 0, -1, -2]
    assert a["rews"].tolist() == [1, 2, 3, 4, 1, 2, 1, 2, 3]
    assert a["dones"].nonzero()[0].tolist() == [3, 5, 8]
    assert a["terminated"].nonzero()[0].tolist() == [3, 8]  # the time-limit cut of episode 1 is not terminal
    assert a["obs"].dtype == np.float32 and a["dones"].dtype == bool


def test_saved_file_splits_into_imitation_style_episodes(tmp_path):
    path = interop.save_transitions(_trajectories(), tmp_path / "demos.npz", source="test")
    eps = interop.episodes(interop.load_transitions(path))
    assert [e["acts"].shape[0] for e in eps] == [4, 2, 3]
    assert [e["obs"].shape for e in eps] == [(5, 2), (3, 2), (4, 2)]
    assert [e["terminal"] for e in eps] == [True, False, True]
    assert eps[1]["obs"][:, 0].tolist() == [10, 11, 11.5]  # the last next observation closes the episode
    assert eps[2]["rews"].tolist() == [1, 2, 3]


def test_refuses_missing_keys_and_inconsistent_files(tmp_path):
    traj = _trajectories()
    with pytest.raises(ValueError, match="'next', 'observation'"):
        interop.trajectories_to_arrays(Trajectories(traj.td.exclude((keys.NEXT, keys.OBSERVATION))))
    arrays = interop.trajectories_to_arrays(traj)
    bad = dict(arrays, dones=np.zeros_like(arrays["dones"]))
    with pytest.raises(ValueError, match="'dones' must be True exactly on each episode's last step"):
        interop.episodes(bad)
    np.savez(tmp_path / "other.npz", obs=arrays["obs"])
    with pytest.raises(ValueError, match="is not a 'reirl_torch.transitions_npz/v1' file"):
        interop.load_transitions(tmp_path / "other.npz")


def test_numpy_forward_matches_the_actors_deterministic_action(tmp_path):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from reirl_torch.ppo import build_actor_critic, set_obs_stats

    torch.manual_seed(0)
    actor, _ = build_actor_critic(envs.make("pendulum", batch_size=[1]))
    with torch.no_grad():  # away from the near-zero initial head, and a non-trivial input standardization
        for p in actor.parameters():
            p.normal_()
    set_obs_stats([actor], torch.tensor([0.1, -0.2, 1.0]), torch.tensor([0.5, 2.0, 3.0]))
    obs = torch.randn(64, 3) * 2
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = actor(TensorDict({keys.OBSERVATION: obs}, [64])).get(keys.ACTION).numpy()
    policy = interop.load_policy_arrays(interop.save_policy_arrays(actor, tmp_path / "expert.npz"))
    got = interop.deterministic_action(policy, obs.numpy())
    assert got.shape == (64, 1)
    assert np.abs(got).max() <= 2.0 and np.abs(got).max() > 1.0  # Pendulum's box is [-2, 2]
    np.testing.assert_allclose(got, expected, atol=1e-5)
    categorical, _ = build_actor_critic(envs.make("cartpole", batch_size=[1]))
    with pytest.raises(ValueError, match="needs a 'tanh_normal' actor"):
        interop.policy_to_arrays(categorical)


def test_loads_by_file_path_in_a_venv_without_reirl_torch(tmp_path):
    """The other venv (imitation's) has numpy only: the module, loaded by path, reads both file kinds and raises
    standard errors for bad files, with ``reirl_torch`` unimportable."""
    import subprocess
    import sys
    from pathlib import Path

    from reirl_torch.ppo import build_actor_critic

    demos = interop.save_transitions(_trajectories(), tmp_path / "demos.npz")
    actor, _ = build_actor_critic(envs.make("pendulum", batch_size=[1]))
    policy = interop.save_policy_arrays(actor, tmp_path / "expert.npz")
    script = f"""
import importlib.util, sys
sys.modules["reirl_torch"] = None  # as in a venv that lacks it: any import of it raises ImportError
spec = importlib.util.spec_from_file_location("reirl_interop", {str(Path(interop.__file__))!r})
io = importlib.util.module_from_spec(spec); spec.loader.exec_module(io)
eps = io.episodes(io.load_transitions({str(demos)!r}))
p = io.load_policy_arrays({str(policy)!r})
a = io.deterministic_action(p, __import__("numpy").zeros((2, 3)))
try:
    io.load_transitions({str(tmp_path / "missing.npz")!r})
except FileNotFoundError as e:
    print("missing:", type(e).__name__)
print(len(eps), a.shape)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "missing: FileNotFoundError" in out.stdout and "3 (2, 1)" in out.stdout
