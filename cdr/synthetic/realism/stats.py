"""The statistics of the realism report: the two-sample Kolmogorov-Smirnov test, quantiles and
moments of one sample, and the colour and contrast of one box crop."""

from __future__ import annotations

import math

import cv2
import numpy as np

#: the KS test's level: D above critical_value(n, m) rejects "same distribution" at 1 %
KS_ALPHA = 0.01
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
#: alpha / rotation_y histogram: 8 bins of 45 degrees over [-pi, pi)
ANGLE_BINS = np.linspace(-math.pi, math.pi, 9)
#: box crops are resized to this square before colour and edge statistics (scale-free)
STAT_SIDE = 48
#: Canny thresholds of the edge density (8-bit grey levels)
CANNY = (60, 150)


def ks_statistic(a, b) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: sup |F_a - F_b| over the pooled sample."""
    a, b = np.sort(np.asarray(a, dtype=np.float64)), np.sort(np.asarray(b, dtype=np.float64))
    if not len(a) or not len(b):
        return float("nan")
    pooled = np.concatenate([a, b])
    fa = np.searchsorted(a, pooled, side="right") / len(a)
    fb = np.searchsorted(b, pooled, side="right") / len(b)
    return float(np.abs(fa - fb).max())


def ks_critical(n: int, m: int, alpha: float = KS_ALPHA) -> float:
    """The asymptotic critical value c(α) · sqrt((n + m) / (n m)), c(α) = sqrt(-ln(α/2) / 2)
    (1.628 at α = 0.01): a KS statistic above it rejects equal distributions at level α."""
    if not n or not m:
        return float("nan")
    return math.sqrt(-math.log(alpha / 2) / 2) * math.sqrt((n + m) / (n * m))


def quantiles(x) -> list[float]:
    """The QUANTILES of a sample ([] when it is empty)."""
    x = np.asarray(x, dtype=np.float64)
    return [float(q) for q in np.quantile(x, QUANTILES)] if len(x) else []


def moments(x) -> dict:
    """n, mean, sd and median of a sample (n alone when it is empty)."""
    x = np.asarray(x, dtype=np.float64)
    if not len(x):
        return {"n": 0}
    return {"n": int(len(x)), "mean": float(x.mean()), "sd": float(x.std()),
            "median": float(np.median(x))}


def crop_statistics(image: np.ndarray, box) -> dict:
    """Colour and contrast of one box's pixels: mean RGB (0..255), the per-channel sd, RMS
    contrast (sd of the luminance over 0..1) and edge density (share of Canny edge pixels
    once the crop is resized to STAT_SIDE², so near and far boxes are measured alike)."""
    x1, y1, x2, y2 = box
    crop = image[y1:y2, x1:x2]
    small = cv2.resize(crop, (STAT_SIDE, STAT_SIDE), interpolation=cv2.INTER_AREA)
    pixels = small.reshape(-1, 3).astype(np.float64)
    grey = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    return {"mean_rgb": pixels.mean(axis=0), "sd_rgb": pixels.std(axis=0),
            "rms_contrast": float(grey.astype(np.float64).std() / 255.0),
            "edge_density": float((cv2.Canny(grey, *CANNY) > 0).mean())}
