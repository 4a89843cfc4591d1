"""Data you can trust: caches notice changed input files (and rebuild only those frames),
`strict` means it on a reused table, and every bad value becomes a problem line naming the
file and the value. All on damaged copies of the shared KITTI frames, made in tmp_path (the
shared files are linked, never modified: a damaged file replaces its link)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from conftest import link_raw_drive

import cdr.data.prepare as prep
from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_velodyne
from cdr.errors import DataError
from cdr.training.features import store_key

ROOT = Path(__file__).resolve().parents[2]
PARTS = ("image_2", "velodyne", "calib", "label_2")
SUFFIX = {"image_2": ".png", "velodyne": ".bin", "calib": ".txt", "label_2": ".txt"}
#: frames 000000..000005: with two frames a chunk, chunks [0, 1], [2, 3], [4, 5]
IDS = [f"{i:06d}" for i in range(6)]


@pytest.fixture(autouse=True)
def two_frames_a_chunk(monkeypatch):
    monkeypatch.setattr(prep, "CHUNK_FRAMES", 2)


def link_frames(src_root: Path, dst_root: Path, ids) -> Path:
    for part in PARTS:
        (dst_root / "training" / part).mkdir(parents=True, exist_ok=True)
        for frame_id in ids:
            link(src_root, dst_root, part, frame_id)
    return dst_root


def link(src_root: Path, dst_root: Path, part: str, frame_id: str) -> None:
    """(Re)place one file of the copy by a link to the shared original: the repair."""
    dst = dst_root / "training" / part / f"{frame_id}{SUFFIX[part]}"
    dst.unlink(missing_ok=True)
    dst.symlink_to(src_root / "training" / part / f"{frame_id}{SUFFIX[part]}")


def path_of(root: Path, part: str, frame_id: str) -> Path:
    return root / "training" / part / f"{frame_id}{SUFFIX[part]}"


def replace_file(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


def edit_text(path: Path, edit) -> None:
    lines = path.read_text().splitlines()
    replace_file(path, ("\n".join(edit(lines)) + "\n").encode())


def spec_for(root: Path, cache: Path, **kw) -> DataSpec:
    return DataSpec(name="copy", root=str(root), cache_dir=str(cache), num_workers=0, **kw)


def outputs(prepared) -> dict[str, bytes]:
    """The table and the crops, byte for byte."""
    files = [prepared.table_path, prepared.crops_path("pool"), prepared.crops_path("test")]
    return {f.name: f.read_bytes() for f in files}


def warning_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


# ---- 1. stale caches ------------------------------------------------------------------------

def narrow_label_box(root):
    # the Car's right edge 727.31 -> 707.31
    def edit(lines):
        v = lines[0].split()
        v[6] = f"{float(v[6]) - 20:.2f}"
        return [" ".join(v)] + lines[1:]
    edit_text(path_of(root, "label_2", "000003"), edit)


def shift_calibration(root):
    # Tr_velo_to_cam's x translation moved by 0.5 m: every LIDAR pixel moves
    def edit(lines):
        out = []
        for line in lines:
            if line.startswith("Tr_velo_to_cam:"):
                v = line.split()
                v[4] = repr(float(v[4]) + 0.5)
                line = " ".join(v)
            out.append(line)
        return out
    edit_text(path_of(root, "calib", "000003"), edit)


def thin_out_velodyne(root):
    path = path_of(root, "velodyne", "000003")
    replace_file(path, read_velodyne(path)[::2].tobytes())


def mirror_image(root):
    path = path_of(root, "image_2", "000003")
    image = cv2.imread(str(path))
    path.unlink()
    cv2.imwrite(str(path), image[:, ::-1])


CHANGES = {f.__name__: f for f in (narrow_label_box, shift_calibration, thin_out_velodyne,
                                   mirror_image)}


@pytest.mark.parametrize("change", sorted(CHANGES))
def test_a_changed_file_rebuilds_its_frame_only(change, kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS)
    spec = spec_for(root, tmp_path / "cache")
    before = prepare(spec, CropSpec())
    CHANGES[change](root)
    after = prepare(spec, CropSpec())
    # today's main said "reusing object table" and kept the old rows
    fresh = prepare(spec_for(root, tmp_path / "fresh"), CropSpec())
    assert outputs(after) != outputs(before) and outputs(after) == outputs(fresh)
    assert before.frames_processed == IDS and before.chunks_written == [0, 1, 2]
    assert after.built and after.table_dir != before.table_dir
    assert after.frames_processed == ["000003"] and after.chunks_written == [1]
    # and the cheap path: nothing changed, nothing read
    again = prepare(spec, CropSpec())
    assert not again.built and again.frames_processed == [] and again.table_dir == after.table_dir


def test_added_and_removed_frames_rebuild_only_their_chunks(kitti_object_root, tmp_path):
    ids = [i for i in IDS if i != "000002"]  # chunks [0, 1], [3, 4], [5]
    root = link_frames(kitti_object_root, tmp_path / "kitti", ids)
    spec = spec_for(root, tmp_path / "cache")
    prepare(spec, CropSpec())
    link_frames(kitti_object_root, root, ["000002"])  # now [0, 1], [2, 3], [4, 5]
    added = prepare(spec, CropSpec())
    assert added.frames_processed == ["000002"] and added.chunks_written == [1, 2]
    assert "000002" in set(added.load_table()["frame"])
    for part in PARTS:
        path_of(root, part, "000005").unlink()
    removed = prepare(spec, CropSpec())  # [0, 1], [2, 3], [4]
    assert removed.frames_processed == [] and removed.chunks_written == [2]
    assert outputs(removed) == outputs(prepare(spec_for(root, tmp_path / "fresh"), CropSpec()))


def test_a_touched_file_is_read_again(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:2])
    spec = spec_for(root, tmp_path / "cache")
    before = prepare(spec, CropSpec())
    velodyne = path_of(root, "velodyne", "000001")
    velodyne.unlink()
    velodyne.write_bytes(path_of(kitti_object_root, "velodyne", "000001").read_bytes())
    os.utime(velodyne, ns=(10**18, 10**18))  # same bytes, another modification time
    after = prepare(spec, CropSpec())
    assert after.frames_processed == ["000001"] and outputs(after) == outputs(before)


def test_detection_file_added_later_is_read(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:2])
    det = tmp_path / "yolo"
    det.mkdir()
    (det / "000000.txt").write_text("2 0.5 0.6 0.05 0.1 0.9\n")
    spec = spec_for(root, tmp_path / "cache", boxes="detections", detections=str(det))
    first = prepare(spec, CropSpec())
    assert first.summary["dropped_objects"] == {"frame_without_detections": 1}
    (det / "000001.txt").write_text("2 0.336 0.51 0.029 0.058 0.93\n")
    second = prepare(spec, CropSpec())
    assert second.frames_processed == ["000001"]
    assert list(second.load_table()["frame"]) == ["000000", "000001"]


def test_crop_cache_and_feature_store_follow_a_rebuilt_table(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:2])
    spec = spec_for(root, tmp_path / "cache")
    net = SimpleNamespace(backbone=SimpleNamespace(weights_hash="w", train_mode="eval",
                                                   key_settings=dict),
                          normalize="imagenet", channels_last=False)
    before = prepare(spec, CropSpec())
    mirror_image_of = path_of(root, "image_2", "000001")
    image = cv2.imread(str(mirror_image_of))
    mirror_image_of.unlink()
    cv2.imwrite(str(mirror_image_of), image[:, ::-1])
    after = prepare(spec, CropSpec())
    # the table rows do not depend on the pixels (label boxes, LIDAR): the crops do
    assert after.table_path.read_bytes() == before.table_path.read_bytes()
    assert after.load_crops("pool").tobytes() != before.load_crops("pool").tobytes()
    assert after.crops_dir != before.crops_dir
    assert store_key(after, net, 1, True, 0) != store_key(before, net, 1, True, 0)


def test_raw_day_calibration_and_disparity_changes_are_seen(kitti_raw_root, tmp_path):
    """The raw layout's shared calibration (read once per process and day) is read again
    when it changes; a changed Monodepth2 file re-reads its frame only."""
    date, drive = kitti_raw_root.name, "2011_09_26_drive_0000_sync"
    raw, det, disp = tmp_path / "raw", tmp_path / "yolo", tmp_path / "md2"
    link_raw_drive(kitti_raw_root, raw, drive)
    frames = sorted(p.stem for p in (raw / date / drive / "image_02" / "data").iterdir())
    (det / date / drive).mkdir(parents=True)
    (disp / date / drive).mkdir(parents=True)
    for frame in frames:
        (det / date / drive / f"{frame}.txt").write_text("2 0.62 0.62 0.10 0.20 0.93\n")
        np.save(disp / date / drive / f"{frame}_disp.npy",
                np.full((1, 1, 320, 1024), 0.25, dtype=np.float32))  # 5.4 / 0.25 = 21.6 m
    spec = DataSpec(name="raw", root=str(raw), layout="kitti_raw", boxes="detections",
                    detections=str(det), disparities=str(disp),
                    cache_dir=str(tmp_path / "cache"), num_workers=0)
    clean = prepare(spec, CropSpec())
    assert clean.summary["problems"] == [] and len(clean.load_table()) == len(frames)

    calib = raw / date / "calib_cam_to_cam.txt"
    edit_text(calib, lambda lines: [ln.replace("P_rect_02: 7.215377e+02", "P_rect_02: 0")
                                    for ln in lines])
    damaged = prepare(spec, CropSpec())
    assert damaged.summary["frames"]["left_out"] == {"bad_calib": len(frames)}
    assert all(p.startswith(f"{calib}: P_rect_02 focal length fx = 0.0")
               for p in damaged.summary["problems"])

    calib.unlink()
    calib.symlink_to(kitti_raw_root / calib.name)
    repaired = prepare(spec, CropSpec())
    assert not repaired.built and repaired.table_dir == clean.table_dir

    np.save(disp / date / drive / f"{frames[1]}_disp.npy",
            np.full((1, 1, 320, 1024), 0.5, dtype=np.float32))  # 10.8 m
    changed = prepare(spec, CropSpec())
    assert changed.frames_processed == [f"{date}/{drive}/{frames[1]}"]
    t = changed.load_table()
    np.testing.assert_allclose(t["baseline"], [10.8 if f == frames[1] else 21.6
                                               for f in t["frame"]], rtol=1e-6)


# ---- 2. strict on a reused table ------------------------------------------------------------

def test_strict_fails_on_the_problems_of_a_reused_table(kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:2])
    replace_file(path_of(root, "image_2", "000001"), b"\x89PNG\r\n\x1a\n broken")
    cache = tmp_path / "cache"
    built = prepare(spec_for(root, cache), CropSpec())
    assert len(built.summary["problems"]) == 1
    with pytest.raises(DataError, match="000001.png: not a decodable image.*data.strict"):
        prepare(spec_for(root, cache, strict=True), CropSpec())
    with caplog.at_level(logging.WARNING):
        reused = prepare(spec_for(root, cache), CropSpec())
    assert not reused.built and reused.table_dir == built.table_dir
    assert any("1 problem recorded" in line for line in warning_lines(caplog))


def test_strict_cli_exits_2_on_a_reused_table(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:2])
    replace_file(path_of(root, "image_2", "000001"), b"\x89PNG\r\n\x1a\n broken")
    cache = tmp_path / "cache"
    # the table the CLI will look up: data=kitti_object's name and settings
    prepare(DataSpec(name="kitti_object", root=str(root), cache_dir=str(cache), num_workers=0),
            CropSpec())
    cmd = [sys.executable, str(ROOT / "prepare.py"), "data=kitti_object", f"data.root={root}",
           f"paths.cache_dir={cache}", f"paths.log_dir={tmp_path / 'logs'}",
           "data.strict=true", "data.num_workers=0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "000001.png" in errors[0] and "Traceback" not in proc.stderr
    assert len(list((cache / "kitti_object").glob("table-*"))) == 1  # it was reused


# ---- 3. bad values become problem lines -----------------------------------------------------

def nan_points(root):
    """Non-finite coordinates in 1000 points of 000001's scan: dropped and counted."""
    path = path_of(root, "velodyne", "000001")
    points = read_velodyne(path).copy()
    points[:500, 0] = np.nan
    points[500:1000, 2] = np.inf
    replace_file(path, points.tobytes())
    return path, "kept", "1000 of", "lidar_not_finite"


def all_nan_points(root):
    path = path_of(root, "velodyne", "000001")
    points = np.full_like(read_velodyne(path), np.nan)
    replace_file(path, points.tobytes())
    return path, "frame", "all", "corrupt_velodyne"


def empty_velodyne(root):
    path = path_of(root, "velodyne", "000001")
    replace_file(path, b"")
    return path, "frame", "empty (0 bytes)", "empty_velodyne"


def calib_value(key: str, index: int, value: str):
    def damage(root):
        path = path_of(root, "calib", "000001")

        def edit(lines):
            out = []
            for line in lines:
                if line.startswith(f"{key}:"):
                    v = line.split()
                    v[1 + index] = value
                    line = " ".join(v)
                out.append(line)
            return out
        edit_text(path, edit)
        return path, "frame", value, "bad_calib"
    damage.__name__ = f"calib_{key}_{index}_{value}"
    return damage


def image_640x480(root):
    path = path_of(root, "image_2", "000001")
    path.unlink()
    cv2.imwrite(str(path), np.full((480, 640, 3), 128, np.uint8))
    return path, "frame", "(609.6, 172.9)", "size_mismatch"


def inverted_label_box(root):
    # the Truck: 599.41 156.40 629.75 189.25 with left and right swapped
    path = path_of(root, "label_2", "000001")

    def edit(lines):
        v = lines[0].split()
        v[4], v[6] = v[6], v[4]
        return [" ".join(v)] + lines[1:]
    edit_text(path, edit)
    return path, "object", "(629.75, 156.40, 599.41, 189.25) is inverted (x2 < x1)", \
        "box_inverted"


def nan_occlusion(root):
    path = path_of(root, "label_2", "000001")

    def edit(lines):
        v = lines[0].split()
        v[2] = "nan"
        return [" ".join(v)] + lines[1:]
    edit_text(path, edit)
    return path, "object", "occluded is 'nan'", "bad_label"


DAMAGES = {f.__name__: f for f in (
    nan_points, all_nan_points, empty_velodyne, calib_value("P2", 0, "0"),
    calib_value("P2", 0, "nan"), calib_value("P2", 5, "-721.5377"), image_640x480,
    inverted_label_box, nan_occlusion)}


@pytest.mark.parametrize("case", sorted(DAMAGES))
def test_bad_values_are_problem_lines(case, kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS[:3])
    path, what, value, reason = DAMAGES[case](root)
    with caplog.at_level(logging.WARNING):
        result = prepare(spec_for(root, tmp_path / "cache"), CropSpec())
    lines = warning_lines(caplog)
    assert len(lines) == 1 and lines[0].startswith(f"{path}: ") and value in lines[0]
    s = result.summary
    assert s["problems"] == lines
    frames = set(result.load_table()["frame"])
    if what == "frame":
        assert s["frames"]["left_out"] == {reason: 1} and "000001" not in frames
    elif what == "object":
        assert s["dropped_objects"][reason] == 1
    else:
        assert s["dropped_lidar_points"] == {"not_finite": 1000} and "000001" in frames
    with pytest.raises(DataError, match=path.name):
        prepare(spec_for(root, tmp_path / "cache2", strict=True), CropSpec())


def test_dropped_nan_points_are_as_if_absent(kitti_object_root, tmp_path):
    """The distances with NaN points equal those of the scan without them (an independent
    fact: a copy with the points removed)."""
    damaged = link_frames(kitti_object_root, tmp_path / "damaged", ["000001"])
    nan_points(damaged)
    removed = link_frames(kitti_object_root, tmp_path / "removed", ["000001"])
    path = path_of(removed, "velodyne", "000001")
    replace_file(path, read_velodyne(path)[1000:].tobytes())
    a = prepare(spec_for(damaged, tmp_path / "cache"), CropSpec())
    b = prepare(spec_for(removed, tmp_path / "cache"), CropSpec())
    assert a.table_path.read_bytes() == b.table_path.read_bytes()


def test_bad_detection_values(kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", ["000001"])
    det = tmp_path / "yolo"
    det.mkdir()
    (det / "000001.txt").write_text("2 0.336 0.51 0.029 0.058 0.93\n"
                                    "2 0.5 0.5 -0.05 0.1 0.9\n"  # negative width: inverted
                                    "2 0.5 0.5 0.05 0.1 nan\n")  # no confidence
    with caplog.at_level(logging.WARNING):
        result = prepare(spec_for(root, tmp_path / "cache", boxes="detections",
                                  detections=str(det)), CropSpec())
    lines = warning_lines(caplog)
    assert len(lines) == 2 and all(ln.startswith(f"{det / '000001.txt'}: ") for ln in lines)
    assert "line 2: box (652.05, 168.75, 589.95, 206.25) is inverted (x2 < x1)" in lines[0]
    assert "line 3: confidence nan is not a number in [0, 1]" in lines[1]
    assert result.summary["dropped_objects"] == {"bad_detection": 1, "box_inverted": 1}
    assert len(result.load_table()) == 1


# ---- the repair round trip ------------------------------------------------------------------

def test_repair_round_trip(kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", IDS)
    replace_file(path_of(root, "image_2", "000001"), b"\x89PNG\r\n\x1a\n broken")  # chunk 0
    nan_points_of = path_of(root, "velodyne", "000004")  # chunk 2
    points = read_velodyne(nan_points_of).copy()
    points[:10, 1] = np.nan
    replace_file(nan_points_of, points.tobytes())
    inverted_label_box(root)  # 000001 too: the frame is left out for its image anyway
    edit_text(path_of(root, "calib", "000005"), lambda lines: [  # chunk 2
        ln for ln in lines if not ln.startswith("P2:")])
    spec = spec_for(root, tmp_path / "cache")
    with caplog.at_level(logging.WARNING):
        damaged = prepare(spec, CropSpec())
    problems = damaged.summary["problems"]
    assert len(problems) == 3 and problems == warning_lines(caplog)
    assert [p.split(": ")[0] for p in problems] == [
        str(path_of(root, "image_2", "000001")), str(nan_points_of),
        str(path_of(root, "calib", "000005"))]
    for part, frame_id in (("image_2", "000001"), ("label_2", "000001"),
                           ("velodyne", "000004"), ("calib", "000005")):
        link(kitti_object_root, root, part, frame_id)
    repaired = prepare(spec, CropSpec())
    clean = link_frames(kitti_object_root, tmp_path / "clean", IDS)
    fresh = prepare(spec_for(clean, tmp_path / "fresh"), CropSpec())
    assert outputs(repaired) == outputs(fresh)
    assert repaired.crops_dir.name == fresh.crops_dir.name
    assert repaired.summary["problems"] == []
    assert repaired.frames_processed == ["000001", "000004", "000005"]
    assert repaired.chunks_written == [0, 2]


def test_round_trip_on_the_synthetic_tiny_set(synthetic_tiny, tmp_path):
    """A label edited in a copy of the synthetic tiny set: only its frame is read again."""
    cfg, _ = synthetic_tiny
    src = Path(cfg.data.root)
    ids = sorted(p.stem for p in (src / "training" / "image_2").iterdir())[:4]
    root = link_frames(src, tmp_path / "tiny", ids)
    spec = spec_for(root, tmp_path / "cache")
    before = prepare(spec, CropSpec())
    assert before.summary["problems"] == []
    edit_text(path_of(root, "label_2", ids[2]), lambda lines: lines + [
        "DontCare -1 -1 -10 0 0 10 10 -1 -1 -1 -1000 -1000 -1000 -10"])
    after = prepare(spec, CropSpec())
    assert after.frames_processed == [ids[2]] and after.chunks_written == [1]
    link(src, root, "label_2", ids[2])
    repaired = prepare(spec, CropSpec())
    # back to inputs seen before: that table is reused as it is
    assert not repaired.built and repaired.table_dir == before.table_dir
