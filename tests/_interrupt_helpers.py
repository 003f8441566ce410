"""A Lightning callback that signals its own process at the end of one epoch (tests of interrupted fits)."""

from __future__ import annotations

import os

import lightning.pytorch as L


class SignalAt(L.Callback):
    """Send ``signum`` to this process in ``on_train_epoch_end`` of epoch ``epoch`` (0-based)."""

    def __init__(self, epoch: int = 1, signum: int = 15) -> None:
        self.epoch, self.signum = epoch, signum

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == self.epoch:
            os.kill(os.getpid(), self.signum)


class RecordCheckpoint(L.Callback):
    """Append, at the start of every epoch, the processed-epoch count of the run's last.ckpt (or 'missing')."""

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        import torch
        from pathlib import Path

        folder = Path(trainer.default_root_dir)
        ckpt = folder / "last.ckpt"
        seen = "missing"
        if ckpt.is_file():
            seen = str(torch.load(ckpt, weights_only=True)["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])
        with open(folder / "seen.txt", "a") as f:
            f.write(seen + "\n")
