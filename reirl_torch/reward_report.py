"""What ``reirl evaluate`` says about a fitted reward itself: its EPIC distance to the true reward (or to another
fit), and whether it ranks a fixed behaviour library as the true reward does.

On an env with an exact model (the tabular tasks) everything is exact: the learned reward is tabulated over every
outcome of the model (:func:`reirl_torch.rewards.outcome_reward_table`), the EPIC distance is
:func:`reirl_torch.reward_metrics.epic_distance_tabular` on :data:`COVERAGE`, and each behaviour's return is its
exact ``d0 . V^pi`` under either reward (a sparse linear solve).

The behaviour library (:func:`behaviour_library`, declared here): the expert (optimal under the true reward), the
uniform policy, "always action a" for every action, the expert mixed with the uniform policy at 25 / 50 / 75 %,
and the greedy policy of the learned reward.

Example:
    >>> COVERAGE
    "D = uniform over (s, a) x the model's dynamics; D_S, D_A uniform; gamma = the model's"
"""

from __future__ import annotations

import os
from typing import Any

import torch

from reirl_torch.errors import UserError

__all__ = ["COVERAGE", "behaviour_library", "policy_return", "tabular_reward_of", "reward_report"]

COVERAGE = "D = uniform over (s, a) x the model's dynamics; D_S, D_A uniform; gamma = the model's"


def tabular_reward_of(model: Any, feature_map: Any, theta: torch.Tensor) -> tuple[Any, torch.Tensor]:
    """``(TabularReward, [S, A, K] outcome table)`` of ``theta . f`` on ``model``."""
    from reirl_torch.reward_metrics import outcome_tabular_reward
    from reirl_torch.rewards import outcome_reward_table

    table = outcome_reward_table(model, feature_map, theta.detach())
    return outcome_tabular_reward(model, table), table


def policy_return(model: Any, probs: torch.Tensor, table: torch.Tensor) -> float:
    """Exact ``d0 . V^pi`` of an ``[S, A]`` policy under an ``[S, A, K]`` outcome reward, discounted by the model's
    gamma: ``(I - gamma P_pi) V = r_pi`` solved sparsely.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> u = torch.full((16, 4), 0.25, dtype=torch.float64)
        >>> from reirl_torch import protocol
        >>> abs(policy_return(m, u, m.outcome_reward()) - protocol.expected_return(m, u)) < 1e-6
        True
    """
    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    S, A, K = model.next_state.shape
    pi = probs.to(torch.float64)
    w = (pi[:, :, None] * model.prob.to(torch.float64)).reshape(-1).numpy()
    rows = np.repeat(np.arange(S), A * K)
    P = sp.csr_matrix((w, (rows, model.next_state.reshape(-1).numpy())), shape=(S, S))
    r = (pi * (model.prob.to(torch.float64) * table.to(torch.float64)).sum(-1)).sum(-1).numpy()
    v = spsolve((sp.identity(S, format="csr") - float(model.gamma) * P).tocsc(), r)
    return float(model.initial.to(torch.float64).numpy() @ v)


def behaviour_library(model: Any, learned_table: torch.Tensor) -> dict[str, torch.Tensor]:
    """The declared behaviours (module docstring) as ``[S, A]`` action probabilities."""
    from reirl_torch import protocol
    from reirl_torch.planning import value_iteration

    S, A = model.num_states, model.num_actions
    eye = torch.eye(A, dtype=torch.float64)
    expert = eye[protocol.expert_policy(model).actions.long()]
    uniform = torch.full((S, A), 1.0 / A, dtype=torch.float64)
    out = {"expert": expert, "uniform": uniform}
    out.update({f"always_{a}": eye[a].expand(S, A).clone() for a in range(A)})
    out.update({f"expert_{int(100 * e)}pc_uniform": (1 - e) * expert + e * uniform for e in (0.25, 0.5, 0.75)})
    out["greedy_learned"] = eye[value_iteration(model, learned_table.to(torch.float64)).policy]
    return out


def _load(path: str | os.PathLike, trusted_modules: list[str] | None) -> Any:
    from reirl_torch.lightning import load_reirl_checkpoint

    return load_reirl_checkpoint(path, trusted_modules=trusted_modules)


def reward_report(ckpt: str | os.PathLike, against: str | os.PathLike | None = None,
                  trusted_modules: list[str] | None = None) -> dict[str, Any]:
    """The reward-recovery metrics of a ``REIRLModule`` checkpoint (``reirl evaluate``'s second half).

    Returns ``epic_to_true`` (exact EPIC distance to the true reward), ``rank_correlation`` (Spearman's rho of
    the behaviour library's returns under the learned and the true reward), ``behaviour_returns`` and
    ``epic_coverage``; with ``against``, ``epic_between`` (the distance between the two learned rewards; both
    checkpoints must be of one env).

    Raises:
        UserError: for an env without an exact model (naming it and what to use instead), or two checkpoints of
            different envs.
    """
    from reirl_torch.reward_metrics import epic_distance_tabular, outcome_tabular_reward, tabular_coverage
    from reirl_torch.reward_verdict import policy_ranking_correlation

    module = _load(ckpt, trusted_modules)
    env, model = module.hparams.env, module.model
    if model is None:
        raise UserError(f"checkpoint {ckpt}: env {env!r} has no exact model, so its EPIC distance and ranking need a "
                        "declared coverage and behaviour library: use reirl_torch.reward_metrics.epic_distance and "
                        "reirl_torch.reward_verdict.policy_ranking_correlation (the control reproduction's "
                        "reirl_torch.reproduce.control_recovery shows both).")
    learned, table = tabular_reward_of(model, module.feature_map, module.theta)
    true_table = model.outcome_reward().to(torch.float64)
    cov = tabular_coverage(model)
    out: dict[str, Any] = {"env": env, "epic_coverage": COVERAGE,
                           "epic_to_true": epic_distance_tabular(learned, outcome_tabular_reward(model, true_table), cov)}
    lib = behaviour_library(model, table)
    under_learned = {k: policy_return(model, p, table) for k, p in lib.items()}
    under_true = {k: policy_return(model, p, true_table) for k, p in lib.items()}
    out["rank_correlation"] = policy_ranking_correlation(under_learned, under_true)
    out["behaviour_returns"] = {k: {"learned": round(under_learned[k], 6), "true": round(under_true[k], 6)} for k in lib}
    if against is not None:
        other = _load(against, trusted_modules)
        if other.hparams.env != env or dict(other.hparams.env_kwargs or {}) != dict(module.hparams.env_kwargs or {}):
            raise UserError(f"--against {against}: its env {other.hparams.env!r} ({dict(other.hparams.env_kwargs or {})}) "
                            f"is not {ckpt}'s {env!r} ({dict(module.hparams.env_kwargs or {})}); compare fits of one env.")
        out["against"] = str(against)
        out["epic_between"] = epic_distance_tabular(learned, tabular_reward_of(model, other.feature_map, other.theta)[0], cov)
    return out
