"""Distances for new images: a trained checkpoint, an RGB frame, 2D boxes and the camera's
focal lengths in, distances in metres (and σ for WKLD models) out.

    from cdr.predict import Predictor
    predictor = Predictor.load("logs/train/runs/<time>")          # or a .ckpt file
    result = predictor(image_rgb, [(x1, y1, x2, y2), ...], fx=721.5, fy=721.5)
    for obj in result.objects:
        print(obj.box, obj.distance, obj.sigma)

`predict_folder` does the same for a folder of images with YOLO detections, KITTI labels or
boxes as JSON, and writes per image a JSON, a CSV and a PNG with the distances drawn.

**Frames of other cameras.** The model saw crops of KITTI frames resized to the working size
621×187 (about half the nominal 1242×375 in both axes). A frame of the training camera's size
(within 2 % of 1242×375: every KITTI frame) takes exactly that path, `CDRNet.forward_frames`,
with the model's own box normalisation. Any other frame is resized to the working *height*
(187) keeping its aspect ratio, so pixels stay square and the normalised focal lengths
fx/W, fy/H do not change (a 1920×1080 frame becomes 332×187, not a 621×187 squashed copy);
the crops, of the checkpoint's side, are gathered from it by the training crop function with
the box centre at the crop centre. Boxes are then placed by the frame's own size under both
box normalisations: [authors]' division by 1242×375 only means something for frames of
KITTI's size. The decoder sees the original boxes and focal lengths in pixels, and Eq. (3) is
invariant to how they are normalised (f·X/x), so no rounding of scaled boxes enters the
distance. A checkpoint trained with `protocol.focal=fixed` ([authors]) decodes with KITTI's
normalised 0.58 and 1.92 whatever fx and fy are given (as the authors did): its distances
hold for KITTI's camera only.

What the network sees of an object is its size on the working grid, set by the focal length
in grid pixels. It is compared with the training camera's (normalised focal lengths stored in
the checkpoint under `cdr.camera`, else KITTI's 0.58 and 1.92); a frame whose objects appear
more than 20 % larger or smaller than in training gets a warning: distances are then biased.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from cdr.classes import CLASS_NAMES, class_name
from cdr.data.boxes import (
    DEFAULT_CONF_THRESHOLD,
    Box,
    BoxDropped,
    detection_boxes,
    integer_box,
    label_boxes,
    read_labels,
)
from cdr.data.crops import NOMINAL_SIZE, CropSpec, crop_resized, resize_frames
from cdr.data.io import (
    IMAGE_SUFFIXES,
    DataError,
    atomic_path,
    atomic_write_json,
    atomic_write_text,
    calib_matrix,
    read_image_rgb,
    read_key_value_file,
)
from cdr.errors import ConfigError
from cdr.losses import sigma_metres
from cdr.models.decoders import KITTI_NORMALISED_FOCAL

log = logging.getLogger("cdr.predict")

#: a frame within this fraction of the nominal 1242×375 in both axes takes the training path
TRAINING_SIZE_TOLERANCE = 0.02
#: warn when objects appear more than this fraction larger or smaller than in training
FOV_TOLERANCE = 0.2
#: calibration keys holding the left colour camera's 3x4 projection: object split, raw
CALIB_KEYS = ("P2", "P_rect_02")
#: box-drop reasons that are the data's normal content, not problems worth a line
ROUTINE_DROPS = {"type_not_used", "class_not_used", "below_threshold"}


# --- the model path ---------------------------------------------------------------------------

def working_grid(width: int, height: int, crop: CropSpec) -> tuple[int, int] | None:
    """The (width, height) a frame is resized to before cropping, or None where the frame is of
    the training camera's size and takes the training path unchanged (`crop_frames`: resized
    to the working size, boxes placed by the model's box normalisation)."""
    nominal_w, nominal_h = NOMINAL_SIZE
    if (abs(width / nominal_w - 1) <= TRAINING_SIZE_TOLERANCE
            and abs(height / nominal_h - 1) <= TRAINING_SIZE_TOLERANCE):
        return None
    work_h = crop.working_size[1]
    return max(1, round(width * work_h / height)), work_h


class FrameDistances(nn.Module):
    """CDR from frames and boxes to distances for frames of one size: the module the predictor
    runs and `cdr.export` traces.

    forward(frames (B, 3, H, W) uint8, boxes (N, 4) integer pixels, frame_index (N,),
    fx (N,), fy (N,) focal lengths in pixels of those frames) -> (distance (N,) m, α (N,))."""

    def __init__(self, net: nn.Module, grid: tuple[int, int] | None = None):
        super().__init__()
        self.net = net
        self.grid = None if grid is None else (int(grid[0]), int(grid[1]))

    def forward(self, frames: torch.Tensor, boxes: torch.Tensor, frame_index: torch.Tensor,
                fx: torch.Tensor, fy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.grid is None:
            return self.net.forward_frames(frames, boxes, frame_index, fx, fy)
        crops = self.crops(frames, boxes, frame_index)
        return self.net(boxes.float(), _frame_size(frames, boxes), fx, fy, crops=crops)

    def crops(self, frames: torch.Tensor, boxes: torch.Tensor,
              frame_index: torch.Tensor) -> torch.Tensor:
        """The (N, 3, S, S) uint8 crops the network sees."""
        if self.grid is None:
            return self.net.preprocess(frames, boxes, frame_index)
        # the training crop function in its two steps, on a grid of the frame's own aspect;
        # boxes are placed by the frame's own size (module docstring)
        crop: CropSpec = self.net.crop
        return crop_resized(resize_frames(frames, self.grid, crop.filter), boxes, frame_index,
                            _frame_size(frames, boxes), crop.half, crop.padding, crop.centre)


def _frame_size(frames: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """(N, 2) (width, height) of the frames, one row per box."""
    return torch.tensor([frames.shape[-1], frames.shape[-2]], dtype=torch.int64,
                        device=frames.device).expand(boxes.shape[0], 2)


# --- results ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class ObjectDistance:
    box: tuple[int, int, int, int]  # x1, y1, x2, y2: integer pixels of the image
    distance: float  # metres
    sigma: float | None  # predicted standard deviation in metres (WKLD models), else None
    cls: int | None = None  # class id 0..6 where the box source gives one
    conf: float | None = None  # detector confidence

    @property
    def class_name(self) -> str:
        return "" if self.cls is None else class_name(self.cls)

    def as_dict(self) -> dict:
        return {"box": list(self.box), "class_id": self.cls, "class": self.class_name,
                "conf": self.conf, "distance_m": self.distance, "sigma_m": self.sigma}


@dataclass
class FramePrediction:
    image: str
    width: int
    height: int
    fx: float
    fy: float
    #: the (width, height) the frame was resized to before cropping
    grid: tuple[int, int]
    objects: list[ObjectDistance] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"image": self.image, "width": self.width, "height": self.height,
                "fx": self.fx, "fy": self.fy, "working_grid": list(self.grid),
                "objects": [o.as_dict() for o in self.objects], "warnings": self.warnings}


@dataclass(frozen=True)
class BoxInput:
    """A box as a source gives it: float pixel corners, optional class and confidence."""
    corners: tuple[float, float, float, float]
    cls: int | None = None
    conf: float | None = None

    @classmethod
    def from_box(cls, box: Box) -> BoxInput:
        return cls((box.x1, box.y1, box.x2, box.y2), box.cls, box.conf)


# --- the predictor ----------------------------------------------------------------------------

def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint file, or a run folder's checkpoints/best.ckpt (else last.ckpt)."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.ckpt", "last.ckpt"):
            if (path / "checkpoints" / name).is_file():
                return path / "checkpoints" / name
        raise DataError(path, "run folder has no checkpoints/best.ckpt or last.ckpt",
                        "missing_checkpoint")
    if not path.is_file():
        raise DataError(path, "checkpoint file is missing", "missing_checkpoint")
    return path


def read_focal_lengths(path: str | os.PathLike) -> tuple[float, float]:
    """(fx, fy) in pixels from a KITTI calibration file: P2 (object split) or P_rect_02 (raw
    calib_cam_to_cam.txt)."""
    calib = read_key_value_file(path)
    key = next((k for k in CALIB_KEYS if k in calib), CALIB_KEYS[0])
    P = calib_matrix(calib, key, (3, 4), path)
    return float(P[0, 0]), float(P[1, 1])


class Predictor:
    """A trained CDR model ready for frames of any size. `Predictor.load(path)` needs the
    checkpoint only (no training config)."""

    def __init__(self, module, device: str | torch.device = "cpu",
                 train_focal: tuple[float, float] = KITTI_NORMALISED_FOCAL, source: str = ""):
        self.device = torch.device(device)
        self.module = module.to(self.device).eval()
        self.net = self.module.net
        self.with_sigma = bool(module.with_sigma)
        self.train_focal = (float(train_focal[0]), float(train_focal[1]))
        self.source = source

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> Predictor:
        from cdr.models.backbone import WeightsError
        from cdr.module import BackboneMismatch, CDRModule

        ckpt = resolve_checkpoint(path)
        try:
            module = CDRModule.load_from_checkpoint(ckpt, map_location=device)
            meta = torch.load(ckpt, map_location="cpu", mmap=True, weights_only=True).get(
                "cdr", {})
        except (WeightsError, BackboneMismatch) as err:
            # a checkpoint that stores its frozen backbone by identity rebuilds it here
            raise DataError(ckpt, f"backbone: {err}", "bad_backbone") from None
        except (pickle.UnpicklingError, RuntimeError, KeyError, TypeError, ValueError, EOFError,
                OSError) as err:
            text = " ".join(str(err).split())[:200]
            raise DataError(ckpt, f"not a CDR checkpoint ({type(err).__name__}: {text})",
                            "bad_checkpoint") from None
        camera = meta.get("camera") or {}
        focal = (camera.get("fx_norm", KITTI_NORMALISED_FOCAL[0]),
                 camera.get("fy_norm", KITTI_NORMALISED_FOCAL[1]))
        return cls(module, device, focal, str(ckpt))

    @property
    def crop(self) -> CropSpec:
        return self.net.crop

    def frame_model(self, width: int, height: int) -> FrameDistances:
        return FrameDistances(self.net, working_grid(width, height, self.crop))

    def grid_for(self, width: int, height: int) -> tuple[int, int]:
        return working_grid(width, height, self.crop) or self.crop.working_size

    def fov_warning(self, width: int, height: int, fx: float, fy: float) -> str | None:
        """A line when objects appear on the working grid more than FOV_TOLERANCE larger or
        smaller than the training camera's, else None."""
        grid_w, grid_h = self.grid_for(width, height)
        train_w, train_h = self.crop.working_size
        scale_x = (fx * grid_w / width) / (self.train_focal[0] * train_w)
        scale_y = (fy * grid_h / height) / (self.train_focal[1] * train_h)
        if all(abs(math.log(s)) <= math.log(1 + FOV_TOLERANCE) for s in (scale_x, scale_y)):
            return None
        return (f"focal lengths fx/W {fx / width:.2f}, fy/H {fy / height:.2f} on a {width}x"
                f"{height} frame: objects appear {scale_x:.2f}x (x) / {scale_y:.2f}x (y) the size"
                f" they had for the training camera ({self.train_focal[0]:.2f}, "
                f"{self.train_focal[1]:.2f}); distances may be biased")

    def integer_boxes(self, boxes: Sequence, width: int, height: int,
                      on_drop: Callable[[str, str], None] | None = None, name: str = ""
                      ) -> list[BoxInput]:
        """Boxes (BoxInput, cdr Box or (x1, y1, x2, y2)) with corners ceil'd and clipped to the
        image (the data preparation's rule). An unusable box raises BoxDropped, or with
        `on_drop(reason, message)` is reported there and left out."""
        kept = []
        for n, b in enumerate(boxes, start=1):
            b = (BoxInput.from_box(b) if isinstance(b, Box) else b if isinstance(b, BoxInput)
                 else BoxInput(tuple(float(c) for c in b)))
            try:
                kept.append(BoxInput(integer_box(*b.corners, width, height), b.cls, b.conf))
            except BoxDropped as err:
                if on_drop is None:
                    raise
                on_drop(err.reason, f"{name}: box {n}: {err}" if name else f"box {n}: {err}")
        return kept

    def crops(self, image: np.ndarray, boxes: Sequence) -> torch.Tensor:
        """The uint8 (N, 3, S, S) crops the network sees for these boxes (S: the checkpoint's
        crop side)."""
        height, width = image.shape[:2]
        kept = self.integer_boxes(boxes, width, height)
        frame, box_t, index = self._tensors(image, kept)
        with torch.inference_mode():
            return self.frame_model(width, height).crops(frame, box_t, index).cpu()

    def _tensors(self, image: np.ndarray, boxes: list[BoxInput]):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image: expected an (H, W, 3) uint8 RGB array, got {image.dtype} "
                             f"{image.shape}")
        # a channels-last view, no copy: the uint8 resize kernel is fastest on it
        frame = torch.from_numpy(image).permute(2, 0, 1)[None].to(self.device)
        box_t = torch.tensor([b.corners for b in boxes], dtype=torch.int64,
                             device=self.device).reshape(-1, 4)
        return frame, box_t, torch.zeros(len(boxes), dtype=torch.int64, device=self.device)

    def __call__(self, image: np.ndarray, boxes: Sequence, fx: float | None = None,
                 fy: float | None = None, calib: str | os.PathLike | None = None,
                 name: str = "", on_drop: Callable[[str, str], None] | None = None
                 ) -> FramePrediction:
        """Distances of the boxes in one (H, W, 3) uint8 RGB image. Intrinsics: fx (and fy,
        default fx) in pixels of this image, or a KITTI calibration file."""
        height, width = image.shape[:2]
        fx, fy = intrinsics(fx, fy, calib)
        kept = self.integer_boxes(boxes, width, height, on_drop, name)
        result = FramePrediction(name, width, height, fx, fy, self.grid_for(width, height))
        warning = self.fov_warning(width, height, fx, fy)
        if warning:
            result.warnings.append(warning)
        if not kept:
            return result
        frame, box_t, index = self._tensors(image, kept)
        focal_x = torch.full((len(kept),), fx, device=self.device)
        focal_y = torch.full((len(kept),), fy, device=self.device)
        with torch.inference_mode():
            distance, alpha = self.frame_model(width, height)(frame, box_t, index, focal_x,
                                                             focal_y)
            sigma = sigma_metres(alpha) if self.with_sigma else None
        distance = distance.cpu().tolist()
        sigma = sigma.cpu().tolist() if sigma is not None else [None] * len(kept)
        result.objects = [ObjectDistance(tuple(int(c) for c in b.corners), d, s, b.cls, b.conf)
                          for b, d, s in zip(kept, distance, sigma)]
        return result


def intrinsics(fx: float | None, fy: float | None,
               calib: str | os.PathLike | None) -> tuple[float, float]:
    """(fx, fy) in pixels: given, or from a calibration file; fy defaults to fx."""
    if fx is None and calib is not None:
        return read_focal_lengths(calib)
    if fx is None:
        raise ValueError("intrinsics: give fx (and fy) in pixels of the image, or a KITTI "
                         "calibration file")
    fx = float(fx)
    fy = fx if fy is None else float(fy)
    if not (fx > 0 and fy > 0 and math.isfinite(fx) and math.isfinite(fy)):
        raise ValueError(f"intrinsics: fx and fy must be positive, got {fx}, {fy}")
    return fx, fy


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
        if self.kind == "detections":
            path = self.path / f"{stem}.txt"
            if not path.is_file():  # YOLO writes no file for a frame without detections
                return []
            return [BoxInput.from_box(b) for b in
                    detection_boxes(path, width, height, on_drop, self.conf_threshold)]
        if self.kind == "labels":
            path = self.path / f"{stem}.txt"
            objects = read_labels(path, on_drop)
            return [BoxInput.from_box(b) for b in label_boxes(objects, width, height, path,
                                                              on_drop)]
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
            "crop": predictor.crop.as_dict(), "crop_side": predictor.crop.side,
            "focal": predictor.net.focal}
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


def predict_from_config(cfg) -> dict:
    """`predict.py`: a composed conf/predict.yaml -> predict_folder's summary."""
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True)
    given = [k for k in ("detections", "labels", "boxes") if c.get(k) not in (None, "")]
    if len(given) > 1:
        raise ConfigError(f"{', '.join(given)}: give one box source")
    if c.get("fx") is None and c.get("calib") in (None, ""):
        raise ConfigError("fx: give fx (and fy) in pixels, or calib=<KITTI calib file or "
                          "folder>")
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    source = None
    if given:
        kind = {"detections": "detections", "labels": "labels", "boxes": "json"}[given[0]]
        source = BoxSource(kind, Path(c[given[0]]), float(c["conf_threshold"]))
    if c.get("fx") is not None:
        try:
            intrinsics(c["fx"], c.get("fy"), None)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    predictor = Predictor.load(c["ckpt"], c.get("device") or "cpu")
    return predict_folder(predictor, c["images"], source, Path(c["out"]), c.get("fx"),
                          c.get("fy"), c.get("calib") or None, bool(c.get("draw", True)))


