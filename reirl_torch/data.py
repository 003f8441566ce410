"""Validated batches of fixed-horizon trajectories ``[N, T]`` and demonstration-set I/O.

A :class:`Trajectories` wraps a TensorDict with batch size ``[N, T]`` holding per-step entries
(``keys.ACTION``, ``keys.STEP_COUNT``, ``keys.MASK`` and, as available, ``keys.STATE``,
``keys.OBSERVATION``, ``keys.SAMPLING_LOG_PROB``, ``keys.BASELINE_LOG_PROB``) and the ``"next"``
sub-tensordict written by TorchRL envs. It checks its own shapes and values on construction.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> td = TensorDict({
    ...     keys.ACTION: torch.zeros(3, 5, dtype=torch.long),
    ...     keys.STEP_COUNT: torch.arange(5).expand(3, 5),
    ...     keys.MASK: torch.ones(3, 5, dtype=torch.bool),
    ... }, [3, 5])
    >>> traj = Trajectories(td)
    >>> traj.num_trajectories, traj.horizon
    (3, 5)
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase  # noqa: F401 - TensorDict: the docstring examples
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.objectives.functional import (
    discounted_feature_counts,
    log_importance_weights,
    mixture_log_importance_weights,
)
from reirl_torch.trajectory_files import check_memmap_folder, read_trajectories, write_trajectory_file

__all__ = ["Trajectories", "HORIZON_HANDLING", "check_horizon_handling", "load_demonstrations", "save_demonstrations", "check_memmap_folder"]

HORIZON_HANDLING = ("pad", "absorbing")
"""How an episode that ends before the fixed horizon T is completed (``Trajectories.from_sequence``,
``collect_episodes``, ``REIRLDataModule``):

* ``"pad"`` (the default; what every shipped number used): its missing steps are padding, masked out.
  They add nothing to the counts (as if their features were 0), so with features ``>= 0`` an episode that
  ends early has *smaller* counts and survival is rewarded by construction; with centred features the
  dead steps count as the average state.
* ``"absorbing"``: it moves to an absorbing state for its remaining steps (:meth:`Trajectories.to_absorbing`).
  Those steps are real steps of the fixed horizon (``keys.MASK`` True, ``keys.ABSORBING`` True), take no
  action (log-probability 0 under U and under pi, so they add nothing to ln U/pi) and carry only the
  absorbing-state indicator feature of :class:`reirl_torch.features.AbsorbingFeatures` (its base
  features are 0 there). The indicator's weight is learned like any other, so whether ending early is
  good or bad is the fit's answer, not the padding's.
"""


def check_horizon_handling(value: str, where: str = "horizon_handling") -> str:
    """``value`` if it is one of :data:`HORIZON_HANDLING`; else a ValueError naming it and the choices."""
    if value not in HORIZON_HANDLING:
        raise ValueError(f"{where}: horizon_handling must be one of {HORIZON_HANDLING}, got {value!r}.")
    return value


_LOG_PROB_KEYS = (keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB, keys.COMPONENT_LOG_PROBS)


class Trajectories:
    """A validated batch of trajectories with batch size ``[N, T]``.

    Args:
        td: the TensorDict. ``keys.MASK`` (bool ``[N, T]``) is added as all-True when missing; real steps
            must come first in every row (a mask like ``[1, 1, 0, 0]``); ``keys.STEP_COUNT`` is added as
            ``0..T-1`` when missing.
        validate: check shapes, finiteness and log-probabilities (default True).

    Raises:
        ValueError: naming the offending key and what was expected.
    """

    required = (keys.ACTION,)

    def __init__(self, td: TensorDictBase, validate: bool = True) -> None:
        if not isinstance(td, TensorDictBase):
            raise TypeError(f"Trajectories expects a TensorDict with batch [N, T], got {type(td).__name__}.")
        if td.batch_dims != 2:
            raise ValueError(
                f"Trajectories needs a TensorDict with batch size [N, T] (trajectories x steps), got "
                f"batch_size {tuple(td.batch_size)}; reshape it or use Trajectories.from_collector."
            )
        N, T = td.batch_size
        if keys.MASK not in td.keys():
            td.set(keys.MASK, torch.ones(N, T, dtype=torch.bool, device=td.device))
        if keys.STEP_COUNT not in td.keys():
            td.set(keys.STEP_COUNT, torch.arange(T, device=td.device).expand(N, T).clone())
        self.td = td
        if validate:
            self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> Trajectories:
        """Check keys, shapes, mask layout, finiteness and log-probabilities; return self."""
        td = self.td
        N, T = td.batch_size
        if N == 0:
            raise ValueError(
                f"Trajectories is empty: batch_size {tuple(td.batch_size)} holds no trajectories (N = 0); "
                "pass at least one trajectory (no demonstrations / no samples?)."
            )
        if T == 0:
            raise ValueError(f"Trajectories has horizon T = 0 (batch_size {tuple(td.batch_size)}): trajectories need >= 1 step.")
        for key in self.required:
            if key not in td.keys():
                raise ValueError(f"Trajectories is missing the required key {key!r}; it has {sorted(td.keys())}.")
        mask = td.get(keys.MASK)
        if mask.dtype != torch.bool or tuple(mask.shape) != (N, T):
            raise ValueError(f"{keys.MASK!r} must be bool [N, T] = [{N}, {T}], got {mask.dtype} {tuple(mask.shape)}.")
        lengths = mask.sum(-1)
        prefix = torch.arange(T, device=mask.device) < lengths.unsqueeze(-1)
        if not torch.equal(prefix, mask):
            bad = (prefix != mask).any(-1).nonzero()[0].item()
            raise ValueError(
                f"{keys.MASK!r} of trajectory {bad} is {mask[bad].int().tolist()}: real steps must come first "
                "(pad at the end)."
            )
        if (lengths == 0).any():
            raise ValueError(f"trajectory {(lengths == 0).nonzero()[0].item()} has no real step (mask all False).")
        step = td.get(keys.STEP_COUNT)
        if step.shape == (N, T, 1):
            step = step.squeeze(-1)
        if tuple(step.shape) != (N, T) or step.dtype.is_floating_point:
            raise ValueError(f"{keys.STEP_COUNT!r} must be integer [N, T], got {step.dtype} {tuple(step.shape)}.")
        for key, value in td.items(include_nested=True, leaves_only=True):
            if not torch.is_floating_point(value) or key in _LOG_PROB_KEYS:
                continue
            real = value[mask]
            if not torch.isfinite(real).all():
                where = (~torch.isfinite(real)).reshape(real.shape[0], -1).any(-1)
                n_bad = int(where.sum())
                traj = mask.nonzero()[where.nonzero()[0].item()].tolist()
                raise ValueError(
                    f"key {key!r} has NaN/inf on {n_bad} real steps (first: trajectory {traj[0]}, step {traj[1]}); "
                    "drop or repair those trajectories."
                )
        for key in (keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB):
            if key in td.keys():
                lp = td.get(key)
                if lp.shape == (N, T, 1):
                    lp = lp.squeeze(-1)
                if tuple(lp.shape) != (N, T):
                    raise ValueError(f"{key!r} must be [N, T] = [{N}, {T}] per-step log-probabilities, got {tuple(lp.shape)}.")
        if keys.COMPONENT_LOG_PROBS in td.keys():
            clp = td.get(keys.COMPONENT_LOG_PROBS)
            if clp.ndim != 3 or tuple(clp.shape[:2]) != (N, T):
                raise ValueError(f"{keys.COMPONENT_LOG_PROBS!r} must be [N, T, M] = [{N}, {T}, M] per-step "
                                 f"log-probabilities under each mixture component, got {tuple(clp.shape)}.")
        if keys.ABSORBING in td.keys():
            self._validate_absorbing()
        if keys.SAMPLING_LOG_PROB in td.keys():
            # raises on -inf / NaN at real steps with a message naming the step
            self.log_importance_weights(required=False)
        return self

    def _validate_absorbing(self) -> None:
        td = self.td
        N, T = td.batch_size
        absorbing = td.get(keys.ABSORBING)
        if absorbing.dtype != torch.bool or tuple(absorbing.shape) != (N, T):
            raise ValueError(f"{keys.ABSORBING!r} must be bool [N, T] = [{N}, {T}], got {absorbing.dtype} "
                             f"{tuple(absorbing.shape)}.")
        mask = td.get(keys.MASK)
        if (absorbing & ~mask).any():
            bad = (absorbing & ~mask).any(-1).nonzero()[0].item()
            raise ValueError(f"trajectory {bad}: {keys.ABSORBING!r} is True on a padding step; absorbing steps are "
                             "real steps of the fixed horizon (build them with Trajectories.to_absorbing).")
        lived = mask & ~absorbing
        prefix = torch.arange(T, device=mask.device) < lived.sum(-1, keepdim=True)
        if not torch.equal(prefix, lived):
            bad = (prefix != lived).any(-1).nonzero()[0].item()
            raise ValueError(f"trajectory {bad}: its absorbing steps {absorbing[bad].int().tolist()} must all come after "
                             "its lived steps (once absorbed, an episode stays absorbed).")
        for key in _LOG_PROB_KEYS:
            if key in td.keys():
                lp = td.get(key)
                lp = lp.reshape(N, T, -1)
                if (lp[absorbing] != 0).any():
                    raise ValueError(f"{key!r} is non-zero on absorbing steps: no action is taken there, so its "
                                     "log-probability must be 0 under U and under pi (use Trajectories.to_absorbing).")

    # ------------------------------------------------------------------ views
    @property
    def num_trajectories(self) -> int:
        return self.td.batch_size[0]

    @property
    def horizon(self) -> int:
        return self.td.batch_size[1]

    @property
    def mask(self) -> torch.Tensor:
        return self.td.get(keys.MASK)

    @property
    def lengths(self) -> torch.Tensor:
        return self.mask.sum(-1)

    @property
    def absorbing(self) -> torch.Tensor:
        """``[N, T]`` bool: the absorbing steps (all False without ``keys.ABSORBING``)."""
        a = self.td.get(keys.ABSORBING, None)
        return torch.zeros_like(self.mask) if a is None else a

    @property
    def lived(self) -> torch.Tensor:
        """``[N, T]`` bool: the steps the episode actually lived (real and not absorbing)."""
        return self.mask & ~self.absorbing

    @property
    def lived_lengths(self) -> torch.Tensor:
        """``[N]`` steps each episode lived (its length before any absorbing steps)."""
        return self.lived.sum(-1)

    def __len__(self) -> int:
        return self.num_trajectories

    def __getitem__(self, index) -> Trajectories:
        sub = self.td[index]
        if sub.batch_dims != 2:
            raise IndexError("index Trajectories along the trajectory dim only (e.g. traj[:10] or traj[idx_tensor]).")
        return Trajectories(sub, validate=False)

    def __repr__(self) -> str:
        return f"Trajectories(N={self.num_trajectories}, T={self.horizon}, keys={sorted(map(str, self.td.keys()))})"

    def to(self, device: torch.device | str) -> Trajectories:
        return Trajectories(self.td.to(device), validate=False)

    @staticmethod
    def cat(items: Sequence[Trajectories]) -> Trajectories:
        """Concatenate along the trajectory dim (same horizon and keys)."""
        if not items:
            raise ValueError("Trajectories.cat needs at least one batch.")
        horizons = {t.horizon for t in items}
        if len(horizons) != 1:
            raise ValueError(f"Trajectories.cat: batches have different horizons {sorted(horizons)}.")
        return Trajectories(torch.cat([t.td for t in items], 0), validate=False)

    # ------------------------------------------------------------------ RE-IRL quantities
    def features(self, feature_map: torch.nn.Module) -> torch.Tensor:
        """``[N, T, k]`` per-step features, zero on padding steps.

        Trajectories with absorbing steps (``keys.ABSORBING``) need a feature map that knows them
        (``absorbing_aware``, e.g. :class:`reirl_torch.features.AbsorbingFeatures`); any other map would
        read the zeroed entries of those steps as a state.
        """
        if keys.ABSORBING in self.td.keys() and not getattr(feature_map, "absorbing_aware", False):
            raise ValueError(
                f"these trajectories have absorbing steps ({keys.ABSORBING!r}) but the feature map "
                f"{type(feature_map).__name__} does not handle them: it would read the zeroed entries of the "
                "absorbing steps as a state. Wrap it: reirl_torch.features.AbsorbingFeatures(feature_map)."
            )
        f = feature_map(self.td)
        return torch.where(self.mask.unsqueeze(-1), f, torch.zeros((), dtype=f.dtype, device=f.device))

    def feature_range(self, feature_map: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
        """``([k], [k])`` min and max of the per-step features over the valid (unpadded) steps.

        The ``max_{s,a} f_i - min_{s,a} f_i`` of Hoeffding's bound (section 4.1) as seen in the data.
        Padding steps are left out: :meth:`features` is zero there, which would widen the range of any
        feature that never takes the value 0 (a constant bias feature's range would be 1, not 0).

        Example:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from reirl_torch import keys
            >>> from reirl_torch.features import TabularFeatures
            >>> td = TensorDict({keys.STATE: torch.tensor([[0, 1]]), keys.ACTION: torch.tensor([[0, 0]]),
            ...                  keys.MASK: torch.tensor([[True, False]])}, batch_size=[1, 2])
            >>> fm = TabularFeatures(torch.tensor([[1.0, 0.0], [1.0, 2.0]]), key=keys.STATE)  # a bias and a state term
            >>> lo, hi = Trajectories(td).feature_range(fm)  # step 2 is padding: state 1 is never visited
            >>> lo.tolist(), hi.tolist()
            ([1.0, 0.0], [1.0, 0.0])
        """
        f = self.features(feature_map)[self.mask]
        if f.shape[0] == 0:
            raise ValueError("feature_range: the batch has no valid step (its mask is all False).")
        return f.min(0).values, f.max(0).values

    def feature_counts(self, feature_map: torch.nn.Module, gamma: float) -> torch.Tensor:
        """``[N, k]`` discounted feature counts ``f^tau`` (section 2)."""
        return discounted_feature_counts(self.features(feature_map), gamma, self.mask)

    def log_importance_weights(self, required: bool = False) -> torch.Tensor | None:
        """``[N]`` ``ln U(tau)/pi(tau)`` from the stored per-step log-probabilities (section 4.3).

        Returns None when the batch has no ``keys.BASELINE_LOG_PROB`` (sampled from U itself) unless
        ``required``.
        """
        td = self.td
        if keys.SAMPLING_LOG_PROB not in td.keys() or keys.BASELINE_LOG_PROB not in td.keys():
            if required:
                raise ValueError(
                    f"importance weights need both {keys.SAMPLING_LOG_PROB!r} and {keys.BASELINE_LOG_PROB!r}; "
                    f"this batch has {sorted(map(str, td.keys()))}."
                )
            if keys.SAMPLING_LOG_PROB in td.keys():  # still validate the sampling log-probs
                lp = td.get(keys.SAMPLING_LOG_PROB).reshape(self.mask.shape)
                log_importance_weights(torch.zeros_like(lp), lp, self.mask, densities=self._continuous_actions())
            return None
        b = td.get(keys.BASELINE_LOG_PROB).reshape(self.mask.shape)
        s = td.get(keys.SAMPLING_LOG_PROB).reshape(self.mask.shape)
        return log_importance_weights(b, s, self.mask, densities=self._continuous_actions())

    def mixture_log_importance_weights(self, component_sizes: Sequence[float] | torch.Tensor) -> torch.Tensor:
        """``[N]`` ``ln U(tau) - ln sum_m (N_m/N) pi_m(tau)`` from ``keys.BASELINE_LOG_PROB`` and the per-step
        ``keys.COMPONENT_LOG_PROBS`` ``[N, T, M]`` (see
        :func:`reirl_torch.objectives.functional.mixture_log_importance_weights`), summed over this batch's
        steps (a segment's own L steps after :meth:`segments`).

        Raises:
            ValueError: naming the missing key.
        """
        td = self.td
        for key in (keys.BASELINE_LOG_PROB, keys.COMPONENT_LOG_PROBS):
            if key not in td.keys():
                raise ValueError(f"mixture weights need {key!r} (per-step log-probabilities); this batch has "
                                 f"{sorted(map(str, td.keys()))}. Record them with reirl_torch.collection.mixture_components.")
        b = td.get(keys.BASELINE_LOG_PROB).reshape(self.mask.shape)
        return mixture_log_importance_weights(b, td.get(keys.COMPONENT_LOG_PROBS), component_sizes, self.mask,
                                              densities=self._continuous_actions())

    # ------------------------------------------------------------------ fixed horizons
    def to_absorbing(self, horizon: int | None = None) -> Trajectories:
        """The same episodes on a fixed horizon, completed by an absorbing state instead of padding.

        An episode that lived ``n < H`` steps moves, after its last step, to an absorbing state for its
        ``H - n`` remaining steps: they become real steps (``keys.MASK`` True) marked ``keys.ABSORBING``;
        every float entry (observations, rewards, log-probabilities) is 0 there, so no action is taken
        (log-probability 0 under U and under pi: they add nothing to ln U/pi, section 4.3) and only the
        indicator feature of :class:`reirl_torch.features.AbsorbingFeatures` is non-zero. ``keys.STEP_COUNT``
        keeps counting. Applying it twice changes nothing.

        Args:
            horizon: the fixed horizon H (default: this batch's T; a larger H appends steps).

        Raises:
            ValueError: ``horizon < T``, or an episode that stopped before H without terminating
                (``("next", "terminated")`` False on its last lived step: it was cut, not ended, and its
                future is unknown; collect it to H or drop it).

        Example:
            >>> td = TensorDict({keys.ACTION: torch.ones(2, 3, 1), keys.MASK: torch.tensor([[1, 1, 1], [1, 0, 0]]).bool()}, [2, 3])
            >>> a = Trajectories(td).to_absorbing()
            >>> a.td[keys.ABSORBING].int().tolist(), a.mask.all().item(), a.lived_lengths.tolist()
            ([[0, 0, 0], [0, 1, 1]], True, [3, 1])
        """
        from reirl_torch.validation import check_int

        td = self.td
        N, T = td.batch_size
        H = T if horizon is None else check_int(horizon, "horizon", minimum=1)
        if H < T:
            raise ValueError(f"to_absorbing: horizon={H} is shorter than the trajectories' {T} steps; cut them first "
                             f"(traj.td[:, :{H}]) or give horizon >= {T}.")
        lived = self.lived
        n = lived.sum(-1)
        term_key = (keys.NEXT, keys.TERMINATED)
        if term_key in td.keys(include_nested=True):
            term = td.get(term_key).reshape(N, T, -1).any(-1)
            ended = term[torch.arange(N), (n - 1).clamp(min=0)] | (n == 0)
            cut = (n < H) & ~ended
            if cut.any():
                i = int(cut.nonzero()[0])
                raise ValueError(
                    f"to_absorbing: trajectory {i} lived {int(n[i])} of {H} steps but its last step is not terminated "
                    f"({term_key!r} False): it was cut (a time limit or a batch boundary), not ended, so it has no "
                    "absorbing future. Collect it to the full horizon or drop it."
                )
        td = td.clone()
        if H > T:
            pad = td[:, -1:].expand(N, H - T).clone()
            td = torch.cat([td, pad], 1)
        steps = torch.arange(H, device=td.device)
        absorbing = steps.expand(N, H) >= n.unsqueeze(-1)

        def zero_absorbing(x: torch.Tensor) -> torch.Tensor:
            if not x.is_floating_point():
                return x
            at = absorbing.reshape(N, H, *([1] * (x.ndim - 2)))
            return torch.where(at, torch.zeros((), dtype=x.dtype, device=x.device), x)

        td = td.apply(zero_absorbing)
        step = td.get(keys.STEP_COUNT)
        step_shape = step.shape
        step = step.reshape(N, H)
        last = step[torch.arange(N), (n - 1).clamp(min=0)]  # the last lived step's t (counting goes on from it)
        counted = last.unsqueeze(-1) + (steps - (n - 1).unsqueeze(-1))
        step = torch.where(absorbing & (n > 0).unsqueeze(-1), counted.to(step.dtype), step)
        td.set(keys.STEP_COUNT, step.reshape(step_shape))
        td.set(keys.MASK, torch.ones(N, H, dtype=torch.bool, device=td.device))
        td.set(keys.ABSORBING, absorbing)
        return Trajectories(td)

    def segments(self, length: int, *, return_source: bool = False) -> Trajectories | tuple[Trajectories, torch.Tensor]:
        """Cut every trajectory into consecutive segments of ``length`` steps: the trajectories of a
        segment-level dual.

        ``[N, T]`` becomes ``[N * T / L, L]``. Every per-step entry is cut alike, so ``ln U/pi``
        (:meth:`log_importance_weights`, :meth:`mixture_log_importance_weights`) sums the segment's own L
        steps and the counts are the segment's. ``keys.STEP_COUNT`` restarts at 0 in every segment (for
        time-localized features within a segment, :class:`reirl_torch.features.TimeGaussianFeatures` with
        ``horizon=L``); the episode's time is kept under ``keys.EPISODE_STEP``. Segments with no real step
        (the padding of ``"pad"`` trajectories) are dropped; with ``"absorbing"`` trajectories every segment
        is real, the all-absorbing ones included.

        This changes the estimator: a segment's start state comes from the policy that sampled it, not
        from U, so Q is the distribution of L-step segments from the sampled start states with U's
        actions. Its start-state density is not in the weights (it is unknown): segments of samplers whose
        state distributions differ are weighted as if they shared one.

        Args:
            length: L, a divisor of T.
            return_source: also return the ``[N * T / L]`` index of each segment's trajectory.

        Raises:
            ValueError: when L does not divide T (name the fix).

        Example:
            >>> td = TensorDict({keys.ACTION: torch.zeros(2, 6, 1)}, [2, 6])
            >>> seg = Trajectories(td).segments(3)
            >>> tuple(seg.td.batch_size), seg.td[keys.STEP_COUNT][1].tolist(), seg.td[keys.EPISODE_STEP][1].tolist()
            ((4, 3), [0, 1, 2], [3, 4, 5])
        """
        from reirl_torch.validation import check_int

        L = check_int(length, "length", minimum=1)
        N, T = self.td.batch_size
        if T % L:
            raise ValueError(f"segments: length {L} does not divide the horizon T = {T}; choose a divisor of {T} or "
                             f"extend the trajectories (to_absorbing(horizon={T + (-T) % L})).")
        S = T // L
        td = self.td.clone()
        step = td.get(keys.STEP_COUNT).reshape(N, T)
        if keys.EPISODE_STEP not in td.keys():
            td.set(keys.EPISODE_STEP, step.clone())
        td.set(keys.STEP_COUNT, torch.arange(L, device=td.device).repeat(S).expand(N, T).clone())
        seg = td.reshape(N * S, L)
        source = torch.arange(N, device=td.device).repeat_interleave(S)
        keep = seg.get(keys.MASK).any(-1)
        if not keep.all():
            seg, source = seg[keep], source[keep]
        out = Trajectories(seg)
        return (out, source) if return_source else out

    def _continuous_actions(self) -> bool:
        """Floating actions are continuous: their log-probabilities are log-densities (may be > 0)."""
        a = self.td.get(keys.ACTION, None)
        return isinstance(a, torch.Tensor) and a.is_floating_point()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_sequence(cls, trajectories: Sequence[TensorDictBase], pad: bool = False, *,
                      horizon_handling: str = "pad", horizon: int | None = None) -> Trajectories:
        """Stack single trajectories (TensorDicts with batch ``[T_i]``).

        Variable lengths need ``pad=True``: they are padded at the end (with zeros, the last step's
        integer entries repeated) and masked. ``horizon_handling="absorbing"`` (see :data:`HORIZON_HANDLING`)
        then completes the episodes that ended early with absorbing steps instead (:meth:`to_absorbing`), to
        ``horizon`` steps (default: the longest).
        """
        check_horizon_handling(horizon_handling, "Trajectories.from_sequence")
        if horizon_handling == "absorbing":
            return cls.from_sequence(trajectories, pad=True).to_absorbing(horizon)
        if horizon is not None:
            raise ValueError("from_sequence: horizon is only used with horizon_handling='absorbing'.")
        if not trajectories:
            raise ValueError("from_sequence got no trajectories.")
        lengths = [t.batch_size[0] if t.batch_dims == 1 else -1 for t in trajectories]
        if min(lengths) < 1:
            raise ValueError(f"each trajectory must be a TensorDict with batch [T_i] and T_i >= 1, got lengths {lengths}.")
        T = max(lengths)
        if len(set(lengths)) > 1 and not pad:
            raise ValueError(
                f"trajectories have different lengths {sorted(set(lengths))} and no mask; pass pad=True to pad "
                "them to the longest and mark real steps in keys.MASK."
            )
        out = []
        for t, n in zip(trajectories, lengths):
            t = t.clone()
            t.set(keys.MASK, torch.ones(n, dtype=torch.bool, device=t.device))
            if keys.STEP_COUNT not in t.keys():
                t.set(keys.STEP_COUNT, torch.arange(n, device=t.device))
            if n < T:
                padding = t[-1:].expand(T - n).clone()
                padding.apply_(lambda x: x.zero_() if x.is_floating_point() else x)
                padding.set(keys.MASK, torch.zeros(T - n, dtype=torch.bool, device=t.device))
                for key, value in padding.items(include_nested=True, leaves_only=True):
                    if key in (keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB):
                        padding.set(key, torch.zeros_like(value))
                t = torch.cat([t, padding], 0)
            out.append(t)
        return cls(torch.stack(out, 0))

    @classmethod
    def from_collector(cls, batch: TensorDictBase, horizon: int, keep_partial: bool = False) -> Trajectories:
        """Split TorchRL collector output into trajectories of ``horizon`` steps.

        Uses the collector's trajectory ids (``("collector", "traj_ids")``) through
        ``torchrl.collectors.utils.split_trajectories``; trajectories shorter than ``horizon`` (cut by the
        batch boundary) are dropped unless ``keep_partial`` (then they are masked); longer ones are cut.
        """
        from torchrl.collectors.utils import split_trajectories

        if ("collector", "traj_ids") not in batch.keys(include_nested=True):
            raise ValueError(
                "collector output has no ('collector', 'traj_ids'); pass the batch yielded by a "
                "torchrl.collectors.Collector."
            )
        split = split_trajectories(batch.reshape(-1) if batch.batch_dims > 1 else batch)
        mask = split.get(("collector", "mask"))
        split = split[:, :horizon]
        mask = mask[:, :horizon]
        lengths = mask.sum(-1)
        # a trajectory must start at its first step to be usable
        step = split.get(keys.STEP_COUNT) if keys.STEP_COUNT in split.keys() else None
        starts = torch.ones_like(lengths, dtype=torch.bool) if step is None else step.reshape(mask.shape)[:, 0] == 0
        keep = starts & ((lengths == horizon) | (keep_partial & (lengths > 0)))
        if not keep.any():
            raise ValueError(
                f"no trajectory of {horizon} steps in this collector batch (lengths {lengths.tolist()}); "
                "make frames_per_batch a multiple of num_envs * horizon and truncate the env at the horizon."
            )
        split = split[keep]
        if split.shape[1] < horizon:
            raise ValueError(f"collector batch holds at most {split.shape[1]} steps per trajectory, fewer than horizon={horizon}.")
        split.set(keys.MASK, mask[keep].clone())
        split.exclude("collector", inplace=True)
        return cls(split)

    @classmethod
    def from_ted(cls, td: TensorDictBase, done_key: NestedKey = (keys.NEXT, keys.DONE)) -> Trajectories:
        """Split a flat TED batch ``[L]`` (TorchRL's layout: consecutive steps, ``("next", "done")`` True on
        each trajectory's last step, as in a replay buffer's storage) into padded, masked trajectories.

        A trailing run of steps without a final done (cut by the end of the data) is kept as one (shorter)
        trajectory.

        Example:
            >>> flat = TensorDict({keys.ACTION: torch.arange(5), ("next", "done"): torch.tensor([0, 1, 0, 0, 1]).bool()}, [5])
            >>> Trajectories.from_ted(flat).lengths.tolist()
            [2, 3]
        """
        if td.batch_dims != 1:
            raise ValueError(f"from_ted expects a flat [L] TensorDict of steps, got batch_size {tuple(td.batch_size)}.")
        if done_key not in td.keys(include_nested=True):
            raise ValueError(f"from_ted: the TED batch has no {done_key!r} entry marking the last step of each trajectory.")
        if td.batch_size[0] == 0:
            raise ValueError("from_ted: the TED batch is empty (0 steps), so it holds no trajectory; give at least one step.")
        done = td.get(done_key).reshape(td.batch_size[0], -1).any(-1)
        ends = (done.nonzero().squeeze(-1) + 1).tolist()
        if not ends or ends[-1] != td.batch_size[0]:
            ends.append(td.batch_size[0])
        starts = [0, *ends[:-1]]
        return cls.from_sequence([td[a:b] for a, b in zip(starts, ends) if b > a], pad=True)

    # ------------------------------------------------------------------ I/O (the formats: reirl_torch.trajectory_files)
    def save(self, path: str | os.PathLike) -> Path:
        """Save as a plain dict of tensors (loadable with ``torch.load(weights_only=True)``)."""
        return write_trajectory_file(self.td, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Trajectories:
        """Load a file written by :meth:`save` (``weights_only=True``) or a tensordict memmap folder (of
        ``[N, T]`` trajectories or a flat TED batch of steps), each checked whole first
        (:func:`reirl_torch.trajectory_files.read_trajectories`).

        Raises:
            MissingFileError: when ``path`` does not exist.
            UserError: naming the file and what is wrong with it (corrupt, truncated, missing or
                malformed keys, shapes).
        """
        return read_trajectories(path, lambda td: cls.from_ted(td) if td.batch_dims == 1 else cls(td))

    def memmap(self, prefix: str | os.PathLike) -> Path:
        """Write as a tensordict memmap folder (fast, lazily loaded); read back with :meth:`load`."""
        self.td.memmap(prefix)
        return Path(prefix)



def save_demonstrations(trajectories: Trajectories, path: str | os.PathLike) -> Path:
    """Save a demonstration set; see :meth:`Trajectories.save`."""
    return trajectories.save(path)


def load_demonstrations(path: str | os.PathLike) -> Trajectories:
    """Load a demonstration set; see :meth:`Trajectories.load`."""
    return Trajectories.load(path)
