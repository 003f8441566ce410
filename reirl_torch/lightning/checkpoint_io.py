"""Checkpoint I/O and trust of the Lightning adapters: the keys a ``REIRLModule`` checkpoint adds, the loader's
trusted modules, and :class:`AtomicCheckpointIO` (atomic writes, CRC-checked ``weights_only`` reads).

The loader itself, :func:`reirl_torch.lightning.load_reirl_checkpoint`, sits with the class it rebuilds
(:mod:`reirl_torch.lightning.module`); the byte-level reading and writing is :mod:`reirl_torch.checkpoints`.

Example:
    >>> CLASS_PATHS_KEY
    'reirl_class_paths'
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from reirl_torch import validation

if TYPE_CHECKING:
    from reirl_torch.lightning.module import REIRLModule

__all__ = ["AtomicCheckpointIO", "CLASS_PATHS_KEY", "SELECTION_KEY", "DIAGNOSTICS_KEY", "loader_trusted_modules", "TRUSTED_ENV_VAR"]

CLASS_PATHS_KEY = "reirl_class_paths"
SELECTION_KEY = "reirl_selection"
DIAGNOSTICS_KEY = "reirl_fit_diagnostics"


def _restore_selection(module: REIRLModule, checkpoint: dict[str, Any]) -> None:
    table = checkpoint.get(SELECTION_KEY)
    if table is None:
        return
    if not isinstance(table, dict) or not isinstance(table.get("choice"), dict) or "l2" not in table["choice"]:
        raise ValueError(f"checkpoint: {SELECTION_KEY!r} must be the selection table of regularization='auto' "
                         "(a dict with a 'choice' holding 'l2'); the file is damaged: refit.")
    module.selection = table
    module.loss.l2 = validation.check_l2(table["choice"]["l2"], "selection l2")


from reirl_torch.trust import TRUSTED_ENV_VAR  # noqa: E402  (one spelling: reirl_torch.trust)


def loader_trusted_modules(trusted_modules: list[str] | None = None) -> list[str]:
    """``reirl_torch`` + ``trusted_modules`` + ``--trust`` of the running command + ``REIRL_TRUSTED_MODULES``
    (:func:`reirl_torch.trust.trusted_modules`)."""
    from reirl_torch.trust import trusted_modules as _trusted

    return list(_trusted(trusted_modules))


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning ``CheckpointIO`` writing through :func:`reirl_torch.checkpoints.atomic_save` (temp file in
    the checkpoint's own directory + fsync + ``os.replace``) and reading through
    :func:`reirl_torch.checkpoints.read_checkpoint` (local only, CRC-checked, ``weights_only=True``).

    :class:`REIRLModule` installs it on its trainer's strategy in ``setup`` when the strategy uses
    Lightning's default writer.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        from reirl_torch.checkpoints import atomic_save

        atomic_save(checkpoint, path)

    def load_checkpoint(self, path: Any, map_location: Any | None = None, weights_only: bool | None = None) -> dict[str, Any]:
        from reirl_torch.checkpoints import read_checkpoint

        return read_checkpoint(path, map_location=map_location or "cpu")


