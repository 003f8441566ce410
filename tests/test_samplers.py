"""The env's sampler: what the DataModule asks the env for, instead of branching on the kind of env."""

from __future__ import annotations

import pytest
import torch

from reirl_torch import protocol
from reirl_torch.envs import make_gridworld_model
from reirl_torch.lightning import REIRLDataModule
from reirl_torch.samplers import EnvSampler, ExactModelSampler, ModelWeights, TrajectoryWeights, sampler_for


def test_the_env_model_picks_the_sampler_and_the_recipe_the_weights():
    model = make_gridworld_model(size=5)
    exact = sampler_for(model)
    assert isinstance(exact, ExactModelSampler) and exact.model is model
    assert isinstance(exact.weights(None, None, None), ModelWeights)  # the paper's setting: pi = U = uniform
    for spec in ({"sampling_policy": "x"}, {"baseline": "sampling"}, {"samples_path": "s.pt"}):
        args = {"sampling_policy": None, "baseline": None, "samples_path": None, **spec}
        assert isinstance(exact.weights(**args), TrajectoryWeights)
    general = sampler_for(None, "pendulum")
    assert type(general) is EnvSampler and general.model is None
    assert general.expert_demonstrations(3, 10, 0) is None
    with pytest.raises(ValueError, match="num_workers=2.*set num_workers=1"):
        general.collect(lambda: None, None, 4, 10, baseline=None, seed=0, num_workers=2)


def test_the_exact_sampler_gives_the_protocol_expert_and_uniform_tables():
    model = make_gridworld_model(size=5)
    s = ExactModelSampler(model)
    a, b = s.expert_demonstrations(3, 10, seed=7), protocol.expert_demonstrations(model, 3, 10, seed=7)
    assert torch.equal(a.td.get("action"), b.td.get("action"))
    w = s.weights(None, None, None)
    assert torch.allclose(w.uniform_log_table().exp().sum(-1), torch.ones(model.num_states))
    assert s.uniform_policy().num_actions == model.num_actions


@pytest.mark.parametrize("baseline, weights", [(None, ModelWeights), ("sampling", TrajectoryWeights)])
def test_the_datamodule_asks_its_env(baseline, weights):
    dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=2, num_samples=8, demo_horizon=6,
                         num_envs=4, seed=0, baseline=baseline)
    assert isinstance(dm.sampler, ExactModelSampler) and isinstance(dm.weights, weights)
    dm.setup("fit")
    batch = dm.batch()
    assert tuple(batch["sampled"].batch_size) == (8, 6)
    # round 0 with pi = U: every weight is exactly 1 on both paths (absent = 1 on the model's)
    if weights is TrajectoryWeights:
        assert torch.equal(batch["log_weights"], torch.zeros(8))
    else:
        assert "log_weights" not in batch.keys()
    assert dm.model_free == (weights is TrajectoryWeights)
