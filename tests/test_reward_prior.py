"""The reward-space prior of bilevel fits (``REIRLModule(l2_on="reward")``, ``RewardPrior``): the prior
does not depend on how the feature map scales or combines its features, the fit stops once the outer
problem's Eq. (7) residual on the inputs meets the tolerance (and only then), and the option is validated."""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict

from reirl_torch.data import Trajectories
from reirl_torch.features.mlp import MLPFeatures, RewardPrior
from reirl_torch.fit import fit_reirl

D = torch.float64


def _trajectories(seed: int, n: int, T: int = 6, classes: int = 3, goal_bias: float = 0.0) -> Trajectories:
    """``n`` trajectories over ``classes`` one-hot inputs (the gridworld's cell classes), class 0 rarer
    unless ``goal_bias`` > 0."""
    g = torch.Generator().manual_seed(seed)
    p = torch.tensor([0.05 + goal_bias] + [1.0] * (classes - 1))
    idx = torch.multinomial(p / p.sum(), n * T, replacement=True, generator=g).reshape(n, T)
    obs = torch.nn.functional.one_hot(idx, classes).float()
    td = TensorDict({"next": {"observation": obs}, "mask": torch.ones(n, T, dtype=torch.bool)}, [n, T])
    return Trajectories(td, validate=False)


def _solve(fm: MLPFeatures, expert: Trajectories, sampled: Trajectories, l2: float) -> torch.Tensor:
    """theta* under the reward prior (whitened solve), and the reward it gives on the distinct inputs."""
    prior = RewardPrior.from_trajectories(fm, expert, sampled, gamma=0.9)
    fe, fs, R, S = prior.whitened_counts(fm)
    res = fit_reirl(fe, fs, l2=l2, warn=False, hull_test=False)
    assert res.status == "ok"
    theta = R @ (res.theta / S)
    with torch.no_grad():
        return fm.features_of_inputs(prior.inputs).double() @ theta


def test_reward_prior_is_the_same_for_rescaled_and_duplicated_features_and_equals_the_indicator_fit():
    """Features x 10 (linear outputs) and the same features with a duplicate give the same reward on the
    inputs, and it is the fit with one indicator per distinct input and prior l2 / m. The plain l2 on theta
    gives a different reward for the rescaled features (the circumvention the prior removes)."""
    torch.manual_seed(0)
    expert, sampled = _trajectories(0, 10, goal_bias=2.0), _trajectories(1, 60)
    fm = MLPFeatures([("next", "observation")], [3], num_features=4, hidden=[8], output_activation=None, normalize=False)
    big = MLPFeatures([("next", "observation")], [3], num_features=4, hidden=[8], output_activation=None, normalize=False)
    big.load_state_dict(fm.state_dict())
    with torch.no_grad():
        big.net[-1].weight.mul_(10.0)
        big.net[-1].bias.mul_(10.0)
    dup = MLPFeatures([("next", "observation")], [3], num_features=8, hidden=[8], output_activation=None, normalize=False)
    with torch.no_grad():
        dup.net[0].load_state_dict(fm.net[0].state_dict())
        dup.net[-1].weight.copy_(torch.cat([fm.net[-1].weight, fm.net[-1].weight]))
        dup.net[-1].bias.copy_(torch.cat([fm.net[-1].bias, fm.net[-1].bias]))
    l2 = 1.0
    r = _solve(fm, expert, sampled, l2)
    torch.testing.assert_close(_solve(big, expert, sampled, l2), r, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(_solve(dup, expert, sampled, l2), r, rtol=1e-4, atol=1e-4)
    prior = RewardPrior.from_trajectories(fm, expert, sampled, gamma=0.9)
    assert prior.num_inputs == 3
    indicator = fit_reirl(prior.expert_visits, prior.sample_visits, l2=l2 / prior.num_inputs, warn=False, hull_test=False)
    torch.testing.assert_close(r, indicator.theta, rtol=1e-4, atol=1e-4)  # the reward of each input itself
    assert prior.outer_residual(fm, torch.linalg.lstsq(fm.features_of_inputs(prior.inputs).detach().double(),
                                                       r[:, None]).solution[:, 0], None, l2) < 1e-5

    def plain(f: MLPFeatures) -> torch.Tensor:
        with torch.no_grad():
            fe, fs = expert.feature_counts(f, 0.9).mean(0), sampled.feature_counts(f, 0.9)
            th = fit_reirl(fe, fs, l2=l2, warn=False, hull_test=False).theta
            return f.features_of_inputs(prior.inputs).double() @ th

    assert (plain(big) - plain(fm)).abs().max() > 0.1  # the plain l2 on theta: rescaling changes the reward


def _gridworld_module(num_features: int, **kw):
    import lightning.pytorch as L

    from reirl_torch.lightning import REIRLDataModule, REIRLModule

    env_kwargs = {"size": 5, "observation": "cell_classes"}
    spec = {"class_path": "reirl_torch.features.MLPFeatures",
            "init_args": {"in_keys": [["next", "observation"]], "in_dims": [3], "num_features": num_features, "hidden": [16]}}
    L.seed_everything(0)
    dm = REIRLDataModule(env="gridworld", env_kwargs=env_kwargs, num_demos=8, num_samples=32, demo_horizon=10,
                         sample_horizon=10, num_envs=8, seed=0)
    module = REIRLModule(env="gridworld", env_kwargs=env_kwargs, features=spec, optimizer="bilevel", lr=0.05,
                         l2_on="reward", **kw)
    return dm, module


def _trainer(tmp_path, epochs: int):
    import lightning.pytorch as L

    return L.Trainer(max_epochs=epochs, logger=False, enable_progress_bar=False, enable_model_summary=False,
                     enable_checkpointing=False, default_root_dir=str(tmp_path), accelerator="cpu")


def test_bilevel_reward_prior_stops_at_the_first_step_whose_outer_residual_meets_the_tolerance(tmp_path):
    """4 features over the 3 cell classes span every reward on them, so theta*(phi) of the first step is
    already the outer optimum: the fit stops after that epoch, takes no step on phi, and its reward is
    the indicator fit's with prior l2 / 3."""
    dm, module = _gridworld_module(4)
    before = [p.detach().clone() for p in module.feature_map.parameters()]
    trainer = _trainer(tmp_path, 20)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # neither an untrusted fit nor an unconverged outer problem
        warnings.filterwarnings("ignore", message=".*effective sample size.*")
        trainer.fit(module, datamodule=dm)
    assert trainer.current_epoch == 1
    assert all(torch.equal(b, p) for b, p in zip(before, module.feature_map.parameters()))
    assert module.outer_residual is not None and module.outer_residual <= module.hparams.residual_tol
    d = module.fit_diagnostics
    assert d is not None and d.status == "ok" and d.converged and d.tilted_ess > 0
    batch = dm.batch()
    from reirl_torch import keys

    prior = RewardPrior.from_trajectories(module.feature_map, Trajectories(batch[keys.EXPERT], validate=False),
                                          Trajectories(batch[keys.SAMPLED], validate=False), module.loss.gamma)
    lw = Trajectories(batch[keys.SAMPLED], validate=False).log_importance_weights()
    ref = fit_reirl(prior.expert_visits, prior.sample_visits, lw, l2=1.0 / prior.num_inputs, warn=False, hull_test=False)
    with torch.no_grad():
        r = module.feature_map.features_of_inputs(prior.inputs).double() @ module.theta.double()
    torch.testing.assert_close(r, ref.theta, rtol=1e-3, atol=1e-3)
    assert len(module.history) == 1 and module.history[0]["outer_residual"] <= module.hparams.residual_tol


def test_bilevel_reward_prior_keeps_stepping_while_the_outer_residual_is_above_the_tolerance(tmp_path):
    """2 features over 3 classes cannot represent every reward: at the start the outer residual is above
    the tolerance, so phi takes steps every epoch, and a fit capped before the criterion holds warns that
    its outer problem did not converge."""
    dm, module = _gridworld_module(2)
    before = [p.detach().clone() for p in module.feature_map.parameters()]
    trainer = _trainer(tmp_path, 3)
    with pytest.warns(RuntimeWarning, match="outer problem did not converge"):
        trainer.fit(module, datamodule=dm)
    assert trainer.current_epoch == 3
    assert any(not torch.equal(b, p) for b, p in zip(before, module.feature_map.parameters()))
    assert module.outer_residual > module.hparams.residual_tol
    assert all(h["outer_residual"] > module.hparams.residual_tol for h in module.history)
    d = module.fit_diagnostics
    assert d is not None and d.converged  # theta*(phi) itself is exact for the final phi


def test_l2_on_is_validated_before_any_work():
    from reirl_torch import validation
    from reirl_torch.lightning import REIRLModule

    mlp = {"class_path": "reirl_torch.features.MLPFeatures",
           "init_args": {"in_keys": [["next", "observation"]], "in_dims": [3], "num_features": 4, "hidden": [8]}}
    kw = {"env": "gridworld", "env_kwargs": {"size": 5, "observation": "cell_classes"}}
    with pytest.raises(ValueError, match="l2_on must be 'theta'.*or 'reward'"):
        REIRLModule(**kw, features=mlp, optimizer="bilevel", l2_on="rewards")
    with pytest.raises(ValueError, match="l2_on must be"):
        validation.check_hparams({"l2_on": "phi"})  # checkpoints and the CLI go through the same rule
    with pytest.raises(ValueError, match="optimizer='bilevel'"):
        REIRLModule(**kw, features=mlp, optimizer="adam", l2_on="reward")
    with pytest.raises(ValueError, match="needs MLPFeatures"):
        REIRLModule(**kw, features="model", optimizer="bilevel", l2_on="reward")
    with pytest.raises(ValueError, match="epsilon = 0"):
        REIRLModule(**kw, features=mlp, optimizer="bilevel", l2_on="reward", epsilon=0.1)
    with pytest.raises(ValueError, match="l2 > 0"):
        REIRLModule(**kw, features=mlp, optimizer="bilevel", l2_on="reward", l2=0.0)
    assert REIRLModule(**kw, features=mlp, optimizer="bilevel", l2_on="reward").hparams.l2_on == "reward"
