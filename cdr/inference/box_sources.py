"""Where `predict` reads the boxes of an image: YOLO text files, KITTI labels or a JSON file."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from cdr.classes import CLASS_NAMES
from cdr.data.boxes import DEFAULT_CONF_THRESHOLD, frame_boxes
from cdr.errors import DataError
from cdr.inference.predictor import BoxInput

log = logging.getLogger("cdr.predict")


# --- box sources ------------------------------------------------------------------------------

@dataclass(frozen=True)
class BoxSource:
    """Where each frame's boxes come from: kind "detections" (folder of YOLO txt files),
    "labels" (folder of KITTI label_2 files) or "json" (one JSON file, or a folder of
    <stem>.json files)."""
    kind: str
    path: Path
    conf_threshold: float = DEFAULT_CONF_THRESHOLD

    def stems(self) -> set[str]:
        """The frames this source has boxes for."""
        if self.kind == "json" and self.path.is_file():
            return {Path(k).stem for k in self._json_file()}
        if not self.path.is_dir():
            raise DataError(self.path, f"{self.kind} folder is missing", f"missing_{self.kind}")
        suffix = ".json" if self.kind == "json" else ".txt"
        return {p.stem for p in self.path.iterdir() if p.suffix == suffix}

    def _json_file(self) -> dict:
        data = _read_json(self.path)
        if not isinstance(data, dict):
            raise DataError(self.path, "expected an object mapping image names to box lists",
                            "bad_boxes")
        return data

    def boxes(self, stem: str, width: int, height: int, on_drop) -> list[BoxInput]:
        if self.kind in ("detections", "labels"):
            boxes = frame_boxes(self.kind, self.path / f"{stem}.txt", width, height, on_drop,
                                self.conf_threshold)
            return [BoxInput.from_box(b) for b in boxes or []]
        if self.path.is_file():
            data = self._json_file()
            entry = next((v for k, v in data.items() if Path(k).stem == stem), [])
            return json_boxes(entry, self.path, on_drop)
        path = self.path / f"{stem}.json"
        if not path.is_file():
            raise DataError(path, "boxes file is missing", "missing_boxes")
        return json_boxes(_read_json(path), path, on_drop)


def _read_json(path: Path):
    if not path.is_file():
        raise DataError(path, "boxes file is missing", "missing_boxes")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(path, f"not JSON ({' '.join(str(err).split())})", "bad_boxes") from None


def json_boxes(entry, path: Path, on_drop) -> list[BoxInput]:
    """A frame's boxes from JSON: a list of {"box": [x1, y1, x2, y2], "class": name or id,
    "conf": number} (class and conf optional), or an object with such a list under "objects"
    (what `predict_folder` writes). Float corners are ceil'd later, like detections."""
    items = entry.get("objects", []) if isinstance(entry, dict) else entry
    if not isinstance(items, list):
        raise DataError(path, "boxes must be a list of objects with a 'box'", "bad_boxes")
    boxes = []
    for n, item in enumerate(items, start=1):
        try:
            corners = item["box"] if isinstance(item, dict) else item
            if len(corners) != 4:
                raise ValueError(f"'box' has {len(corners)} numbers, expected 4")
            corners = tuple(float(c) for c in corners)
            cls = _json_class(item.get("class_id", item.get("class")) if isinstance(item, dict)
                              else None)
            conf = item.get("conf") if isinstance(item, dict) else None
            boxes.append(BoxInput(corners, cls, None if conf is None else float(conf)))
        except (KeyError, TypeError, ValueError) as err:
            on_drop("bad_box", f"{path}: object {n}: {' '.join(str(err).split())}")
    return boxes


def _json_class(value) -> int | None:
    if value in (None, ""):
        return None
    if isinstance(value, str) and value in CLASS_NAMES:
        return CLASS_NAMES.index(value)
    if isinstance(value, int | float) and int(value) == value and 0 <= int(value) < len(
            CLASS_NAMES):
        return int(value)
    raise ValueError(f"class {value!r} is not one of {list(CLASS_NAMES)} or an id 0..6")


