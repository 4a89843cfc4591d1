"""Structural similarity of crop pairs, the two kinds near-miss downsampling uses (docs/method.md §10):

- `ssim_wang`: the standard SSIM of Wang et al. 2004 [clean] — 11×11 Gaussian window
  (σ 1.5), population covariance, data range 1, the map averaged over the positions where the
  window lies fully inside the image, per channel, then over channels (scikit-image's
  `structural_similarity(..., gaussian_weights=True, sigma=1.5, use_sample_covariance=False)`,
  the tests' golden file `golden/ssim_skimage.npz`).
- `md2_dissimilarity`: Monodepth2's `layers.SSIM` [authors] — 3×3 mean pooling after a
  reflection pad of 1, the map turned into the dissimilarity clamp((1 − SSIM)/2, 0, 1) and
  averaged over channels and pixels, as the authors' NM1/NM2_downsampling reduce it.

Both work on the *patches* of one output row at a time: every window position (channel,
row, column) is a vector of k² pixels, its local mean a dot product with the window's
weights. For every car against every minority crop (`pairwise_scores`), 2σab + C2 at one
position is then one matrix product over all pairs, (cars, k²+2) @ (k²+2, minority), with
−2μa, μb and the constant appended to the weighted patches, and the two denominators and the
luminance term are products of rank 4 and rank 2. What is left per pair and position is a
multiply, a divide and a sum, on blocks that stay near the CPU cache. On two cores this is
about 2.6× (Wang) and 10× (Monodepth2) faster than filtering every pair's product image
(`python -m cdr.bench.near_miss`; docs/method.md §10), and the same code runs on the GPU
with larger blocks. Images are float (…, C, H, W) in [0, 1] or
uint8 (divided by 255)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch
from tqdm import tqdm

#: (a images, b images) per block of `pairwise_scores` on a CPU: 1024 × 512 pairs (2 MB) were
#: fastest on two cores (1.46× Wang, 2.6× Monodepth2 over 256 × 2048; same scores to the bit):
#: the products stay near peak and the formula's memory-bound steps near the cache
CPU_BLOCK = (1024, 512)

#: SSIM constants of Wang et al. (K1 = 0.01, K2 = 0.03, data range 1); Monodepth2 uses the same
C1 = 0.01 ** 2
C2 = 0.03 ** 2

#: the Gaussian window: σ 1.5, truncated at 3.5 σ as scikit-image does -> 11 taps
GAUSSIAN_SIGMA = 1.5
GAUSSIAN_TAPS = 2 * int(3.5 * GAUSSIAN_SIGMA + 0.5) + 1


def _gaussian_taps() -> np.ndarray:
    offsets = np.arange(GAUSSIAN_TAPS) - GAUSSIAN_TAPS // 2
    taps = np.exp(-0.5 * (offsets / GAUSSIAN_SIGMA) ** 2)
    return taps / taps.sum()


@dataclass(frozen=True)
class SSIMKind:
    """One way of scoring a pair: its window (separable taps, optional reflection pad of
    half the window) and how the SSIM map becomes one number."""
    name: str
    #: the window's weights along one axis (they sum to 1); the 2-D window is their outer product
    taps: tuple[float, ...]
    #: True: reflection-pad the image by half the window, so every pixel is a position
    #: (Monodepth2); False: only the positions where the window lies inside the image (Wang)
    reflect_pad: bool
    #: True: the score is the mean of clamp((1 − SSIM)/2, 0, 1) (Monodepth2's dissimilarity);
    #: False: the mean of the SSIM map
    dissimilarity: bool

    @property
    def similarity(self) -> bool:
        """True when a higher score means more alike."""
        return not self.dissimilarity

    @property
    def size(self) -> int:
        return len(self.taps)

    @cached_property
    def window(self) -> np.ndarray:
        """The 2-D window flattened in patch order (row-major over the k × k taps)."""
        return np.outer(self.taps, self.taps).ravel()

    def source_index(self, side: int, what: str) -> np.ndarray:
        """For each pixel of the (padded) axis, the image pixel it reads."""
        half = self.size // 2
        need = 2 if self.reflect_pad else self.size
        if side < need:
            raise ValueError(f"{self.name} SSIM needs images of at least {need} px, got {what} "
                             f"{side}")
        index = np.arange(-half, side + half) if self.reflect_pad else np.arange(side)
        # reflection without repeating the edge pixel (torch's "reflect" padding)
        index = np.abs(index)
        return np.where(index >= side, 2 * (side - 1) - index, index)

    def out_side(self, side: int) -> int:
        return side if self.reflect_pad else side - self.size + 1

    def row_patches(self, x: torch.Tensor | np.ndarray, row: int, cols: np.ndarray,
                    rows: np.ndarray, device: torch.device) -> torch.Tensor:
        """Patches of output row `row` of images x (N, C, H, W): float32 (C·W', N, k²) in
        [0, 1], W' the output columns, patches in the window's order."""
        k = self.size
        if isinstance(x, torch.Tensor):
            rows, cols = torch.as_tensor(rows, device=x.device), torch.as_tensor(cols, device=x.device)
        strip = x[:, :, rows[row:row + k]][..., cols]  # (N, C, k, W + pad); copies numpy input
        strip = torch.as_tensor(strip).to(device)
        strip = strip.float() / 255 if strip.dtype == torch.uint8 else strip.float()
        patches = strip.unfold(3, k, 1)  # (N, C, k, W', k)
        n, c, _, w_out, _ = patches.shape
        return patches.permute(1, 3, 0, 2, 4).reshape(c * w_out, n, k * k)

    def patch_stats(self, patches: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Local mean and population variance (E[x²] − μ²) at each position: (P, N) each."""
        w = torch.as_tensor(self.window, dtype=patches.dtype, device=patches.device)
        mean = patches @ w
        return mean, patches.square() @ w - mean.square()

    def finish(self, ssim_sum: torch.Tensor, positions: int) -> torch.Tensor:
        """The score from the sum of the SSIM map over `positions` positions. Monodepth2's
        mean of clamp((1 − s)/2, 0, 1) is (1 − mean of clamp(s, −1, 1))/2, so the sum
        already holds clamped values (see `summand`)."""
        mean = ssim_sum / positions
        return (1 - mean) / 2 if self.dissimilarity else mean

    def summand(self, ssim_map: torch.Tensor) -> torch.Tensor:
        """What each position adds to the sum `finish` takes (in place)."""
        return ssim_map.clamp_(-1, 1) if self.dissimilarity else ssim_map

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """The score of each pair (a[i], b[i]): a, b float (N, C, H, W) in [0, 1] -> (N,)."""
        if a.shape != b.shape:
            raise ValueError(f"{self.name} SSIM of pairs needs equal shapes, got "
                             f"{tuple(a.shape)} and {tuple(b.shape)}")
        rows = self.source_index(a.shape[-2], "height")
        cols = self.source_index(a.shape[-1], "width")
        w = torch.as_tensor(self.window, dtype=torch.float32, device=a.device)
        total = torch.zeros(len(a), device=a.device)
        out_rows = self.out_side(a.shape[-2])
        for row in range(out_rows):
            pa = self.row_patches(a, row, cols, rows, a.device)
            pb = self.row_patches(b, row, cols, rows, b.device)
            (ma, va), (mb, vb) = self.patch_stats(pa), self.patch_stats(pb)
            cov = (pa * pb) @ w - ma * mb
            ssim_map = ((2 * ma * mb + C1) * (2 * cov + C2)
                        / ((ma.square() + mb.square() + C1) * (va + vb + C2)))
            total += self.summand(ssim_map).sum(0)
        positions = out_rows * self.out_side(a.shape[-1]) * a.shape[-3]
        return self.finish(total, positions)


WANG = SSIMKind("wang", tuple(_gaussian_taps()), reflect_pad=False, dissimilarity=False)
MD2 = SSIMKind("md2", (1 / 3, 1 / 3, 1 / 3), reflect_pad=True, dissimilarity=True)
KINDS: dict[str, SSIMKind] = {kind.name: kind for kind in (WANG, MD2)}


def ssim_wang(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Wang SSIM of each pair: a, b float (N, C, H, W) in [0, 1] -> (N,)."""
    return WANG(a, b)


def md2_dissimilarity(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Monodepth2's SSIM dissimilarity of each pair, averaged over channels and pixels:
    a, b float (N, C, H, W) in [0, 1] -> (N,) in [0, 1]."""
    return MD2(a, b)


class _PairTerms:
    """The pair-independent parts of one output row for one side (cars or minority crops):
    the weighted patches with the local mean and a constant appended (so that a product of
    the two sides is 2σab + C2), and the factors whose products are the SSIM formula's other
    terms."""

    def __init__(self, kind: SSIMKind, patches: torch.Tensor, side: str):
        mean, var = kind.patch_stats(patches)
        root = torch.as_tensor(np.sqrt(kind.window), dtype=patches.dtype, device=patches.device)
        one, mean_sq = torch.ones_like(mean), mean.square()
        if side == "a":
            # 2 (Σ_k w_k a_k b_k − μa μb) + C2 = [2√w ⊙ a, −2μa, C2] · [√w ⊙ b, μb, 1]
            self.patches = torch.cat([2 * patches * root, (-2 * mean)[..., None],
                                      (C2 * one)[..., None]], dim=-1)
            # 2 μa μb + C1 = [2 μa, 1] · [μb, C1]
            self.luminance = torch.stack([2 * mean, one], dim=-1)
            # (μa² + μb² + C1)(σa² + σb² + C2), expanded into four products
            self.denominator = torch.stack([(mean_sq + C1) * (var + C2), mean_sq + C1,
                                            var + C2, one], dim=-1)
        else:
            self.patches = torch.cat([patches * root, mean[..., None], one[..., None]], dim=-1)
            self.luminance = torch.stack([mean, one * C1], dim=-1)
            self.denominator = torch.stack([one, var, mean_sq, mean_sq * var], dim=-1)

    def rows(self, sl: slice, positions: slice) -> tuple[torch.Tensor, ...]:
        return (self.patches[positions, sl], self.luminance[positions, sl],
                self.denominator[positions, sl])


@torch.no_grad()
def pairwise_scores(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray, kind: str, *,
                    a_chunk: int = CPU_BLOCK[0], b_chunk: int = CPU_BLOCK[1], position_chunk: int = 1,
                    device: torch.device | str = "cpu", progress: bool = False) -> torch.Tensor:
    """Score every image of `a` (M, C, H, W) against every image of `b` (K, C, H, W), uint8 or
    float: (M, K) float32 on `device`.

    The work goes one output row of the window at a time: the patches of that row for all of
    b and for `a_chunk` images of a, then, for `position_chunk` positions at a time, one
    batched matrix product per term over blocks of `a_chunk` × `b_chunk` pairs (small blocks
    stay in the CPU cache; the GPU wants large ones). Memory: the (M, K) sums, all of b's
    patches for one row, and a few blocks."""
    if min(a_chunk, b_chunk, position_chunk) < 1:
        raise ValueError(f"chunk sizes must be >= 1, got a_chunk={a_chunk}, b_chunk={b_chunk}, "
                         f"position_chunk={position_chunk}")
    score = KINDS[kind]
    device = torch.device(device)
    if tuple(a.shape[1:]) != tuple(b.shape[1:]):
        raise ValueError(f"{kind} SSIM needs crops of one shape, got {tuple(a.shape[1:])} and "
                         f"{tuple(b.shape[1:])}")
    height, width = a.shape[-2:]
    rows = score.source_index(height, "height")
    cols = score.source_index(width, "width")
    out_rows = score.out_side(height)
    # the sums, one contiguous (M, b_chunk) block per chunk of b, so a block of pairs is a
    # contiguous slice of one of them
    b_slices = [slice(s, s + b_chunk) for s in range(0, len(b), b_chunk)]
    sums = [torch.zeros(len(a), len(b[sl]), device=device) for sl in b_slices]
    a_slices = [slice(s, s + a_chunk) for s in range(0, len(a), a_chunk)]
    with tqdm(total=out_rows * len(a_slices), desc=f"{kind} SSIM pairs", unit="row·chunk",
              disable=not progress, leave=False) as bar:
        for row in range(out_rows):
            b_terms = _PairTerms(score, score.row_patches(b, row, cols, rows, device), "b")
            n_positions = b_terms.patches.shape[0]
            for a_sl in a_slices:
                a_terms = _PairTerms(score, score.row_patches(a[a_sl], row, cols, rows,
                                                              device), "a")
                for b_sl, block_sums in zip(b_slices, sums):
                    target = block_sums[a_sl]
                    for p0 in range(0, n_positions, position_chunk):
                        p_sl = slice(p0, p0 + position_chunk)
                        pa, la, da = a_terms.rows(slice(None), p_sl)
                        pb, lb, db = b_terms.rows(b_sl, p_sl)
                        # 2σab + C2
                        ssim_map = torch.bmm(pa, pb.transpose(1, 2))
                        ssim_map.mul_(torch.bmm(la, lb.transpose(1, 2)))
                        ssim_map.div_(torch.bmm(da, db.transpose(1, 2)))
                        ssim_map = score.summand(ssim_map)
                        target += ssim_map[0] if len(ssim_map) == 1 else ssim_map.sum(0)
                bar.update(1)
    positions = out_rows * score.out_side(width) * a.shape[-3]
    return score.finish(torch.cat(sums, dim=1), positions)
