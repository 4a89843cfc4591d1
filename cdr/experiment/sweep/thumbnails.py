"""Thumbnails of sweep folders for the docs (docs/figures/, shown in docs/results.md): each
folder's figures side by side, scaled down."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from cdr.io import atomic_path

#: what a sweep folder's thumbnail shows, first match wins: a learning-curve sweep also has
#: the per-class and per-bin figures, but its point is the curve
SWEEP_FIGURES = (("learning_curve.png",), ("classwise.png", "distancewise.png"))


def sweep_thumbnail(folder: Path, width: int = 1500) -> np.ndarray | None:
    """A sweep folder's figures side by side, scaled down to at most `width` px: uint8 BGR
    image, or None when the folder has no figures."""
    for names in SWEEP_FIGURES:
        paths = [folder / name for name in names]
        if all(p.is_file() for p in paths):
            break
    else:
        return None
    images = []
    for path in paths:
        image = cv2.imread(str(path))
        if image is None:
            raise ValueError(f"{path}: not a readable PNG")
        images.append(image)
    height = max(image.shape[0] for image in images)
    image = np.hstack([np.pad(i, ((0, height - i.shape[0]), (0, 0), (0, 0)),
                              constant_values=255) for i in images])
    scale = min(1.0, width / image.shape[1])
    return cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


def write_thumbnails(root: Path, out: Path) -> int:
    """`sweep_thumbnail` of every sweep folder under `root` -> `out`/<folder>.png; the exit
    code: 1 when `root` holds no sweep folder with figures."""
    if not root.is_dir():
        print(f"{root}: no such folder of sweeps", file=sys.stderr)
        return 1
    written = 0
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        image = sweep_thumbnail(folder)
        if image is None:
            continue
        ok, png = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise RuntimeError(f"{folder}: could not encode its thumbnail as PNG")
        with atomic_path(out / f"{folder.name}.png") as tmp:
            tmp.write_bytes(png.tobytes())
        print(f"{out / folder.name}.png ({image.shape[1]}x{image.shape[0]}, {len(png)} bytes)")
        written += 1
    if not written:
        print(f"{root}: no sweep folder with figures", file=sys.stderr)
        return 1
    return 0
