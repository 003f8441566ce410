"""Small hand-built tabular models for the baseline tests (independent of reirl_torch.envs)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel

MOVES = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1]])  # N E S W


def small_gridworld(n: int = 5, success: float = 0.7, seed: int = 0, uniform_start: bool = True) -> TabularModel:
    """n x n grid, 4 actions; success prob ``success``, otherwise a uniform move to one of the 4 neighbours
    (walls: stay). Features: indicators of the ENTERED state's class (goal, bad, neutral); goal = upper
    right corner, bad = random third of the other cells; true theta [1, -1, 0]; goal absorbing-free."""
    g = torch.Generator().manual_seed(seed)
    S, A = n * n, 4
    ij = torch.stack(torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij"), -1).reshape(S, 2)
    nb = (ij[:, None, :] + MOVES[None]).clamp(0, n - 1)
    nbs = nb[..., 0] * n + nb[..., 1]  # [S, 4]
    next_state = nbs[:, None, :].expand(S, A, 4).clone()
    prob = torch.full((S, A, 4), (1 - success) / 4, dtype=torch.float64)
    prob[:, torch.arange(A), torch.arange(A)] += success
    goal = 0 * n + (n - 1)
    cls = torch.where(torch.rand(S, generator=g) < 1 / 3, 1, 2)
    cls[goal] = 0
    feature_table = torch.nn.functional.one_hot(cls, 3).double()  # row s = features of entering s
    initial = torch.full((S,), 1.0 / S, dtype=torch.float64) if uniform_start else torch.nn.functional.one_hot(
        torch.tensor((n - 1) * n), S
    ).double()
    goal_states = torch.zeros(S, dtype=torch.bool)
    goal_states[goal] = True
    return TabularModel(
        next_state=next_state, prob=prob, feature_index=next_state.clone(), feature_table=feature_table,
        true_theta=torch.tensor([1.0, -1.0, 0.0], dtype=torch.float64), initial=initial, gamma=0.99,
        observation_table=ij.double(), feature_names=["goal", "bad", "neutral"], goal_states=goal_states,
        name="gridworld",
    )


def greedy_policy(model: TabularModel, theta: torch.Tensor | None = None, gamma: float | None = None,
                  iters: int = 3000) -> torch.Tensor:
    """Plain value iteration (test oracle), ``[S]`` greedy actions."""
    gamma = model.gamma if gamma is None else gamma
    r = model.expected_reward(None if theta is None else theta.to(model.feature_table.dtype)).double()
    v = torch.zeros(model.num_states, dtype=torch.float64)
    for _ in range(iters):
        q = r + gamma * (model.prob.double() * v[model.next_state]).sum(-1)
        v_new = q.max(-1).values
        if (v_new - v).abs().max() < 1e-10:
            break
        v = v_new
    return q.argmax(-1)


def policy_value(model: TabularModel, actions: torch.Tensor, gamma: float | None = None) -> float:
    """Exact expected discounted true return of deterministic ``actions`` from ``model.initial``."""
    gamma = model.gamma if gamma is None else gamma
    S = model.num_states
    s = torch.arange(S)
    P = torch.zeros(S, S, dtype=torch.float64)
    P.index_put_((s[:, None].expand_as(model.next_state[s, actions]), model.next_state[s, actions]),
                 model.prob[s, actions].double(), accumulate=True)
    r = model.expected_reward()[s, actions].double()
    v = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - gamma * P, r)
    return float(model.initial.double() @ v)


def sample(model: TabularModel, probs: torch.Tensor, n: int, horizon: int, seed: int) -> TensorDict:
    """Roll out ``probs [S, A]`` on ``model``: TensorDict [n, horizon] with the Trajectories keys."""
    g = torch.Generator().manual_seed(seed)
    S, A, K = model.next_state.shape
    s = torch.multinomial(model.initial.float(), n, replacement=True, generator=g)
    out = {k: [] for k in ("s", "a", "s2", "f", "lp")}
    for _ in range(horizon):
        a = torch.multinomial(probs[s].float(), 1, generator=g).squeeze(-1)
        k = torch.multinomial(model.prob[s, a].float(), 1, generator=g).squeeze(-1)
        s2 = model.next_state[s, a, k]
        out["s"].append(s); out["a"].append(a); out["s2"].append(s2)
        out["f"].append(model.feature_index[s, a, k]); out["lp"].append(probs[s, a].log().float())
        s = s2
    st = {k: torch.stack(v, 1) for k, v in out.items()}
    return TensorDict({
        keys.STATE: st["s"], keys.ACTION: st["a"], keys.STEP_COUNT: torch.arange(horizon).expand(n, horizon).clone(),
        keys.MASK: torch.ones(n, horizon, dtype=torch.bool), keys.SAMPLING_LOG_PROB: st["lp"],
        keys.NEXT: TensorDict({keys.STATE: st["s2"], keys.FEATURE_INDEX: st["f"]}, [n, horizon]),
    }, [n, horizon])


def onehot_policy(actions: torch.Tensor, A: int, eps: float = 0.0) -> torch.Tensor:
    p = torch.nn.functional.one_hot(actions, A).double()
    return (1 - eps) * p + eps / A
