"""Augmentation of minority-class training crops with torchvision's semantics (docs/method.md §9–§11), batched on tensors and drawn per sample:

    RandomApply(p=0.5, [ColorJitter(brightness=0.4, contrast=0.4, saturation=0.4, hue=0.2),
                        GaussianBlur(3, sigma=(0.1, 2.0)),
                        RandomAdjustSharpness(0.7, p=0.5)])

Each operation is a deterministic function of float (N, 3, H, W) images in [0, 1] and
explicit per-sample parameters (tensors (N,) or scalars; other dtypes are refused with a
TypeError), reproducing torchvision's functional op on float tensors
(the tests hold it to a golden file, `golden/augment_torchvision.npz`) and clamping to [0, 1] after each step. `draw_augment_params` draws those parameters as the transforms above
do; `apply_augment` applies them; `augment_batch` is the entry the DataModule calls, with a
generator from `augment_generator(seed, epoch, batch)` so every epoch re-draws and a run
repeats exactly. Cars, validation and test samples are never changed: only rows flagged
`eligible` are."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from cdr.classes import MAJORITY_CLASS
from cdr.seeds import derived_seed

#: ColorJitter(0.4, 0.4, 0.4, 0.2): factors drawn from U(1 − 0.4, 1 + 0.4), hue from U(−0.2, 0.2)
JITTER_STRENGTH = 0.4
HUE_RANGE = 0.2
#: GaussianBlur(3, sigma=(0.1, 2.0))
BLUR_KERNEL = 3
BLUR_SIGMA_RANGE = (0.1, 2.0)
#: RandomAdjustSharpness(0.7, p=0.5)
SHARPNESS_FACTOR = 0.7
SHARPNESS_P = 0.5
#: RandomApply(p=0.5) over the three
APPLY_P = 0.5

#: ColorJitter's operations by index, as its random order `fn_idx` numbers them
JITTER_OPS = ("brightness", "contrast", "saturation", "hue")

#: ITU-R 601-2 luma, torchvision's rgb_to_grayscale
_LUMA = (0.2989, 0.587, 0.114)


def _require_float(img: torch.Tensor, op: str) -> None:
    """The ops compute in the image's dtype: uint8 would truncate their factors to integers
    and wrap, so anything but float images in [0, 1] is refused."""
    if not img.is_floating_point():
        raise TypeError(f"{op}: needs float images in [0, 1], got {img.dtype} "
                        "(convert uint8 crops with crops.float() / 255)")


def _per_sample(value: torch.Tensor | float, img: torch.Tensor) -> torch.Tensor:
    """A scalar or (N,) parameter as (N, 1, 1, 1) (or a scalar tensor) on img's device."""
    value = torch.as_tensor(value, dtype=img.dtype, device=img.device)
    return value.reshape(-1, 1, 1, 1) if value.ndim else value


def _blend(img1: torch.Tensor, img2: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
    """ratio·img1 + (1 − ratio)·img2, clamped to [0, 1] (torchvision's `_blend` on floats)."""
    return (ratio * img1 + (1 - ratio) * img2).clamp_(0, 1)


def rgb_to_grayscale(img: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) -> (N, 1, H, W) luma."""
    r, g, b = img.unbind(dim=-3)
    return (_LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b).unsqueeze(-3)


def adjust_brightness(img: torch.Tensor, factor: torch.Tensor | float) -> torch.Tensor:
    """Blend with black: factor·img, clamped."""
    _require_float(img, "adjust_brightness")
    return _blend(img, torch.zeros_like(img), _per_sample(factor, img))


def adjust_contrast(img: torch.Tensor, factor: torch.Tensor | float) -> torch.Tensor:
    """Blend with the mean of the grayscale image (one value per image)."""
    _require_float(img, "adjust_contrast")
    mean = rgb_to_grayscale(img).mean(dim=(-3, -2, -1), keepdim=True)
    return _blend(img, mean, _per_sample(factor, img))


def adjust_saturation(img: torch.Tensor, factor: torch.Tensor | float) -> torch.Tensor:
    """Blend with the grayscale image."""
    _require_float(img, "adjust_saturation")
    return _blend(img, rgb_to_grayscale(img), _per_sample(factor, img))


def _rgb_to_hsv(img: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1] -> HSV with hue in [0, 1) (hexcone model; grey pixels get hue 0)."""
    r, g, b = img.unbind(dim=-3)
    value, _ = img.max(dim=-3)
    chroma = value - img.min(dim=-3).values
    # grey pixels (chroma 0) divide by 1 instead: their saturation and hue come out 0
    grey = chroma == 0
    saturation = chroma / torch.where(grey, torch.ones_like(value), value)
    safe_chroma = torch.where(grey, torch.ones_like(chroma), chroma)
    # the sector is picked by which channel is the maximum, red first, then green
    red_max = value == r
    green_max = (value == g) & ~red_max
    blue_max = ~red_max & ~green_max
    hue = (red_max * ((g - b) / safe_chroma)
           + green_max * (2.0 + (b - r) / safe_chroma)
           + blue_max * (4.0 + (r - g) / safe_chroma))
    hue = torch.remainder(hue / 6.0, 1.0)
    return torch.stack((hue, saturation, value), dim=-3)


def _hsv_to_rgb(hsv: torch.Tensor) -> torch.Tensor:
    """HSV with hue in [0, 1) -> RGB; the three ramp values are clamped to [0, 1] as
    torchvision clamps them."""
    hue, saturation, value = hsv.unbind(dim=-3)
    scaled = hue * 6.0
    sector = torch.floor(scaled)
    frac = scaled - sector
    sector = sector.long().remainder(6)
    low = (value * (1.0 - saturation)).clamp(0, 1)
    falling = (value * (1.0 - saturation * frac)).clamp(0, 1)
    rising = (value * (1.0 - saturation * (1.0 - frac))).clamp(0, 1)
    # per sector 0..5, which of (value, falling, low, rising) each channel takes
    candidates = torch.stack((value, falling, low, rising), dim=-3)
    table = torch.tensor([[0, 3, 2], [1, 0, 2], [2, 0, 3], [2, 1, 0], [3, 2, 0], [0, 2, 1]],
                         device=hsv.device)
    pick = table[sector].movedim(-1, -3)
    return torch.gather(candidates, -3, pick)


def adjust_hue(img: torch.Tensor, shift: torch.Tensor | float) -> torch.Tensor:
    """Rotate the hue in HSV by `shift` (a fraction of the circle, in [−0.5, 0.5])."""
    _require_float(img, "adjust_hue")
    hsv = _rgb_to_hsv(img)
    shift = torch.as_tensor(shift, dtype=img.dtype, device=img.device)
    shift = shift.reshape(-1, 1, 1) if shift.ndim else shift
    hue = torch.remainder(hsv[..., 0, :, :] + shift, 1.0)
    return _hsv_to_rgb(torch.cat((hue.unsqueeze(-3), hsv[..., 1:, :, :]), dim=-3)).clamp_(0, 1)


def gaussian_blur(img: torch.Tensor, sigma: torch.Tensor | float,
                  kernel_size: int = BLUR_KERNEL) -> torch.Tensor:
    """Gaussian blur with per-sample σ (the same in x and y), reflect padding, as torchvision's
    `gaussian_blur(img, [k, k], [σ, σ])`: taps exp(−x²/2σ²) at x = −(k−1)/2 … (k−1)/2,
    normalised; applied separably (rows, then columns)."""
    _require_float(img, "gaussian_blur")
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be odd and positive, got {kernel_size}")
    half = kernel_size // 2
    sigma = torch.as_tensor(sigma, dtype=img.dtype, device=img.device).reshape(-1, 1)
    offsets = torch.linspace(-half, half, kernel_size, dtype=img.dtype, device=img.device)
    taps = torch.exp(-0.5 * (offsets / sigma) ** 2)
    taps = (taps / taps.sum(dim=1, keepdim=True)).T.reshape(kernel_size, -1, 1, 1, 1)
    height, width = img.shape[-2:]
    padded = F.pad(img, (half, half, half, half), mode="reflect")
    across = sum(taps[k] * padded[..., k:k + width] for k in range(kernel_size))
    return sum(taps[k] * across[..., k:k + height, :] for k in range(kernel_size)).clamp_(0, 1)


def adjust_sharpness(img: torch.Tensor, factor: torch.Tensor | float) -> torch.Tensor:
    """Blend with a smoothed copy ([[1, 1, 1], [1, 5, 1], [1, 1, 1]] / 13 inside, the 1-px
    border kept as it is); factor < 1 softens, > 1 sharpens."""
    _require_float(img, "adjust_sharpness")
    if img.shape[-1] <= 2 or img.shape[-2] <= 2:
        return img
    kernel = torch.ones(3, 3, dtype=img.dtype, device=img.device)
    kernel[1, 1] = 5.0
    kernel = (kernel / kernel.sum()).expand(img.shape[-3], 1, 3, 3)
    smoothed = img.clone()
    smoothed[..., 1:-1, 1:-1] = F.conv2d(img, kernel, groups=img.shape[-3])
    return _blend(img, smoothed, _per_sample(factor, img))


_JITTER_FUNCTIONS = (adjust_brightness, adjust_contrast, adjust_saturation, adjust_hue)


@dataclass
class AugmentParams:
    """Per-sample parameters of one draw of the pipeline; all tensors have N rows."""
    #: RandomApply fired: the three transforms run (in this order: jitter, blur, sharpness)
    apply: torch.Tensor
    #: (N, 4) ColorJitter's order: a permutation of 0..3 indexing JITTER_OPS
    jitter_order: torch.Tensor
    brightness: torch.Tensor
    contrast: torch.Tensor
    saturation: torch.Tensor
    hue: torch.Tensor
    blur_sigma: torch.Tensor
    #: RandomAdjustSharpness fired (inside RandomApply, so p = 0.25 overall)
    sharpen: torch.Tensor

    def __len__(self) -> int:
        return len(self.apply)

    def to(self, device: torch.device | str) -> AugmentParams:
        return AugmentParams(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def __getitem__(self, rows) -> AugmentParams:
        return AugmentParams(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def jitter_factor(self, op: int) -> torch.Tensor:
        return (self.brightness, self.contrast, self.saturation, self.hue)[op]


def _uniform(n: int, low: float, high: float, generator: torch.Generator) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, device=generator.device)


def draw_augment_params(n: int, generator: torch.Generator) -> AugmentParams:
    """Draw the pipeline's parameters for n samples, independently per sample, on the
    generator's device: RandomApply's coin, ColorJitter's order (a uniform permutation:
    the argsort of four uniform draws) and factors, the blur σ and the sharpness coin."""
    def coin(p: float) -> torch.Tensor:
        return torch.rand(n, generator=generator, device=generator.device) < p

    apply = coin(APPLY_P)
    order = torch.rand(n, len(JITTER_OPS), generator=generator,
                       device=generator.device).argsort(dim=1)
    low, high = 1 - JITTER_STRENGTH, 1 + JITTER_STRENGTH
    return AugmentParams(
        apply=apply,
        jitter_order=order,
        brightness=_uniform(n, low, high, generator),
        contrast=_uniform(n, low, high, generator),
        saturation=_uniform(n, low, high, generator),
        hue=_uniform(n, -HUE_RANGE, HUE_RANGE, generator),
        blur_sigma=_uniform(n, *BLUR_SIGMA_RANGE, generator),
        sharpen=coin(SHARPNESS_P),
    )


def apply_augment(img: torch.Tensor, params: AugmentParams) -> torch.Tensor:
    """Apply one draw: rows with `apply` get ColorJitter in their own order, then the blur,
    then (where `sharpen`) the sharpness adjustment; other rows are returned unchanged.
    img float (N, 3, H, W) in [0, 1]; the input is not modified."""
    _require_float(img, "apply_augment")
    if len(params) != len(img):
        raise ValueError(f"{len(params)} parameter rows for {len(img)} images")
    out = img.clone()
    rows = params.apply.nonzero().squeeze(1)
    if not len(rows):
        return out
    work = img[rows]
    order = params.jitter_order[rows]
    for step in range(len(JITTER_OPS)):
        for op, function in enumerate(_JITTER_FUNCTIONS):
            hit = (order[:, step] == op).nonzero().squeeze(1)
            if len(hit):
                work[hit] = function(work[hit], params.jitter_factor(op)[rows[hit]])
    work = gaussian_blur(work, params.blur_sigma[rows], BLUR_KERNEL)
    hit = params.sharpen[rows].nonzero().squeeze(1)
    if len(hit):
        work[hit] = adjust_sharpness(work[hit], SHARPNESS_FACTOR)
    out[rows] = work
    return out


def augment_generator(seed: int, epoch: int, batch: int,
                      device: torch.device | str = "cpu") -> torch.Generator:
    """A generator for one batch of one epoch, seeded from (seed, epoch, batch) through
    NumPy's SeedSequence, so neighbouring triples give unrelated streams."""
    generator = torch.Generator(device=device)
    generator.manual_seed(derived_seed(seed, epoch, batch, bits=64))
    return generator


def augmentation_eligible(cls: torch.Tensor, training: bool) -> torch.Tensor:
    """Which samples may be augmented: minority classes, and only while training."""
    cls = torch.as_tensor(cls)
    return (cls != MAJORITY_CLASS) if training else torch.zeros_like(cls, dtype=torch.bool)


def augment_batch(crops: torch.Tensor, eligible: torch.Tensor,
                  generator: torch.Generator, drawn_for: int | None = None,
                  share: slice = slice(None)) -> torch.Tensor:
    """Augment the `eligible` rows of a batch with a fresh draw: crops uint8 (the crop cache)
    or float in [0, 1], (N, 3, H, W); returns float crops in [0, 1] on their device (the
    generator's device is where the parameters are drawn: the same device gives the same
    draws). Parameters are drawn for every row, so a row's draw does not depend on which
    other rows are eligible. Under DDP the crops are a process's `share` of a global batch of
    `drawn_for` rows: parameters are drawn for the whole batch and the share's rows kept, so
    every row gets the draw it gets in one process."""
    img = crops.float() / 255 if crops.dtype == torch.uint8 else crops.float()
    eligible = torch.as_tensor(eligible, dtype=torch.bool, device=img.device)
    if eligible.shape != (len(img),):
        raise ValueError(f"eligible must be ({len(img)},), got {tuple(eligible.shape)}")
    drawn = draw_augment_params(len(img) if drawn_for is None else drawn_for, generator)
    params = drawn[share].to(img.device)
    params.apply &= eligible
    return apply_augment(img, params)

