"""Decoders: the network's output activations -> metric distance (docs/method.md §13).

Inputs are normalised: box width w = (x2 - x1) / W and height h = (y2 - y1) / H, focal
lengths fx = f_x / W and fy = f_y / H (0.58 and 1.92 on KITTI), W, H the normalisation size.
A zero-size box or a vanishing 1 + a is an error, never a silent inf/NaN."""

from __future__ import annotations

import torch
from torch import nn

from cdr.errors import check_choice

#: |1 + a| below this counts as zero
EPS = 1e-6

#: normalised focal lengths (f_x/W, f_y/H) of KITTI's colour cameras: what the authors feed
#: the decoder for every frame
KITTI_NORMALISED_FOCAL = (0.58, 1.92)
#: where the decoder's focal lengths come from: [clean] "calib", each frame's calibration;
#: [authors] "fixed", KITTI_NORMALISED_FOCAL whatever the frame
FOCAL_MODES = ("calib", "fixed")


class DecoderError(ValueError):
    """Inputs on which a decoder's formula is undefined."""


def _check(condition: torch.Tensor, message: str) -> None:
    # a data-dependent check cannot be traced by torch.export / torch.compile: skip it there
    if not torch.compiler.is_compiling() and bool(condition.any()):
        raise DecoderError(f"{int(condition.sum())} {message}")


class BaseDecoder(nn.Module):
    """Eq. (3): d = 1/2 · [ fx·a1 / (w·(1 + a2)) + fy·a3 / (h·(1 + a4)) ].

    a1 and a3 act as the object's metric width and height, a2 and a4 as corrections of the
    box width and height: each half is a pinhole estimate f·X / x."""

    n_outputs = 4

    def forward(self, a: torch.Tensor, w: torch.Tensor, h: torch.Tensor, fx: torch.Tensor,
                fy: torch.Tensor) -> torch.Tensor:
        _check((w <= 0) | (h <= 0), "boxes have zero width or height")
        one_a2, one_a4 = 1 + a[:, 1], 1 + a[:, 3]
        _check((one_a2.abs() < EPS) | (one_a4.abs() < EPS),
               "outputs have 1 + a2 or 1 + a4 = 0 (division by zero in Eq. (3))")
        return 0.5 * (fx * a[:, 0] / (w * one_a2) + fy * a[:, 2] / (h * one_a4))


class DummyDecoder(nn.Module):
    """d = a1: the single output neuron is the distance."""

    n_outputs = 1

    def forward(self, a: torch.Tensor, w: torch.Tensor, h: torch.Tensor, fx: torch.Tensor,
                fy: torch.Tensor) -> torch.Tensor:
        return a[:, 0]


DECODERS: dict[str, type[nn.Module]] = {"base": BaseDecoder, "dummy": DummyDecoder}


def build_decoder(name: str) -> nn.Module:
    check_choice("decoder", name, sorted(DECODERS))
    return DECODERS[name]()
