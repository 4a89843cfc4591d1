"""Generating the data set: frames in KITTI's object layout, restartable, in worker processes.

Frame i is drawn from its own random streams, seeded by (seed, i, sensor), so a frame's bytes
do not depend on which process made it, on the order, or on the other frames. Every file is
written atomically and `label_2` last: a frame with a label file is complete, and an
interrupted run resumes with the frames it lacks. `manifest.json` records the size, time and
hash of every file; each use checks the frames against it, and a damaged frame is generated
again (the same bytes), never used. Within one process (a sweep's jobs) the manifest is read
once while it is unchanged (`cdr.data.memo`); the frames are checked at every use."""

from __future__ import annotations

import json
import logging
import os
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from cdr.data.boxes import COCO_NAMES, DEFAULT_CONF_THRESHOLD, read_labels
from cdr.data.memo import FileMemo
from cdr.data.readers import read_text_lines
from cdr.errors import DataError
from cdr.io import (
    MANIFEST,
    atomic_path,
    atomic_save_npy,
    atomic_write_json,
    atomic_write_text,
    cache_lock,
    file_problem,
    file_record,
    read_manifest,
)
from cdr.synthetic.detector import detect
from cdr.synthetic.formats import calib_text, label_lines
from cdr.synthetic.heap import keep_freed_memory
from cdr.synthetic.monodepth import scaled_disparity
from cdr.synthetic.params import as_plain, check_params
from cdr.synthetic.png import encode_png
from cdr.synthetic.render import render
from cdr.synthetic.scanner import scan
from cdr.synthetic.scene import sample_scene
from cdr.workers import map_unordered

log = logging.getLogger(__name__)

#: independent random streams of a frame: changing the detector's settings changes no image
STREAMS = {"scene": 0, "camera": 1, "lidar": 2, "detector": 3, "disparity": 4}
SPLIT_STREAM = 99
#: the frame's files, in writing order (label_2 last: it marks the frame complete)
FOLDERS = ("image_2", "calib", "velodyne", "yolo", "monodepth2", "label_2")
#: manifests read in this process (a KITTI-sized set's records 72 000 files)
_MANIFESTS = FileMemo(max_entries=2)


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
    with atomic_path(paths["image_2"]) as tmp:
        tmp.write_bytes(encode_png(rendered.image, p.image.png_compression))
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

    def __call__(self, index: int) -> dict:
        generate_frame(self.p, self.root, index)
        return frame_records(self.root, index)


def frame_records(root: Path, index: int) -> dict[str, dict]:
    """The manifest's records of frame `index`'s files (a frame without detections has no
    yolo file), keyed by their paths relative to `root`."""
    return {path.relative_to(root).as_posix(): file_record(path)
            for path in frame_paths(root, index).values() if path.exists()}


def _frame_index(name: str) -> int | None:
    """The frame a manifest entry belongs to ("training/image_2/000123.png" -> 123)."""
    parts = name.split("/")
    return int(parts[2][:6]) if parts[0] == "training" and len(parts) == 3 else None


def _read_manifest(root: Path) -> tuple[dict[str, dict], frozenset]:
    """The data set's records, and the frames they record (None among them: the split lists
    and the summary). Kept for the next use while the manifest is unchanged: not to be
    changed."""
    path = root / MANIFEST
    return _MANIFESTS.get(str(path), (path,), lambda: _parse_manifest(root),
                          keep=lambda read: bool(read[0]))


def _parse_manifest(root: Path) -> tuple[dict[str, dict], frozenset]:
    try:
        records = read_manifest(root)
    except FileNotFoundError:
        records = {}
    except (OSError, ValueError):
        log.warning("%s: unreadable; the frames are checked and recorded again",
                    root / MANIFEST)
        records = {}
    return records, frozenset(map(_frame_index, records))


def damaged_frames(root: Path, records: dict[str, dict]) -> dict[int | None, str]:
    """frame index (None: the split lists or the summary) -> why it does not match its
    records: a stat call per file, a hash where its time changed."""
    damaged = {}
    prefix = f"{root}/"
    for name, record in records.items():
        if _as_recorded(prefix + name, record) or (index := _frame_index(name)) in damaged:
            continue
        if problem := file_problem(root / name, record, hash_small=False):
            damaged[index] = f"{name}: {problem}"
    return damaged


def _as_recorded(path: str, record: dict) -> bool:
    """Whether the file has its recorded size and modification time, which `file_problem`
    (small files not hashed) accepts as they are: one stat call, without building a Path
    (for 72 000 files that is most of the check's time)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return st.st_size == record["bytes"] and st.st_mtime_ns == record["mtime_ns"]


def _init_worker():
    cv2.setNumThreads(1)
    keep_freed_memory()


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


#: the data set's files that are no frame's, rewritten with any generation
SET_FILES = ("ImageSets/pool.txt", "ImageSets/test.txt", "summary.json")


def _ensure_dataset(root: Path, p, num_workers: int) -> None:
    plain = as_plain(p)
    _claim(root, plain)
    records, recorded = _read_manifest(root)
    damaged = damaged_frames(root, records)
    for index, why in sorted(damaged.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
        what = "the split lists and summary are" if index is None else \
            f"frame {frame_id(index)} is"
        log.warning("synthetic data %s: %s; %s made again", root, why, what)
    recorded = recorded - set(damaged)
    unrecorded = [i for i in range(p.frames) if i not in recorded]
    # a frame with a label file and no record is whole (label_2 is written last): one made
    # before manifests existed, or by a run killed before it wrote the manifest
    complete = [i for i in unrecorded if i not in damaged
                and frame_paths(root, i)["label_2"].exists()]
    todo = sorted(set(unrecorded) - set(complete))
    if not todo and not complete and not damaged and all(n in records for n in SET_FILES):
        log.info("synthetic data set %s is complete (%d frames)", root, p.frames)
        return
    if complete:
        print(f"synthetic data {root}: recording {len(complete)} complete frames in "
              f"{MANIFEST}" + (f", making {len(todo)}" if todo else ""), file=sys.stderr)
    records = {n: r for n, r in records.items() if _frame_index(n) in recorded}
    for i in tqdm(complete, desc="recording frames", unit="frame", file=sys.stderr,
                  disable=len(complete) < 100):
        records.update(frame_records(root, i))
    job = _Generate(p, root)
    bar = dict(total=len(todo), desc=f"synthetic {root.name}", unit="frame", file=sys.stderr,
               smoothing=0.1)
    if num_workers <= 0:
        keep_freed_memory()  # this process is the generator's, as asked
    # with workers: the pool's server imports the generator once, and its forks start at
    # once; this process makes frames until then (its heap left as it is)
    frames = (map(job, todo) if num_workers <= 0 or len(todo) <= 1 else
              map_unordered(job, todo, num_workers, __name__, _init_worker))
    for frame in tqdm(frames, **bar):
        records.update(frame)
    sets = root / "ImageSets"
    pool_ids, test_ids = split_lists(p)
    atomic_write_text(sets / "pool.txt", "".join(f"{i}\n" for i in pool_ids))
    atomic_write_text(sets / "test.txt", "".join(f"{i}\n" for i in test_ids))
    summary = dataset_summary(root, p)
    atomic_write_json(root / "summary.json", summary)
    records.update((name, file_record(root / name)) for name in SET_FILES)
    atomic_write_json(root / MANIFEST, {"files": dict(sorted(records.items()))})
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
