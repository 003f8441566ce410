"""The RE-IRL dual sharded over processes (plain ``torch.distributed``; any backend: gloo, nccl).

Each rank holds ``N_r`` of the ``N = sum_r N_r`` sampled trajectories (its rows of the ``[N, k]`` count
matrix) and evaluates, for its shard, the local ``l_r = logsumexp_j (theta . f^tau_j + ln w_j)``. The
importance-sampled partition function of section 4.3 is then

    ``ln Z(theta) = logsumexp_r l_r - ln N``

(the weights are normalized over the *global* N), combined with a differentiable all-gather of the
scalars ``l_r``, so only ``world_size`` numbers cross the wire per evaluation. The expert counts
``f_hat`` are the global mean over every rank's demonstrations, weighted by how many each rank holds
(replicated demonstrations give the same mean).

Gradient convention (the same as ``DistributedDataParallel``'s): every rank computes the *full* global
loss (the same value on every rank, so L-BFGS's line search takes the same decisions everywhere); the
backward of each collective sums the ranks' contributions, so each rank's ``theta.grad`` is
``world_size`` times its share of the gradient of ln Z plus the (replicated) gradient of the other terms.
Averaging ``theta.grad`` over ranks, which DDP does in its backward and :func:`average_gradients` does
without DDP, gives exactly the single-process gradient of Eq. (8). Without a process group (or with
one rank) every function here reduces to its single-process counterpart.

Example (one process; under ``torchrun`` each rank passes its own shard):
    >>> import torch
    >>> from reirl_torch.objectives.distributed import sharded_negative_dual, shard_bounds
    >>> counts = torch.rand(10, 3)
    >>> start, stop = shard_bounds(10, rank=0, world_size=1)
    >>> theta = torch.zeros(3, requires_grad=True)
    >>> loss = sharded_negative_dual(theta, counts[:4].mean(0), counts[start:stop])
    >>> loss.backward()
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.distributed as dist

from reirl_torch.objectives.functional import _check_dual_inputs, _logits

__all__ = [
    "world",
    "shard_bounds",
    "shard_seed",
    "shards_of_rank",
    "DEFAULT_NUM_SHARDS",
    "default_num_shards",
    "global_count",
    "global_mean",
    "sharded_log_partition",
    "sharded_negative_dual",
    "sharded_dual_diagnostics",
    "average_gradients",
]

_SHARD_SEED_STRIDE = 1_000_003  # a prime; shard 0 keeps the base seed (1-process results are unchanged)


def world(group: dist.ProcessGroup | None = None) -> tuple[int, int]:
    """``(rank, world_size)`` of ``group``; ``(0, 1)`` when ``torch.distributed`` is not initialized."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(group), dist.get_world_size(group)
    return 0, 1


def _distributed(group: dist.ProcessGroup | None) -> bool:
    return world(group)[1] > 1


def shard_bounds(n: int, rank: int, world_size: int) -> tuple[int, int]:
    """Rows ``[start, stop)`` of ``n`` that shard ``rank`` of ``world_size`` holds (sizes differ by <= 1).

    Example:
        >>> [shard_bounds(5, r, 2) for r in range(2)]
        [(0, 3), (3, 5)]
    """
    if world_size < 1 or not (0 <= rank < world_size):
        raise ValueError(f"rank must be in [0, world_size) with world_size >= 1, got rank={rank}, world_size={world_size}.")
    if n < world_size:
        raise ValueError(
            f"cannot shard {n} sampled trajectories over {world_size} ranks: every rank needs at least one; "
            "sample more trajectories or use fewer processes."
        )
    base, extra = divmod(n, world_size)
    start = rank * base + min(rank, extra)
    return start, start + base + (1 if rank < extra else 0)


def shard_seed(seed: int, shard: int) -> int:
    """The seed of data shard ``shard``: the one place where rank-aware (shard-aware) seeding is defined.

    Shard 0 keeps ``seed``, so a 1-process run is unchanged; the others are spread by a large prime.

    Example:
        >>> shard_seed(7, 0), shard_seed(7, 1)
        (7, 1000010)
    """
    if shard < 0:
        raise ValueError(f"shard must be >= 0, got {shard}.")
    from reirl_torch.seeding import derive

    return derive(int(seed), _SHARD_SEED_STRIDE * int(shard))  # in [0, 2**32) for any seed


DEFAULT_NUM_SHARDS = 4
"""Chunks of a sample set when the recipe names none (fewer when there are fewer trajectories): any 1 to 4
processes then hold the same trajectories; more processes need ``data.num_shards`` >= their number. Each
chunk costs one collector start (~0.1-0.3 s on a CPU), hence not more by default."""


def default_num_shards(num: int) -> int:
    """The number of chunks of ``num`` trajectories: ``min(num, DEFAULT_NUM_SHARDS)``, fixed by the sample
    set alone (never by the number of processes).

    Example:
        >>> default_num_shards(100), default_num_shards(3)
        (4, 3)
    """
    if num < 1:
        raise ValueError(f"num must be >= 1 trajectories, got {num}.")
    return min(int(num), DEFAULT_NUM_SHARDS)


def shards_of_rank(num_shards: int, rank: int, world_size: int) -> range:
    """Data chunks (shards) that ``rank`` collects when the data are ``num_shards`` chunks over ``world_size``
    ranks: a contiguous block of them, the blocks' sizes differing by at most one.

    The sample set is defined by ``num_shards`` (not by the number of processes): chunk i is drawn with its
    own seed ``shard_seed(seed, i)`` by whichever rank takes it, so the same ``num_shards`` gives the same
    trajectories, and the same fit, on any ``world_size <= num_shards``.

    Example:
        >>> list(shards_of_rank(4, 1, 2)), list(shards_of_rank(4, 2, 3))
        ([2, 3], [3])
    """
    if num_shards < world_size:
        raise ValueError(
            f"num_shards={num_shards} chunks cannot be spread over {world_size} ranks (every rank takes at least "
            f"one); set data.num_shards to at least {world_size}, or use fewer processes."
        )
    start, stop = shard_bounds(num_shards, rank, world_size)
    return range(start, stop)


def global_count(n_local: int, device: torch.device | str = "cpu", group: dist.ProcessGroup | None = None) -> int:
    """``sum_r n_r`` over ranks (``n_local`` with one process)."""
    if not _distributed(group):
        return int(n_local)
    t = torch.tensor([int(n_local)], dtype=torch.int64, device=device)
    dist.all_reduce(t, group=group)
    return int(t.item())


def global_mean(rows: torch.Tensor, group: dist.ProcessGroup | None = None) -> torch.Tensor:
    """Mean over the rows of every rank, weighted by each rank's number of rows (differentiable).

    Args:
        rows: ``[M_r, k]`` this rank's rows (e.g. its expert demonstrations' counts); ``M_r`` may be 0.

    Returns:
        ``[k]`` ``sum_r sum_i rows_ri / sum_r M_r``, the same on every rank.
    """
    if rows.ndim != 2:
        raise ValueError(f"rows must be [M, k] (one row per trajectory), got shape {tuple(rows.shape)}.")
    if not _distributed(group):
        if rows.shape[0] == 0:
            raise ValueError("rows is empty: the mean of no expert demonstration is undefined.")
        return rows.mean(0)
    total = global_count(rows.shape[0], rows.device, group)
    if total == 0:
        raise ValueError("no rank holds an expert demonstration: the global mean f_hat is undefined.")
    with _differentiable_collectives() as nn_dist:
        return nn_dist.all_reduce(rows.sum(0), group=group) / total


class _differentiable_collectives:
    """``torch.distributed.nn.functional`` (autograd-aware collectives whose backward sums over ranks).

    torch 2.13 marks it deprecated in favour of the private ``torch.distributed._functional_collectives``;
    it is public, works on every backend we support (gloo's backward goes through scatter) and on every
    torch in our range, so its FutureWarning is silenced here.
    """

    def __enter__(self):
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", FutureWarning)
        import torch.distributed.nn.functional as nn_dist

        return nn_dist

    def __exit__(self, *exc) -> None:
        self._ctx.__exit__(*exc)


def _gather_scalars(x: torch.Tensor, group: dist.ProcessGroup | None) -> torch.Tensor:
    """``[world_size]`` stack of every rank's scalar ``x`` (differentiable; backward sums over ranks)."""
    with _differentiable_collectives() as nn_dist:
        return torch.cat(nn_dist.all_gather(x.reshape(1), group=group))


def sharded_log_partition(
    logits: torch.Tensor, num_samples: int | None = None, group: dist.ProcessGroup | None = None
) -> torch.Tensor:
    """``ln Z = logsumexp_r logsumexp_j logits_rj - ln N`` over every rank's ``[N_r]`` logits.

    Args:
        logits: ``[N_r]`` this rank's ``theta . f^tau_j + ln w_j``.
        num_samples: the global N (default: summed over ranks with one extra all-reduce).
    """
    local = torch.logsumexp(logits, dim=0)
    if not _distributed(group):
        n = logits.shape[0] if num_samples is None else num_samples
        return local - math.log(n)
    n = global_count(logits.shape[0], logits.device, group) if num_samples is None else num_samples
    return torch.logsumexp(_gather_scalars(local, group), dim=0) - math.log(n)


def sharded_negative_dual(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    epsilon: float | torch.Tensor = 0.0,
    *,
    num_samples: int | None = None,
    group: dist.ProcessGroup | None = None,
) -> torch.Tensor:
    """``-g(theta)`` of section 4.2 with the sampled trajectories sharded over the ranks of ``group``.

    The same value as :func:`reirl_torch.objectives.negative_dual` on the concatenation of every rank's
    shard; see the module docstring for the gradient convention (average ``theta.grad`` over ranks).

    Args:
        theta: ``[k]`` reward weights (the same on every rank).
        expert_counts: ``[k]`` global f_hat (see :func:`global_mean`).
        sample_counts: ``[N_r, k]`` this rank's sampled counts.
        log_weights: ``[N_r]`` this rank's ``ln U/pi`` (None: samples from U).
        epsilon: scalar or ``[k]`` slack of constraint (3).
        num_samples: global N (default: summed over ranks).
        group: process group (default: the world; no group or one rank: single-process).

    Returns:
        Scalar ``-g(theta)``, identical on every rank.
    """
    eps = _check_dual_inputs(theta, expert_counts, sample_counts, log_weights, epsilon)
    log_z = sharded_log_partition(_logits(theta, sample_counts, log_weights), num_samples, group)
    g = theta @ expert_counts.to(theta.dtype) - log_z - (theta.abs() * eps).sum()
    return -g


@torch.no_grad()
def sharded_dual_diagnostics(
    theta: torch.Tensor,
    expert_counts: torch.Tensor,
    sample_counts: torch.Tensor,
    log_weights: torch.Tensor | None = None,
    group: dist.ProcessGroup | None = None,
) -> dict[str, torch.Tensor]:
    """Global ``ess``, ``feature_gap`` and ``max_weight`` of the self-normalized weights (Eq. (8)).

    ``ess = exp(2 lse(l) - lse(2 l))`` (Kish), ``feature_gap = max_i |f_hat_i - E_P[f_i]|`` and the largest
    normalized weight, each over every rank's samples; the same on every rank.
    """
    logits = _logits(theta.detach(), sample_counts, log_weights)
    lse = torch.logsumexp(logits, 0)
    lse2 = torch.logsumexp(2 * logits, 0)
    top = logits.max()
    if _distributed(group):
        stacked = torch.stack([lse, lse2, top])
        gathered = [torch.empty_like(stacked) for _ in range(world(group)[1])]
        dist.all_gather(gathered, stacked, group=group)
        g = torch.stack(gathered)  # [world, 3]
        lse, lse2, top = torch.logsumexp(g[:, 0], 0), torch.logsumexp(g[:, 1], 0), g[:, 2].max()
    p = (logits - lse).exp()
    expected = p @ sample_counts.to(p.dtype)
    if _distributed(group):
        dist.all_reduce(expected, group=group)
    return {
        "ess": torch.exp(2 * lse - lse2),
        "feature_gap": (expert_counts.to(p.dtype) - expected).abs().max(),
        "max_weight": (top - lse).exp(),
    }


def average_gradients(parameters, group: dist.ProcessGroup | None = None) -> None:
    """Average ``.grad`` over ranks in place (what DDP does in its backward), for use without DDP.

    After :func:`sharded_negative_dual` ``.backward()`` and this call, every rank holds the exact
    single-process gradient.
    """
    if not _distributed(group):
        return
    size = world(group)[1]
    for p in parameters:
        if p.grad is not None:
            dist.all_reduce(p.grad, group=group)
            p.grad.div_(size)
