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
    """A BGR copy of the RGB image with every box and "12.3 ± 1.1 m" beside it."""
    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    scale = max(0.4, min(1.2, image.shape[0] / 700))
    thickness = max(1, round(2 * scale))
    for obj in result.objects:
        colour = CLASS_COLOURS.get(obj.cls, (255, 255, 255))
        x1, y1, x2, y2 = obj.box
        cv2.rectangle(canvas, (x1, y1), (x2 - 1, y2 - 1), colour, thickness)
        _draw_label(canvas, distance_label(obj), x1, y1, colour, scale)
    return canvas


def _draw_label(canvas: np.ndarray, parts: tuple[str, str | None], x: int, y: int,
                colour: tuple[int, int, int], scale: float) -> None:
    # Hershey fonts have no "±": it is drawn as a "+" over a bar between the two numbers
    head, tail = parts
    gap = " "
    (w_head, h), base = cv2.getTextSize(head + gap, FONT, scale, 1)
    w_pm = cv2.getTextSize("+", FONT, scale, 1)[0][0] if tail else 0
    w_tail = cv2.getTextSize(gap + tail, FONT, scale, 1)[0][0] if tail else 0
    width = w_head + w_pm + w_tail
    top = y - h - base - 4 if y - h - base - 4 >= 0 else y + 1
    left = min(max(x, 0), max(canvas.shape[1] - width - 4, 0))
    cv2.rectangle(canvas, (left, top), (left + width + 4, top + h + base + 4), colour, -1)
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


