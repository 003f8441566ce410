"""Learned rewards on tabular models: tables of theta . f over every (s, a, outcome).

Any feature map that reads step keys of a tabular env (``keys.STATE``, ``keys.ACTION``,
``keys.OBSERVATION`` and their ``"next"`` versions, ``("next", keys.FEATURE_INDEX)``) can be tabulated
exactly by evaluating it on the ``[S, A, K]`` batch of all transitions; planners then take the table.

Example:
    >>> import torch
    >>> from reirl_torch.envs import make_gridworld_model
    >>> from reirl_torch.features.factory import build_feature_map
    >>> m = make_gridworld_model(size=5)
    >>> r = outcome_reward_table(m, build_feature_map("model", m), m.true_theta)
    >>> torch.allclose(r, m.outcome_reward().to(r.dtype))
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel
from reirl_torch.features import FeatureMap

__all__ = ["transition_tensordict", "outcome_reward_table"]


def transition_tensordict(model: TabularModel) -> TensorDict:
    """TensorDict with batch ``[S, A, K]`` describing every transition outcome of ``model``."""
    S, A, K = model.next_state.shape
    s = torch.arange(S).view(S, 1, 1).expand(S, A, K)
    a = torch.arange(A).view(1, A, 1).expand(S, A, K)
    nxt = model.next_state
    obs = model.observation_table if model.observation_table is not None else torch.arange(S, dtype=torch.float32)[:, None]
    return TensorDict(
        {
            keys.STATE: s,
            keys.ACTION: a,
            keys.OBSERVATION: obs[s],
            keys.NEXT: TensorDict(
                {keys.STATE: nxt, keys.OBSERVATION: obs[nxt], keys.FEATURE_INDEX: model.feature_index}, [S, A, K]
            ),
        },
        [S, A, K],
    )


@torch.no_grad()
def outcome_reward_table(model: TabularModel, feature_map: FeatureMap, theta: torch.Tensor) -> torch.Tensor:
    """``[S, A, K]`` learned reward theta . f(s, a, s'_k) of every outcome (float64)."""
    td = transition_tensordict(model)
    S, A, K = td.batch_size
    flat = td.reshape(-1)
    out = torch.empty(S * A * K, dtype=torch.float64)
    chunk = 1 << 16
    th = theta.detach().to(torch.float64)
    for i in range(0, flat.shape[0], chunk):
        out[i : i + chunk] = feature_map(flat[i : i + chunk]).to(torch.float64) @ th
    return out.view(S, A, K)
