"""Reading a ``REIRLModule`` checkpoint safely: nothing in the file is executed or imported before it is
checked (local files only, CRC-checked, ``weights_only=True``, class paths against the loader's trusted
modules, hyperparameters by the constructors' rules, theta and epsilon finite and of their shapes).

:func:`reirl_torch.lightning.load_reirl_checkpoint` and ``REIRLModule.load_from_checkpoint`` call
:func:`read_reirl_checkpoint` with the module class.

Example:
    >>> from pathlib import Path
    >>> import reirl_torch
    >>> from reirl_torch.lightning import REIRLModule
    >>> shipped = Path(reirl_torch.__file__).parent.parent / "checkpoints" / "racetrack.ckpt"
    >>> read_reirl_checkpoint(REIRLModule, shipped).theta.shape
    torch.Size([3])
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import torch

from reirl_torch import validation
from reirl_torch.features.factory import check_trusted, feature_class_paths
from reirl_torch.lightning.checkpoint_io import CLASS_PATHS_KEY, DIAGNOSTICS_KEY, _restore_selection, loader_trusted_modules
from reirl_torch.objectives.diagnostics import FitDiagnostics

__all__ = ["read_reirl_checkpoint"]

M = TypeVar("M")


def read_reirl_checkpoint(
    cls: type[M], path: str | Path, map_location: Any = "cpu", trusted_modules: list[str] | None = None, **overrides: Any
) -> M:
    """Load a checkpoint of module class ``cls`` (``REIRLModule``) safely; nothing in it is executed or imported
    before it is checked.

    Order: refuse URLs (only local files), check every zip record's CRC-32 (corrupt/truncated files),
    ``torch.load(weights_only=True)``, check the class paths it needs (recorded ones and those of its feature
    spec) against :func:`loader_trusted_modules` (the loader's list, never one saved in the file), check the
    hyperparameters by the constructors' rules (:func:`reirl_torch.validation.check_hparams`, class paths
    without importing), check theta/epsilon (finite, shape), then build the module.

    Raises:
        ValueError: naming the file and what is wrong with it (for an untrusted module: how to trust it).
    """
    from reirl_torch.checkpoints import read_checkpoint

    ckpt = read_checkpoint(path, map_location=map_location)
    where = f"checkpoint {path}: "
    if "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise ValueError(f"{where}not a Lightning checkpoint (no 'state_dict'/'hyper_parameters').")
    state = ckpt["state_dict"]
    if not isinstance(state, dict) or not isinstance(state.get("loss.theta"), torch.Tensor):
        raise ValueError(f"{where}not a {cls.__name__} checkpoint (no 'loss.theta' tensor in its state_dict).")
    raw = ckpt["hyper_parameters"]
    if not isinstance(raw, dict):
        raise ValueError(f"{where}hyper_parameters must be a dict, got {type(raw).__name__}.")
    hp = {k: v for k, v in raw.items() if not (isinstance(k, str) and k.startswith("_"))}
    hp.update(overrides)
    trusted = loader_trusted_modules(trusted_modules)
    recorded = ckpt.get(CLASS_PATHS_KEY) or []
    if not isinstance(recorded, list):
        raise ValueError(f"{where}{CLASS_PATHS_KEY!r} must be a list of class paths, got {type(recorded).__name__}.")
    check_trusted([*recorded, *feature_class_paths(hp.get("features"))], trusted, where=f"checkpoint {path}")
    hp["trusted_modules"] = trusted  # the loader's list, never the file's
    hp = validation.check_hparams(hp, cls.__init__, where=where, trusted=tuple(trusted))
    theta = state["loss.theta"]
    # the package's |theta| limit, not the file's (a file's max_theta_norm: null or 1e30 does not raise it); a
    # caller's own max_theta_norm= does
    limit = overrides.get("max_theta_norm", validation.MAX_THETA_NORM)
    validation.check_loaded_state(state, f"checkpoint {path}", max_theta_norm=limit)
    eps = state.get("loss.epsilon")
    if isinstance(eps, torch.Tensor):
        if eps.ndim == 0:  # files written before epsilon was stored as [k]
            state = {**state, "loss.epsilon": eps.expand(theta.shape).clone()}
        try:
            validation.check_epsilon(state["loss.epsilon"], "epsilon (loss.epsilon)", k=theta.shape[0])
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}{e}") from None
    try:
        module = cls(**hp)
        module.load_state_dict(state)
    except (TypeError, RuntimeError, ValueError, KeyError) as e:
        raise ValueError(f"{where}does not match {cls.__name__}({hp}): {e}") from None
    try:
        _restore_selection(module, ckpt)
    except ValueError as e:
        raise ValueError(f"{where}{e}") from None
    diag = ckpt.get(DIAGNOSTICS_KEY)
    if isinstance(diag, dict):
        fields = {k: diag[k] for k in FitDiagnostics.__dataclass_fields__ if k in diag}
        required = [k for k, f in FitDiagnostics.__dataclass_fields__.items() if f.default is dataclasses.MISSING]
        if all(k in fields for k in required):  # a checkpoint written before a field was added keeps its default
            module.fit_diagnostics = FitDiagnostics(**fields)
    module.eval()
    return module
