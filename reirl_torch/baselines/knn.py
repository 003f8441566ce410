"""k-nearest-neighbour classification baseline of section 5 (majority vote over demonstrated states).

For each state ``s`` the distance ``k`` grows from 0 until at least one state that appears in the
demonstrations is within ``k`` steps; the action is the majority vote of the demonstrated
``(state, action)`` pairs at exactly that distance (each occurrence in the demonstrations is one vote;
ties go to the lowest action index). The distance from ``s`` to ``s'`` is the length of the shortest
path from ``s`` to ``s'`` over the transitions of positive probability (``model.next_state`` where
``model.prob > 0``, any action). States from which no demonstrated state can be reached act uniformly.

The search is one multi-source frontier expansion for all states at once: ``reached[s, m]`` (bool
``[S, M]``, ``M`` distinct demonstrated states) holds "s reaches demonstrated state m within d steps"
and grows by ``reached <- reached | (Adj @ reached)`` with the sparse ``[S, S]`` adjacency, until every
state has found a demonstrated state (or nothing changes).

Example:
    >>> from reirl_torch.baselines import KNNPolicy
    >>> policy = KNNPolicy(model, demos)       # doctest: +SKIP
    >>> policy.actions.shape                   # doctest: +SKIP
    torch.Size([5100])
"""

from __future__ import annotations

import warnings

import torch

from reirl_torch import keys
from reirl_torch.envs.model import TabularModel

__all__ = ["KNNPolicy", "knn_votes"]


def _adjacency(model: TabularModel) -> torch.Tensor:
    """Sparse CSR ``[S, S]`` float32 with 1 where some action moves ``s -> s'`` with positive probability."""
    S, A, K = model.next_state.shape
    src = torch.arange(S).repeat_interleave(A * K)
    dst = model.next_state.reshape(-1)
    keep = model.prob.reshape(-1) > 0
    pairs = torch.unique(src[keep] * S + dst[keep])
    idx = torch.stack([pairs // S, pairs % S])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.sparse_coo_tensor(idx, torch.ones(idx.shape[1]), (S, S)).coalesce().to_sparse_csr()


def knn_votes(
    model: TabularModel, states: torch.Tensor, actions: torch.Tensor, max_distance: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Votes of the nearest demonstrated states for every state.

    Args:
        model: the MDP (its positive-probability transitions define the distance).
        states: long ``[n]`` demonstrated states (one entry per demonstrated step).
        actions: long ``[n]`` the expert's actions in those steps.
        max_distance: stop after this many expansions (default: until nothing changes).

    Returns:
        ``(votes [S, A] float, distance [S] long)``; ``distance`` is -1 where no demonstrated state is
        reachable (their votes are all 0).
    """
    S, A = model.num_states, model.num_actions
    if states.shape != actions.shape or states.ndim != 1:
        raise ValueError(f"states and actions must be equal [n] vectors, got {tuple(states.shape)} and {tuple(actions.shape)}")
    if states.numel() == 0:
        raise ValueError("knn_votes needs at least one demonstrated step, got none")
    demo, inv = torch.unique(states, return_inverse=True)
    M = demo.shape[0]
    counts = torch.zeros(M, A).index_put_((inv, actions), torch.ones(actions.shape[0]), accumulate=True)
    adj = _adjacency(model)
    reached = torch.zeros(S, M)
    reached[demo, torch.arange(M)] = 1.0
    votes = torch.zeros(S, A)
    distance = torch.full((S,), -1, dtype=torch.long)
    frontier = reached
    d = 0
    while True:
        hit = frontier.any(-1) & (distance < 0)  # states whose nearest demonstrated states are at d
        if hit.any():
            votes[hit] = frontier[hit] @ counts
            distance[hit] = d
        if bool((distance >= 0).all()) or (max_distance is not None and d >= max_distance):
            break
        grown = ((adj @ reached) > 0).float()
        grown = torch.maximum(grown, reached)
        frontier = grown - reached  # newly reached pairs at distance d + 1
        if not frontier.any():
            break
        reached = grown
        d += 1
    return votes, distance


class KNNPolicy:
    """Deterministic k-NN policy from expert demonstrations (section 5); usable by ``protocol.evaluate``.

    Args:
        model: the MDP whose positive-probability transitions define the distance.
        demonstrations: Trajectories (or TensorDict ``[N, T]``) with ``keys.STATE``, ``keys.ACTION``
            (and ``keys.MASK``).
        max_distance: optional cap on the search radius.

    Attributes:
        actions: ``[S]`` long chosen action per state.
        probs: ``[S, A]`` its one-hot distribution (uniform where no demonstrated state is reachable).
        distance: ``[S]`` distance to the nearest demonstrated state (-1: unreachable).
        policy: a :class:`reirl_torch.policies.TabularPolicy` over ``probs``.
    """

    def __init__(self, model: TabularModel, demonstrations, *, max_distance: int | None = None) -> None:
        td = getattr(demonstrations, "td", demonstrations)
        mask = td.get(keys.MASK).bool() if keys.MASK in td.keys() else torch.ones(td.batch_size, dtype=torch.bool)
        states = td.get(keys.STATE)[mask].long()
        actions = td.get(keys.ACTION)[mask].long().reshape(-1)
        votes, self.distance = knn_votes(model, states, actions, max_distance)
        A = model.num_actions
        self.actions = votes.argmax(-1)
        probs = torch.nn.functional.one_hot(self.actions, A).float()
        none = self.distance < 0
        probs[none] = 1.0 / A
        self.probs = probs
        self.votes = votes
        self._policy = None

    @property
    def policy(self):
        """The :class:`reirl_torch.policies.TabularPolicy` of ``probs`` (built on first use)."""
        if self._policy is None:
            from reirl_torch.policies import TabularPolicy

            self._policy = TabularPolicy(self.probs)
        return self._policy
