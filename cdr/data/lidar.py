"""LIDAR depth maps and the per-box distance rule (docs/method.md §5).

`depth_map` is Monodepth2's `generate_depth_map(..., cam=2, vel_depth=True)`; `box_distance`
is the authors' `get_gt_distance`. The same averaging turns Monodepth2's dense depth into the
baseline distance (step 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdr.errors import check_choice

#: the cap applied to every value before averaging (KITTI's evaluation range)
MAX_DEPTH = 80.0
#: values at or below this are "no measurement"
MIN_DEPTH = 1e-3
#: keep values strictly inside (mean / margin, mean * margin)
MARGIN = 2.0

DEPTH_VALUES = ("velodyne_x", "camera_z")


@dataclass(frozen=True)
class LidarPixels:
    """A sparse depth map: the value of every pixel a point landed on (nearest wins), in
    row-major pixel order. Boxes select from it without building the dense map."""
    u: np.ndarray
    v: np.ndarray
    value: np.ndarray
    width: int
    height: int

    def dense(self) -> np.ndarray:
        """(height, width) float64, 0 where no point landed."""
        depth = np.zeros((self.height, self.width), dtype=np.float64)
        depth[self.v, self.u] = self.value
        return depth

    def in_box(self, x1: int, y1: int, x2: int, y2: int) -> np.ndarray:
        """The values of the pixels in rows y1:y2, columns x1:x2."""
        inside = (self.u >= x1) & (self.u < x2) & (self.v >= y1) & (self.v < y2)
        return self.value[inside]


def non_finite_points(points: np.ndarray) -> np.ndarray:
    """Indices of the scan's points with a NaN or infinite x, y or z (reflectance is not
    used). The projection would drop them silently; preparation drops them with a count."""
    return np.flatnonzero(~np.isfinite(points[:, :3]).all(axis=1))


def lidar_pixels(points: np.ndarray, velo_to_image: np.ndarray, width: int, height: int,
                 value: str = "velodyne_x") -> LidarPixels:
    """Project a velodyne scan into the image, as Monodepth2's `generate_depth_map`:

    - points with velodyne x < 0 are dropped (behind the sensor);
    - (x, y, z, 1) is projected with `velo_to_image` (P · R0 · T) and divided by its third row;
    - u, v = np.round(coordinate) - 1 (round half to even; "- 1" matches KITTI's MATLAB code);
      only 0 <= u < width, 0 <= v < height are kept;
    - the pixel's value is the point's velodyne x (forward distance) or, with
      `value="camera_z"`, the projected depth; where several points hit one pixel the smallest
      value wins; negative values become 0.
    """
    check_choice("depth_value", value, DEPTH_VALUES)
    ahead = np.flatnonzero(points[:, 0] >= 0)
    x, y, z = (points[ahead, i].astype(np.float64) for i in range(3))
    # P · R0 · T · (x, y, z, 1), written out: no BLAS call, so worker processes never start
    # BLAS threads of their own (oversubscribing the cores)
    m = velo_to_image
    proj = [m[r, 0] * x + m[r, 1] * y + m[r, 2] * z + m[r, 3] for r in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(proj[0] / proj[2]) - 1
        v = np.round(proj[1] / proj[2]) - 1
        keep = (u >= 0) & (v >= 0) & (u < width) & (v < height)
    vals = (x if value == "velodyne_x" else proj[2])[keep]
    lin = v[keep].astype(np.int64) * width + u[keep].astype(np.int64)
    # nearest wins: group the points by pixel and keep each group's minimum (one sort of
    # the pixel indices and a segmented minimum: no two-key sort)
    if lin.size == 0:
        return LidarPixels(u=lin, v=lin, value=vals, width=width, height=height)
    order = np.argsort(lin)
    lin, vals = lin[order], vals[order]
    starts = np.flatnonzero(np.concatenate(([True], lin[1:] != lin[:-1])))
    lin, vals = lin[starts], np.maximum(np.minimum.reduceat(vals, starts), 0.0)
    return LidarPixels(u=lin % width, v=lin // width, value=vals, width=width, height=height)


def depth_map(points: np.ndarray, velo_to_image: np.ndarray, width: int, height: int,
              value: str = "velodyne_x") -> np.ndarray:
    """The dense (height, width) float64 depth map of `lidar_pixels`; 0 where no point
    landed (Monodepth2's `generate_depth_map(..., cam=2, vel_depth=True)`)."""
    return lidar_pixels(points, velo_to_image, width, height, value).dense()


@dataclass(frozen=True)
class BoxDistance:
    #: metres, or NaN when no value survived
    distance: float
    #: number of values kept after the band
    n_values: int
    #: why there is no distance: "" (there is one), "no_depth_in_box", "no_depth_in_band"
    reason: str


def band_mean(values: np.ndarray, max_depth: float = MAX_DEPTH, min_depth: float = MIN_DEPTH,
              margin: float = MARGIN) -> BoxDistance:
    """The distance rule on a box's values: cap them at `max_depth`, drop values <=
    `min_depth`, take their mean m, keep the values strictly inside (m / margin, m * margin);
    the distance is the mean of those."""
    values = np.minimum(values, max_depth)
    values = values[values > min_depth]
    if values.size == 0:
        return BoxDistance(float("nan"), 0, "no_depth_in_box")
    m = values.mean()
    band = values[(values > m / margin) & (values < m * margin)]
    if band.size == 0:
        return BoxDistance(float("nan"), 0, "no_depth_in_band")
    return BoxDistance(float(band.mean()), int(band.size), "")


def box_distance(depth: np.ndarray, x1: int, y1: int, x2: int, y2: int,
                 max_depth: float = MAX_DEPTH, min_depth: float = MIN_DEPTH,
                 margin: float = MARGIN) -> BoxDistance:
    """The distance of an integer box (rows y1:y2, columns x1:x2) on a dense depth map."""
    return band_mean(depth[y1:y2, x1:x2].ravel(), max_depth, min_depth, margin)
