"""Object-centred square crops (docs/method.md §8, Eq. (2)).

One torch implementation serves the crop cache (data preparation) and the model's
preprocessing block (training on frames, prediction, export): frames are resized to the
working size, and fixed-size windows are gathered with index arithmetic, so the function is
batched, runs on any device and has static output shapes (`torch.export` traces it).
It imports torch and nothing of the models."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from cdr.errors import check_choice

#: the nominal KITTI frame (width, height); the working size is this divided by rfactor
NOMINAL_SIZE = (1242, 375)

#: antialiased resize filters by name: (torch interpolate mode, antialias)
FILTERS = {
    # bicubic (a = -0.5) with a support widened by the scale factor, as PIL's default
    # `Image.resize` (the authors' filter)
    "bicubic_aa": ("bicubic", True),
    "bilinear_aa": ("bilinear", True),
}
DEFAULT_FILTER = "bicubic_aa"

#: [clean] zeros go where the window left the image, so the box centre stays at the crop
#: centre; [authors] the clipped window is padded on both sides equally and the first 2·half
#: pixels kept, which shifts clipped crops (the authors' CDRDataset)
PADDING_MODES = ("authors", "clean")

#: what boxes are normalised by: [authors] the nominal 1242x375, [clean] the frame's own size
BOX_NORMS = ("nominal", "frame")

#: how the box centre on the working grid is computed: [clean] "exact", in integers; [authors]
#: "float32", the authors' float32 arithmetic (CDRDataset.__init__), which lands just above
#: the integer for some boxes with x1 + x2 = 4k and moves their window one column right
CENTRES = ("float32", "exact")

#: bumped whenever the crop arithmetic changes, so caches made by older code are rebuilt
CROP_CODE_VERSION = 1


@dataclass(frozen=True)
class CropSpec:
    """Everything that determines a crop, apart from frame and box.

    The three protocol switches (`padding`, `box_norm`, `centre`) default to the clean
    protocol's exact arithmetic, on purpose: specs written before a switch existed (cache
    keys, checkpoints) read back as that arithmetic, and `as_dict` relies on it. Runs never
    use these defaults: conf/crop/default.yaml sets every switch from `protocol=` (authors by
    default, as every other default of a run)."""
    cfactor: float = 0.3
    rfactor: float = 2.0
    filter: str = DEFAULT_FILTER
    padding: str = "clean"
    #: what boxes are normalised by: the frame's own size [clean, "frame"] or the nominal
    #: 1242×375 whatever the frame [authors, "nominal"]
    box_norm: str = "frame"
    #: the box centre in exact integer arithmetic [clean, "exact"] or in the authors' float32
    #: arithmetic [authors, "float32"]
    centre: str = "exact"

    def __post_init__(self):
        if not 0 < self.cfactor <= 1:  # Eq. (2): a crop side of λc · min(W, H), within the frame
            raise ValueError(f"cfactor: must be in (0, 1], got {self.cfactor}")
        if not self.rfactor > 0:
            raise ValueError(f"rfactor: must be > 0, got {self.rfactor}")
        check_choice("filter", self.filter, sorted(FILTERS))
        check_choice("padding", self.padding, PADDING_MODES)
        check_choice("box_norm", self.box_norm, BOX_NORMS)
        check_choice("centre", self.centre, CENTRES)

    @property
    def working_size(self) -> tuple[int, int]:
        """(width, height) every frame is resized to: 621×187 at rfactor 2."""
        return working_size(self.rfactor)

    @property
    def half(self) -> int:
        return crop_half(self.cfactor, self.working_size)

    @property
    def side(self) -> int:
        """Crop side in pixels: 58 at cfactor 0.3."""
        return 2 * self.half

    @classmethod
    def from_dict(cls, values) -> CropSpec:
        """From `as_dict()` (checkpoints, cache records) or any mapping of the fields; keys
        that are not fields (the code version) are ignored, missing switches take the
        defaults (see the class docstring)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in dict(values).items() if k in names})

    def as_dict(self) -> dict:
        """The fields and the crop code version: cache keys and checkpoints. `centre` is left
        out where it is "exact" (the arithmetic before the switch existed), so caches made
        then keep their keys; a spec without it reads back as "exact"."""
        fields = {"cfactor": self.cfactor, "rfactor": self.rfactor, "filter": self.filter,
                  "padding": self.padding, "box_norm": self.box_norm}
        if self.centre != "exact":
            fields["centre"] = self.centre
        return {**fields, "crop_code_version": CROP_CODE_VERSION}


def working_size(rfactor: float = 2.0) -> tuple[int, int]:
    """The nominal 1242×375 divided by rfactor, truncated (the authors' int())."""
    return int(NOMINAL_SIZE[0] / rfactor), int(NOMINAL_SIZE[1] / rfactor)


def crop_half(cfactor: float, size: tuple[int, int]) -> int:
    """Eq. (2): half = ceil(cfactor · min(W, H) / 2) of the working size (29 at 0.3)."""
    return math.ceil(0.5 * cfactor * min(size))


def resize_frames(frames: torch.Tensor, size: tuple[int, int], filter: str = DEFAULT_FILTER
                  ) -> torch.Tensor:
    """Resize (B, 3, H, W) frames to `size` = (width, height) with a named antialiased filter.

    uint8 frames stay uint8 and are resized as PIL's `Image.resize` resizes them (the authors'
    resize), to within one level, not bit-exactly: a horizontal pass in fixed point, rounded to
    8 bits, then a vertical pass. On the CPU this is PyTorch's native uint8 kernel, modelled on
    Pillow-SIMD with coarser fixed-point filter weights than Pillow's: on the 20 KITTI object
    sample frames of the tests 0.086 % of values differ from Pillow 13's, each by one level. Elsewhere
    (no uint8 kernel on CUDA) the two passes run in float32 with rounding in between: 0.25 % of
    values differ from Pillow's, by at most two levels. (tests/test_crops.py pins both bounds
    against a stored Pillow output.)
    Float frames (values in [0, 1]) are resized in one pass and clamped to [0, 1]."""
    mode, antialias = FILTERS[filter]
    width, height = size

    def interpolate(x, hw):
        return F.interpolate(x, size=hw, mode=mode, antialias=antialias, align_corners=False)

    if frames.dtype != torch.uint8:
        return interpolate(frames, (height, width)).clamp(0.0, 1.0)
    if frames.device.type == "cpu":
        return interpolate(frames, (height, width))
    return resize_uint8_two_pass(frames, size, filter)


def resize_uint8_two_pass(frames: torch.Tensor, size: tuple[int, int],
                          filter: str = DEFAULT_FILTER) -> torch.Tensor:
    """PIL's uint8 resize emulated in float32 (for devices without a uint8 kernel):
    horizontal pass, round to 8 bits, vertical pass, round; within two levels of Pillow's
    (`resize_frames`)."""
    mode, antialias = FILTERS[filter]
    width, height = size
    horizontal = F.interpolate(frames.float(), size=(frames.shape[-2], width), mode=mode,
                               antialias=antialias, align_corners=False).round_().clamp_(0, 255)
    return F.interpolate(horizontal, size=(height, width), mode=mode, antialias=antialias,
                         align_corners=False).round_().clamp_(0, 255).to(torch.uint8)


def _ceil_div(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return -torch.div(-a, b, rounding_mode="floor")


def _box_centre(near: torch.Tensor, far: torch.Tensor, norm: torch.Tensor, work: int,
                centre: str) -> torch.Tensor:
    """The box centre on the working grid, Eq. (2): x0 = ceil((x1n + wn/2) · work), with
    x1n = x1 / norm and wn = (x2 − x1) / norm.

    "exact": ceil((x1 + x2) · work / (2 · norm)) in integers (no float noise at exact halves).
    "float32": the authors' arithmetic step by step in float32 (IEEE division, as torch's CPU
    and CUDA kernels divide): x1n and wn rounded to float32 on their own, then the sum, then
    the product. Where x1 + x2 is a multiple of 4 the exact value is an integer, and float32
    lands just above it for some boxes (e.g. (801, 879) at 621/1242: 420.00003, ceil 421
    instead of 420): their window sits one column right. (A compiler that approximates
    division, as Triton's float32 `/` does, may move a rare window by a column.)"""
    if check_choice("centre", centre, CENTRES) == "exact":
        return _ceil_div((near + far) * work, 2 * norm)
    norm = norm.to(torch.float32)
    start = near.to(torch.float32) / norm
    extent = (far - near).to(torch.float32) / norm
    return torch.ceil((start + extent * 0.5) * work).to(torch.int64)


def _window(near: torch.Tensor, far: torch.Tensor, norm: torch.Tensor, work: int, half: int,
            padding: str, centre: str):
    """Start and valid interval [lo, hi) of the windows along one axis, for boxes spanning
    [near, far) integer pixels normalised by `norm`."""
    x0 = _box_centre(near, far, norm, work, centre).clamp(0, work)
    if padding == "clean":
        start = x0 - half
        return start, torch.zeros_like(start), torch.full_like(start, work)
    lo = (x0 - half).clamp(min=0)
    hi = (x0 + half).clamp(max=work)
    pad = _ceil_div(2 * half - (hi - lo), torch.full_like(lo, 2))  # ceil(half - Δ/2)
    return lo - pad, lo, hi


def crop_resized(resized: torch.Tensor, boxes: torch.Tensor, frame_index: torch.Tensor,
                 norm_sizes: torch.Tensor, half: int, padding: str = "clean",
                 centre: str = "exact") -> torch.Tensor:
    """Gather (N, 3, 2·half, 2·half) windows from frames already at the working size.

    resized: (B, 3, Hw, Ww) frames at the working size, any dtype.
    boxes: (N, 4) integer pixel boxes (x1, y1, x2, y2) in their frame's own pixels.
    frame_index: (N,) index of each box's frame in `resized`.
    norm_sizes: (N, 2) the (width, height) boxes are normalised by: the frame's own size
        [clean] or the nominal 1242×375 [authors].
    centre: the box centre's arithmetic, "exact" [clean] or "float32" [authors].
    """
    check_choice("padding", padding, PADDING_MODES)
    boxes = boxes.to(torch.int64)
    norm_sizes = norm_sizes.to(torch.int64)
    work_h, work_w = resized.shape[-2], resized.shape[-1]
    sx, lox, hix = _window(boxes[:, 0], boxes[:, 2], norm_sizes[:, 0], work_w, half, padding,
                           centre)
    sy, loy, hiy = _window(boxes[:, 1], boxes[:, 3], norm_sizes[:, 1], work_h, half, padding,
                           centre)
    offsets = torch.arange(2 * half, device=resized.device)
    cols = sx[:, None] + offsets  # (N, S)
    rows = sy[:, None] + offsets
    valid = (((rows >= loy[:, None]) & (rows < hiy[:, None]))[:, :, None]
             & ((cols >= lox[:, None]) & (cols < hix[:, None]))[:, None, :])  # (N, S, S)
    rows = rows.clamp(0, work_h - 1)
    cols = cols.clamp(0, work_w - 1)
    # advanced indices around the channel slice: the result is (N, S, S, C)
    picked = resized[frame_index.to(torch.int64)[:, None, None], :, rows[:, :, None],
                     cols[:, None, :]]
    picked = torch.where(valid[..., None], picked, torch.zeros((), dtype=picked.dtype,
                                                               device=picked.device))
    return picked.permute(0, 3, 1, 2).contiguous()


def crop_frames(frames: torch.Tensor, boxes: torch.Tensor, frame_index: torch.Tensor,
                spec: CropSpec, frame_sizes: torch.Tensor | None = None) -> torch.Tensor:
    """Crops of boxes in (B, 3, H, W) frames of one size: resize to the working size, then
    gather. `frame_sizes` (N, 2) are the boxes' frames' original (width, height), by default
    the size of `frames`."""
    resized = resize_frames(frames, spec.working_size, spec.filter)
    if frame_sizes is None:
        h, w = frames.shape[-2], frames.shape[-1]
        frame_sizes = torch.tensor([[w, h]], dtype=torch.int64, device=frames.device).expand(
            len(boxes), 2)
    return crop_resized(resized, boxes, frame_index, norm_sizes_for(spec.box_norm, frame_sizes),
                        spec.half, spec.padding, spec.centre)


def norm_sizes_for(box_norm: str, frame_sizes: torch.Tensor) -> torch.Tensor:
    """(N, 2) sizes boxes are normalised by: the frames' own ("frame") or 1242×375
    ("nominal")."""
    if check_choice("box_norm", box_norm, BOX_NORMS) == "frame":
        return frame_sizes.to(torch.int64)
    return torch.tensor(NOMINAL_SIZE, dtype=torch.int64,
                        device=frame_sizes.device).expand(len(frame_sizes), 2)
