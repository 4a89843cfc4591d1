"""What `predict` writes per image: a JSON, a CSV and a PNG with the distances drawn."""

from __future__ import annotations

import csv
import io
import logging
from pathlib import Path

import cv2
import numpy as np

from cdr.errors import DataError
from cdr.inference.predictor import FramePrediction, ObjectDistance
from cdr.io import atomic_path, atomic_write_json, atomic_write_text

log = logging.getLogger("cdr.predict")


# --- writers ----------------------------------------------------------------------------------

CSV_COLUMNS = ("image", "object", "class_id", "class", "conf", "x1", "y1", "x2", "y2",
               "distance_m", "sigma_m")
#: BGR colours per class id (OpenCV draws in BGR); unknown class: white
CLASS_COLOURS = {0: (60, 60, 255), 1: (255, 160, 0), 2: (80, 220, 80), 3: (255, 0, 255),
                 4: (0, 200, 255), 5: (255, 255, 0), 6: (0, 140, 255)}
FONT = cv2.FONT_HERSHEY_SIMPLEX


def prediction_csv(result: FramePrediction) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for n, o in enumerate(result.objects):
        writer.writerow([result.image, n, "" if o.cls is None else o.cls, o.class_name,
                         "" if o.conf is None else f"{o.conf:.4f}", *o.box, f"{o.distance:.3f}",
                         "" if o.sigma is None else f"{o.sigma:.3f}"])
    return buf.getvalue()


def distance_label(obj: ObjectDistance) -> tuple[str, str | None]:
    """("12.3", "1.1 m") drawn as "12.3 ± 1.1 m", or ("12.3 m", None) without σ."""
    if obj.sigma is None:
        return f"{obj.distance:.1f} m", None
    return f"{obj.distance:.1f}", f"{obj.sigma:.1f} m"


def draw_prediction(image: np.ndarray, result: FramePrediction) -> np.ndarray:
    """A BGR copy of the RGB image with every box and "12.3 ± 1.1 m" beside it (labels of
    nearby boxes placed so that none covers another: `place_labels`)."""
    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    scale = max(0.4, min(1.2, image.shape[0] / 700))
    thickness = max(1, round(2 * scale))
    labels = [distance_label(obj) for obj in result.objects]
    rects = place_labels([label_size(parts, scale) for parts in labels],
                         [obj.box[:2] for obj in result.objects], image.shape[1], image.shape[0])
    colours = [CLASS_COLOURS.get(obj.cls, (255, 255, 255)) for obj in result.objects]
    for obj, colour in zip(result.objects, colours):
        x1, y1, x2, y2 = obj.box
        cv2.rectangle(canvas, (x1, y1), (x2 - 1, y2 - 1), colour, thickness)
    for parts, rect, colour in zip(labels, rects, colours):
        _draw_label(canvas, parts, rect, colour, scale)
    return canvas


def label_size(parts: tuple[str, str | None], scale: float) -> tuple[int, int]:
    """(width, height) in pixels of a drawn label, its margins included."""
    head, tail = parts
    (w_head, h), base = cv2.getTextSize(head + " ", FONT, scale, 1)
    if tail:
        w_head += (cv2.getTextSize("+", FONT, scale, 1)[0][0]
                   + cv2.getTextSize(" " + tail, FONT, scale, 1)[0][0])
    return w_head + 4, h + base + 4


def place_labels(sizes: list[tuple[int, int]], corners: list[tuple[int, int]], width: int,
                 height: int) -> list[tuple[int, int, int, int]]:
    """(left, top, right, bottom) of each label: at its box's top-left corner, above the box
    where the frame has room (else just inside it), moved up or down by whole label heights,
    nearest first, past the labels placed before it, so no two overlap while the frame has
    room for them."""
    placed: list[tuple[int, int, int, int]] = []
    for (w, h), (x, y) in zip(sizes, corners):
        left = min(max(int(x), 0), max(width - w, 0))
        first = int(y) - h if int(y) - h >= 0 else int(y) + 1
        tops = [first] + [first + sign * k * h for k in range(1, height // max(h, 1) + 1)
                          for sign in (-1, 1)]
        free = (t for t in tops if 0 <= t <= height - h
                and not any(_overlap((left, t, left + w, t + h), r) for r in placed))
        top = next(free, first)
        placed.append((left, top, left + w, top + h))
    return placed


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _draw_label(canvas: np.ndarray, parts: tuple[str, str | None],
                rect: tuple[int, int, int, int], colour: tuple[int, int, int],
                scale: float) -> None:
    # Hershey fonts have no "±": it is drawn as a "+" over a bar between the two numbers
    head, tail = parts
    gap = " "
    left, top, right, bottom = rect
    (w_head, h), _ = cv2.getTextSize(head + gap, FONT, scale, 1)
    w_pm = cv2.getTextSize("+", FONT, scale, 1)[0][0] if tail else 0
    cv2.rectangle(canvas, (left, top), (right - 1, bottom - 1), colour, -1)
    baseline_y = top + h + 2
    ink = (0, 0, 0)
    cv2.putText(canvas, head + gap, (left + 2, baseline_y), FONT, scale, ink, 1, cv2.LINE_AA)
    if tail:
        px = left + 2 + w_head
        cv2.putText(canvas, "+", (px, baseline_y - max(1, round(2 * scale))), FONT, scale, ink,
                    1, cv2.LINE_AA)
        cv2.line(canvas, (px + 1, baseline_y + 1), (px + w_pm - 1, baseline_y + 1), ink, 1,
                 cv2.LINE_AA)
        cv2.putText(canvas, gap + tail, (px + w_pm, baseline_y), FONT, scale, ink, 1,
                    cv2.LINE_AA)


def write_prediction(out_dir: Path, stem: str, image: np.ndarray, result: FramePrediction,
                     meta: dict, draw: bool = True) -> list[Path]:
    """<stem>.json, <stem>.csv and (draw) <stem>.png in out_dir; returns their paths."""
    paths = [out_dir / f"{stem}.json", out_dir / f"{stem}.csv"]
    atomic_write_json(paths[0], {**result.as_dict(), "model": meta})
    atomic_write_text(paths[1], prediction_csv(result))
    if draw:
        paths.append(out_dir / f"{stem}.png")
        ok, png = cv2.imencode(".png", draw_prediction(image, result))
        if not ok:
            raise DataError(paths[-1], "OpenCV could not encode the picture", "write_failed")
        with atomic_path(paths[-1]) as tmp:
            tmp.write_bytes(png.tobytes())
    return paths


