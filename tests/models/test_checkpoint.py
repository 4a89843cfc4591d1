"""A run folder resolved to the checkpoint its metrics.json was computed from
(cdr/models/checkpoint.py)."""

from __future__ import annotations

import json

import pytest
import torch

from cdr.errors import DataError
from cdr.models.checkpoint import checkpoint_record, resolve_checkpoint


def run_folder(tmp_path, tested: str | None):
    folder = tmp_path / "run"
    (folder / "checkpoints").mkdir(parents=True)
    for name in ("best.ckpt", "best-v1.ckpt", "last.ckpt"):
        torch.save({"name": name}, folder / "checkpoints" / name)
    if tested:
        record = checkpoint_record(folder / "checkpoints" / tested)
        (folder / "metrics.json").write_text(json.dumps({"run": record}))
    return folder


def test_a_run_folder_resolves_to_the_checkpoint_its_metrics_come_from(tmp_path, caplog):
    folder = run_folder(tmp_path, "best-v1.ckpt")
    with caplog.at_level("INFO"):
        assert resolve_checkpoint(folder) == folder / "checkpoints" / "best-v1.ckpt"
    assert "the one its metrics.json was computed from" in caplog.text


def test_a_moved_run_folder_finds_its_checkpoint_by_name(tmp_path):
    folder = run_folder(tmp_path, "best-v1.ckpt")
    moved = tmp_path / "moved"
    folder.rename(moved)
    assert resolve_checkpoint(moved) == moved / "checkpoints" / "best-v1.ckpt"


def test_a_changed_checkpoint_is_said(tmp_path, caplog):
    folder = run_folder(tmp_path, "best.ckpt")
    torch.save({"name": "trained again"}, folder / "checkpoints" / "best.ckpt")
    with caplog.at_level("WARNING"):
        resolve_checkpoint(folder)
    assert "best.ckpt changed after" in caplog.text


def test_without_metrics_best_then_last(tmp_path):
    folder = run_folder(tmp_path, None)
    assert resolve_checkpoint(folder) == folder / "checkpoints" / "best.ckpt"
    (folder / "checkpoints" / "best.ckpt").unlink()
    assert resolve_checkpoint(folder) == folder / "checkpoints" / "last.ckpt"


def test_a_recorded_checkpoint_that_is_gone(tmp_path):
    folder = run_folder(tmp_path, "best-v1.ckpt")
    (folder / "checkpoints" / "best-v1.ckpt").unlink()
    with pytest.raises(DataError, match="metrics.json: names .*best-v1.ckpt, which is missing"):
        resolve_checkpoint(folder)
