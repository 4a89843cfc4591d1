"""Checkpoints written atomically (cdr/training/checkpoints.py)."""

from __future__ import annotations

import shutil

import pytest
import torch

from cdr.errors import MachineError
from cdr.training.checkpoints import AtomicCheckpointIO


def test_a_full_disk_keeps_the_previous_checkpoint_whole(tmp_path, monkeypatch):
    last = tmp_path / "checkpoints" / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"epoch": 3, "state_dict": {"w": torch.ones(8)}}, last)
    before = last.read_bytes()
    real_save = torch.save

    def cut_short(obj, f, *args, **kwargs):  # as torch's zip writer meets a full disk
        real_save(obj, f, *args, **kwargs)
        with open(f, "r+b") as handle:
            handle.truncate(100)
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos")

    monkeypatch.setattr(torch, "save", cut_short)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(1, 1, 0))
    with pytest.raises(MachineError, match=f"^{last}: no space left on the device"):
        io.save_checkpoint({"epoch": 4, "state_dict": {"w": torch.zeros(8)}}, last)
    assert last.read_bytes() == before
    assert [p.name for p in last.parent.iterdir()] == ["last.ckpt"]


def test_any_other_write_failure_is_raised_as_it_is(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("something else")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(RuntimeError, match="something else"):
        AtomicCheckpointIO().save_checkpoint({}, tmp_path / "a.ckpt")
    assert list(tmp_path.iterdir()) == []
