"""crops.png: box crops of both worlds, one row per class and side, spread over distance."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cdr.classes import CLASS_NAMES
from cdr.data.kitti_object import image_path_for, split_root
from cdr.data.readers import read_image_rgb
from cdr.io import atomic_path

#: the grey of empty tile space
BACKGROUND = 40
#: width (px) of the class and side names left of each row
LABEL_WIDTH = 150


def _tile(image: np.ndarray, box, side: int) -> np.ndarray:
    """A box with a quarter of its size as context, letterboxed into a side² tile."""
    x1, y1, x2, y2 = box
    mx, my = (x2 - x1) // 4, (y2 - y1) // 4
    H, W = image.shape[:2]
    crop = image[max(y1 - my, 0):min(y2 + my, H), max(x1 - mx, 0):min(x2 + mx, W)]
    scale = side / max(crop.shape[:2])
    crop = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)),
                             max(1, round(crop.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    tile = np.full((side, side, 3), BACKGROUND, np.uint8)
    oy, ox = (side - crop.shape[0]) // 2, (side - crop.shape[1]) // 2
    tile[oy:oy + crop.shape[0], ox:ox + crop.shape[1]] = crop
    return tile


def _row(title: str, root: Path, objs: dict, cls: int, per_row: int, side: int
         ) -> np.ndarray | None:
    """One side's row of class `cls`: up to per_row crops at evenly spaced distance ranks
    (nearest first) after the names; None when the side has no object of the class."""
    idx = np.nonzero(objs["cls"] == cls)[0]
    if not len(idx):
        return None
    order = idx[np.argsort(objs["distance"][idx])]
    pick = order[np.linspace(0, len(order) - 1, min(per_row, len(order))).round().astype(int)]
    tiles = []
    images: dict[str, np.ndarray] = {}
    base = split_root(root)
    for i in pick:
        frame = objs["frame"][i]
        if frame not in images:
            images[frame] = read_image_rgb(image_path_for(base / "image_2", frame))
        tiles.append(_tile(images[frame], objs["box"][i], side))
    tiles += [np.full((side, side, 3), BACKGROUND, np.uint8)] * (per_row - len(tiles))
    label = np.full((side, LABEL_WIDTH, 3), 255, np.uint8)
    cv2.putText(label, CLASS_NAMES[cls], (6, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(label, title, (6, 70), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 180), 1,
                cv2.LINE_AA)
    return np.concatenate([label, *tiles], axis=1)


def crops_picture(sides: list[tuple[str, Path, dict]], per_row: int = 8, side: int = 96
                  ) -> np.ndarray:
    """One row per class and side: up to per_row crops spread evenly over the class's
    distances (nearest first), synthetic rows above real rows of the same class."""
    rows = []
    classes = sorted({c for _, _, objs in sides for c in objs["cls"].tolist()})
    for cls in classes:
        for title, root, objs in sides:
            row = _row(title, root, objs, cls, per_row, side)
            if row is not None:
                rows.append(row)
        rows.append(np.full((6, LABEL_WIDTH + per_row * side, 3), 255, np.uint8))
    return np.concatenate(rows, axis=0)


def write_png(path: Path, picture: np.ndarray) -> None:
    """An RGB picture as a PNG file, written atomically."""
    ok, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"{path}: could not encode the picture as PNG")
    with atomic_path(path) as tmp:
        tmp.write_bytes(png.tobytes())
