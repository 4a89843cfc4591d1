"""Distances for new images: a trained checkpoint, an RGB frame, 2D boxes and the camera's
focal lengths in, distances in metres (and σ for WKLD models) out.

    from cdr.inference.predictor import Predictor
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

import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from cdr.classes import class_name
from cdr.data.boxes import (
    Box,
    BoxDropped,
    integer_box,
)
from cdr.data.crops import NOMINAL_SIZE, CropSpec, crop_resized, resize_frames
from cdr.data.readers import projection_matrix, read_key_value_file
from cdr.errors import DataError
from cdr.method.losses import sigma_metres
from cdr.models.checkpoint import load_net, resolve_checkpoint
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
    runs and `cdr.inference.export` traces.

    forward(frames (B, 3, H, W) uint8, boxes (N, 4) integer pixels, frame_index (N,),
    fx (N,), fy (N,) focal lengths in pixels of those frames) -> (distance (N,) m, α (N,))."""

    def __init__(self, net: nn.Module, grid: tuple[int, int] | None = None):
        super().__init__()
        self.net = net
        self.grid = None if grid is None else (int(grid[0]), int(grid[1]))

    def forward(self, frames: torch.Tensor, boxes: torch.Tensor, frame_index: torch.Tensor,
                fx: torch.Tensor, fy: torch.Tensor, cls: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.grid is None:
            return self.net.forward_frames(frames, boxes, frame_index, fx, fy, cls)
        crops = self.crops(frames, boxes, frame_index)
        return self.net(boxes.float(), _frame_size(frames, boxes), fx, fy, crops=crops, cls=cls)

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

def read_focal_lengths(path: str | os.PathLike) -> tuple[float, float]:
    """(fx, fy) in pixels from a KITTI calibration file: P2 (object split) or P_rect_02 (raw
    calib_cam_to_cam.txt)."""
    calib = read_key_value_file(path)
    key = next((k for k in CALIB_KEYS if k in calib), CALIB_KEYS[0])
    P = projection_matrix(calib, key, path)
    return float(P[0, 0]), float(P[1, 1])


class Predictor:
    """A trained CDR model ready for frames of any size. `Predictor.load(path)` needs the
    checkpoint only (no training config)."""

    def __init__(self, net: nn.Module, with_sigma: bool, device: str | torch.device = "cpu",
                 train_focal: tuple[float, float] = KITTI_NORMALISED_FOCAL, source: str = ""):
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        #: σ is meaningful for a model trained with WKLD only
        self.with_sigma = bool(with_sigma)
        self.train_focal = (float(train_focal[0]), float(train_focal[1]))
        self.source = source

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> Predictor:
        ckpt = resolve_checkpoint(path)
        net, checkpoint = load_net(ckpt)
        camera = checkpoint.get("cdr", {}).get("camera") or {}
        focal = (camera.get("fx_norm", KITTI_NORMALISED_FOCAL[0]),
                 camera.get("fy_norm", KITTI_NORMALISED_FOCAL[1]))
        loss = (checkpoint.get("hyper_parameters") or {}).get("loss", "wkld")
        return cls(net, loss == "wkld", device, focal, str(ckpt))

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

    def _classes(self, boxes: list[BoxInput], name: str) -> torch.Tensor:
        """The boxes' class ids, which a model with box inputs needs."""
        missing = [n for n, b in enumerate(boxes, start=1) if b.cls is None]
        if missing:
            raise DataError(name or "boxes", f"box {missing[0]} has no class, and this model "
                            f"(model.box_inputs) takes each box's class: give boxes with a class "
                            f"(\"class\" in boxes JSON, a detector's or a label file's boxes)")
        return torch.tensor([b.cls for b in boxes], dtype=torch.int64, device=self.device)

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
        cls = self._classes(kept, name) if self.net.box_inputs else None
        with torch.inference_mode():
            distance, alpha = self.frame_model(width, height)(frame, box_t, index, focal_x,
                                                             focal_y, cls)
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
