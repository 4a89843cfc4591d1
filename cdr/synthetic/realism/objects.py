"""The objects of one KITTI-layout root as the realism report measures them: prepared by the
project's own preparation (`cdr.data.prepare`), so both worlds get the same integer boxes and
the same LIDAR ground truth, then joined with their label lines and crop statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cdr.data.boxes import BoxDropped, integer_box, read_labels
from cdr.data.crops import CropSpec
from cdr.data.kitti_object import split_root
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_image_rgb
from cdr.errors import DataError
from cdr.synthetic.realism.stats import crop_statistics


def prepare_root(root: Path, boxes: str, cache_dir: Path, num_workers: int):
    """The object table `prepare` builds from a KITTI-layout root (a synthetic root brings its
    detections and disparities)."""
    training = split_root(root)
    detections = training / "yolo"
    disparities = training / "monodepth2"
    spec = DataSpec(name=f"realism_{Path(root).name}_{boxes}", root=str(root), boxes=boxes,
                    detections=str(detections) if detections.is_dir() else None,
                    disparities=str(disparities) if disparities.is_dir() else None,
                    cache_dir=str(cache_dir), num_workers=num_workers)
    return prepare(spec, CropSpec()).load_table()


def label_objects(root: Path, table) -> dict[str, np.ndarray]:
    """Per prepared label-box object: its class, KITTI type, box, LIDAR distance and f_y (the
    table's), its label line's dimensions, alpha, rotation_y, truncation and occlusion, and
    the colour statistics of its pixels."""
    base = split_root(root)
    cols = {k: [] for k in ("cls", "type", "w_box", "h_box", "distance", "fy", "h", "w", "l",
                            "alpha", "rotation_y", "truncated", "occluded", "mean_rgb",
                            "sd_rgb", "rms_contrast", "edge_density", "frame", "box")}
    rows_by_frame: dict[str, list[int]] = {}
    for i, frame in enumerate(table["frame"]):
        rows_by_frame.setdefault(str(frame), []).append(i)
    for frame, rows in rows_by_frame.items():
        image = read_image_rgb(Path(root) / table["image"][rows[0]])
        height, width = image.shape[:2]
        by_box = {}
        for obj in read_labels(base / "label_2" / f"{frame}.txt"):
            try:
                key = (obj.type, *integer_box(*obj.box, width, height))
            except BoxDropped:  # prepare dropped it too: not in the table
                continue
            by_box.setdefault(key, obj)
        for i in rows:
            box = tuple(int(table[c][i]) for c in ("x1", "y1", "x2", "y2"))
            obj = by_box.get((str(table["label_type"][i]), *box))
            if obj is None:
                raise DataError(base / "label_2" / f"{frame}.txt", f"no label line for the "
                                f"prepared box {box}", "realism_label_missing")
            stats = crop_statistics(image, box)
            for k, v in (("cls", int(table["cls"][i])), ("type", obj.type),
                         ("w_box", box[2] - box[0]), ("h_box", box[3] - box[1]),
                         ("distance", float(table["distance"][i])),
                         ("fy", float(table["fy"][i])), ("h", obj.dimensions[0]),
                         ("w", obj.dimensions[1]), ("l", obj.dimensions[2]),
                         ("alpha", obj.alpha), ("rotation_y", obj.rotation_y),
                         ("truncated", obj.truncated), ("occluded", obj.occluded),
                         ("frame", frame), ("box", box), *stats.items()):
                cols[k].append(v)
    return {k: np.array(v) if k not in ("type", "frame", "box") else v
            for k, v in cols.items()}


def detection_objects(table) -> dict[str, np.ndarray]:
    """Per prepared detection (confidence > the threshold, with ground truth): class, box
    height, LIDAR distance and f_y."""
    return {"cls": np.asarray(table["cls"], dtype=np.int64),
            "h_box": np.asarray(table["y2"] - table["y1"], dtype=np.float64),
            "distance": np.asarray(table["distance"], dtype=np.float64),
            "fy": np.asarray(table["fy"], dtype=np.float64)}


def implied_height(objs) -> np.ndarray:
    """d · h_box / f_y: the height the pinhole model gives an object of this box and distance
    (PAPER.md's prior inverted)."""
    return objs["distance"] * objs["h_box"] / objs["fy"]
