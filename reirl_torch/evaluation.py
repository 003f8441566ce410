"""Evaluate a learned reward by the paper's protocol: plan with the TRUE model, run the greedy policy.

One evaluation path: everything here goes through :func:`reirl_torch.protocol.evaluate_reward`
(``feature_map=None``: the model's own reward features, as the reproductions use it).

Works for any feature map on a tabular env (the reward is tabulated over every transition outcome by
:func:`reirl_torch.rewards.outcome_reward_table`).

Example:
    >>> from reirl_torch.envs import make_gridworld_model
    >>> from reirl_torch.features.factory import build_feature_map
    >>> m = make_gridworld_model(size=5)
    >>> ev = evaluate_learned_reward(m, build_feature_map("model", m), m.true_theta, num_trials=20)
    >>> sorted(ev)[:3]
    ['discounted_return', 'goal_reached_fraction', 'horizon']
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from reirl_torch.envs.model import TabularModel
from reirl_torch.features import FeatureMap

__all__ = ["evaluate_learned_reward", "greedy_policy_of_reward", "evaluate_checkpoint"]


def greedy_policy_of_reward(model: TabularModel, feature_map: FeatureMap, theta: torch.Tensor):
    """Greedy optimal policy of the TRUE dynamics under the learned reward theta . f (section 5);
    :func:`reirl_torch.protocol.greedy_policy`."""
    from reirl_torch.protocol import greedy_policy

    return greedy_policy(model, theta, feature_map)


def evaluate_learned_reward(
    model: TabularModel, feature_map: FeatureMap, theta: torch.Tensor, **evaluate_kwargs: Any
) -> dict[str, Any]:
    """The paper's metrics of the greedy policy under the learned reward: the one evaluation path,
    :func:`reirl_torch.protocol.evaluate_reward` with this feature map."""
    from reirl_torch.protocol import evaluate_reward

    return evaluate_reward(model, theta, feature_map=feature_map, **evaluate_kwargs)


def evaluate_checkpoint(
    path: str | Path,
    num_trials: int | None = None,
    seed: int = 0,
    trusted_modules: list[str] | None = None,
    horizon: int | None = None,
) -> dict[str, Any]:
    """Metrics of a ``REIRLModule`` checkpoint next to the expert's and the uniform policy's, with the
    exact expected return ``d0 . V^pi`` (``*_expected_return``, ``learned_over_expert_expected_return``).

    ``trusted_modules``: extra modules the checkpoint's feature classes may come from (see
    :func:`reirl_torch.lightning.load_reirl_checkpoint`); ``horizon``: steps per trial (default: the
    paper's protocol for the env).
    """
    from reirl_torch.lightning import load_reirl_checkpoint
    from reirl_torch.policies import UniformPolicy
    from reirl_torch.protocol import evaluate, expected_return, expert_policy

    module = load_reirl_checkpoint(path, trusted_modules=trusted_modules)
    model = module.model
    if model is None:
        raise ValueError(f"checkpoint {path}: env {module.hparams.env!r} has no tabular model to plan with; "
                         f"recover a policy from the reward with PPO instead: reirl recover --ckpt {path}")
    kw = {"num_trials": num_trials, "seed": seed, "horizon": horizon}
    greedy = greedy_policy_of_reward(model, module.feature_map, module.theta.detach())
    learned = evaluate(model, greedy, **kw)
    expert = evaluate(model, expert_policy(model), **kw)
    rand = evaluate(model, UniformPolicy(model.num_actions), **kw)
    learned["expected_return"] = expected_return(model, greedy)
    expert["expected_return"] = expected_return(model, expert_policy(model))
    rand["expected_return"] = expected_return(model, UniformPolicy(model.num_actions))
    out = {"env": module.hparams.env, "theta": [round(float(t), 6) for t in module.theta.detach()[:16]]}
    for name, ev in (("learned", learned), ("expert", expert), ("random", rand)):
        for k in ("expected_return", "reward_per_step", "steps_to_goal", "offtrack_rate"):
            out[f"{name}_{k}"] = ev[k]
    out["learned_over_expert_reward"] = learned["reward_per_step"] / expert["reward_per_step"] if expert["reward_per_step"] else None
    out["learned_over_expert_expected_return"] = (
        learned["expected_return"] / expert["expected_return"] if expert["expected_return"] else None
    )
    return out
