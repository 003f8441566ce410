"""Hardening, envs: actions are checked against the action spec on every public path."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import StepCounter, TransformedEnv

from reirl_torch import keys
from reirl_torch.envs import make

B = 4


@pytest.fixture(params=["racetrack", "gridworld"])
def env(request):
    kw = {"size": 5} if request.param == "gridworld" else {}
    return make(request.param, batch_size=[B], **kw)


def _with_action(env, action):
    td = env.reset()
    if action is not None:
        td.set(keys.ACTION, action)
    return td


def _bad_actions(A):
    return [
        (torch.full((B,), A), ValueError, f"must be in \\[0, {A}\\)"),
        (torch.full((B,), -1), ValueError, f"must be in \\[0, {A}\\)"),
        (torch.full((B,), 10**12), ValueError, "must be in"),
        (torch.zeros(B), TypeError, "integer action index"),
        (torch.full((B,), float("nan")), TypeError, "integer action index"),
        (torch.zeros(B, dtype=torch.bool), TypeError, "integer action index"),
        (torch.zeros(B, 3, dtype=torch.long), ValueError, "must have shape"),
        (None, ValueError, "no 'action' entry"),
    ]


def test_public_step_refuses_invalid_actions(env):
    A = env.model.num_actions
    for action, exc, match in _bad_actions(A):
        with pytest.raises(exc, match=match):
            env.step(_with_action(env, action))


def test_transformed_env_step_refuses_invalid_actions(env):
    # TransformedEnv calls base_env._step directly: the check lives there
    tenv = TransformedEnv(env, StepCounter(max_steps=10, step_count_key="_c"))
    A = env.model.num_actions
    for action, exc, match in _bad_actions(A)[:4]:
        td = tenv.reset()
        td.set(keys.ACTION, action)
        with pytest.raises(exc, match=match):
            tenv.step(td)


def test_valid_actions_of_other_int_dtypes_and_shapes_step(env):
    outs = []
    for a in (torch.ones(B, dtype=torch.long), torch.ones(B, dtype=torch.int32), torch.ones(B, 1, dtype=torch.long)):
        env.set_seed(0)
        outs.append(env.step(_with_action(env, a))["next", keys.STATE])
    assert outs[0].shape == (B,)
    torch.testing.assert_close(outs[1], outs[0])
    torch.testing.assert_close(outs[2], outs[0])


def test_trusted_unchecked_step_matches_checked_step(env):
    a = torch.randint(env.model.num_actions, (B,))
    env.set_seed(3)
    td = _with_action(env, a)
    checked = env._step(td)
    env.set_seed(3)
    td = _with_action(env, a)
    unchecked = env._step_unchecked(td)
    assert (checked == unchecked).all()


class _BuggyPolicy(torch.nn.Module):
    def __init__(self, action):
        super().__init__()
        self.action = action

    def forward(self, td: TensorDict) -> TensorDict:
        n = td.batch_size
        td.set(keys.ACTION, torch.full(n, self.action, dtype=torch.long))
        td.set(keys.SAMPLING_LOG_PROB, torch.zeros(n))
        return td


@pytest.mark.parametrize("bad", [-1, "A"])
def test_rollout_and_collector_refuse_a_buggy_policy(bad):
    from reirl_torch.collection import collect_trajectories

    env = make("racetrack", batch_size=[B])
    A = env.model.num_actions
    bad = A if bad == "A" else bad
    with pytest.raises(ValueError, match=f"must be in \\[0, {A}\\)"):
        env.rollout(3, _BuggyPolicy(bad))
    with pytest.raises(ValueError, match=f"must be in \\[0, {A}\\)"):
        collect_trajectories(lambda: make("racetrack", batch_size=[B]), _BuggyPolicy(bad), num_trajectories=4, horizon=3)


def test_collector_output_is_checked_against_the_spec_for_any_env():
    from torchrl.data import Bounded, Categorical

    from reirl_torch.validation import check_actions_in_spec

    with pytest.raises(ValueError, match="outside the action spec"):
        check_actions_in_spec(Categorical(4, shape=(2,)), torch.tensor([[0, 4]]), 1)
    spec = Bounded(-1.0, 1.0, shape=(2, 3))
    check_actions_in_spec(spec, torch.zeros(5, 2, 3), 1)
    with pytest.raises(ValueError, match="outside the action spec bounds"):
        check_actions_in_spec(spec, torch.full((5, 2, 3), 2.0), 1)
    with pytest.raises(ValueError, match="NaN/inf"):
        check_actions_in_spec(spec, torch.full((5, 2, 3), float("nan")), 1)


@pytest.mark.parametrize("kw, match", [(dict(num_trajectories=0), "num_trajectories"), (dict(horizon=0), "horizon"),
                                       (dict(num_workers=0), "num_workers"), (dict(horizon=2.5), "horizon")])
def test_collect_trajectories_refuses_bad_sizes(kw, match):
    from reirl_torch.collection import collect_trajectories
    from reirl_torch.policies import UniformPolicy

    args = dict(num_trajectories=4, horizon=3)
    args.update(kw)
    with pytest.raises((ValueError, TypeError), match=match):
        collect_trajectories(lambda: make("racetrack", batch_size=[B]), UniformPolicy(make('racetrack', batch_size=[1]).model.num_actions), **args)


@pytest.mark.parametrize("kw, match", [(dict(num_envs=0), "num_envs"), (dict(num_workers=0), "num_workers"),
                                       (dict(num_demos=0), "num_demos"), (dict(num_samples=-1), "num_samples"),
                                       (dict(env="nope"), "unknown env"), (dict(env="gridworld", env_kwargs={"size": 3000}), "size"),
                                       (dict(demos_path="http://127.0.0.1:9/demos.pt"), "not a local path")])
def test_datamodule_refuses_bad_settings(kw, match):
    from reirl_torch.lightning import REIRLDataModule

    with pytest.raises((ValueError, TypeError), match=match):
        REIRLDataModule(**kw)
