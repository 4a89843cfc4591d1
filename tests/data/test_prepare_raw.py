"""KITTI raw layout, Monodepth2 split lists, YOLO detections and Monodepth2 baselines in
mirrored trees, and the locked cache (issue: raw layout)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import link_raw_drive

from cdr.data.baseline import STEREO_SCALE, baseline_depth, read_scaled_disparity
from cdr.data.crops import CropSpec
from cdr.data.kitti_object import object_frame
from cdr.data.kitti_raw import list_raw_frames, raw_frame
from cdr.data.lidar import box_distance, depth_map
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_velodyne

ROOT = Path(__file__).resolve().parents[2]
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0000_sync"
# boxes on road agents visible in the shared raw drive (cls cx cy w h conf, normalised)
DETECTIONS = ("2 0.62 0.62 0.10 0.20 0.93\n"
              "2 0.30 0.58 0.08 0.14 0.85\n"
              "0 0.50 0.50 0.02 0.10 0.50\n")  # below the 0.8 threshold


def test_same_rig_products_are_equal(kitti_raw_root, kitti_object_root):
    # P_rect_02 · R_rect_00 · [R|T] of the raw calibration of 2011_09_26 equals
    # P2 · R0_rect · Tr_velo_to_cam of object frames recorded with the same rig that day
    raw = raw_frame(kitti_raw_root.parent, DATE, DRIVE, "0000000000")
    for frame_id in ("000001", "000002", "000010"):
        obj = object_frame(kitti_object_root, frame_id)
        np.testing.assert_allclose(obj.velo_to_image(), raw.velo_to_image(), rtol=0, atol=1e-9)
    assert raw.image_size == (1242, 375)  # S_rect_02
    assert raw.frame_key == f"{DATE}/{DRIVE}/0000000000" and raw.drive == DRIVE


def test_lidar_in_the_image(kitti_raw_root):
    frames = list_raw_frames(kitti_raw_root.parent)
    assert len(frames) == 5
    for date, drive, frame in frames:
        f = raw_frame(kitti_raw_root.parent, date, drive, frame)
        depth = depth_map(read_velodyne(f.velodyne_path), f.velo_to_image(), *f.image_size)
        values = depth[depth > 0]
        assert 14_000 <= len(values) <= 18_000
        assert 2.5 < values.min() < 4 and 70 < values.max() <= 80.5


def test_real_monodepth2_file(monodepth2_disp, tmp_path):
    s = read_scaled_disparity(monodepth2_disp)
    assert s.shape == (192, 640) and s.min() == pytest.approx(0.0447, abs=1e-3)
    assert s.max() == pytest.approx(1.006, abs=1e-3)
    d = STEREO_SCALE / s
    assert d.min() == pytest.approx(5.37, abs=0.05) and d.max() == pytest.approx(120.7, abs=0.5)
    assert np.median(d) == pytest.approx(25, abs=1.0)
    # a _depth.npy made from it (D = 5.4 / s) gives the same per-box baseline after resizing
    # to a frame, because both are resized as disparity, then inverted (the authors' order)
    depth_file = tmp_path / "x_depth.npy"
    np.save(depth_file, (STEREO_SCALE / np.load(monodepth2_disp)).astype(np.float32))
    from_disp = baseline_depth(monodepth2_disp, 1242, 375)
    from_depth = baseline_depth(depth_file, 1242, 375)
    assert from_disp.n_invalid == from_depth.n_invalid == 0
    for box in ((100, 100, 200, 200), (600, 150, 700, 300), (1000, 50, 1242, 375)):
        a = box_distance(from_disp.depth, *box).distance
        b = box_distance(from_depth.depth, *box).distance
        assert a == pytest.approx(b, rel=1e-5)


def test_invalid_disparities_are_reported_not_averaged(tmp_path):
    s = np.full((1, 1, 32, 64), 0.2, dtype=np.float32)  # D = 27 m everywhere
    s[..., :4, :4] = np.nan
    s[..., 10, 10] = 12.0  # s > 10: outside Monodepth2's range
    s[..., 20, 20] = 0.0
    path = tmp_path / "f_disp.npy"
    np.save(path, s)
    base = baseline_depth(path, 128, 64)
    assert base.n_invalid == 16 + 2
    assert np.isfinite(base.depth).all()
    valid = base.depth[base.depth > 0]
    np.testing.assert_allclose(valid, 27.0, rtol=1e-6)
    # the pixels those values touched are left out: their box has no baseline
    assert box_distance(base.depth, 0, 0, 6, 6).reason == "no_depth_in_box"


def write_split_list(path: Path, lines: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))
    return path


def raw_inputs(tmp_path: Path):
    """Detections and disparities in trees mirroring the raw tree, and split lists."""
    det = tmp_path / "yolo"
    disp = tmp_path / "md2"
    for frame in ("0000000000", "0000000001", "0000000002", "0000000003"):  # not 0000000004
        (det / DATE / DRIVE).mkdir(parents=True, exist_ok=True)
        (det / DATE / DRIVE / f"{frame}.txt").write_text(DETECTIONS)
    (disp / DATE / DRIVE).mkdir(parents=True, exist_ok=True)
    s = np.full((1, 1, 320, 1024), 0.25, dtype=np.float32)  # 21.6 m everywhere
    for frame in ("0000000000", "0000000001"):
        np.save(disp / DATE / DRIVE / f"{frame}_disp.npy", s)
    pool = write_split_list(tmp_path / "splits" / "pool_files.txt", [
        f"{DATE}/{DRIVE} 0 l", f"{DATE}/{DRIVE} 1 l", f"{DATE}/{DRIVE} 1 r",
        f"{DATE}/{DRIVE} 4 l", f"{DATE}/{DRIVE} 99 l"])  # 99: no such frame
    test = write_split_list(tmp_path / "splits" / "test_files.txt", [
        f"{DATE}/{DRIVE} 2 l", f"{DATE}/{DRIVE} 3 l"])
    return det, disp, pool, test


def raw_spec(raw_root: Path, tmp_path: Path, **kw) -> DataSpec:
    det, disp, pool, test = raw_inputs(tmp_path)
    return DataSpec(name="kitti_raw", root=str(raw_root), layout="kitti_raw", boxes="detections",
                    detections=str(det), disparities=str(disp), pool_lists=[str(pool)],
                    test_lists=[str(test)], cache_dir=str(tmp_path / "cache"), num_workers=0,
                    **kw)


def test_split_lists_missing_frames_right_camera_and_no_detections(kitti_raw_root, tmp_path):
    result = prepare(raw_spec(kitti_raw_root.parent, tmp_path), CropSpec())
    f = result.summary["frames"]
    assert f["skipped_right_camera"] == 1 and f["missing_frames"] == 1
    assert f["listed"] == f["prepared"] == 5  # 0, 1, 4 (pool), 2, 3 (test)
    assert result.summary["dropped_objects"]["frame_without_detections"] == 1  # frame 4
    assert result.summary["dropped_objects"]["below_threshold"] == 4
    t = result.load_table()
    assert set(t["frame_key"]) == {f"{DATE}/{DRIVE}/{i:010d}" for i in range(4)}
    assert set(t["drive"]) == {DRIVE}
    pool, test = t["source_split"] == "pool", t["source_split"] == "test"
    assert set(t["frame"][pool]) == {"0000000000", "0000000001"}
    assert set(t["frame"][test]) == {"0000000002", "0000000003"}
    assert set(t["split"][test]) == {"splits/test_files.txt"}
    # every detection of the frames that have one is there: 2 per frame above 0.8
    assert len(t) == 8 and (t["box_source"] == "detections").all()
    assert t["image"][0].startswith(f"{DATE}/{DRIVE}/image_02/data/")
    # baseline where a disparity file exists (frames 0 and 1): 5.4 / 0.25 = 21.6 m
    has = np.isfinite(t["baseline"])
    assert set(t["frame"][has]) == {"0000000000", "0000000001"}
    np.testing.assert_allclose(t["baseline"][has], 21.6, rtol=1e-6)
    assert result.summary["objects"]["with_baseline"] == 4
    assert result.load_crops("pool").shape == (4, 3, 58, 58)
    assert result.load_crops("test").shape == (4, 3, 58, 58)
    # the LIDAR ground truth of the raw frames is in range
    assert (t["distance"] > 3).all() and (t["distance"] < 80).all()


def test_without_baseline_files_the_column_stays_empty(kitti_raw_root, tmp_path):
    spec = raw_spec(kitti_raw_root.parent, tmp_path)
    spec.disparities = None
    t = prepare(spec, CropSpec()).load_table()
    assert len(t) == 8 and np.isnan(t["baseline"]).all()


def test_detections_beside_the_images(kitti_raw_root, tmp_path):
    # a copy of the drive with YOLO files next to the images
    raw = tmp_path / "raw"
    images = link_raw_drive(kitti_raw_root, raw, DRIVE) / DRIVE / "image_02" / "data"
    for f in (kitti_raw_root / DRIVE / "image_02" / "data").iterdir():
        (images / f"{f.stem}.txt").write_text(DETECTIONS)
    spec = DataSpec(name="beside", root=str(raw), layout="kitti_raw", boxes="detections",
                    detections="beside", cache_dir=str(tmp_path / "cache"), num_workers=0)
    t = prepare(spec, CropSpec()).load_table()
    assert len(t) == 10 and (t["source_split"] == "pool").all()


def test_raw_cli(kitti_raw_root, tmp_path):
    det, disp, pool, test = raw_inputs(tmp_path)
    cmd = [sys.executable, str(ROOT / "prepare.py"), "data=kitti_raw",
           f"data.root={kitti_raw_root.parent}", f"data.splits.pool=[{pool}]",
           f"data.splits.test=[{test}]", f"data.detections={det}", f"data.disparities={disp}",
           f"paths.cache_dir={tmp_path / 'cache'}", f"paths.log_dir={tmp_path / 'logs'}",
           "data.num_workers=0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "5 of 5 frames prepared, 8 objects (4 with a baseline)" in proc.stderr
    assert "skipped right camera: 1" in proc.stderr and "missing frames: 1" in proc.stderr


LOCK_SCRIPT = """
import sys, time
import cdr.data.prepare as p
from cdr.data.crops import CropSpec
slow = p.process_frame
def process_frame(*a):
    time.sleep(0.2)
    return slow(*a)
p.process_frame = process_frame
spec = p.DataSpec(name="k", root=sys.argv[1], layout="kitti_raw", boxes="detections",
                  detections=sys.argv[2], cache_dir=sys.argv[3], num_workers=0)
result = p.prepare(spec, CropSpec())
print("BUILT" if result.built else "REUSED", result.table_path)
"""


def test_two_prepares_at_once_build_once(kitti_raw_root, tmp_path):
    det, _, _, _ = raw_inputs(tmp_path)
    cache = tmp_path / "cache"
    args = [sys.executable, "-c", LOCK_SCRIPT, str(kitti_raw_root.parent), str(det), str(cache)]
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    procs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env) for _ in range(2)]
    outs = [p.communicate(timeout=180) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1000:] for o in outs]
    words = sorted(o[0].split()[0] for o in outs)
    assert words == ["BUILT", "REUSED"]
    paths = {o[0].split()[1] for o in outs}
    assert len(paths) == 1
    assert len(list(cache.rglob("objects.csv"))) == 1
    assert len(list(cache.rglob("crops_pool.npy"))) == 1
