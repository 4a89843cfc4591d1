"""prepare() on the real KITTI object-split frames: golden ground truth, agreement with the
labels, every frame size, the crop cache, bad input, and interrupted runs."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec, prepare
from cdr.data.process import crop_image_boxes
from cdr.data.readers import read_image_rgb, read_key_value_file, read_velodyne
from cdr.errors import DataError

ROOT = Path(__file__).resolve().parents[2]
PARTS = ("image_2", "velodyne", "calib", "label_2")


@pytest.fixture(scope="module")
def prepared(kitti_object_root, tmp_path_factory):
    # with worker processes, unlike the shared fixture
    spec = DataSpec(name="kitti_object", root=str(kitti_object_root),
                    cache_dir=str(tmp_path_factory.mktemp("cache")), num_workers=2)
    return prepare(spec, CropSpec())


def link_frames(src_root: Path, dst_root: Path, ids) -> Path:
    """A KITTI object root of symlinks to some shared frames (the data is never copied)."""
    for part in PARTS:
        (dst_root / "training" / part).mkdir(parents=True, exist_ok=True)
        for frame_id in ids:
            for f in (src_root / "training" / part).glob(f"{frame_id}.*"):
                (dst_root / "training" / part / f.name).symlink_to(f)
    return dst_root


def replace_file(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


def reference_box_distance(frame_dir: Path, frame_id: str, box) -> tuple[float, int]:
    """Monodepth2's generate_depth_map + the authors' get_gt_distance written as plain loops,
    independent of cdr.data.lidar."""
    calib = read_key_value_file(frame_dir / "calib" / f"{frame_id}.txt")
    P = calib["P2"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = calib["R0_rect"].reshape(3, 3)
    T = np.vstack([calib["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    M = P @ R0 @ T
    height, width = read_image_rgb(frame_dir / "image_2" / f"{frame_id}.png").shape[:2]
    nearest: dict[tuple[int, int], float] = {}
    for x, y, z, _ in read_velodyne(frame_dir / "velodyne" / f"{frame_id}.bin"):
        if x < 0:
            continue
        p = M @ np.array([x, y, z, 1.0])
        u, v = np.round(p[0] / p[2]) - 1, np.round(p[1] / p[2]) - 1
        if 0 <= u < width and 0 <= v < height:
            key = (int(v), int(u))
            nearest[key] = min(nearest.get(key, np.inf), float(x))
    x1, y1, x2, y2 = box
    values = [min(d, 80.0) for (r, c), d in nearest.items() if y1 <= r < y2 and x1 <= c < x2]
    values = [d for d in values if d > 1e-3]
    m = sum(values) / len(values)
    band = [d for d in values if m / 2 < d < 2 * m]
    return sum(band) / len(band), len(band)


# Three objects checked by hand: the label box, ceil'd, and the LIDAR values inside it.
GOLDEN = [
    # 000003 Car, label box 614.24 181.78 727.31 284.77 -> (615, 182, 728, 285); label z 13.22.
    # 934 values survive the band; the mean 14.04 m is 0.8 m beyond z: LIDAR sees the
    # car's near surface from 0.27 m further back (velodyne x vs camera z), plus road points
    # below the car, and the box centre of a 4.15 m long car is at z.
    ("000003", (615, 182, 728, 285), 14.0355428352601, 934),
    # 000001 Truck at z 69.44 (599.41 156.40 629.75 189.25 -> (600, 157, 630, 190)): 72 values,
    # 63.24 m: the near face of a 12.34 m long truck is about 6 m in front of its centre.
    ("000001", (600, 157, 630, 190), 63.236736138661705, 72),
    # 000000 Pedestrian at z 8.41 (712.40 143.00 810.73 307.92 -> (713, 143, 811, 308)):
    # 1451 values, 12.28 m: the box is mostly background behind a thin person, the band
    # (m/2, 2m) cannot remove it. This is the paper's ground-truth rule, not a bug.
    ("000000", (713, 143, 811, 308), 12.283273604883973, 1451),
]


def test_golden_objects(prepared, kitti_object_root):
    table = prepared.load_table()
    frame_dir = kitti_object_root / "training"
    for frame_id, box, distance, n in GOLDEN:
        rows = np.flatnonzero((table["frame"] == frame_id) & (table["x1"] == box[0])
                              & (table["y1"] == box[1]))
        assert len(rows) == 1
        i = rows[0]
        assert tuple(int(table[c][i]) for c in ("x1", "y1", "x2", "y2")) == box
        assert table["distance"][i] == pytest.approx(distance, abs=1e-9)
        assert table["n_lidar"][i] == n
        ref, ref_n = reference_box_distance(frame_dir, frame_id, box)
        assert ref == pytest.approx(distance, abs=1e-9) and ref_n == n


def test_ground_truth_agrees_with_labels(prepared):
    t = prepared.load_table()
    cars = (t["cls"] == 2) & (t["occluded"] == 0) & (t["n_lidar"] >= 20)
    assert cars.sum() >= 20
    assert np.median(np.abs(t["distance"][cars] - t["label_z"][cars])) < 2.0


def test_every_frame_of_every_size_prepares(prepared):
    t = prepared.load_table()
    s = prepared.summary
    assert s["frames"]["listed"] == s["frames"]["prepared"] == 20
    # every shared frame has objects of the seven classes
    assert set(t["frame"]) == {f"{i:06d}" for i in range(20)}
    sizes = {(int(w), int(h)) for w, h in zip(t["width"], t["height"])}
    assert sizes == {(1242, 375), (1224, 370), (1238, 374)}
    assert set(s["dropped_objects"]) <= {"type_not_used", "no_depth_in_box", "no_depth_in_band"}
    assert s["problems"] == []
    # 000001 has 4 DontCare lines; the readme promises LIDAR inside all labelled boxes
    assert "no_depth_in_box" not in s["dropped_objects"]


def test_table_columns(prepared):
    t = prepared.load_table()
    assert np.array_equal(t["object_id"], np.arange(len(t)))
    assert (t["source_split"] == "pool").all() and (t["split"] == "training").all()
    assert (t["box_source"] == "labels").all() and np.isnan(t["conf"]).all()
    assert np.isnan(t["baseline"]).all()
    assert t["image"][0] == "training/image_2/000000.png"
    assert (t["fx"] > 700).all() and (t["fy"] > 700).all()
    assert ((t["x2"] > t["x1"]) & (t["y2"] > t["y1"])).all()


def test_cached_crops_equal_a_fresh_call(prepared, kitti_object_root):
    t = prepared.load_table()
    crops = prepared.load_crops("pool")
    assert crops.shape == (len(t), 3, 58, 58) and crops.dtype == np.uint8
    by_image = defaultdict(list)
    for i, image in enumerate(t["image"]):
        by_image[image].append(i)
    for image, idx in by_image.items():
        boxes = [tuple(int(t[c][i]) for c in ("x1", "y1", "x2", "y2")) for i in idx]
        fresh = crop_image_boxes(read_image_rgb(kitti_object_root / image), boxes, CropSpec())
        assert fresh.tobytes() == crops[idx].tobytes()


def test_cache_is_reused_and_a_new_crop_key_rebuilds(prepared, kitti_object_root):
    spec = DataSpec(name="kitti_object", root=str(kitti_object_root),
                    cache_dir=str(prepared.table_dir.parents[1]), num_workers=0)
    mtime = prepared.table_path.stat().st_mtime_ns
    again = prepare(spec, CropSpec())
    assert again.table_path == prepared.table_path
    assert again.table_path.stat().st_mtime_ns == mtime
    other = prepare(spec, CropSpec(cfactor=0.5, padding="authors", box_norm="nominal"))
    assert other.crops_dir != prepared.crops_dir
    assert other.load_crops("pool").shape[-1] == 94


# ---- bad input ------------------------------------------------------------------------------

def break_corrupt_image(root):
    replace_file(root / "training/image_2/000001.png", b"\x89PNG\r\n\x1a\n broken")
    return "000001.png", "frame", "corrupt_image"


def break_velodyne_size(root):
    replace_file(root / "training/velodyne/000001.bin", b"\0" * 1000)
    return "000001.bin", "frame", "corrupt_velodyne"


def break_calib_without_p2(root):
    path = root / "training/calib/000001.txt"
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("P2:")]
    replace_file(path, ("\n".join(lines) + "\n").encode())
    return "000001.txt", "frame", "bad_calib"


def break_label_with_14_fields(root):
    path = root / "training/label_2/000001.txt"
    lines = path.read_text().splitlines()
    lines[0] = " ".join(lines[0].split()[:14])  # the Truck line
    replace_file(path, ("\n".join(lines) + "\n").encode())
    return "000001.txt", "object", "bad_label"


BREAKERS = {f.__name__[6:]: f for f in (break_corrupt_image, break_velodyne_size,
                                        break_calib_without_p2, break_label_with_14_fields)}


def make_spec(root: Path, cache: Path, **kw) -> DataSpec:
    return DataSpec(name="broken", root=str(root), cache_dir=str(cache), num_workers=0, **kw)


@pytest.mark.parametrize("case", sorted(BREAKERS))
def test_bad_input_leaves_out_frame_or_object(case, kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", ["000000", "000001", "000002"])
    file_name, what, reason = BREAKERS[case](root)
    with caplog.at_level(logging.WARNING):
        result = prepare(make_spec(root, tmp_path / "cache"), CropSpec())
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(lines) == 1 and file_name in lines[0] and "\n" not in lines[0]
    s = result.summary
    assert lines[0] in s["problems"]
    t = result.load_table()
    if what == "frame":
        assert s["frames"]["left_out"] == {reason: 1} and "000001" not in set(t["frame"])
    else:  # the Truck is gone, the rest of frame 000001 stays
        assert s["dropped_objects"][reason] == 1
        assert set(t["label_type"][t["frame"] == "000001"]) == {"Car", "Cyclist"}
    assert {"000000", "000002"} <= set(t["frame"])
    with pytest.raises(DataError, match=file_name):
        prepare(make_spec(root, tmp_path / "cache2", strict=True), CropSpec())


def test_zero_area_detection_is_dropped(kitti_object_root, tmp_path, caplog):
    root = link_frames(kitti_object_root, tmp_path / "kitti", ["000001"])
    det = tmp_path / "yolo"
    det.mkdir()
    (det / "000001.txt").write_text("2 0.336 0.51 0.029 0.058 0.93\n2 0.5 0.5 0.0 0.1 0.9\n")
    with caplog.at_level(logging.WARNING):
        result = prepare(make_spec(root, tmp_path / "cache", boxes="detections",
                                   detections=str(det)), CropSpec())
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(lines) == 1 and "000001.txt: line 2" in lines[0] and "zero area" in lines[0]
    assert result.summary["dropped_objects"] == {"box_zero_area": 1}
    assert len(result.load_table()) == 1  # the other detection of the frame is kept
    with pytest.raises(DataError, match="zero area"):
        prepare(make_spec(root, tmp_path / "cache2", boxes="detections", detections=str(det),
                          strict=True), CropSpec())


def test_strict_cli_exits_nonzero(kitti_object_root, tmp_path):
    root = link_frames(kitti_object_root, tmp_path / "kitti", ["000000", "000001"])
    break_corrupt_image(root)
    cmd = [sys.executable, str(ROOT / "prepare.py"), "data=kitti_object", f"data.root={root}",
           f"paths.cache_dir={tmp_path / 'cache'}", f"paths.log_dir={tmp_path / 'logs'}",
           "data.strict=true", "data.num_workers=0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    err_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(err_lines) == 1 and "000001.png" in err_lines[0]
    assert "Traceback" not in proc.stderr


# ---- interrupted runs -----------------------------------------------------------------------

KILL_SCRIPT = """
import sys, time
import cdr.data.prepare as p
from cdr.data.crops import CropSpec
p.CHUNK_FRAMES = 2
slow = p.process_frame
def process_frame(*a):
    time.sleep(0.3)
    return slow(*a)
p.process_frame = process_frame
p.prepare(p.DataSpec(name="k", root=sys.argv[1], cache_dir=sys.argv[2], num_workers=0), CropSpec())
"""


def outputs(cache: Path) -> dict[str, bytes]:
    return {str(p.relative_to(cache)): _content(p) for p in sorted(cache.rglob("*"))
            if p.is_file() and not p.name.startswith(".") and not p.name.endswith(".lock")}


def _content(path: Path) -> bytes:
    """A file's bytes; a manifest's without the modification times it records of this copy's
    files (every size and hash stays)."""
    if path.name != "manifest.json":
        return path.read_bytes()
    files = json.loads(path.read_text())["files"]
    return json.dumps({name: {k: v for k, v in record.items() if k != "mtime_ns"}
                       for name, record in files.items()}).encode()


def test_killed_prepare_resumes_to_identical_outputs(kitti_object_root, tmp_path, monkeypatch):
    import cdr.data.prepare as prep

    root = link_frames(kitti_object_root, tmp_path / "kitti", [f"{i:06d}" for i in range(8)])
    cache = tmp_path / "cache"
    monkeypatch.setattr(prep, "CHUNK_FRAMES", 2)
    spec = DataSpec(name="k", root=str(root), cache_dir=str(cache), num_workers=0)
    prepare(spec, CropSpec())
    uninterrupted = outputs(cache)
    for p in sorted(cache.rglob("*"), reverse=True):
        p.unlink() if p.is_file() else p.rmdir()

    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(root), str(cache)],
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.time() + 60
    while not list(cache.rglob("parts-*/00001.pkl")) and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert list(cache.rglob("parts-*/*.pkl")), "the run was killed before any chunk finished"
    assert not list(cache.rglob("objects.csv")) and not list(cache.rglob("crops_*.npy"))
    assert not list(cache.rglob("done.json"))

    prepare(spec, CropSpec())
    assert outputs(cache) == uninterrupted
