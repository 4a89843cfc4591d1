"""Box sources: KITTI `label_2` files and YOLO text detections (docs/method.md §4).

Both end in `Box` records with integer pixel corners (ceil'd, clipped to the image). A box
that cannot be used drops that object only; the reason is counted in the summary."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from cdr.classes import COCO_TO_CLASS, KITTI_IGNORED_TYPES, KITTI_TYPE_TO_CLASS
from cdr.data.readers import read_text_lines
from cdr.errors import DataError

#: YOLOv5x confidence threshold of the paper; detections must be strictly above it
DEFAULT_CONF_THRESHOLD = 0.8
#: a corner may overshoot the image by this many pixels and is clipped; more drops the box
OVERSHOOT_PX = 1.0
#: ceil(x - EPS): float noise such as 614.0000000001 must not round up to 615
CEIL_EPS = 1e-6

#: the numeric fields of a KITTI label line, after the type
LABEL_FIELDS = ("truncated", "occluded", "alpha", "left", "top", "right", "bottom", "height",
                "width", "length", "x", "y", "z", "rotation_y", "score")

COCO_NAMES = {0: "person", 1: "bicycle", 2: "car", 3: "motorcycle", 5: "bus", 6: "train",
              7: "truck"}


@dataclass(frozen=True)
class LabelObject:
    """One line of a KITTI label file (15 fields, or 16 with a score)."""
    type: str
    truncated: float
    occluded: int
    alpha: float
    box: tuple[float, float, float, float]
    dimensions: tuple[float, float, float]  # h, w, l (metres)
    location: tuple[float, float, float]  # x, y, z of the bottom centre, camera coordinates
    rotation_y: float
    score: float | None = None


@dataclass(frozen=True)
class Box:
    """An object candidate with an integer box, before ground truth."""
    cls: int
    label_type: str
    box_source: str  # "labels" or "detections"
    x1: int
    y1: int
    x2: int
    y2: int
    conf: float | None = None
    truncated: float | None = None
    occluded: int | None = None
    label_z: float | None = None


class BoxDropped(Exception):
    """An unusable box; `reason` is its summary key, `str()` the one-line message."""

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


def read_labels(path: str | os.PathLike, on_bad_line=None) -> list[LabelObject]:
    """Parse a KITTI label file. A malformed line raises DataError naming file and line, or,
    with `on_bad_line(reason, message)`, is reported there and skipped (that object only)."""
    objects = []
    for n, line in enumerate(read_text_lines(path, "missing_label"), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            objects.append(_label_object(fields, path, n))
        except DataError as err:
            if on_bad_line is None:
                raise
            on_bad_line(err.reason, str(err))
    return objects


def _label_object(fields: list[str], path, n: int) -> LabelObject:
    if len(fields) not in (15, 16):
        raise DataError(path, f"line {n} has {len(fields)} fields, expected 15 (or 16 with "
                        "a score)", "bad_label")
    try:
        v = [float(x) for x in fields[1:]]
    except ValueError:
        raise DataError(path, f"line {n} has a non-numeric field", "bad_label") from None
    # the box corners (fields 4-7) are checked with the box (box_not_finite)
    for i in (0, 1, 2, *range(7, len(v))):
        if not math.isfinite(v[i]):
            raise DataError(path, f"line {n}: {LABEL_FIELDS[i]} is {fields[i + 1]!r}, not a "
                            "finite number", "bad_label")
    if v[1] != int(v[1]):
        raise DataError(path, f"line {n}: occluded is {fields[2]!r}, not an integer",
                        "bad_label")
    return LabelObject(
        type=fields[0], truncated=v[0], occluded=int(v[1]), alpha=v[2],
        box=(v[3], v[4], v[5], v[6]), dimensions=(v[7], v[8], v[9]),
        location=(v[10], v[11], v[12]), rotation_y=v[13],
        score=v[14] if len(v) == 15 else None)


def integer_box(x1: float, y1: float, x2: float, y2: float, width: int, height: int
                ) -> tuple[int, int, int, int]:
    """Ceil the four corners (docs/method.md §4) and clip them to the image.

    Raises BoxDropped when a corner is not finite, the box is inverted (x2 < x1 or y2 < y1),
    a corner lies more than OVERSHOOT_PX outside the image, or the rounded box has no
    area."""
    coords = (x1, y1, x2, y2)
    if not all(math.isfinite(c) for c in coords):
        raise BoxDropped("box_not_finite", f"box {coords} has a non-finite corner")
    if x2 < x1 or y2 < y1:
        axes = " and ".join(a for a, bad in (("x2 < x1", x2 < x1), ("y2 < y1", y2 < y1)) if bad)
        raise BoxDropped("box_inverted", f"box ({x1:.2f}, {y1:.2f}, {x2:.2f}, {y2:.2f}) is "
                         f"inverted ({axes})")
    if (x1 < -OVERSHOOT_PX or y1 < -OVERSHOOT_PX or x2 > width + OVERSHOOT_PX
            or y2 > height + OVERSHOOT_PX):
        raise BoxDropped("box_outside_image",
                         f"box ({x1:.2f}, {y1:.2f}, {x2:.2f}, {y2:.2f}) lies outside the "
                         f"{width}x{height} image")
    ix1, iy1, ix2, iy2 = (math.ceil(c - CEIL_EPS) for c in coords)
    ix1, ix2 = min(max(ix1, 0), width), min(max(ix2, 0), width)
    iy1, iy2 = min(max(iy1, 0), height), min(max(iy2, 0), height)
    if ix2 <= ix1 or iy2 <= iy1:
        raise BoxDropped("box_zero_area",
                         f"box ({x1:.2f}, {y1:.2f}, {x2:.2f}, {y2:.2f}) has zero area after "
                         "rounding")
    return ix1, iy1, ix2, iy2


def label_boxes(objects: list[LabelObject], width: int, height: int, path: str | os.PathLike,
                on_drop) -> list[Box]:
    """Boxes of the label objects of the seven classes. `on_drop(reason, message)` is called
    for every object left out (Misc/DontCare count as `type_not_used`)."""
    boxes = []
    for n, obj in enumerate(objects, start=1):
        cls = KITTI_TYPE_TO_CLASS.get(obj.type)
        if cls is None:
            reason = "type_not_used" if obj.type in KITTI_IGNORED_TYPES else "unknown_type"
            on_drop(reason, f"{path}: object {n}: type {obj.type!r} is not one of the classes")
            continue
        try:
            x1, y1, x2, y2 = integer_box(*obj.box, width, height)
        except BoxDropped as err:
            on_drop(err.reason, f"{path}: object {n}: {err}")
            continue
        boxes.append(Box(cls=cls, label_type=obj.type, box_source="labels", x1=x1, y1=y1,
                         x2=x2, y2=y2, truncated=obj.truncated, occluded=obj.occluded,
                         label_z=obj.location[2]))
    return boxes


def detection_boxes(path: str | os.PathLike, width: int, height: int, on_drop,
                    threshold: float = DEFAULT_CONF_THRESHOLD) -> list[Box]:
    """Boxes from a YOLO text file (`cls cx cy w h conf` per line, normalised, as
    `detect.py --save-txt --save-conf` writes). Corners are rebuilt in float64 from the
    normalised centre and size, then ceil'd and clipped. Only the seven COCO classes with a
    confidence strictly above `threshold` are kept."""
    boxes = []
    for n, line in enumerate(read_text_lines(path, "missing_detections"), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 6:
            on_drop("bad_detection", f"{path}: line {n} has {len(fields)} fields, expected 6 "
                    "(cls cx cy w h conf; run detect.py with --save-conf)")
            continue
        try:
            coco = int(fields[0])
            cx, cy, w, h, conf = (float(x) for x in fields[1:])
        except ValueError:
            on_drop("bad_detection", f"{path}: line {n} has a non-numeric field")
            continue
        if not 0.0 <= conf <= 1.0:  # NaN fails too
            on_drop("bad_detection", f"{path}: line {n}: confidence {fields[5]} is not a "
                    "number in [0, 1]")
            continue
        cls = COCO_TO_CLASS.get(coco)
        if cls is None:
            on_drop("class_not_used", f"{path}: line {n}: COCO class {coco} is not used")
            continue
        if not conf > threshold:
            on_drop("below_threshold", f"{path}: line {n}: confidence {conf} <= {threshold}")
            continue
        try:
            x1, y1, x2, y2 = integer_box((cx - w / 2) * width, (cy - h / 2) * height,
                                         (cx + w / 2) * width, (cy + h / 2) * height,
                                         width, height)
        except BoxDropped as err:
            on_drop(err.reason, f"{path}: line {n}: {err}")
            continue
        boxes.append(Box(cls=cls, label_type=COCO_NAMES[coco], box_source="detections",
                         x1=x1, y1=y1, x2=x2, y2=y2, conf=conf))
    return boxes


def frame_boxes(kind: str, path: str | os.PathLike, width: int, height: int, on_drop,
                threshold: float = DEFAULT_CONF_THRESHOLD) -> list[Box] | None:
    """The boxes of one frame from its KITTI label file (`kind` "labels") or its YOLO text
    file ("detections"), for data preparation and prediction alike. None when the detection
    file does not exist: YOLO writes no file for a frame without detections."""
    if kind == "labels":
        return label_boxes(read_labels(path, on_drop), width, height, path, on_drop)
    if not Path(path).is_file():
        return None
    return detection_boxes(path, width, height, on_drop, threshold)
