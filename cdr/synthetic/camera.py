"""The camera's response: haze over the scene's light, exposure, white balance, vignetting,
lens blur, sensor noise, then sRGB and 8 bits (the pixel loops compiled, in numpy's float32
arithmetic)."""

from __future__ import annotations

import cv2
import numba
import numpy as np

from cdr.synthetic.normal_draws import standard_normal_f32
from cdr.synthetic.surface import clip_scalar


def _srgb_table() -> np.ndarray:
    """sRGB values (0..1) of 16-bit linear values."""
    x = np.arange(65536, dtype=np.float64) / 65535.0
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


SRGB = _srgb_table()
#: the display value the camera's contrast curve turns about
CONTRAST_PIVOT = 0.45


@numba.njit(cache=True)
def tone_table(contrast):
    """8-bit codes of 16-bit linear values: sRGB, then the camera's contrast (a gain about
    CONTRAST_PIVOT in display values, clipping shadows and highlights as KITTI's camera
    does: about 9 % of a KITTI frame's pixels are below 16 and 8 % above 249); numpy's
    round(clip(...) * 255), value by value."""
    out = np.empty(len(SRGB), dtype=np.uint8)
    for i in range(len(SRGB)):
        x = (SRGB[i] - CONTRAST_PIVOT) * contrast + CONTRAST_PIVOT
        x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
        out[i] = np.uint8(np.rint(x * 255.0))
    return out


def camera(linear: np.ndarray, trans: np.ndarray, cn, light, rng: np.random.Generator
           ) -> np.ndarray:
    """Haze (the air's transmittance `trans` per pixel), exposure, white balance, vignetting,
    lens blur, sensor noise, sRGB, 8 bits."""
    H, W = linear.shape[:2]
    # cos^4-like fall-off towards the corners
    x2 = (((np.arange(W) - W / 2) / (W / 2)) ** 2 * 0.6).astype(np.float32)
    y2 = (((np.arange(H) - H / 2) / (W / 2)) ** 2 * 0.6).astype(np.float32)
    vignetting = np.float32(rng.uniform(*cn.vignetting))
    gain = (light.exposure * light.white_balance).astype(np.float32)
    img = _expose(linear, trans, light.sky_horizon.astype(np.float32), gain, x2, y2,
                  vignetting)
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(*cn.blur_sd_px))
    read, shot = rng.uniform(*cn.read_noise), rng.uniform(*cn.shot_noise)
    noise = standard_normal_f32(rng, img.size)
    return _sensor(img, noise, np.float32(read * read), np.float32(shot * shot),
                   tone_table(rng.uniform(*cn.contrast)))


@numba.njit(cache=True)
def _expose(linear, trans, haze, gain, x2, y2, vignetting):
    """The haze over the scene's light, times the exposure and the vignetting
    1 - vignetting · (x2 + y2) (float32, in numpy's order of operations)."""
    H, W = trans.shape
    img = np.empty((H, W, 3), dtype=np.float32)
    for v in range(H):
        for u in range(W):
            t = trans[v, u]
            vignette = np.float32(1) - vignetting * (x2[u] + y2[v])
            for c in range(3):
                img[v, u, c] = (linear[v, u, c] * t + haze[c] * (np.float32(1) - t)) * gain[c] \
                    * vignette
    return img


@numba.njit(cache=True)
def _sensor(img, noise, read2, shot2, table):
    """Shot and read noise on the blurred image (float32, as numpy computed it), clipping,
    then the 8-bit codes of the 16-bit linear values (the arithmetic and the table look-up in
    two loops: the first one vectorises)."""
    flat, noise = img.reshape(-1), noise.reshape(-1)
    linear16 = np.empty(len(flat), dtype=np.uint16)
    for i in range(len(flat)):
        x = clip_scalar(flat[i], np.float32(0.0), np.float32(1.5))
        x = x + np.sqrt(read2 + shot2 * x) * noise[i]
        x = clip_scalar(x, np.float32(0.0), np.float32(1.0))
        linear16[i] = np.uint16(x * np.float32(65535.0) + np.float32(0.5))
    out = np.empty(img.shape, dtype=np.uint8)
    codes = out.reshape(-1)
    for i in range(len(flat)):
        codes[i] = table[linear16[i]]
    return out
