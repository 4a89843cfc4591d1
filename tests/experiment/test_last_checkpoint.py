"""last.ckpt is written at every epoch end, whether or not the validation loss improved:
a killed run resumes from its last epoch, not from its best one."""

from __future__ import annotations

import torch
from conftest import compose

from cdr.experiment.run import run


def test_last_ckpt_is_the_last_epoch_after_epochs_without_improvement(tmp_path, test_cache):
    # monitoring the epoch number with mode=min: epoch 0 stays the best, no later epoch
    # improves on it, as when the validation loss stops falling
    cfg = compose("train", [
        "experiment=demo", "data=synthetic_tiny", "sampling.majority_size=20",
        "trainer.max_epochs=3", "trainer.enable_progress_bar=false", "logger=none", "threads=1",
        "test=false", "callbacks.model_checkpoint.monitor=epoch",
        "callbacks.model_checkpoint.mode=min"], tmp_path, test_cache)
    run(cfg)
    folder = tmp_path / "run" / "checkpoints"
    assert sorted(p.name for p in folder.iterdir()) == ["best.ckpt", "last.ckpt"]
    epoch = {name: torch.load(folder / name, map_location="cpu", weights_only=False)["epoch"]
             for name in ("best.ckpt", "last.ckpt")}
    assert epoch == {"best.ckpt": 0, "last.ckpt": 2}
