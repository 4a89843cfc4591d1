"""Checkpoint files written atomically (reading them back: cdr.models.checkpoint)."""

from __future__ import annotations

import errno
import os
import shutil

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from cdr.io import atomic_path


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, but through a temporary file beside the target and a
    rename: a full disk or a killed process leaves the previous checkpoint (say last.ckpt,
    what `resume=` continues from) whole, never a truncated one under its name."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        with atomic_path(path) as tmp:
            try:
                torch.save(checkpoint, tmp)
            except RuntimeError:
                # torch's zip writer reports a full disk without an errno ("file write
                # failed", "unexpected pos"): tell it by the space left beside the file
                if shutil.disk_usage(tmp.parent).free > 1 << 26:
                    raise
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
