"""Monodepth2-like disparity: the scene's true depth seen through a network's errors.

Monodepth2's `test_simple.py` saves the scaled disparity s (Eq. (1): depth D = 5.4 / s, s in
[0.01, 10]) at the network's size, (1, 1, 320, 1024) float32 for the 1024x320 model
(docs/method.md §6). Here s is the true disparity 5.4 / D, area-resampled
to that size, with the errors such a network makes: one scale error for the whole frame, a
smooth relative error whose size grows with distance (neighbouring pixels, and so one object,
err together), and soft depth edges that mix foreground and background near object borders.
The sky gets a finite depth, and nothing is farther than the network's far limit. The
per-pixel arithmetic is compiled, in numpy's float64 and float32 operation for operation
(surface.py); exp, resampling and blurring stay numpy's and OpenCV's."""

from __future__ import annotations

import cv2
import numba
import numpy as np

from cdr.data.baseline import MAX_DEPTH, MIN_DEPTH, STEREO_SCALE


def _smooth_field(rng: np.random.Generator, height: int, width: int, cell: float
                  ) -> tuple[np.ndarray, np.float32]:
    """Noise correlated over about `cell` pixels, and its sd (the field divided by it has
    unit sd)."""
    gh, gw = max(int(np.ceil(height / cell)) + 1, 2), max(int(np.ceil(width / cell)) + 1, 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    field = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return field, np.float32(max(float(field.std()), 1e-6))


def scaled_disparity(depth: np.ndarray, p, rng: np.random.Generator) -> np.ndarray:
    """(1, 1, h, w) float32 s from a camera depth map (metres, inf for the sky)."""
    dp = p.disparity
    # the network's far limit: it sees nothing farther than far_depth, and the sky nearer
    sky, far = rng.uniform(*dp.sky_depth_m), rng.uniform(*dp.far_depth_m)
    s_true = cv2.resize(_true_disparity(depth, far, sky), (dp.width, dp.height),
                        interpolation=cv2.INTER_AREA)
    cell = rng.uniform(*dp.noise_cell_px)
    field = _smooth_field(rng, dp.height, dp.width, cell)
    detail = _smooth_field(rng, dp.height, dp.width, max(cell / 4, 1.0))
    # numpy's float32 arithmetic: the Python numbers meet float32 arrays as float32
    scale_error = np.float32(rng.normal(0.0, dp.scale_sd))
    neg_log_error = _neg_log_error(s_true, *field, *detail, scale_error,
                                   np.float32(dp.relative_sd_near),
                                   np.float32(dp.relative_sd_per_m))
    s = s_true * np.exp(neg_log_error)
    if dp.edge_blur_px > 0:
        s = cv2.GaussianBlur(s, (0, 0), dp.edge_blur_px)
    s = np.clip(s, 1.0 / MAX_DEPTH, 1.0 / MIN_DEPTH)
    return s.astype(np.float32)[None, None]


@numba.njit(cache=True, error_model="numpy")
def _true_disparity(depth, far, sky):
    """float32 5.4 / depth, the depth at most `far` and `sky` where infinite."""
    H, W = depth.shape
    out = np.empty((H, W), dtype=np.float32)
    for v in range(H):
        for u in range(W):
            d = depth[v, u]
            d = (d if d <= far else far) if np.isfinite(d) else sky
            out[v, u] = np.float32(STEREO_SCALE / d)
    return out


@numba.njit(cache=True, error_model="numpy")
def _neg_log_error(s_true, field, field_sd, detail, detail_sd, scale_error, sd_near, sd_per_m):
    """-(scale error + relative sd · (0.8 field + 0.6 detail)) of the network's log depth,
    the relative sd near + per_m · depth (the network's depth, at most MAX_DEPTH), the fields
    at unit sd; float32 throughout."""
    H, W = s_true.shape
    out = np.empty((H, W), dtype=np.float32)
    stereo, far = np.float32(STEREO_SCALE), np.float32(MAX_DEPTH)
    for v in range(H):
        for u in range(W):
            d_net = stereo / s_true[v, u]
            relative_sd = sd_near + sd_per_m * (d_net if d_net <= far else far)
            f, g = field[v, u] / field_sd, detail[v, u] / detail_sd
            mixed = np.float32(0.8) * f + np.float32(0.6) * g
            out[v, u] = -(scale_error + relative_sd * mixed)
    return out
