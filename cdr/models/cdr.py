"""The CDR network (docs/method.md §12): preprocessing block -> backbone (ConvNeXt or
EfficientNet-Lite, which resizes and normalises its own input) -> regression block -> output
and uncertainty heads -> decoder.

One forward serves every path: frames and pixel boxes (prediction, export), crops from the
cache (the exact training path), or precomputed backbone features (the fast path)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from cdr.data.crops import NOMINAL_SIZE, CropSpec, crop_frames, norm_sizes_for
from cdr.models.backbone import Backbone
from cdr.models.decoders import FOCAL_MODES, KITTI_NORMALISED_FOCAL, build_decoder

#: the paper's regression block after the 768-d features
DEFAULT_WIDTHS = (512, 256, 128, 64, 32)
#: standard deviation of the uncertainty head's initial weights
SIGMA_INIT_STD = 1e-4


class RegressionBlock(nn.Module):
    """A new LayerNorm over the features (eps 1e-6), then Linear + ReLU layers of the given
    widths (PyTorch's default init)."""

    def __init__(self, in_dim: int, widths: Sequence[int] = DEFAULT_WIDTHS):
        super().__init__()
        if not widths or any(int(w) < 1 for w in widths):
            raise ValueError(f"model.widths: need one or more positive widths, got {widths}")
        self.norm = nn.LayerNorm(in_dim, eps=1e-6)
        layers: list[nn.Module] = []
        for w_in, w_out in zip([in_dim, *widths[:-1]], widths):
            layers += [nn.Linear(int(w_in), int(w_out)), nn.ReLU()]
        self.layers = nn.Sequential(*layers)
        self.out_dim = int(widths[-1])

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.layers(self.norm(features))


class CDRNet(nn.Module):
    def __init__(self, backbone: Backbone, decoder: str = "base",
                 widths: Sequence[int] = DEFAULT_WIDTHS, crop: CropSpec | None = None,
                 channels_last: bool = True, focal: str = "calib"):
        super().__init__()
        if focal not in FOCAL_MODES:
            raise ValueError(f"focal: must be one of {FOCAL_MODES}, got {focal!r}")
        self.crop = crop or CropSpec()
        #: the decoder's focal lengths: "calib" (each frame's) or "fixed" (the authors' 0.58,
        #: 1.92 for every frame)
        self.focal = focal
        self.channels_last = bool(channels_last)
        self.backbone = backbone
        self.regression = RegressionBlock(backbone.out_dim, tuple(widths))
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

    def head(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Regression block and both heads: (a (B, 4|1), α (B,))."""
        z = self.regression(features.float())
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

    def forward(self, box: torch.Tensor, frame_size: torch.Tensor, fx: torch.Tensor,
                fy: torch.Tensor, crops: torch.Tensor | None = None,
                features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Distances (B,) in metres and α (B,) from crops or from precomputed features."""
        if (crops is None) == (features is None):
            raise ValueError("CDRNet: give crops or features")
        if features is None:
            features = self.embed(crops)
        a, alpha = self.head(features)
        return self.decode(a, box.float(), frame_size, fx.float(), fy.float()), alpha

    def forward_frames(self, frames: torch.Tensor, boxes: torch.Tensor,
                       frame_index: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """End to end: (B, 3, H, W) uint8 frames of one size and (N, 4) integer pixel boxes
        with their frame's index and focal lengths -> distances and α. Static shapes: this
        is what `torch.export` traces."""
        frame_size = torch.tensor([frames.shape[-1], frames.shape[-2]], dtype=torch.int64,
                                  device=frames.device).expand(len(boxes), 2)
        crops = self.preprocess(frames, boxes, frame_index, frame_size)
        return self(boxes.float(), frame_size, fx, fy, crops=crops)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def describe(self) -> dict:
        """What prediction needs to rebuild and use this network (stored in checkpoints)."""
        return {"crop": self.crop.as_dict(), "working_size": list(self.crop.working_size),
                "crop_side": self.crop.side, "normalize": self.normalize, "focal": self.focal,
                "backbone": self.backbone.describe(),
                "nominal_size": list(NOMINAL_SIZE),
                "decoder": type(self.decoder).__name__, "widths": [
                    m.out_features for m in self.regression.layers if isinstance(m, nn.Linear)]}
