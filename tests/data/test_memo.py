"""A sweep's jobs run one after another in one process: what a job hashed, checked or read is
not hashed, checked or read again by the next while its files are unchanged, and a file
changed between two jobs is noticed by the second (its size, times or inode differ: an edit
that keeps the size and puts the modification time back still moves the status-change
time)."""

from __future__ import annotations

import logging
import os
import shutil

import pytest
from test_reliability import IDS, link_frames, path_of, spec_for, warning_lines

import cdr.data.memo as memo
import cdr.data.prepare as prep
import cdr.io
from cdr.data.crops import CropSpec
from cdr.data.prepare import prepare


@pytest.fixture(autouse=True)
def at_once(monkeypatch):
    """Values of files written a moment ago are kept too (the tests write their files just
    before the first job); CHUNK_FRAMES as the other data tests have it."""
    monkeypatch.setattr(memo, "SETTLED_NS", 0)
    monkeypatch.setattr(prep, "CHUNK_FRAMES", 2)


@pytest.fixture
def hashed(monkeypatch) -> list:
    """The files hashed (cdr.io.file_hash) from now on."""
    calls = []
    real = cdr.io.file_hash

    def counting(path, length=16):
        calls.append(os.path.basename(path))
        return real(path, length)

    monkeypatch.setattr(cdr.io, "file_hash", counting)
    return calls


def edit_in_place(path, old: bytes, new: bytes) -> None:
    """Rewrite the file with `old` replaced by `new` (same length), its modification time put
    back: what a stat call sees of it is its size and that time."""
    st = path.stat()
    data = path.read_bytes()
    assert len(old) == len(new) and old in data
    with open(path, "r+b") as f:
        f.write(data.replace(old, new, 1))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_size == st.st_size and path.stat().st_mtime_ns == st.st_mtime_ns


def a_copy(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:4])
    label = path_of(root, "label_2", "000002")
    shutil.copy(label.resolve(), label.with_suffix(".copy"))
    label.unlink()
    label.with_suffix(".copy").rename(label)  # a file of its own, to edit in place
    return root, label


def test_a_second_job_reads_nothing_again_and_notices_a_changed_input(kitti_object_root,
                                                                      tmp_path, hashed):
    root, label = a_copy(kitti_object_root, tmp_path)
    spec = spec_for(root, tmp_path / "cache")
    first = prepare(spec, CropSpec())
    assert first.built
    prepare(spec, CropSpec())  # the folders it built, checked once
    hashed.clear()
    again = prepare(spec, CropSpec())
    assert not again.built and again.table_dir == first.table_dir and hashed == []
    edit_in_place(label, b"Car", b"Van")
    changed = prepare(spec, CropSpec())
    assert changed.table_dir != first.table_dir and changed.frames_processed == ["000002"]
    assert hashed[0] == "000002.txt"  # the changed label alone of the inputs
    table = changed.load_table()
    assert "Van" in set(table["label_type"][table["frame_key"] == "000002"])


def test_a_table_damaged_between_two_jobs_is_rebuilt(kitti_object_root, tmp_path, caplog):
    root, _ = a_copy(kitti_object_root, tmp_path)
    spec = spec_for(root, tmp_path / "cache")
    first = prepare(spec, CropSpec())
    before = first.table_path.read_bytes()
    assert len(prepare(spec, CropSpec()).load_table()) == first.summary["objects"]["total"]
    edit_in_place(first.table_path, b"Car", b"Van")
    with caplog.at_level(logging.WARNING):
        third = prepare(spec, CropSpec())
    assert warning_lines(caplog) == [f"{first.table_dir}: objects.csv: content differs from "
                                     "the recorded hash; the object table is built again"]
    assert third.built and third.table_path.read_bytes() == before
    assert list(third.load_table()["label_type"]) == list(first.load_table()["label_type"])


def test_a_value_is_kept_while_its_file_is_unchanged(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("one")
    kept = memo.FileMemo()
    read = lambda: path.read_text()  # noqa: E731
    assert kept.get("a", [path], read) == "one"
    path.with_name("b.txt").write_text("two")
    assert kept.get("a", [path], lambda: "not read") == "one"
    edit_in_place(path, b"one", b"two")
    assert kept.get("a", [path], read) == "two"
    path.unlink()
    assert kept.get("a", [path], lambda: None) is None


def test_a_file_changed_just_now_is_not_kept(tmp_path, monkeypatch):
    """Within the file system's clock tick a second change could leave every time as it was:
    a value of files changed less than SETTLED_NS before is computed again next time."""
    monkeypatch.setattr(memo, "SETTLED_NS", 60 * 10**9)
    path = tmp_path / "a.txt"
    path.write_text("one")
    kept = memo.FileMemo()
    assert kept.get("a", [path], lambda: 1) == 1
    assert kept.get("a", [path], lambda: 2) == 2
