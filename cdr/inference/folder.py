"""`predict_folder`: a folder (or list) of images in, per image a JSON, a CSV and a PNG out;
problems listed, the other images processed."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

from cdr.data.readers import IMAGE_SUFFIXES, read_image_rgb
from cdr.errors import DataError
from cdr.inference.box_sources import BoxSource
from cdr.inference.predictor import ROUTINE_DROPS, Predictor
from cdr.inference.writers import write_prediction
from cdr.io import atomic_write_json

log = logging.getLogger("cdr.predict")


# --- folders of images ------------------------------------------------------------------------

def list_images(images: str | os.PathLike | Sequence) -> tuple[list[Path], Path | None]:
    """(image paths, the folder they were listed from or None): a folder's image files (by
    suffix, sorted), one file, or a list of files."""
    if isinstance(images, str | os.PathLike):
        path = Path(images)
        if path.is_dir():
            return sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), path
        return [path], None
    return [Path(p) for p in images], None


def predict_folder(predictor: Predictor, images, source: BoxSource | None, out_dir: Path,
                   fx: float | None = None, fy: float | None = None,
                   calib: str | os.PathLike | None = None, draw: bool = True) -> dict:
    """Predict every image, write its JSON, CSV and PNG into out_dir, and a summary.json.

    A bad image, box file or calibration costs that frame one line (logged and listed in the
    summary); an unusable box costs that box one line; the other frames go on. `calib` is one
    file for all frames or a folder of <stem>.txt files."""
    paths, folder = list_images(images)
    problems: list[str] = []

    def problem(message: str) -> None:
        log.warning("%s", message)
        problems.append(message)

    if source is not None and folder is not None:
        image_stems = {p.stem for p in paths}
        for stem in sorted(source.stems() - image_stems):
            problem(f"{source.path / stem}: {source.kind} for a frame without an image in "
                    f"{folder}")
    meta = {"checkpoint": predictor.source, "with_sigma": predictor.with_sigma,
            "crop": predictor.crop.as_dict(), "crop_side": predictor.crop.side}
    written, n_objects = [], 0
    for path in paths:
        try:
            image = read_image_rgb(path)
            height, width = image.shape[:2]

            def on_drop(reason: str, message: str) -> None:
                if reason not in ROUTINE_DROPS:
                    problem(message)

            boxes = [] if source is None else source.boxes(path.stem, width, height, on_drop)
            frame_calib = calib
            if calib is not None and Path(calib).is_dir():
                frame_calib = Path(calib) / f"{path.stem}.txt"
            result = predictor(image, boxes, fx, fy, frame_calib, name=str(path),
                               on_drop=on_drop)
            for warning in result.warnings:
                log.warning("%s: %s", path, warning)
            write_prediction(out_dir, path.stem, image, result, meta, draw)
        except DataError as err:
            problem(str(err))
            continue
        written.append(path.stem)
        n_objects += len(result.objects)
    summary = {"images": len(paths), "written": len(written), "objects": n_objects,
               "problems": problems, "out": str(out_dir), **meta}
    atomic_write_json(out_dir / "summary.json", summary)
    log.info("%d of %d frames written to %s, %d objects, %d problems", len(written),
             len(paths), out_dir, n_objects, len(problems))
    return summary
