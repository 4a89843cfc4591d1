"""Boxes and rays in KITTI's rectified camera coordinates (x right, y down, z forward).

A KITTI object box has its origin at the bottom centre, x along the length (the front at
+l/2), y down (the top at -h), z along the width, and is turned by rotation_y about the
camera's y axis (KITTI devkit `computeBox3D`). Every shape in the scene is a union of such
upright boxes, so the camera's rays, the LIDAR's rays and the label boxes share one model."""

from __future__ import annotations

import numba
import numpy as np


def rot_y(ry: float) -> np.ndarray:
    """KITTI's rotation about the camera y axis: object -> camera coordinates."""
    c, s = np.cos(ry), np.sin(ry)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: which extent (0 lo, 1 hi) each of a box's 8 corners takes on each axis
CORNER_INDEX = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])


def box_corners(lo: np.ndarray, hi: np.ndarray, ry: float, loc: np.ndarray) -> np.ndarray:
    """(8, 3) camera coordinates of an upright box with local extents lo..hi."""
    local = np.where(CORNER_INDEX == 0, lo, hi)
    return local @ rot_y(ry).T + loc


def all_box_corners(lo: np.ndarray, hi: np.ndarray, ry: np.ndarray, loc: np.ndarray
                    ) -> np.ndarray:
    """(K, 8, 3) corners of K boxes (extents (K, 3), rotations (K,), locations (K, 3))."""
    local = np.where(CORNER_INDEX[None] == 0, lo[:, None, :], hi[:, None, :])
    c, s = np.cos(ry)[:, None], np.sin(ry)[:, None]
    x = c * local[..., 0] + s * local[..., 2]
    z = -s * local[..., 0] + c * local[..., 2]
    return np.stack([x, local[..., 1], z], axis=-1) + loc[:, None, :]


def label_box_extents(h: float, w: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Local extents of a KITTI label box (dimensions h, w, l)."""
    return np.array([-length / 2, -h, -w / 2]), np.array([length / 2, 0.0, w / 2])


def project(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) image coordinates of (N, 3) points under a 3x4 projection."""
    homo = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ P.T
    return homo[:, :2] / homo[:, 2:3]


#: the 12 edges of a box, as pairs of corner indices (corners differing in one extent)
BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                      if bin(a ^ b).count("1") == 1])


def visible_hull_points(corners: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
    """The parts of K boxes' hulls in front of the plane z = near, as points: (K, 20, 3) the
    8 corners and the crossings of the 12 edges with the plane, and (K, 20) which of them
    count (corners in front, edges that cross). For image rectangles."""
    a, b = corners[:, BOX_EDGES[:, 0]], corners[:, BOX_EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - near) * (zb - near) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (near - za) / (zb - za)
        cuts = a + t[..., None] * (b - a)
    return (np.concatenate([corners, cuts], axis=1),
            np.concatenate([corners[..., 2] >= near, crosses], axis=1))


@numba.njit(cache=True, inline="always")
def ray_box(o, d, lo, hi):
    """Slab test of the ray o + t·d against the box lo..hi (box coordinates; all 3-tuples:
    inlined into a loop, an array argument would cost a reference count update per ray): the
    entry distance (inf where the ray misses or starts inside) and the axis of the
    entry face (0, 1, 2). numpy's slab test, compiled: fmin/fmax drop a nan (0 · inf),
    max/min and argmax keep the first nan, as numpy's do."""
    t_in, t_out, a = 0.0, 0.0, 0
    for j in range(3):
        if d[j] == 0:
            # a ray parallel to a slab: inside it for all t or never
            inside = o[j] > lo[j] and o[j] < hi[j]
            near, far = (-np.inf, np.inf) if inside else (np.inf, -np.inf)
        else:
            inv = 1.0 / d[j]
            t0, t1 = (lo[j] - o[j]) * inv, (hi[j] - o[j]) * inv
            near = t0 if (t0 <= t1 or np.isnan(t1)) else t1
            far = t0 if (t0 >= t1 or np.isnan(t1)) else t1
        if j == 0:
            t_in, t_out = near, far
        else:
            if not np.isnan(t_in) and (near > t_in or np.isnan(near)):
                t_in, a = near, j
            if not np.isnan(t_out) and (far < t_out or np.isnan(far)):
                t_out = far
    return (t_in if (t_in < t_out and t_in > 0) else np.inf), a
