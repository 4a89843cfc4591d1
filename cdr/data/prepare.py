"""Data preparation: frames -> object table (ground truth, boxes, baseline) -> crop cache.

`prepare(spec)` is the whole step; the CLI `prepare.py` and `run(cfg)` call it. Frames are
spread over worker processes in chunks; each finished chunk is saved atomically under the
cache folder, so an interrupted run resumes where it stopped and ends with the same bytes as
an uninterrupted one. The table and crops are built once per cache key under a file lock:
parallel jobs wait for the first and reuse its files."""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import pickle
import shutil
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cdr.classes import CLASS_NAMES
from cdr.data import layouts
from cdr.data.baseline import baseline_depth
from cdr.data.boxes import DEFAULT_CONF_THRESHOLD, Box, detection_boxes, label_boxes, read_labels
from cdr.data.crops import CropSpec, crop_frames
from cdr.data.frame import Frame
from cdr.data.lidar import (
    DEPTH_VALUES,
    MARGIN,
    MAX_DEPTH,
    MIN_DEPTH,
    band_mean,
    box_distance,
    lidar_pixels,
)
from cdr.data.readers import read_image_rgb, read_velodyne
from cdr.data.table import read_table, write_table
from cdr.errors import DataError
from cdr.io import (
    atomic_path,
    atomic_save_npy,
    atomic_write_json,
    atomic_write_text,
    cache_lock,
    file_hash,
    stable_hash,
)

log = logging.getLogger(__name__)

#: bumped when the table's content rules change, so old caches are rebuilt
TABLE_CODE_VERSION = 1
#: frames per resumable chunk
CHUNK_FRAMES = 64

#: drops that are selection, not problems: counted silently
SILENT_REASONS = frozenset({"type_not_used", "class_not_used", "below_threshold",
                            "no_depth_in_box", "no_depth_in_band"})
BOX_SOURCES = ("labels", "detections")


@dataclass
class DataSpec:
    """Everything preparation depends on (plain Python; Hydra's `data` config maps onto it)."""
    name: str
    root: str
    layout: str = "kitti_object"
    boxes: str = "labels"
    #: folder of YOLO text files (mirroring the frame keys), or "beside" the images
    detections: str | None = None
    #: folder of Monodepth2 `_disp.npy` / `_depth.npy` files, or "beside"; None: no baseline
    disparities: str | None = None
    conf_threshold: float = DEFAULT_CONF_THRESHOLD
    #: split-list files; without any, every frame is pool
    pool_lists: list[str] = field(default_factory=list)
    test_lists: list[str] = field(default_factory=list)
    depth_value: str = "velodyne_x"
    max_depth: float = MAX_DEPTH
    min_depth: float = MIN_DEPTH
    margin: float = MARGIN
    cache_dir: str = "cache"
    num_workers: int = 2
    strict: bool = False

    def __post_init__(self):
        if self.layout not in layouts.LAYOUTS:
            raise ValueError(f"layout: must be one of {sorted(layouts.LAYOUTS)}, "
                             f"got {self.layout!r}")
        if self.boxes not in BOX_SOURCES:
            raise ValueError(f"boxes: must be one of {BOX_SOURCES}, got {self.boxes!r}")
        if self.boxes == "detections" and not self.detections:
            raise ValueError("detections: a folder (or 'beside') is needed with "
                             "data.boxes=detections")
        if self.depth_value not in DEPTH_VALUES:
            raise ValueError(f"depth_value: must be one of {DEPTH_VALUES}, "
                             f"got {self.depth_value!r}")
        if self.num_workers < 0:
            raise ValueError(f"num_workers: must be >= 0, got {self.num_workers}")

    def table_key(self, frame_keys: list[str]) -> str:
        """Hash of every input of the table: settings, list contents, the frames found."""
        lists = {kind: [(str(p), file_hash(p) if Path(p).is_file() else None) for p in paths]
                 for kind, paths in (("pool", self.pool_lists), ("test", self.test_lists))}
        return stable_hash({
            "root": str(Path(self.root).resolve()), "layout": self.layout, "boxes": self.boxes,
            "detections": _resolved(self.detections), "disparities": _resolved(self.disparities),
            "conf_threshold": self.conf_threshold, "lists": lists,
            "depth": [self.depth_value, self.max_depth, self.min_depth, self.margin],
            "frames": frame_keys, "version": TABLE_CODE_VERSION})


def _resolved(folder: str | None) -> str | None:
    if folder in (None, "", "beside"):
        return folder or None
    return str(Path(folder).resolve())


@dataclass
class FrameResult:
    """What one worker returns for one frame."""
    frame_key: str
    rows: list[dict] = field(default_factory=list)
    crops: np.ndarray | None = None
    #: per dropped object: (reason, message)
    drops: list[tuple[str, str]] = field(default_factory=list)
    #: the frame was left out: (reason, message)
    error: tuple[str, str] | None = None
    n_lidar_in_image: int = 0
    baseline_invalid: int = 0


def _side_file(frame: Frame, folder: str | None, suffix: str) -> Path | None:
    """A per-frame file in a tree that mirrors the frame keys, or beside the image."""
    if not folder:
        return None
    if folder == "beside":
        return frame.image_path.with_name(frame.frame + suffix)
    return Path(folder) / f"{frame.frame_key}{suffix}"


def _disparity_file(frame: Frame, folder: str | None) -> Path | None:
    for suffix in ("_disp.npy", "_depth.npy"):
        path = _side_file(frame, folder, suffix)
        if path is not None and path.is_file():
            return path
    return None


def process_frame(spec: DataSpec, crop: CropSpec, ref: layouts.FrameRef) -> FrameResult:
    """Ground truth, baseline and crops of one frame's objects. Never raises on bad data:
    problems come back in the result."""
    result = FrameResult(frame_key=ref.frame_key)
    try:
        frame = layouts.load_frame(ref)
        image = read_image_rgb(frame.image_path)
        height, width = image.shape[:2]
        if frame.image_size is not None and frame.image_size != (width, height):
            raise DataError(frame.image_path, f"image is {width}x{height}, calibration says "
                            f"{frame.image_size[0]}x{frame.image_size[1]}", "size_mismatch")
        points = read_velodyne(frame.velodyne_path)

        def on_drop(reason, message):
            result.drops.append((reason, message))

        if spec.boxes == "labels":
            if frame.label_path is None:
                raise DataError(frame.image_path, "this layout has no label files; use "
                                "data.boxes=detections", "missing_label")
            boxes = label_boxes(read_labels(frame.label_path, on_drop), width, height,
                                frame.label_path, on_drop)
        else:
            det_path = _side_file(frame, spec.detections, ".txt")
            if det_path.is_file():
                boxes = detection_boxes(det_path, width, height, on_drop, spec.conf_threshold)
            else:  # YOLO writes no file for a frame without detections
                boxes = []
                result.drops.append(("frame_without_detections", f"{det_path}: no detections"))
        lidar = lidar_pixels(points, frame.velo_to_image(), width, height, spec.depth_value)
        result.n_lidar_in_image = int((lidar.value > 0).sum())
        base = None
        disp_path = _disparity_file(frame, spec.disparities)
        if disp_path is not None:
            base = baseline_depth(disp_path, width, height)
            result.baseline_invalid = base.n_invalid
        kept: list[Box] = []
        for box in boxes:
            gt = band_mean(lidar.in_box(box.x1, box.y1, box.x2, box.y2), spec.max_depth,
                           spec.min_depth, spec.margin)
            if gt.reason:
                result.drops.append((gt.reason, f"{frame.frame_key}: box ({box.x1}, {box.y1}, "
                                     f"{box.x2}, {box.y2}) has no ground truth ({gt.reason})"))
                continue
            baseline = float("nan")
            if base is not None:
                baseline = box_distance(base.depth, box.x1, box.y1, box.x2, box.y2,
                                        spec.max_depth, spec.min_depth, spec.margin).distance
            kept.append(box)
            result.rows.append({
                "frame_key": frame.frame_key, "frame": frame.frame, "drive": frame.drive,
                "source_split": frame.source_split, "split": frame.split,
                "image": frame.image_path.relative_to(Path(spec.root)).as_posix(),
                "width": width, "height": height, "cls": box.cls, "label_type": box.label_type,
                "box_source": box.box_source, "conf": box.conf, "truncated": box.truncated,
                "occluded": box.occluded, "label_z": box.label_z, "x1": box.x1, "y1": box.y1,
                "x2": box.x2, "y2": box.y2, "fx": frame.fx, "fy": frame.fy,
                "distance": gt.distance, "n_lidar": gt.n_values, "baseline": baseline})
        result.crops = crop_image_boxes(image, [(b.x1, b.y1, b.x2, b.y2) for b in kept], crop)
    except DataError as err:
        result.rows, result.crops = [], None
        result.error = (err.reason, str(err))
    return result


def crop_image_boxes(image: np.ndarray, boxes: list[tuple[int, int, int, int]], crop: CropSpec
                     ) -> np.ndarray:
    """uint8 (N, 3, S, S) crops of integer boxes in one (H, W, 3) RGB image."""
    if not boxes:
        return np.zeros((0, 3, crop.side, crop.side), dtype=np.uint8)
    # a channels-last view, no copy: the uint8 resize kernel is fastest on it
    frame = torch.from_numpy(image).permute(2, 0, 1)[None]
    b = torch.tensor(boxes, dtype=torch.int64)
    with torch.no_grad():
        out = crop_frames(frame, b, torch.zeros(len(b), dtype=torch.int64), crop)
    return out.numpy()


# ---------------------------------------------------------------------------------------------
# Worker pool


def _init_worker():
    import cv2
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _map_frames(fn: Callable, items: list, num_workers: int, desc: str):
    """Ordered results of fn over items, in worker processes when num_workers > 0."""
    if num_workers == 0 or len(items) <= 1:
        for item in tqdm(items, desc=desc, unit="frame", leave=False, file=sys.stderr):
            yield fn(item)
        return
    # forkserver, not fork: a process forked after torch ran a parallel op inherits a broken
    # OpenMP pool and hangs. The server imports this module once (preload), single-threaded,
    # and forks the workers from that clean state.
    ctx = mp.get_context("forkserver" if sys.platform.startswith("linux") else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload([__name__])
    with ctx.Pool(num_workers, initializer=_init_worker) as pool:
        it = pool.imap(fn, items, chunksize=4)
        yield from tqdm(it, total=len(items), desc=desc, unit="frame", leave=False,
                        file=sys.stderr)


class _Call:
    """Picklable partial for the pool."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __call__(self, item):
        return self.fn(*self.args, item)


# ---------------------------------------------------------------------------------------------
# The cache


@dataclass
class Prepared:
    """A prepared data set: the object table and the crops of one crop spec."""
    root: Path
    table_dir: Path
    table_path: Path
    summary: dict
    crop_spec: CropSpec
    crops_dir: Path
    #: whether this call built the table (False: another run had, and it was reused)
    built: bool = False

    def crops_path(self, source_split: str) -> Path:
        return self.crops_dir / f"crops_{source_split}.npy"

    def load_table(self):
        return read_table(self.table_path)

    def load_crops(self, source_split: str, mmap: bool = False) -> np.ndarray:
        return np.load(self.crops_path(source_split), mmap_mode="r" if mmap else None)


def crop_key(table_path: Path, crop: CropSpec) -> str:
    return stable_hash({"table": file_hash(table_path), "crop": crop.as_dict()})


def prepare(spec: DataSpec, crop: CropSpec) -> Prepared:
    """Build (or reuse) the object table and the crop cache of `spec` and `crop`."""
    refs, list_report = layouts.list_frames(spec)
    key = spec.table_key([r.frame_key for r in refs])
    table_dir = Path(spec.cache_dir) / spec.name / f"table-{key}"
    table_dir.mkdir(parents=True, exist_ok=True)
    with cache_lock(table_dir / ".lock", f"the object table and crops of {spec.name}"):
        table_path = table_dir / "objects.csv"
        built = not table_path.exists()
        if built:
            _build_table(spec, crop, refs, list_report, table_dir)
        else:
            log.info("reusing object table %s", table_path)
        summary = json.loads((table_dir / "summary.json").read_text())
        crops_dir = table_dir / f"crops-{crop_key(table_path, crop)}"
        if not (crops_dir / "done.json").exists():
            _build_crops(spec, crop, table_path, crops_dir, table_dir)
    return Prepared(root=Path(spec.root), table_dir=table_dir, table_path=table_path,
                    summary=summary, crop_spec=crop, crops_dir=crops_dir, built=built)


def _build_table(spec: DataSpec, crop: CropSpec, refs: list, list_report: dict,
                 table_dir: Path) -> None:
    parts_dir = table_dir / f"parts-{stable_hash(crop.as_dict())}"
    parts_dir.mkdir(exist_ok=True)
    chunks = [refs[i:i + CHUNK_FRAMES] for i in range(0, len(refs), CHUNK_FRAMES)]
    todo = [i for i in range(len(chunks)) if not (parts_dir / f"{i:05d}.pkl").exists()]
    if len(todo) < len(chunks):
        log.info("resuming preparation: %d of %d chunks already done", len(chunks) - len(todo),
                 len(chunks))
    todo_refs = [ref for i in todo for ref in chunks[i]]
    results = _map_frames(_Call(process_frame, spec, crop), todo_refs, spec.num_workers,
                          f"prepare {spec.name}")
    for i in todo:
        part = []
        for _ in chunks[i]:
            res = next(results)
            _report(res, spec.strict)
            part.append(res)
        with atomic_path(parts_dir / f"{i:05d}.pkl") as tmp:
            tmp.write_bytes(pickle.dumps(part, protocol=4))
    results = [r for i in range(len(chunks))
               for r in pickle.loads((parts_dir / f"{i:05d}.pkl").read_bytes())]
    rows, crops_by_split = [], {"pool": [], "test": []}
    for res in results:
        for row, crop_arr in zip(res.rows, res.crops if res.crops is not None else []):
            row["object_id"] = len(rows)
            rows.append(row)
            crops_by_split[row["source_split"]].append(crop_arr)
    summary = _summary(spec, crop, refs, list_report, results, rows)
    # the crops of this pass are written first; the table's rename is the commit point
    table_tmp = table_dir / "objects.csv.building"
    write_table(table_tmp, rows)
    crops_dir = table_dir / f"crops-{crop_key(table_tmp, crop)}"
    _write_crops(crops_dir, crop, crops_by_split)
    atomic_write_json(table_dir / "summary.json", summary)
    atomic_write_text(table_dir / "summary.txt", format_summary(summary))
    os.replace(table_tmp, table_dir / "objects.csv")
    shutil.rmtree(parts_dir)
    print(format_summary(summary), file=sys.stderr)


def _write_crops(crops_dir: Path, crop: CropSpec, crops_by_split: dict) -> None:
    crops_dir.mkdir(exist_ok=True)
    empty = np.zeros((0, 3, crop.side, crop.side), dtype=np.uint8)
    counts = {}
    for split, arrs in crops_by_split.items():
        arr = np.stack(arrs) if arrs else empty
        atomic_save_npy(crops_dir / f"crops_{split}.npy", arr)
        counts[split] = len(arr)
    atomic_write_json(crops_dir / "done.json", {"crop": crop.as_dict(), "counts": counts})


def _build_crops(spec: DataSpec, crop: CropSpec, table_path: Path, crops_dir: Path,
                 table_dir: Path) -> None:
    """Crops of an existing table for another crop spec (decodes each frame once)."""
    table = read_table(table_path)
    frames: dict[str, list[int]] = {}
    for i, image in enumerate(table["image"]):
        frames.setdefault(image, []).append(i)
    items = [(image, [tuple(int(table[c][i]) for c in ("x1", "y1", "x2", "y2")) for i in idx])
             for image, idx in frames.items()]
    out = [None] * len(table)
    results = _map_frames(_Call(_crop_item, str(spec.root), crop), items, spec.num_workers,
                          f"crops {spec.name}")
    for idx, crops in zip(frames.values(), results):
        for i, c in zip(idx, crops):
            out[i] = c
    by_split = {"pool": [], "test": []}
    for i, split in enumerate(table["source_split"]):
        by_split[split].append(out[i])
    _write_crops(crops_dir, crop, by_split)


def _crop_item(root: str, crop: CropSpec, item) -> np.ndarray:
    image, boxes = item
    return crop_image_boxes(read_image_rgb(Path(root) / image), boxes, crop)


# ---------------------------------------------------------------------------------------------
# Reporting


def _report(res: FrameResult, strict: bool) -> None:
    problems = [res.error] if res.error else []
    problems += [d for d in res.drops if d[0] not in SILENT_REASONS]
    for reason, message in problems:
        if strict:
            raise DataError(message.split(": ", 1)[0], message.split(": ", 1)[-1], reason)
        log.warning("%s", message)


def _summary(spec: DataSpec, crop: CropSpec, refs, list_report: dict, results, rows) -> dict:
    per_class = {split: Counter() for split in ("pool", "test")}
    for row in rows:
        per_class[row["source_split"]][CLASS_NAMES[row["cls"]]] += 1
    dropped = Counter(reason for r in results for reason, _ in r.drops)
    frames_left_out = Counter(r.error[0] for r in results if r.error)
    problems = [r.error[1] for r in results if r.error]
    problems += [m for r in results for reason, m in r.drops if reason not in SILENT_REASONS]
    lidar = [r.n_lidar_in_image for r in results if not r.error]
    return {
        "data": asdict(spec), "crop": crop.as_dict(),
        "frames": {"listed": len(refs), "prepared": len(refs) - sum(frames_left_out.values()),
                   "left_out": dict(frames_left_out), **list_report},
        "objects": {"total": len(rows),
                    "per_class": {s: {n: per_class[s][n] for n in CLASS_NAMES if per_class[s][n]}
                                  for s in per_class},
                    "with_baseline": int(sum(np.isfinite(r["baseline"]) for r in rows))},
        "dropped_objects": dict(sorted(dropped.items())),
        "lidar_values_in_image": {"mean": float(np.mean(lidar)) if lidar else 0.0,
                                  "min": int(min(lidar, default=0)),
                                  "max": int(max(lidar, default=0))},
        "baseline_invalid_values": int(sum(r.baseline_invalid for r in results)),
        "problems": problems,
    }


def format_summary(summary: dict) -> str:
    """The summary as a short human-readable text."""
    f, o = summary["frames"], summary["objects"]
    lines = [f"data set {summary['data']['name']}: {f['prepared']} of {f['listed']} frames "
             f"prepared, {o['total']} objects ({o['with_baseline']} with a baseline)"]
    for split, counts in o["per_class"].items():
        if counts:
            lines.append(f"  {split:5s} " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if f["left_out"]:
        lines.append("  frames left out: " + ", ".join(f"{k} {v}" for k, v in f["left_out"].items()))
    for key in ("skipped_right_camera", "missing_frames"):
        if f.get(key):
            lines.append(f"  {key.replace('_', ' ')}: {f[key]}")
    if summary["dropped_objects"]:
        lines.append("  objects dropped: " + ", ".join(
            f"{k} {v}" for k, v in summary["dropped_objects"].items()))
    if summary["baseline_invalid_values"]:
        lines.append(f"  invalid Monodepth2 values (not averaged): "
                     f"{summary['baseline_invalid_values']}")
    if summary["problems"]:
        lines.append(f"  {len(summary['problems'])} problems (see summary.json):")
        lines += [f"    {p}" for p in summary["problems"][:20]]
    return "\n".join(lines) + "\n"

