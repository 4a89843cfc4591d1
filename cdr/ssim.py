"""Structural similarity of crop pairs, the two kinds near-miss downsampling uses (docs/method.md §9–§11, near-miss):

- `ssim_wang`: the standard SSIM of Wang et al. 2004 [clean] — 11×11 Gaussian window
  (σ 1.5), population covariance, data range 1, the map averaged over the positions where the
  window lies fully inside the image, per channel, then over channels (scikit-image's
  `structural_similarity(..., gaussian_weights=True, sigma=1.5, use_sample_covariance=False)`,
  `../shared/golden/ssim_skimage.npz`).
- `md2_dissimilarity`: Monodepth2's `layers.SSIM` [authors] — 3×3 mean pooling after a
  reflection pad of 1, the map turned into the dissimilarity clamp((1 − SSIM)/2, 0, 1) and
  averaged over channels and pixels, as the authors' NM1/NM2_downsampling reduce it.

Both windows are linear and separable, so every local mean is `R.T @ z @ C` with a fixed
(side, output side) matrix per image axis (the reflection pad is folded into the matrix).
On a CPU this dense product is several times faster than a depthwise convolution, and the
same code runs on the GPU. Images are float (…, C, H, W) in [0, 1]; anything that
broadcasts works, which is how `iter_pairwise_scores` scores every car against every
minority crop without repeating the per-image statistics."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

#: SSIM constants of Wang et al. (K1 = 0.01, K2 = 0.03, data range 1); Monodepth2 uses the same
C1 = 0.01 ** 2
C2 = 0.03 ** 2

#: the Gaussian window: σ 1.5, truncated at 3.5 σ as scikit-image does -> 11 taps
GAUSSIAN_SIGMA = 1.5
GAUSSIAN_TAPS = 2 * int(3.5 * GAUSSIAN_SIGMA + 0.5) + 1


@lru_cache(maxsize=32)
def _gaussian_matrix(side: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """(side, side − 10): column j averages rows j … j+10 with the normalised Gaussian, i.e. the
    window's valid positions only (SSIM is averaged where the window lies inside the image)."""
    if side < GAUSSIAN_TAPS:
        raise ValueError(f"Wang SSIM needs images of at least {GAUSSIAN_TAPS} px, got {side}")
    offsets = np.arange(GAUSSIAN_TAPS) - GAUSSIAN_TAPS // 2
    taps = np.exp(-0.5 * (offsets / GAUSSIAN_SIGMA) ** 2)
    taps /= taps.sum()
    out = side - GAUSSIAN_TAPS + 1
    matrix = np.zeros((side, out))
    for j in range(out):
        matrix[j:j + GAUSSIAN_TAPS, j] = taps
    return torch.as_tensor(matrix, dtype=dtype, device=device)


@lru_cache(maxsize=32)
def _box3_reflect_matrix(side: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """(side, side): column j is the 3-tap mean around j after a reflection pad of 1 (index −1
    reads 1, index side reads side − 2), i.e. Monodepth2's ReflectionPad2d(1) + AvgPool2d(3, 1)."""
    if side < 2:
        raise ValueError(f"Monodepth2 SSIM needs images of at least 2 px, got {side}")
    matrix = np.zeros((side, side))
    for j in range(side):
        for i in (j - 1, j, j + 1):
            source = -i if i < 0 else (2 * (side - 1) - i if i >= side else i)
            matrix[source, j] += 1.0 / 3.0
    return torch.as_tensor(matrix, dtype=dtype, device=device)


class _LocalStats(NamedTuple):
    """Per-image local statistics under a window: mean and population variance maps."""
    mean: torch.Tensor
    var: torch.Tensor


@dataclass(frozen=True)
class SSIMKind:
    """One way of scoring a pair: its window and how the SSIM map becomes one number."""
    name: str
    #: (side, device, dtype) -> the window's averaging matrix for one image axis
    window: Callable[[int, torch.device, torch.dtype], torch.Tensor]
    #: SSIM map (…, C, H', W') -> score (…)
    reduce: Callable[[torch.Tensor], torch.Tensor]
    #: True when a higher score means more alike (Wang SSIM); False for a dissimilarity
    similarity: bool

    def local_mean(self, z: torch.Tensor) -> torch.Tensor:
        rows = self.window(z.shape[-2], z.device, z.dtype)
        cols = self.window(z.shape[-1], z.device, z.dtype)
        return rows.T @ (z @ cols)

    def stats(self, x: torch.Tensor) -> _LocalStats:
        mean = self.local_mean(x)
        return _LocalStats(mean, self.local_mean(x * x) - mean * mean)

    def score_from_stats(self, sa: _LocalStats, sb: _LocalStats,
                         cross_mean: torch.Tensor) -> torch.Tensor:
        return self.reduce(_ssim_map(sa, sb, cross_mean))

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.score_from_stats(self.stats(a), self.stats(b), self.local_mean(a * b))


def _ssim_map(sa: _LocalStats, sb: _LocalStats, cross_mean: torch.Tensor) -> torch.Tensor:
    """(2 μa μb + C1)(2 σab + C2) / ((μa² + μb² + C1)(σa² + σb² + C2)), with σab = E[ab] − μa μb.
    In-place steps work on fresh temporaries only (the near-miss loop is memory-bound)."""
    mean_ab = sa.mean * sb.mean
    numerator = (cross_mean - mean_ab).mul_(2).add_(C2)
    numerator.mul_(mean_ab.mul_(2).add_(C1))
    denominator = (sa.mean.square() + sb.mean.square()).add_(C1)
    denominator.mul_((sa.var + sb.var).add_(C2))
    return numerator.div_(denominator)


def _mean_map(ssim_map: torch.Tensor) -> torch.Tensor:
    return ssim_map.mean(dim=(-3, -2, -1))


def _md2_dissimilarity_mean(ssim_map: torch.Tensor) -> torch.Tensor:
    return ssim_map.neg_().add_(1).mul_(0.5).clamp_(0, 1).mean(dim=(-3, -2, -1))


WANG = SSIMKind("wang", _gaussian_matrix, _mean_map, similarity=True)
MD2 = SSIMKind("md2", _box3_reflect_matrix, _md2_dissimilarity_mean, similarity=False)
KINDS: dict[str, SSIMKind] = {kind.name: kind for kind in (WANG, MD2)}


def ssim_wang(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Wang SSIM of each pair: a, b float (N, C, H, W) in [0, 1] -> (N,)."""
    return WANG(a, b)


def md2_dissimilarity(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Monodepth2's SSIM dissimilarity of each pair, averaged over channels and pixels:
    a, b float (N, C, H, W) in [0, 1] -> (N,) in [0, 1]."""
    return MD2(a, b)


def as_unit_float(x: torch.Tensor | np.ndarray, device: torch.device | str) -> torch.Tensor:
    """Crops as float32 in [0, 1] on `device`: uint8 (the crop cache) is divided by 255,
    float is taken as it is."""
    # NumPy input is copied (it may be a read-only memory map of the crop cache)
    x = (torch.tensor(x) if isinstance(x, np.ndarray) else x).to(device)
    return x.float() / 255 if x.dtype == torch.uint8 else x.float()


@torch.no_grad()  # on a generator: grad mode is switched per step, never left off between
def iter_pairwise_scores(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray,
                         kind: str, *, a_chunk: int, b_chunk: int,
                         device: torch.device | str = "cpu", progress: bool = False,
                         ) -> Iterator[tuple[int, torch.Tensor]]:
    """Score every image of `a` (M, C, H, W) against every image of `b` (K, C, H, W), uint8 or
    float: yields (start, block) with block (m, K) float32 on `device`, the scores of
    a[start:start+m] against all of b, for consecutive chunks of `a_chunk` rows.

    Memory is bounded by the chunk sizes: all of b and its statistics live on the device, and
    one step holds a_chunk × b_chunk pair maps. The statistics of each image are computed
    once; a pair costs only the window mean of the product a·b and the SSIM formula."""
    if a_chunk < 1 or b_chunk < 1:
        raise ValueError(f"chunk sizes must be >= 1, got a_chunk={a_chunk}, b_chunk={b_chunk}")
    score = KINDS[kind]
    b_all = as_unit_float(b, device)
    b_stats = score.stats(b_all)
    total = len(a)
    with tqdm(total=total, desc=f"{kind} SSIM pairs", unit="img", disable=not progress,
              leave=False) as bar:
        for start in range(0, total, a_chunk):
            a_part = as_unit_float(a[start:start + a_chunk], device)
            a_stats = score.stats(a_part)
            a_part = a_part[:, None]
            a_stats = _LocalStats(a_stats.mean[:, None], a_stats.var[:, None])
            block = torch.empty(len(a_part), len(b_all), device=device)
            for b_start in range(0, len(b_all), b_chunk):
                sl = slice(b_start, b_start + b_chunk)
                b_stats_part = _LocalStats(b_stats.mean[None, sl], b_stats.var[None, sl])
                cross = score.local_mean(a_part * b_all[None, sl])
                block[:, sl] = score.score_from_stats(a_stats, b_stats_part, cross)
            yield start, block
            bar.update(len(a_part))


def pairwise_scores(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray, kind: str, *,
                    a_chunk: int = 2, b_chunk: int = 128,
                    device: torch.device | str = "cpu") -> torch.Tensor:
    """The whole (M, K) score matrix of `iter_pairwise_scores` (for small sets)."""
    blocks = [block for _, block in iter_pairwise_scores(a, b, kind, a_chunk=a_chunk,
                                                         b_chunk=b_chunk, device=device)]
    if not blocks:
        return torch.empty(0, len(b), device=device)
    return torch.cat(blocks)

