"""Generating the data set: frames in KITTI's object layout, restartable, in worker processes.

Frame i is drawn from its own random streams, seeded by (seed, i, sensor), so a frame's bytes
do not depend on which process made it, on the order, or on the other frames. Every file is
written atomically and `label_2` last: a frame with a label file is complete, and an
interrupted run resumes with the frames it lacks."""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from cdr.data.boxes import COCO_NAMES, DEFAULT_CONF_THRESHOLD, read_labels
from cdr.data.readers import read_text_lines
from cdr.errors import DataError
from cdr.io import atomic_path, atomic_save_npy, atomic_write_json, atomic_write_text, cache_lock
from cdr.synthetic.detector import detect
from cdr.synthetic.formats import calib_text, label_lines
from cdr.synthetic.monodepth import scaled_disparity
from cdr.synthetic.params import as_plain, check_params
from cdr.synthetic.render import render
from cdr.synthetic.scanner import scan
from cdr.synthetic.scene import sample_scene

log = logging.getLogger(__name__)

#: independent random streams of a frame: changing the detector's settings changes no image
STREAMS = {"scene": 0, "camera": 1, "lidar": 2, "detector": 3, "disparity": 4}
SPLIT_STREAM = 99
#: the frame's files, in writing order (label_2 last: it marks the frame complete)
FOLDERS = ("image_2", "calib", "velodyne", "yolo", "monodepth2", "label_2")


def frame_id(index: int) -> str:
    return f"{index:06d}"


def frame_paths(root: Path, index: int) -> dict[str, Path]:
    base, fid = root / "training", frame_id(index)
    return {"image_2": base / "image_2" / f"{fid}.png", "calib": base / "calib" / f"{fid}.txt",
            "velodyne": base / "velodyne" / f"{fid}.bin",
            "yolo": base / "yolo" / f"{fid}.txt",
            "monodepth2": base / "monodepth2" / f"{fid}_disp.npy",
            "label_2": base / "label_2" / f"{fid}.txt"}


def _rng(seed: int, index: int, stream: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index, STREAMS[stream]]))


def generate_frame(p, root: Path, index: int) -> None:
    """Draw frame `index` and write its files."""
    scene = sample_scene(p, _rng(p.seed, index, "scene"))
    rendered = render(scene, p, _rng(p.seed, index, "camera"))
    points = scan(scene, p, _rng(p.seed, index, "lidar"))
    detections = detect(scene, rendered.views, p, _rng(p.seed, index, "detector"))
    disparity = scaled_disparity(rendered.depth, p, _rng(p.seed, index, "disparity"))
    paths = frame_paths(root, index)
    ok, png = cv2.imencode(".png", cv2.cvtColor(rendered.image, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, p.image.png_compression])
    if not ok:
        raise RuntimeError(f"{paths['image_2']}: PNG encoding failed")
    with atomic_path(paths["image_2"]) as tmp:
        tmp.write_bytes(png.tobytes())
    atomic_write_text(paths["calib"], calib_text(scene.rig))
    with atomic_path(paths["velodyne"]) as tmp:
        tmp.write_bytes(points.astype("<f4").tobytes())
    # YOLOv5 writes no file for a frame without detections
    if detections:
        W, H = scene.rig.width, scene.rig.height
        atomic_write_text(paths["yolo"], "".join(d.line(W, H) + "\n" for d in detections))
    elif paths["yolo"].exists():
        paths["yolo"].unlink()
    atomic_save_npy(paths["monodepth2"], disparity)
    lines = label_lines(scene.rig, scene.objects, rendered.views, p.labels)
    atomic_write_text(paths["label_2"], "".join(line + "\n" for line in lines))


class _Generate:
    """Picklable frame job for the pool."""

    def __init__(self, p, root: Path):
        self.p, self.root = p, root

    def __call__(self, index: int) -> int:
        generate_frame(self.p, self.root, index)
        return index


def _init_worker():
    cv2.setNumThreads(1)


def _pool(num_workers: int):
    """Worker processes started from a fresh server process, not forked from the caller: a
    child forked from a process whose OpenCV thread pool has run can hang in OpenCV. The
    server imports the generator once; its forks start at once."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn").Pool(num_workers, initializer=_init_worker)
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    return ctx.Pool(num_workers, initializer=_init_worker)


def split_lists(p) -> tuple[list[str], list[str]]:
    """Frame ids of ImageSets/pool.txt and test.txt: a seeded random test share."""
    rng = np.random.default_rng(np.random.SeedSequence([p.seed, SPLIT_STREAM]))
    n_test = int(round(p.frames * p.test_fraction))
    test = set(rng.permutation(p.frames)[:n_test].tolist())
    pool = [frame_id(i) for i in range(p.frames) if i not in test]
    return pool, [frame_id(i) for i in sorted(test)]


def _first_difference(a, b, key: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k, "<missing>") != b.get(k, "<missing>"):
                return _first_difference(a.get(k, "<missing>"), b.get(k, "<missing>"),
                                         f"{key}.{k}" if key else k)
    return f"{key}: {a!r} here, {b!r} asked for"


def _claim(root: Path, plain: dict) -> None:
    """Write params.json into a new folder, or check that the folder was made with these."""
    params_path = root / "params.json"
    if params_path.exists():
        try:
            old = json.loads(params_path.read_text())
        except (OSError, ValueError) as err:
            raise DataError(params_path, f"unreadable ({err})", "bad_synthetic_root") from None
        if old != plain:
            raise DataError(root, "holds a synthetic data set made with other parameters ("
                            f"{_first_difference(old, plain)}); use another data.root or "
                            "remove the folder", "synthetic_params_differ")
        return
    if root.exists() and any(root.iterdir()):
        raise DataError(root, "is not empty and has no params.json: not a synthetic data set "
                        "folder; use another data.root", "bad_synthetic_root")
    atomic_write_json(params_path, plain)


def ensure_dataset(root: Path, params, num_workers: int) -> None:
    """Generate the synthetic data set described by `params` (the `data.synthetic` config
    node) into `root`, keeping complete frames; a no-op when it is complete."""
    p = check_params(params)
    root = Path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    # beside the root, not in it (a new root must be empty); a second process waits, then
    # finds the data set complete
    with cache_lock(root.parent / f".{root.name}.lock", f"the synthetic data set {root}"):
        _ensure_dataset(root, p, num_workers)


def _ensure_dataset(root: Path, p, num_workers: int) -> None:
    plain = as_plain(p)
    _claim(root, plain)
    todo = [i for i in range(p.frames) if not frame_paths(root, i)["label_2"].exists()]
    sets = root / "ImageSets"
    if not todo and (sets / "test.txt").exists():
        log.info("synthetic data set %s is complete (%d frames)", root, p.frames)
        return
    if len(todo) < p.frames:
        print(f"synthetic data {root}: resuming, {p.frames - len(todo)} of {p.frames} frames "
              "already complete", file=sys.stderr)
    job = _Generate(p, root)
    bar = dict(total=len(todo), desc=f"synthetic {root.name}", unit="frame", file=sys.stderr,
               smoothing=0.1)
    if num_workers <= 0:
        for i in tqdm(todo, **bar):
            job(i)
    else:
        with _pool(num_workers) as pool:
            for _ in tqdm(pool.imap_unordered(job, todo), **bar):
                pass
    pool_ids, test_ids = split_lists(p)
    atomic_write_text(sets / "pool.txt", "".join(f"{i}\n" for i in pool_ids))
    atomic_write_text(sets / "test.txt", "".join(f"{i}\n" for i in test_ids))
    summary = dataset_summary(root, p)
    atomic_write_json(root / "summary.json", summary)
    print(format_summary(summary, plain), file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# Summary


@dataclass(frozen=True)
class _Counts:
    labels: Counter
    detections: Counter
    kept: Counter


def _count(root: Path, frames: int) -> _Counts:
    labels, detections, kept = Counter(), Counter(), Counter()
    for i in range(frames):
        paths = frame_paths(root, i)
        labels.update(o.type for o in read_labels(paths["label_2"]))
        if paths["yolo"].exists():
            for line in read_text_lines(paths["yolo"]):
                coco, *_, conf = line.split()
                detections[COCO_NAMES[int(coco)]] += 1
                if float(conf) > DEFAULT_CONF_THRESHOLD:
                    kept[COCO_NAMES[int(coco)]] += 1
    return _Counts(labels, detections, kept)


def dataset_summary(root: Path, p) -> dict:
    counts = _count(root, p.frames)
    sizes = {}
    for kind in FOLDERS:
        folder = root / "training" / kind
        sizes[kind] = sum(f.stat().st_size for f in folder.iterdir()) if folder.is_dir() else 0
    total = sum(sizes.values())
    return {
        "root": str(root), "frames": p.frames,
        "label_objects": dict(sorted(counts.labels.items())),
        "detections": dict(sorted(counts.detections.items())),
        f"detections_above_{DEFAULT_CONF_THRESHOLD}": dict(sorted(counts.kept.items())),
        "bytes_per_frame": {k: v / p.frames for k, v in sizes.items()},
        "total_bytes": total,
    }


def _flatten(node, prefix: str = "") -> list[str]:
    if isinstance(node, dict):
        return [line for k, v in node.items() for line in _flatten(v, f"{prefix}{k}.")]
    return [f"{prefix[:-1]} = {node}"]


def format_summary(summary: dict, plain: dict) -> str:
    mb = summary["total_bytes"] / summary["frames"] / 1e6
    kept_key = next(k for k in summary if k.startswith("detections_above"))
    lines = [f"synthetic data set {summary['root']}: {summary['frames']} frames, "
             f"{mb:.2f} MB a frame ({summary['total_bytes'] / 1e9:.2f} GB)",
             "  label objects: " + ", ".join(f"{k} {v}" for k, v in
                                             summary["label_objects"].items()),
             "  detections: " + ", ".join(f"{k} {v}" for k, v in summary["detections"].items()),
             f"  {kept_key.replace('_', ' ')}: " + ", ".join(
                 f"{k} {v}" for k, v in summary[kept_key].items()),
             "  bytes a frame: " + ", ".join(f"{k} {v / 1e3:.0f} kB" for k, v in
                                             summary["bytes_per_frame"].items()),
             "  parameters:"]
    lines += [f"    {line}" for line in _flatten(plain)]
    return "\n".join(lines) + "\n"
