"""The CDR network (docs/method.md §12): preprocessing block -> backbone (ConvNeXt or
EfficientNet-Lite, which resizes and normalises its own input) -> regression block -> output
and uncertainty heads -> decoder.

One forward serves every path: frames and pixel boxes (prediction, export), crops from the
cache (the exact training path), or precomputed backbone features (the fast path)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from cdr.classes import NUM_CLASSES
from cdr.data.crops import NOMINAL_SIZE, CropSpec, crop_frames, norm_sizes_for
from cdr.errors import check_choice
from cdr.models.backbone import Backbone
from cdr.models.decoders import FOCAL_MODES, KITTI_NORMALISED_FOCAL, build_decoder

#: the paper's regression block after the 768-d features
DEFAULT_WIDTHS = (512, 256, 128, 64, 32)
#: standard deviation of the uncertainty head's initial weights
SIGMA_INIT_STD = 1e-4


class RegressionBlock(nn.Module):
    """A new LayerNorm over the features (eps 1e-6), then Linear + ReLU layers of the given
    widths (PyTorch's default init). `extra_dim` inputs (the box inputs, when the model takes
    them) join the normalised features before the first Linear; `in_dim` 0: no features, the
    box inputs alone. `feature_dropout` (training only) drops that share of the normalised
    features, not the box inputs: not in the paper (0)."""

    def __init__(self, in_dim: int, widths: Sequence[int] = DEFAULT_WIDTHS, extra_dim: int = 0,
                 feature_dropout: float = 0.0):
        super().__init__()
        if not widths or any(int(w) < 1 for w in widths):
            raise ValueError(f"model.widths: need one or more positive widths, got {widths}")
        if in_dim + extra_dim < 1:
            raise ValueError("RegressionBlock: no inputs (no features and no box inputs)")
        if not 0.0 <= feature_dropout < 1.0:
            raise ValueError(f"model.feature_dropout: must be in [0, 1), got {feature_dropout}")
        self.norm = nn.LayerNorm(in_dim, eps=1e-6) if in_dim else None
        self.dropout = nn.Dropout(feature_dropout) if in_dim and feature_dropout else None
        layers: list[nn.Module] = []
        for w_in, w_out in zip([in_dim + extra_dim, *widths[:-1]], widths):
            layers += [nn.Linear(int(w_in), int(w_out)), nn.ReLU()]
        self.layers = nn.Sequential(*layers)
        self.out_dim = int(widths[-1])

    def forward(self, features: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        parts = []
        if self.norm is not None:
            normalised = self.norm(features)
            parts.append(normalised if self.dropout is None else self.dropout(normalised))
        if extra is not None:
            parts.append(extra.to(features.dtype))
        return self.layers(torch.cat(parts, dim=1) if len(parts) > 1 else parts[0])


#: what the detector says about a box, as the head can take it (`box_inputs`): log width and
#: log height of the box (normalised as the decoder normalises it), its centre column and
#: bottom row (-0.5 .. 0.5 of the frame), whether it touches the left or right edge (a
#: truncated object), then the box's class one-hot (C0..C6)
BOX_GEOMETRY = ("log_w", "log_h", "centre_x", "bottom_y", "at_edge")
BOX_INPUTS = (*BOX_GEOMETRY, *(f"class_{c}" for c in range(NUM_CLASSES)))


def box_geometry(box: torch.Tensor, norm: torch.Tensor, frame_size: torch.Tensor) -> torch.Tensor:
    """(B, 5) box geometry (BOX_GEOMETRY) of pixel boxes; `norm` (B, 2) the decoder's box
    normalisation, `frame_size` (B, 2) the frames' own width and height."""
    size = frame_size.to(box.dtype)
    w = (box[:, 2] - box[:, 0]).clamp(min=1) / norm[:, 0]
    h = (box[:, 3] - box[:, 1]).clamp(min=1) / norm[:, 1]
    centre_x = (box[:, 0] + box[:, 2]) / (2 * size[:, 0]) - 0.5
    bottom_y = box[:, 3] / size[:, 1] - 0.5
    at_edge = ((box[:, 0] <= 0) | (box[:, 2] >= size[:, 0] - 1)).to(box.dtype)
    return torch.stack([w.log(), h.log(), centre_x, bottom_y, at_edge], dim=1)


class CDRNet(nn.Module):
    def __init__(self, backbone: Backbone, decoder: str = "base",
                 widths: Sequence[int] = DEFAULT_WIDTHS, crop: CropSpec | None = None,
                 channels_last: bool = True, focal: str = "calib", box_inputs: bool = False,
                 image_features: bool = True, feature_dropout: float = 0.0):
        super().__init__()
        check_choice("focal", focal, FOCAL_MODES)
        self.crop = crop or CropSpec()
        #: the decoder's focal lengths: "calib" (each frame's) or "fixed" (the authors' 0.58,
        #: 1.92 for every frame)
        self.focal = focal
        self.channels_last = bool(channels_last)
        self.backbone = backbone
        #: the head also takes the box geometry (BOX_INPUTS), not in the paper: a cue that is
        #: the same in every image domain (docs/method.md, "Box geometry as input")
        self.box_inputs = bool(box_inputs)
        #: false: the head takes the box inputs alone, not the crop's features (a learned
        #: pinhole prior: what transfers from the synthetic world to real frames)
        self.image_features = bool(image_features)
        if not (self.image_features or self.box_inputs):
            raise ValueError("model.image_features=false needs model.box_inputs=true (the "
                             "head would have no input)")
        self.regression = RegressionBlock(backbone.out_dim if self.image_features else 0,
                                          tuple(widths),
                                          len(BOX_INPUTS) if self.box_inputs else 0,
                                          float(feature_dropout))
        self.decoder = build_decoder(decoder)
        #: a1..a4 (base) or a1 (dummy)
        self.output_head = nn.Linear(self.regression.out_dim, self.decoder.n_outputs)
        #: α, a log-variance; no bias, N(0, 1e-4) weights (docs/method.md §12)
        self.uncertainty_head = nn.Linear(self.regression.out_dim, 1, bias=False)
        nn.init.normal_(self.uncertainty_head.weight, mean=0.0, std=SIGMA_INIT_STD)

    @property
    def normalize(self) -> bool:
        """Whether the backbone normalises its input (it owns the normalisation)."""
        return self.backbone.normalize

    # --- the blocks -------------------------------------------------------------------------

    def preprocess(self, frames: torch.Tensor, boxes: torch.Tensor, frame_index: torch.Tensor,
                   frame_sizes: torch.Tensor | None = None) -> torch.Tensor:
        """Preprocessing block: (B, 3, H, W) frames of one size and integer pixel boxes ->
        (N, 3, S, S) crops, the crop cache's function (uint8 in, uint8 out)."""
        return crop_frames(frames, boxes, frame_index, self.crop, frame_sizes)

    def embed(self, crops: torch.Tensor) -> torch.Tensor:
        """Crops (uint8, or float in [0, 1]) -> backbone features (B, C); the backbone resizes
        and normalises them its own way."""
        x = crops.float() / 255 if crops.dtype == torch.uint8 else crops
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.backbone(x)

    def head(self, features: torch.Tensor, box_inputs: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """Regression block and both heads: (a (B, 4|1), α (B,)); `box_inputs`
        (box_inputs_of) when the network takes them."""
        z = self.regression(features.float(), box_inputs)
        return self.output_head(z), self.uncertainty_head(z)[:, 0]

    def decode(self, a: torch.Tensor, box: torch.Tensor, frame_size: torch.Tensor,
               fx: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
        """Normalise boxes ([clean] by the frame's size, [authors] by 1242×375) and apply the
        decoder with the focal lengths in pixels normalised likewise ("calib"), or with the
        authors' fixed 0.58 and 1.92 whatever fx and fy ("fixed")."""
        norm = norm_sizes_for(self.crop.box_norm, frame_size).to(box.dtype)
        w = (box[:, 2] - box[:, 0]) / norm[:, 0]
        h = (box[:, 3] - box[:, 1]) / norm[:, 1]
        if self.focal == "fixed":
            fx_norm, fy_norm = (torch.full_like(w, f) for f in KITTI_NORMALISED_FOCAL)
        else:
            fx_norm, fy_norm = fx / norm[:, 0], fy / norm[:, 1]
        return self.decoder(a, w, h, fx_norm, fy_norm)

    # --- the whole network ------------------------------------------------------------------

    def box_inputs_of(self, box: torch.Tensor, frame_size: torch.Tensor,
                      cls: torch.Tensor | None) -> torch.Tensor:
        """(B, len(BOX_INPUTS)): the boxes' geometry and class one-hot."""
        if cls is None:
            raise ValueError("CDRNet: this network takes each box's class (box_inputs); "
                             "give the class ids")
        norm = norm_sizes_for(self.crop.box_norm, frame_size).to(box.dtype)
        one_hot = nn.functional.one_hot(cls.long(), NUM_CLASSES).to(box.dtype)
        return torch.cat([box_geometry(box, norm, frame_size), one_hot], dim=1)

    def forward(self, box: torch.Tensor, frame_size: torch.Tensor, fx: torch.Tensor,
                fy: torch.Tensor, crops: torch.Tensor | None = None,
                features: torch.Tensor | None = None, cls: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Distances (B,) in metres and α (B,) from crops or from precomputed features (and
        the boxes' class ids, for a network with box inputs; a network without image features
        needs neither crops nor features)."""
        if not self.image_features:  # the head takes the box inputs alone: skip the backbone
            features = box.new_zeros((len(box), 0), dtype=torch.float32)
        elif (crops is None) == (features is None):
            raise ValueError("CDRNet: give crops or features")
        elif features is None:
            features = self.embed(crops)
        box = box.float()
        extra = self.box_inputs_of(box, frame_size, cls) if self.box_inputs else None
        a, alpha = self.head(features, extra)
        return self.decode(a, box, frame_size, fx.float(), fy.float()), alpha

    def forward_frames(self, frames: torch.Tensor, boxes: torch.Tensor,
                       frame_index: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor,
                       cls: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """End to end: (B, 3, H, W) uint8 frames of one size and (N, 4) integer pixel boxes
        with their frame's index and focal lengths -> distances and α. Static shapes: this
        is what `torch.export` traces."""
        frame_size = torch.tensor([frames.shape[-1], frames.shape[-2]], dtype=torch.int64,
                                  device=frames.device).expand(len(boxes), 2)
        crops = self.preprocess(frames, boxes, frame_index, frame_size)
        return self(boxes.float(), frame_size, fx, fy, crops=crops, cls=cls)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def describe(self) -> dict:
        """What prediction needs to rebuild and use this network (stored in checkpoints)."""
        return {"crop": self.crop.as_dict(), "working_size": list(self.crop.working_size),
                "crop_side": self.crop.side, "normalize": self.normalize, "focal": self.focal,
                "box_inputs": self.box_inputs, "image_features": self.image_features,
                "backbone": self.backbone.describe(),
                "nominal_size": list(NOMINAL_SIZE),
                "decoder": type(self.decoder).__name__, "widths": [
                    m.out_features for m in self.regression.layers if isinstance(m, nn.Linear)]}
