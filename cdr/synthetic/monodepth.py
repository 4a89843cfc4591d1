"""Monodepth2-like disparity: the scene's true depth seen through a network's errors.

Monodepth2's `test_simple.py` saves the scaled disparity s (Eq. (1): depth D = 5.4 / s, s in
[0.01, 10]) at the network's size, (1, 1, 320, 1024) float32 for the 1024x320 model
(docs/method.md §6). Here s is the true disparity 5.4 / D, area-resampled
to that size, with the errors such a network makes: one scale error for the whole frame, a
smooth relative error whose size grows with distance (neighbouring pixels, and so one object,
err together), and soft depth edges that mix foreground and background near object borders.
The sky gets a finite depth, and nothing is farther than the network's far limit."""

from __future__ import annotations

import cv2
import numpy as np

from cdr.data.baseline import MAX_DEPTH, MIN_DEPTH, STEREO_SCALE


def _smooth_field(rng: np.random.Generator, height: int, width: int, cell: float) -> np.ndarray:
    """Unit-sd noise correlated over about `cell` pixels."""
    gh, gw = max(int(np.ceil(height / cell)) + 1, 2), max(int(np.ceil(width / cell)) + 1, 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    field = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return field / max(float(field.std()), 1e-6)


def scaled_disparity(depth: np.ndarray, p, rng: np.random.Generator) -> np.ndarray:
    """(1, 1, h, w) float32 s from a camera depth map (metres, inf for the sky)."""
    dp = p.disparity
    # the network's far limit: it sees nothing farther than far_depth, and the sky nearer
    sky, far = rng.uniform(*dp.sky_depth_m), rng.uniform(*dp.far_depth_m)
    true_depth = np.where(np.isfinite(depth), np.minimum(depth, far), sky)
    s_true = cv2.resize((STEREO_SCALE / true_depth).astype(np.float32), (dp.width, dp.height),
                        interpolation=cv2.INTER_AREA)
    d_net = STEREO_SCALE / s_true
    cell = rng.uniform(*dp.noise_cell_px)
    field = _smooth_field(rng, dp.height, dp.width, cell)
    detail = _smooth_field(rng, dp.height, dp.width, max(cell / 4, 1.0))
    relative_sd = dp.relative_sd_near + dp.relative_sd_per_m * np.minimum(d_net, MAX_DEPTH)
    log_error = rng.normal(0.0, dp.scale_sd) + relative_sd * (0.8 * field + 0.6 * detail)
    s = s_true * np.exp(-log_error)
    if dp.edge_blur_px > 0:
        s = cv2.GaussianBlur(s, (0, 0), dp.edge_blur_px)
    s = np.clip(s, 1.0 / MAX_DEPTH, 1.0 / MIN_DEPTH)
    return s.astype(np.float32)[None, None]
