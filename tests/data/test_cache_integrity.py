"""Caches that verify what they read: every artefact of a prepared data set (object table,
summary, crop arrays), of the fast path (feature store), of near-miss balancing (scores) and
of the simulator (frames) is checked against its manifest when it is opened; a damaged or
missing piece is rebuilt with one line saying which and why, never used. And one frame, one
file: two images for one frame id leave the frame out with a problem line naming both.

On copies of the shared KITTI frames in tmp_path (links; a damaged file replaces its link)."""

from __future__ import annotations

import logging
import os
import shutil

import numpy as np
import pytest
import torch
from test_reliability import IDS, link_frames, spec_for, warning_lines

import cdr.data.prepare as prep
from cdr.data.crops import CropSpec
from cdr.data.prepare import prepare
from cdr.data.table import read_table
from cdr.errors import DataError
from cdr.io import manifest_problem, write_manifest


@pytest.fixture(autouse=True)
def two_frames_a_chunk(monkeypatch):
    monkeypatch.setattr(prep, "CHUNK_FRAMES", 2)


@pytest.fixture
def prepared(kitti_object_root, tmp_path):
    """A prepared copy of four frames and the bytes of its table and crops."""
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:4])
    spec = spec_for(root, tmp_path / "cache")
    first = prepare(spec, CropSpec())
    files = [first.table_path, first.table_dir / "summary.json", first.crops_path("pool")]
    return spec, first, {f.name: f.read_bytes() for f in files}


def again(spec, caplog):
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        return prepare(spec, CropSpec()), warning_lines(caplog)


def assert_rebuilt_as_before(second, first, before: dict) -> None:
    assert second.table_dir == first.table_dir and second.crops_dir == first.crops_dir
    for path in (second.table_path, second.table_dir / "summary.json",
                 second.crops_path("pool")):
        assert path.read_bytes() == before[path.name], path.name
    assert len(second.load_table()) == second.summary["objects"]["total"]
    assert manifest_problem(second.table_dir) is None
    assert manifest_problem(second.crops_dir) is None


def test_a_table_cut_at_a_line_end_is_rebuilt(prepared, caplog):
    # reused as it was, training and test would see a part of the objects (silently)
    spec, first, before = prepared
    lines = first.table_path.read_text().splitlines(keepends=True)
    first.table_path.write_text("".join(lines[:len(lines) // 2]))
    second, warnings = again(spec, caplog)
    assert any(w.startswith(f"{first.table_dir}: objects.csv: ") and "recorded" in w
               and w.endswith("the object table is built again") for w in warnings), warnings
    assert_rebuilt_as_before(second, first, before)


def test_a_table_cut_mid_line_and_a_deleted_summary_are_rebuilt(prepared, caplog):
    spec, first, before = prepared
    data = first.table_path.read_bytes()
    first.table_path.write_bytes(data[:len(data) // 2 + 7])
    (first.table_dir / "summary.json").unlink()
    second, warnings = again(spec, caplog)
    assert len(warnings) == 1 and "objects.csv: " in warnings[0], warnings
    assert_rebuilt_as_before(second, first, before)


@pytest.mark.parametrize("damage", ["truncated", "same_size"])
def test_damaged_crops_are_rebuilt(damage, prepared, caplog):
    spec, first, before = prepared
    path = first.crops_path("pool")
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[:len(data) // 3]
    else:  # one pixel flipped: same size, new modification time
        data[-1] ^= 0xFF
    path.unlink()
    path.write_bytes(bytes(data))
    second, warnings = again(spec, caplog)
    why = "recorded" if damage == "truncated" else "content differs from the recorded hash"
    assert warnings == [f"{first.crops_dir}: crops_pool.npy: "
                        f"{warnings[0].split('crops_pool.npy: ')[1]}"] and why in warnings[0]
    assert warnings[0].endswith("the crops are built again")
    assert_rebuilt_as_before(second, first, before)


def test_a_cache_made_before_manifests(prepared, caplog):
    """No manifests (an older version's cache): the crops are checked by structure and
    kept (their manifest written now); the table is rebuilt from the saved frame results."""
    spec, first, before = prepared
    (first.table_dir / "manifest.json").unlink()
    (first.crops_dir / "manifest.json").unlink()
    second, warnings = again(spec, caplog)
    assert len(warnings) == 1 and "manifest.json is missing" in warnings[0]
    assert second.frames_processed == []  # the saved frame results, no frame read again
    assert_rebuilt_as_before(second, first, before)
    third, warnings = again(spec, caplog)
    assert not third.built and warnings == []


def test_a_table_row_that_is_cut_is_a_data_error(tmp_path, prepared):
    _, first, _ = prepared
    copy = tmp_path / "objects.csv"
    copy.write_text(first.table_path.read_text().rstrip("\n").rsplit(",", 3)[0] + "\n")
    with pytest.raises(DataError, match=r"objects.csv: line \d+ has \d+ of the 25 columns"):
        read_table(copy)


def test_two_images_for_one_frame(kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:4])
    images = root / "training" / "image_2"
    shutil.copy(images / "000003.png", images / "000003.jpg")
    spec = spec_for(root, tmp_path / "cache")
    with caplog.at_level(logging.WARNING):
        result = prepare(spec, CropSpec())
    line = f"{images}: frame 000003 has 2 images, 000003.jpg and 000003.png; left out"
    assert [w for w in warning_lines(caplog) if "000003" in w] == [f"{line} (keep one of them)"]
    assert result.summary["frames"] == {**result.summary["frames"], "listed": 4, "prepared": 3,
                                        "left_out": {"two_images": 1}}
    table = result.load_table()
    assert "000003" not in set(table["frame_key"]) and len(set(table["object_id"])) == len(table)
    with pytest.raises(DataError, match="frame 000003 has 2 images"):
        prepare(spec_for(root, tmp_path / "strict", strict=True), CropSpec())
    # one of them removed: a change, the frame comes back
    (images / "000003.jpg").unlink()
    assert "000003" in set(prepare(spec, CropSpec()).load_table()["frame_key"])


def test_a_damaged_feature_store_is_rebuilt(prepared, caplog):
    from cdr.training.features import feature_store

    spec, first, _ = prepared

    class Net(torch.nn.Module):
        """The fast path's view of a network: a backbone and an embedding."""

        def __init__(self):
            super().__init__()
            self.backbone = torch.nn.Linear(1, 1)
            self.backbone.freeze, self.backbone.train_mode = True, "eval"
            self.backbone.weights_hash, self.backbone.key_settings = "w", dict
            self.normalize, self.channels_last = "imagenet", False

        def embed(self, crops):
            return crops.float().mean(dim=(2, 3))

    net = Net()
    store = feature_store(first, net, views=2, augment=True, progress=False)
    eval_path = store.path / "eval.npy"
    expected = np.load(eval_path)
    eval_path.write_bytes(eval_path.read_bytes()[:100])
    with caplog.at_level(logging.WARNING):
        again_store = feature_store(first, net, views=2, augment=True, progress=False)
    assert again_store.built and np.array_equal(again_store.eval.numpy(), expected)
    assert warning_lines(caplog) == [f"{store.path}: eval.npy: 100 bytes, "
                                     f"{expected.nbytes + 128} recorded; the feature store is "
                                     "built again"]
    assert not feature_store(first, net, views=2, augment=True, progress=False).built


def test_damaged_near_miss_scores_are_computed_again(tmp_path, caplog):
    from cdr.method.near_miss import NearMissScorer

    rng = np.random.default_rng(0)
    crops = rng.integers(0, 255, (12, 3, 16, 16), dtype=np.uint8)
    scorer = NearMissScorer(crops, "clean", kn=2, cache_dir=tmp_path, progress=False)
    cars, minority = np.arange(8), np.arange(8, 12)
    scores = scorer.table(cars, minority)
    path = scorer.cache_path(crops[cars], crops[minority])
    assert manifest_problem(tmp_path, f"{path.name}.manifest.json") is None
    np.save(path, np.zeros_like(scores))  # same size, other numbers
    with caplog.at_level(logging.WARNING):
        again_scores = scorer.table(cars, minority)
    assert np.array_equal(again_scores, scores)
    assert warning_lines(caplog) == [f"{path}: {path.name}: content differs from the recorded "
                                     "hash; the near-miss scores are computed again"]


def test_a_manifest_names_what_differs(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    (tmp_path / "b.bin").write_bytes(b"x" * 10)
    write_manifest(tmp_path, ["a.json", "b.bin"])
    assert manifest_problem(tmp_path) is None
    (tmp_path / "b.bin").write_bytes(b"y" * 10)
    assert manifest_problem(tmp_path) == "b.bin: content differs from the recorded hash"
    (tmp_path / "b.bin").write_bytes(b"y")
    assert manifest_problem(tmp_path) == "b.bin: 1 bytes, 10 recorded"
    os.remove(tmp_path / "a.json")
    assert manifest_problem(tmp_path) == "a.json: missing"
    (tmp_path / "manifest.json").write_text("{not json")
    assert manifest_problem(tmp_path) == "manifest.json is unreadable (JSONDecodeError)"


def test_a_large_file_is_hashed_when_its_time_changed(tmp_path, monkeypatch):
    """Above HASH_ALWAYS_BYTES a stat call decides: the recorded hash stands while size and
    modification time do, and is checked again as soon as the time differs."""
    import cdr.io

    monkeypatch.setattr(cdr.io, "HASH_ALWAYS_BYTES", 4)
    path = tmp_path / "big.npy"
    path.write_bytes(b"x" * 10)
    write_manifest(tmp_path, ["big.npy"])
    st = path.stat()
    path.write_bytes(b"y" * 10)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # the time put back: trusted
    assert manifest_problem(tmp_path) is None
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    assert manifest_problem(tmp_path) == "big.npy: content differs from the recorded hash"
