"""The generated data set checks its frames against its manifest whenever it is used: a
damaged frame is made again (the same bytes: frames are seeded by their index), with one line
saying which file and why, never used; a data set made before manifests had them gets its
manifest without being made again."""

from __future__ import annotations

import hashlib
import json
import logging

from synthetic_helpers import preset_params

import cdr.data.memo
import cdr.synthetic.dataset as dataset
from cdr.synthetic import ensure_dataset


def hashes(root) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((root / "training").rglob("*")) if p.is_file()}


def warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_damaged_frame_is_made_again(tmp_path, caplog):
    root = tmp_path / "s"
    ensure_dataset(root, preset_params(frames=3), num_workers=0)
    before = hashes(root)
    manifest = json.loads((root / "manifest.json").read_text())["files"]
    assert set(before) <= set(manifest) and "ImageSets/test.txt" in manifest
    image = root / "training" / "image_2" / "000001.png"
    image.write_bytes(image.read_bytes()[:1000])  # cut: a copy that stopped short
    label = root / "training" / "label_2" / "000002.txt"
    label.write_text(label.read_text().replace("Car", "Van", 1))  # edited in place
    with caplog.at_level(logging.WARNING):
        ensure_dataset(root, preset_params(frames=3), num_workers=0)
    size = manifest["training/image_2/000001.png"]["bytes"]
    assert warnings(caplog) == [
        f"synthetic data {root}: training/image_2/000001.png: 1000 bytes, {size} recorded; "
        "frame 000001 is made again",
        f"synthetic data {root}: training/label_2/000002.txt: content differs from the "
        "recorded hash; frame 000002 is made again"]
    assert hashes(root) == before
    caplog.clear()
    with caplog.at_level(logging.INFO):
        ensure_dataset(root, preset_params(frames=3), num_workers=0)
    assert "is complete (3 frames)" in caplog.text and not warnings(caplog)


def test_a_data_set_made_before_manifests_is_recorded_not_made_again(tmp_path, capfd):
    root = tmp_path / "s"
    ensure_dataset(root, preset_params(frames=2), num_workers=0)
    before = hashes(root)
    recorded = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").unlink()
    mtimes = {p: p.stat().st_mtime_ns for p in (root / "training").rglob("*") if p.is_file()}
    capfd.readouterr()
    ensure_dataset(root, preset_params(frames=2), num_workers=0)
    assert "recording 2 complete frames in manifest.json" in capfd.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # no frame written again
    assert hashes(root) == before
    again = json.loads((root / "manifest.json").read_text())["files"]
    assert {n: r["sha256"] for n, r in again.items() if n.startswith("training/")} == {
        n: r["sha256"] for n, r in recorded["files"].items() if n.startswith("training/")}


def test_a_frame_damaged_between_two_jobs_of_one_process_is_made_again(tmp_path, caplog,
                                                                       monkeypatch):
    """The manifest is read once per process while it is unchanged; the frames are checked at
    every use, so a sweep's later job finds a frame damaged after the first."""
    monkeypatch.setattr(cdr.data.memo, "SETTLED_NS", 0)  # files of a moment ago kept too
    root = tmp_path / "s"
    ensure_dataset(root, preset_params(frames=2), num_workers=0)
    before = hashes(root)
    reads = []
    real = dataset.read_manifest
    monkeypatch.setattr(dataset, "read_manifest", lambda *a: reads.append(a) or real(*a))
    ensure_dataset(root, preset_params(frames=2), num_workers=0)
    ensure_dataset(root, preset_params(frames=2), num_workers=0)
    assert len(reads) == 1
    scan = root / "training" / "velodyne" / "000001.bin"
    size = scan.stat().st_size
    scan.write_bytes(scan.read_bytes()[:160])
    with caplog.at_level(logging.WARNING):
        ensure_dataset(root, preset_params(frames=2), num_workers=0)
    assert warnings(caplog) == [f"synthetic data {root}: training/velodyne/000001.bin: 160 "
                                f"bytes, {size} recorded; frame 000001 is made again"]
    assert hashes(root) == before
    caplog.clear()
    with caplog.at_level(logging.INFO):
        ensure_dataset(root, preset_params(frames=2), num_workers=0)
    assert "is complete (2 frames)" in caplog.text and len(reads) == 2  # the new manifest
