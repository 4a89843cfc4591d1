"""The built-in synthetic data set (cdr.synthetic, conf/data/synthetic*.yaml): files and
readers, seeds, restarts, the preparation pipeline, geometry, and realism against the real
KITTI frames in ../shared."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdr.classes import COCO_TO_CLASS, KITTI_TYPE_TO_CLASS
from cdr.data.baseline import baseline_depth
from cdr.data.boxes import detection_boxes, read_labels
from cdr.data.kitti_object import list_frame_ids, object_frame
from cdr.data.readers import read_image_rgb, read_key_value_file, read_velodyne
from cdr.errors import DataError
from cdr.synthetic import ParamsError, check_params, ensure_dataset
from cdr.synthetic.dataset import format_summary
from cdr.synthetic.params import as_plain
from tests.synthetic_helpers import (
    baseline_errors,
    pinhole_errors,
    prepared_table,
    preset_params,
    write_look_picture,
)

ROOT = Path(__file__).resolve().parents[2]
CALIB_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo")
FILES = ("image_2/{}.png", "calib/{}.txt", "velodyne/{}.bin", "yolo/{}.txt",
         "monodepth2/{}_disp.npy", "label_2/{}.txt")


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> Path:
    """The tiny preset, generated once per session with two worker processes."""
    root = tmp_path_factory.mktemp("synthetic") / "synthetic_tiny-s0"
    ensure_dataset(root, preset_params(), num_workers=2)
    return root


def frame_files(root: Path, frame_id: str) -> dict[str, bytes]:
    out = {}
    for pattern in FILES:
        path = root / "training" / pattern.format(frame_id)
        if path.exists():
            out[pattern] = path.read_bytes()
    return out


def kitti_corners(obj) -> np.ndarray:
    """(8, 3) corners of a label's 3D box, as the KITTI devkit's computeBox3D."""
    h, w, length = obj.dimensions
    x = np.array([length, length, -length, -length, length, length, -length, -length]) / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    c, s = math.cos(obj.rotation_y), math.sin(obj.rotation_y)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return (R @ np.stack([x, y, z])).T + np.array(obj.location)


def velodyne_in_camera(frame) -> np.ndarray:
    """Velodyne points in rectified camera coordinates: R0_rect · Tr_velo_to_cam."""
    pts = read_velodyne(frame.velodyne_path)[:, :3].astype(np.float64)
    return (frame.R0 @ (pts @ frame.velo_to_cam[:, :3].T + frame.velo_to_cam[:, 3]).T).T


# ---------------------------------------------------------------------------------------------
# Files, readers, formats


def test_every_file_parses_with_the_kitti_readers(tiny):
    ids = list_frame_ids(tiny)
    assert ids == [f"{i:06d}" for i in range(24)]
    pool = (tiny / "ImageSets" / "pool.txt").read_text().split()
    test = (tiny / "ImageSets" / "test.txt").read_text().split()
    assert sorted(pool + test) == ids and len(test) == 6 and not set(pool) & set(test)
    types = set()
    for fid in ids:
        frame = object_frame(tiny, fid)
        image = read_image_rgb(frame.image_path)
        assert image.shape == (375, 1242, 3)
        assert tuple(read_key_value_file(frame.calib_path)) == CALIB_KEYS
        assert 700 <= frame.fx <= 730 and frame.fx == frame.fy
        # the velodyne sits above (y < 0) and behind (z < 0) the camera, as on KITTI
        origin = frame.R0 @ frame.velo_to_cam[:, 3]
        assert -0.15 < origin[1] < 0 and -0.4 < origin[2] < -0.1
        assert len(read_velodyne(frame.velodyne_path)) > 5000
        labels = read_labels(frame.label_path)
        types |= {o.type for o in labels}
        det = tiny / "training" / "yolo" / f"{fid}.txt"
        if det.exists():
            boxes = detection_boxes(det, 1242, 375, lambda *a: pytest.fail(str(a)), 0.25)
            confs = [float(line.split()[5]) for line in det.read_text().splitlines()]
            assert confs == sorted(confs, reverse=True) and all(0.25 <= c < 1 for c in confs)
            assert {b.cls for b in boxes} <= set(COCO_TO_CLASS.values())
        base = baseline_depth(tiny / "training" / "monodepth2" / f"{fid}_disp.npy", 1242, 375)
        assert base.n_invalid == 0 and 0.5 < base.depth.min() < base.depth.max() < 540
    assert types <= set(KITTI_TYPE_TO_CLASS) | {"DontCare"} and "Car" in types


def test_disparity_file_is_what_test_simple_writes(tiny, monodepth2_disp):
    ours = np.load(tiny / "training" / "monodepth2" / "000000_disp.npy")
    real = np.load(monodepth2_disp)
    assert ours.shape == (1, 1, 320, 1024) and ours.dtype == real.dtype == np.float32
    assert ours.ndim == real.ndim and 0.01 <= ours.min() < ours.max() <= 10


def test_label_lines_look_like_kitti(tiny, kitti_object_root):
    real = (kitti_object_root / "training" / "label_2" / "000001.txt").read_text().splitlines()
    ours = (tiny / "training" / "label_2" / "000000.txt").read_text().splitlines()
    assert ours and all(len(line.split()) == 15 for line in ours)
    # the same number formats: two decimals, an integer occlusion
    first = [next(x for x in lines if not x.startswith("DontCare")) for lines in (ours, real)]
    for line in first:
        fields = line.split()
        assert fields[2].isdigit() and all(len(f.split(".")[1]) == 2 for f in fields[3:])


def test_lidar_is_a_64_beam_scanner(tiny):
    frame = object_frame(tiny, "000000")
    pts = read_velodyne(frame.velodyne_path).astype(np.float64)
    elevation = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    azimuth = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    assert -25.0 < elevation.min() and elevation.max() < 2.1
    assert len(np.unique(np.round(elevation, 1))) > 40
    steps = azimuth / 0.17
    assert np.abs(steps - np.round(steps)).max() < 1e-3  # firings on a 0.17-degree grid
    assert 0 <= pts[:, 3].min() and pts[:, 3].max() < 1


def test_full_360_lidar_option(tmp_path):
    params = preset_params(frames=1)
    params["lidar"]["full_360"] = True
    ensure_dataset(tmp_path / "s", params, num_workers=0)
    pts = read_velodyne(tmp_path / "s" / "training" / "velodyne" / "000000.bin")
    assert (pts[:, 0] < -5).sum() > 1000 and len(pts) > 60000


def test_summary_reports_counts_bytes_and_every_parameter(tiny):
    summary = json.loads((tiny / "summary.json").read_text())
    assert summary["frames"] == 24 and summary["label_objects"]["Car"] > 20
    assert 2e6 < sum(summary["bytes_per_frame"].values()) < 4e6
    plain = as_plain(check_params(preset_params()))
    text = format_summary(summary, plain)
    assert "detector.jitter_frac = 0.03" in text and "lidar.full_360 = False" in text
    assert text.count(" = ") >= 150


# ---------------------------------------------------------------------------------------------
# Seeds, restarts, parameters


def test_same_seed_same_bytes_other_seed_other_scenes(tiny, tmp_path):
    # in one process here, in two workers in the fixture: the same bytes
    ensure_dataset(tmp_path / "again", preset_params(frames=2), num_workers=0)
    for fid in ("000000", "000001"):
        assert frame_files(tmp_path / "again", fid) == frame_files(tiny, fid)
    ensure_dataset(tmp_path / "other", preset_params(seed=1, frames=1), num_workers=0)
    other = frame_files(tmp_path / "other", "000000")
    mine = frame_files(tiny, "000000")
    assert all(other[k] != mine[k] for k in ("image_2/{}.png", "label_2/{}.txt",
                                             "velodyne/{}.bin"))


#: SHA-256 (the first 16 hex digits) of three frames' files as generator version 2 wrote them
#: with its numpy code (commit 9896250), before its pixel loops were compiled: the compiled
#: code must write the same bytes (another image is another generator version)
VERSION_2_FRAMES = {
    "calib/000000.txt": "3cb180347d91edd6", "calib/000007.txt": "51d5f36a7bf1c381",
    "calib/000013.txt": "be41fd560a60c835", "image_2/000000.png": "fbef17fd98a29b95",
    "image_2/000007.png": "6d2932c4db8021f0", "image_2/000013.png": "4b9e06cd79a1895d",
    "label_2/000000.txt": "625069b0b3e8c1c4", "label_2/000007.txt": "a716aeeff36dd032",
    "label_2/000013.txt": "ececc4de6410033e",
    "monodepth2/000000_disp.npy": "48ec14323423f0ea",
    "monodepth2/000007_disp.npy": "81714c43bdf2b4a2",
    "monodepth2/000013_disp.npy": "cb69e241fecc1b4e",
    "velodyne/000000.bin": "9344b59f54bffcac", "velodyne/000007.bin": "9d01a87bf32b6cef",
    "velodyne/000013.bin": "b9a7c0676b628392", "yolo/000000.txt": "a03d8aa57edb40e3",
    "yolo/000007.txt": "9b386f8e67e45788", "yolo/000013.txt": "1912799578a8defe",
}


def test_frames_keep_the_bytes_of_generator_version_2(tiny):
    digests = {name: hashlib.sha256((tiny / "training" / name).read_bytes()).hexdigest()[:16]
               for name in VERSION_2_FRAMES}
    assert digests == VERSION_2_FRAMES


def test_restart_keeps_complete_frames_and_finishes_the_rest(tmp_path):
    root = tmp_path / "s"
    ensure_dataset(root, preset_params(frames=3), num_workers=0)
    before = {fid: frame_files(root, fid) for fid in ("000000", "000001", "000002")}
    kept = root / "training" / "image_2" / "000000.png"
    stamp = kept.stat().st_mtime_ns
    # an interrupted frame: image written, label not yet
    (root / "training" / "label_2" / "000001.txt").unlink()
    (root / "training" / "monodepth2" / "000001_disp.npy").unlink()
    (root / "ImageSets" / "test.txt").unlink()
    ensure_dataset(root, preset_params(frames=3), num_workers=0)
    assert {fid: frame_files(root, fid) for fid in before} == before
    assert kept.stat().st_mtime_ns == stamp
    assert (root / "ImageSets" / "test.txt").exists()



def test_two_generations_at_once_make_each_frame_once(tmp_path, monkeypatch, capfd):
    # two jobs generating one data set at once both did all the work (once)
    from concurrent.futures import ThreadPoolExecutor
    from threading import Barrier, Lock

    from cdr.synthetic import dataset

    made, count = [], Lock()
    generate = dataset._Generate.__call__

    def counted(self, i):
        with count:
            made.append(i)
        return generate(self, i)

    monkeypatch.setattr(dataset._Generate, "__call__", counted)
    root, params, start = tmp_path / "s", preset_params(frames=2), Barrier(2)

    def job():
        start.wait()
        ensure_dataset(root, params, num_workers=0)

    with ThreadPoolExecutor(2) as pool:
        for done in [pool.submit(job) for _ in range(2)]:
            done.result()
    assert sorted(made) == [0, 1]
    assert f"waiting for {tmp_path / '.s.lock'} (another process is building the synthetic " \
           f"data set {root})" in capfd.readouterr().err


WORKERS_AFTER_OPENCV = """
import cv2, numpy as np, sys
from pathlib import Path
from cdr.synthetic import ensure_dataset
from tests.synthetic_helpers import preset_params
if __name__ == "__main__":
    cv2.GaussianBlur(np.zeros((2000, 2000, 3), np.float32), (0, 0), 3.0)  # OpenCV's threads ran
    ensure_dataset(Path(sys.argv[1]), preset_params(frames=2), num_workers=2)
"""


def test_workers_start_after_the_caller_used_opencv(tmp_path):
    # workers forked from a process whose OpenCV thread pool ran would hang
    script = tmp_path / "gen.py"
    script.write_text(WORKERS_AFTER_OPENCV)
    done = subprocess.run([sys.executable, str(script), str(tmp_path / "s")], cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                          text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(list_frame_ids(tmp_path / "s")) == 2


def test_a_folder_made_with_other_parameters_is_refused_not_deleted(tmp_path):
    root = tmp_path / "s"
    ensure_dataset(root, preset_params(frames=1), num_workers=0)
    with pytest.raises(DataError) as err:
        ensure_dataset(root, preset_params(frames=1, seed=5), num_workers=0)
    message = str(err.value)
    assert str(root) in message and "seed" in message and "\n" not in message
    assert (root / "training" / "image_2" / "000000.png").exists()
    (root / "params.json").unlink()
    with pytest.raises(DataError, match="not a synthetic data set"):
        ensure_dataset(root, preset_params(frames=1), num_workers=0)


@pytest.mark.parametrize("change, key", [
    (lambda p: p.update(frames=0), "data.synthetic.frames: must be >= 1"),
    (lambda p: p.update(colour="red"), "data.synthetic.colour: unknown parameter"),
    (lambda p: p["lidar"].pop("dropout"), "data.synthetic.lidar.dropout: missing"),
    (lambda p: p["detector"].update(jitter_frac=-1), "data.synthetic.detector.jitter_frac"),
    (lambda p: p["objects"]["types"].update(Plane=p["objects"]["types"]["Car"]),
     "data.synthetic.objects.types.Plane: must be one of"),
    (lambda p: p["camera"]["focal_px"].update(mean=800.0), "data.synthetic.camera.focal_px"),
    (lambda p: p.update(version=1), "data.synthetic.version: this generator makes version 2"),
])
def test_bad_parameters_name_their_key(change, key):
    params = preset_params()
    change(params)
    with pytest.raises(ParamsError) as err:
        check_params(params)
    assert str(err.value).startswith(key) and "\n" not in str(err.value)


# ---------------------------------------------------------------------------------------------
# The pipeline


def test_prepare_runs_end_to_end_on_the_tiny_preset(tiny, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "prepare.py", "data=synthetic_tiny", f"data.root={tiny}",
           f"paths.cache_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'run'}",
           "data.num_workers=0"]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "is complete" in done.stdout + done.stderr  # reused, not generated again
    table = next(tmp_path.glob("synthetic_tiny/table-*/objects.csv")).read_text().splitlines()
    assert len(table) > 25 and ",detections," in table[1]


def test_module_cli(tiny, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = [sys.executable, "-m", "cdr.synthetic"]
    done = subprocess.run(run + ["synthetic_tiny", "--root", str(tiny), "--workers", "0"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and str(tiny) in done.stdout, done.stderr[-2000:]
    bad = subprocess.run(run + ["kitti_object", "--root", str(tmp_path)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "no synthetic block" in bad.stderr


# ---------------------------------------------------------------------------------------------
# Geometry


def test_label_boxes_are_tight_boxes_within_their_projected_3d_boxes(tiny):
    """A label box is what an annotator draws, the tight box of the object's silhouette, and
    lies within its projected 3D box. Vehicles fill their 3D box, so their label box is the
    projected box to a few per cent, as on KITTI's frames (the 36 untruncated cars of
    ../shared: 2D height / projected height 0.99); a person's is narrower (KITTI: 0.76 of the
    projected width)."""
    ratios = {"Car": [], "Pedestrian": []}
    for fid in list_frame_ids(tiny):
        frame = object_frame(tiny, fid)
        for obj in read_labels(frame.label_path):
            if obj.type == "DontCare" or obj.occluded or obj.truncated:
                continue
            homo = np.hstack([kitti_corners(obj), np.ones((8, 1))]) @ frame.P.T
            uv = homo[:, :2] / homo[:, 2:]
            x1, y1, x2, y2 = obj.box
            (px1, py1), (px2, py2) = uv.min(axis=0), uv.max(axis=0)
            # two decimals in the file
            assert px1 - 0.01 <= x1 < x2 <= px2 + 0.01 and py1 - 0.01 <= y1 < y2 <= py2 + 0.01
            if obj.type in ratios:
                ratios[obj.type].append(((y2 - y1) / (py2 - py1), (x2 - x1) / (px2 - px1)))
    cars, people = np.array(ratios["Car"]), np.array(ratios["Pedestrian"])
    assert len(cars) > 30 and len(people) >= 2
    assert 0.95 < cars[:, 0].mean() <= 1.0 and 0.95 < cars[:, 1].mean() <= 1.0, cars.mean(0)
    assert people[:, 1].mean() < 0.95 and people[:, 0].mean() > 0.95, people.mean(0)


def test_every_unoccluded_object_within_50m_has_lidar_points_in_its_box(tiny):
    checked = 0
    for fid in list_frame_ids(tiny):
        frame = object_frame(tiny, fid)
        points = velodyne_in_camera(frame)
        for obj in read_labels(frame.label_path):
            if obj.type == "DontCare" or obj.occluded or math.hypot(obj.location[0],
                                                                    obj.location[2]) > 50:
                continue
            h, w, length = obj.dimensions
            c, s = math.cos(obj.rotation_y), math.sin(obj.rotation_y)
            R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            local = (points - np.array(obj.location)) @ R
            tol = 0.1
            # above the bottom face by 0.15 m: road points under the box do not count
            inside = ((np.abs(local[:, 0]) <= length / 2 + tol) & (np.abs(local[:, 2]) <= w / 2 + tol)
                      & (local[:, 1] >= -h - tol) & (local[:, 1] <= -0.15))
            assert inside.sum() >= 3, (fid, obj)
            checked += 1
    assert checked > 20


def test_lidar_distance_of_unoccluded_cars_is_near_their_label_z(tiny, tmp_path):
    table = prepared_table(tiny, tmp_path, "labels", "tiny_labels")
    cars = (table["label_type"] == "Car") & (table["occluded"] == 0)
    gap = np.abs(table["distance"][cars] - table["label_z"][cars])
    assert cars.sum() > 20 and np.median(gap) < 2.0


# ---------------------------------------------------------------------------------------------
# Realism


def _realism(root: Path, kitti_root: Path, cache: Path):
    synthetic = pinhole_errors(prepared_table(root, cache, "labels", "synthetic_labels"))
    real = pinhole_errors(prepared_table(kitti_root, cache, "labels", "kitti_labels"))
    distance, error = baseline_errors(prepared_table(root, cache, "detections", "synthetic"))
    bins = [error[(distance >= lo) & (distance < hi)].mean()
            for lo, hi in ((0, 20), (20, 40), (40, 80))]
    return synthetic.mean(), real.mean(), error.mean(), bins, len(synthetic), len(error)


def test_realism_against_kitti(realism_world, kitti_object_root, tmp_path):
    """A pinhole prior (class-mean heights, label boxes) errs on the synthetic frames as on
    the real ones; the Monodepth2-like baseline has a network's error, growing with
    distance."""
    synthetic, real, base, bins, n_labels, n_base = _realism(realism_world, kitti_object_root,
                                                             tmp_path)
    assert n_labels > 250 and n_base > 120
    assert 0.7 * real <= synthetic <= 1.3 * real, (synthetic, real)
    assert 1.5 <= base <= 3.0 and bins[0] < bins[1] < bins[2], (base, bins)


@pytest.mark.slow
def test_realism_against_kitti_on_600_frames(tmp_path, kitti_object_root):
    root = tmp_path / "large-s2"
    ensure_dataset(root, preset_params(seed=2, frames=600), num_workers=2)
    synthetic, real, base, bins, _, _ = _realism(root, kitti_object_root, tmp_path)
    assert 0.8 * real <= synthetic <= 1.2 * real, (synthetic, real)
    assert 1.8 <= base <= 2.8 and bins[0] < bins[1] < bins[2], (base, bins)
    table = prepared_table(root, tmp_path, "detections", "large")
    # Cars among the detections: the paper's YOLOv5x pool is 89 % cars, KITTI's object-split
    # labels 80 % (Car + Van: 31 656 of 39 597 objects of the seven types); a world between
    # the two is KITTI-like (generator version 2: 84.7 % on the demo preset)
    car_share = np.mean(table["cls"] == 2)
    assert 0.80 <= car_share <= 0.93, car_share


def test_look_picture(tiny, kitti_object_root, tmp_path):
    out = write_look_picture(tiny, kitti_object_root, tmp_path / "look.png")
    picture = read_image_rgb(out)
    assert picture.shape == (3 * 375, 2 * 1242 + 8, 3)
    if os.environ.get("CDR_LOOK_PICTURE"):  # keep a copy to look at
        shutil.copy(out, os.environ["CDR_LOOK_PICTURE"])


# ---------------------------------------------------------------------------------------------
# Compiled kernels: numpy's arithmetic, bit for bit


def _awkward(rng, shape):
    """Floats over many magnitudes, with exact zeros, negative zeros and ones among them."""
    x = rng.normal(size=shape) * np.exp(rng.normal(size=shape) * 2)
    pick = rng.random(shape)
    x[pick < 0.1] = 0.0
    x[(pick >= 0.1) & (pick < 0.2)] = -0.0
    x[(pick >= 0.2) & (pick < 0.25)] = 1.0
    return x


def _same_bits(a, b) -> bool:
    a, b = np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def test_compiled_products_round_as_numpy_matmul():
    import numba

    from cdr.synthetic.geometry import rot_y
    from cdr.synthetic.products import dot3, gemm3, gemm4, gemv3, rotated_back, times_rot_y

    @numba.njit
    def times(a, b, transposed):  # a (M, 3) @ b (3, 3), or @ b.T (a Fortran-ordered view)
        out = np.empty((a.shape[0], 3))
        for i in range(a.shape[0]):
            for j in range(3):
                if transposed:
                    p, q, r = b[j, 0], b[j, 1], b[j, 2]
                    out[i, j] = (gemm3(a[i, 0], a[i, 1], a[i, 2], p, q, r) if len(a) >= 2
                                 else gemv3(p, q, r, a[i, 0], a[i, 1], a[i, 2]))
                elif len(a) >= 2:
                    out[i, j] = gemm3(a[i, 0], a[i, 1], a[i, 2], b[0, j], b[1, j], b[2, j])
                else:
                    out[i, j] = dot3(a[i, 0], a[i, 1], a[i, 2], b[0, j], b[1, j], b[2, j])
        return out

    @numba.njit
    def projected(h, p):  # h (M, 4) @ p.T, M >= 2
        out = np.empty((h.shape[0], 3))
        for i in range(h.shape[0]):
            for j in range(3):
                out[i, j] = gemm4(h[i, 0], h[i, 1], h[i, 2], h[i, 3], p[j, 0], p[j, 1],
                                  p[j, 2], p[j, 3])
        return out

    @numba.njit
    def along(a, x):  # a (M, 3) @ x (3,)
        out = np.empty(a.shape[0])
        for i in range(a.shape[0]):
            if len(a) >= 2:
                out[i] = gemv3(a[i, 0], a[i, 1], a[i, 2], x[0], x[1], x[2])
            else:
                out[i] = dot3(a[i, 0], a[i, 1], a[i, 2], x[0], x[1], x[2])
        return out

    @numba.njit
    def turned(d, c, s):  # d (M, 3) @ rot_y, and rot_y.T @ d[0]
        out = np.empty(d.shape)
        for i in range(d.shape[0]):
            out[i] = times_rot_y(c, s, d[i, 0], d[i, 1], d[i, 2], d.shape[0])
        return out, rotated_back(c, s, d[0, 0], d[0, 1], d[0, 2])

    rng = np.random.default_rng(0)
    for _ in range(400):
        m = int(rng.choice([1, 2, 3, 5, 8, 20, 600]))
        a, b, x = _awkward(rng, (m, 3)), _awkward(rng, (3, 3)), _awkward(rng, 3)
        assert _same_bits(times(a, b, False), a @ b)
        assert _same_bits(times(a, b, True), a @ b.T)
        assert _same_bits(along(a, x), a @ x)
        h, p = _awkward(rng, (m + 1, 4)), _awkward(rng, (3, 4))
        assert _same_bits(projected(h, p), h @ p.T)
        ry = float(rng.uniform(-4, 4))
        R = rot_y(ry)
        rows, back = turned(a, np.cos(ry), np.sin(ry))
        assert _same_bits(rows, a @ R) and _same_bits(np.array(back), R.T @ a[0])


def test_compiled_normal_draws_are_numpys_and_leave_the_generator_where_numpy_does():
    from cdr.synthetic.normal_draws import normal, standard_normal_f32

    for seed in range(40):
        ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(3):
            n = int(ours.integers(1, 200_000))
            theirs.integers(1, 200_000)
            assert np.array_equal(standard_normal_f32(ours, n),
                                  theirs.standard_normal(n, dtype=np.float32))
            assert np.array_equal(normal(ours, 0.5, 0.02, n // 3), theirs.normal(0.5, 0.02, n // 3))
            # a pending half word (32-bit draws) and what follows
            assert ours.integers(0, 9, size=seed % 3, dtype=np.uint32).tolist() == theirs.integers(
                0, 9, size=seed % 3, dtype=np.uint32).tolist()
        assert ours.random() == theirs.random()


def test_compiled_fmod_and_mod_are_numpys():
    import numba

    from cdr.synthetic.surface import _fmod, _mod

    @numba.njit
    def both(a, b):
        f, m = np.empty(len(a)), np.empty(len(a))
        for i in range(len(a)):
            f[i], m[i] = _fmod(a[i], b[i]), _mod(a[i], b[i])
        return f, m

    rng = np.random.default_rng(1)
    n = 200_000
    a = rng.normal(size=n) * np.exp(rng.normal(size=n) * 8)
    b = rng.normal(size=n) * np.exp(rng.normal(size=n) * 4)
    a[:1000] = b[:1000] * rng.integers(-50, 50, 1000)  # exact multiples
    a[1000:1010] = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e308, -1e308, 5e-324, -5e-324, 1.0]
    b[1010:1020] = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e-308, 1e308, 5e-324, 3.0, 0.3]
    f, m = both(a, b)
    with np.errstate(all="ignore"):
        assert _same_bits(f, np.fmod(a, b)) and _same_bits(m, np.mod(a, b))


def test_shadow_masks_blurred_in_windows_are_the_whole_image_blurs():
    import cv2

    from cdr.synthetic.shadows import _softened

    rng = np.random.default_rng(2)
    for _ in range(60):
        mask = np.zeros((375, 1242), dtype=np.uint8)
        for _ in range(int(rng.integers(0, 6))):
            corners = (rng.uniform([-100, -50], [1342, 425]) + rng.normal(0, 40, (6, 2))) * 16
            cv2.fillConvexPoly(mask, cv2.convexHull(corners.astype(np.int32)), 255,
                               lineType=cv2.LINE_AA, shift=4)
        sigma = float(rng.choice([1.0, 2.0, rng.uniform(0.1, 4.0)]))
        whole = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), sigma)
        assert np.array_equal(_softened(mask, sigma).view(np.uint32), whole.view(np.uint32))


def test_weighted_choices_are_numpys():
    from cdr.synthetic.rig import choose, cumulative

    for seed in range(200):
        ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
        weights = ours.random(1 + seed % 9) + 0.01
        theirs.random(1 + seed % 9)
        cdf = cumulative(weights.tolist())
        for _ in range(5):
            assert choose(ours, cdf) == theirs.choice(len(weights), p=weights / weights.sum())
        assert ours.random() == theirs.random()
