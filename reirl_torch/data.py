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
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from reirl_torch import keys
from reirl_torch.objectives.functional import discounted_feature_counts, log_importance_weights

__all__ = ["Trajectories", "load_demonstrations", "save_demonstrations", "check_memmap_folder"]

_FORMAT = "reirl_torch.trajectories/v1"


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
            if not torch.is_floating_point(value) or key in (keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB):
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
        if keys.SAMPLING_LOG_PROB in td.keys():
            # raises on -inf / NaN at real steps with a message naming the step
            self.log_importance_weights(required=False)
        return self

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
        """``[N, T, k]`` per-step features, zero on padding steps."""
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

    def _continuous_actions(self) -> bool:
        """Floating actions are continuous: their log-probabilities are log-densities (may be > 0)."""
        a = self.td.get(keys.ACTION, None)
        return isinstance(a, torch.Tensor) and a.is_floating_point()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_sequence(cls, trajectories: Sequence[TensorDictBase], pad: bool = False) -> Trajectories:
        """Stack single trajectories (TensorDicts with batch ``[T_i]``).

        Variable lengths need ``pad=True``: they are padded at the end (with zeros, the last step's
        integer entries repeated) and masked.
        """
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
        done = td.get(done_key).reshape(td.batch_size[0], -1).any(-1)
        ends = (done.nonzero().squeeze(-1) + 1).tolist()
        if not ends or ends[-1] != td.batch_size[0]:
            ends.append(td.batch_size[0])
        starts = [0, *ends[:-1]]
        return cls.from_sequence([td[a:b] for a, b in zip(starts, ends) if b > a], pad=True)

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Save as a plain dict of tensors (loadable with ``torch.load(weights_only=True)``)."""
        from reirl_torch.checkpoints import atomic_save

        return atomic_save({"format": _FORMAT, "batch_size": list(self.td.batch_size), "data": self.td.to_dict()}, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Trajectories:
        """Load a file written by :meth:`save` (``weights_only=True``) or a tensordict memmap folder.

        A memmap folder is checked before it is opened (:func:`check_memmap_folder`: every entry of its
        ``meta.json`` has its ``.memmap`` file at exactly the size its shape and dtype need, and no data
        file is left out), so a missing or truncated file is refused instead of loading without the key
        or as zeros, and the user's files are never extended or written.

        Raises:
            MissingFileError: when ``path`` does not exist.
            UserError: naming the file and what is wrong with it (corrupt, truncated, missing or
                malformed keys, shapes).
        """
        from reirl_torch.validation import MissingFileError, UserError, check_local_path

        path = check_local_path(path, "demonstration file")
        if path.is_dir():
            check_memmap_folder(path)
            try:
                td = TensorDict.load_memmap(path).to_tensordict()  # read into memory: the folder stays untouched
            except Exception as e:  # noqa: BLE001 - any failure to read is a bad folder
                raise UserError(f"{path} is not a tensordict memmap folder of trajectories: {type(e).__name__}: {e}") from None
            try:
                if td.batch_dims == 1:  # a flat TED folder of steps
                    return cls.from_ted(td)
                return cls(td)
            except (ValueError, TypeError, KeyError, RuntimeError) as e:
                raise UserError(f"memmap folder {path}: {e}") from None
        if not path.exists():
            raise MissingFileError(f"demonstration file {path} does not exist; give the path of a file written by "
                                   "Trajectories.save (or a tensordict memmap folder).")
        if not path.is_file():
            raise UserError(f"demonstration file {path} is not a regular file or folder.")
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001
            first = str(e).splitlines()[0] if str(e) else ""
            raise UserError(
                f"{path} could not be loaded as a reirl_torch trajectory file with weights_only=True "
                f"(corrupt, truncated or not ours): {type(e).__name__}: {first}"
            ) from None
        if not isinstance(obj, dict) or obj.get("format") != _FORMAT:
            raise UserError(f"{path} is not a reirl_torch trajectory file (expected format {_FORMAT!r}); write one "
                            "with Trajectories.save.")
        data, size = obj.get("data"), obj.get("batch_size")
        if not isinstance(data, dict) or not data:
            raise UserError(f"trajectory file {path}: 'data' must be a non-empty dict of tensors, got {type(data).__name__}.")
        if not (isinstance(size, (list, tuple)) and len(size) == 2 and all(isinstance(n, int) and n >= 0 for n in size)):
            raise UserError(f"trajectory file {path}: 'batch_size' must be [N, T] (two integers), got {size!r}.")
        try:
            td = TensorDict.from_dict(data, batch_size=size)
            return cls(td)
        except (ValueError, TypeError, KeyError, RuntimeError) as e:
            raise UserError(f"trajectory file {path}: {' '.join(str(e).split())}") from None

    def memmap(self, prefix: str | os.PathLike) -> Path:
        """Write as a tensordict memmap folder (fast, lazily loaded); read back with :meth:`load`."""
        self.td.memmap(prefix)
        return Path(prefix)


def check_memmap_folder(path: str | os.PathLike) -> None:
    """A tensordict memmap folder is whole: ``meta.json`` in it (and each sub-folder) parses, every tensor it
    lists has its ``<key>.memmap`` file with exactly ``prod(shape) * itemsize`` bytes, and every
    ``.memmap`` file is listed. Read-only: nothing is opened for writing.

    Raises:
        UserError: naming the folder, the file and what is wrong.
    """
    import json
    import math

    from reirl_torch.validation import UserError

    root = Path(path)

    def check(folder: Path) -> None:
        meta_path = folder / "meta.json"
        if not meta_path.is_file():
            raise UserError(f"memmap folder {root}: {meta_path} is missing; the folder was not written by "
                            "TensorDict.memmap (or is incomplete). Write it again.")
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"memmap folder {root}: {meta_path} is not valid JSON ({e}); write the folder again.") from None
        if not isinstance(meta, dict):
            raise UserError(f"memmap folder {root}: {meta_path} must hold a JSON object.")
        listed: set[str] = set()
        for key, entry in meta.items():
            if not isinstance(entry, dict) or key.startswith("_") or key in ("shape", "device"):
                continue
            if "type" in entry:  # a nested tensordict: its own sub-folder
                if not (folder / key).is_dir():
                    raise UserError(f"memmap folder {root}: sub-folder {folder / key} listed in {meta_path} is missing.")
                check(folder / key)
                continue
            if "shape" not in entry or "dtype" not in entry:
                continue
            file = folder / f"{key}.memmap"
            listed.add(file.name)
            if not file.is_file():
                raise UserError(f"memmap folder {root}: {file} is missing (listed in {meta_path}); the data of "
                                f"{key!r} would be lost. Restore the file or write the folder again.")
            if entry.get("is_nested"):
                continue
            try:
                dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."))
                need = math.prod(int(n) for n in entry["shape"]) * torch.empty((), dtype=dtype).element_size()
            except (AttributeError, TypeError, ValueError):
                raise UserError(f"memmap folder {root}: {meta_path} gives {key!r} an unreadable shape/dtype "
                                f"{entry.get('shape')!r} / {entry.get('dtype')!r}.") from None
            have = file.stat().st_size
            if have != need:
                raise UserError(f"memmap folder {root}: {file} has {have} bytes, but shape {list(entry['shape'])} "
                                f"{entry['dtype']} needs {need} ({'truncated' if have < need else 'extra bytes'}); "
                                "it would load as padded or cut data. Write the folder again.")
        stray = sorted(p.name for p in folder.glob("*.memmap") if p.name not in listed)
        if stray:
            raise UserError(f"memmap folder {root}: {', '.join(stray)} in {folder} not listed in {meta_path}; "
                            "they would be dropped. Write the folder again.")

    check(root)


def save_demonstrations(trajectories: Trajectories, path: str | os.PathLike) -> Path:
    """Save a demonstration set; see :meth:`Trajectories.save`."""
    return trajectories.save(path)


def load_demonstrations(path: str | os.PathLike) -> Trajectories:
    """Load a demonstration set; see :meth:`Trajectories.load`."""
    return Trajectories.load(path)
