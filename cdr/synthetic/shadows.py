"""Shadows on the ground: the sun's shadow of every box and a contact shadow under every
agent, drawn as antialiased polygons into image-sized masks and softened.

A shadow is the convex hull (OpenCV's) of the box's corners cast onto the ground along the
sun, clipped to the space in front of the camera and projected into the image. The corners
of all boxes are cast in one array pass and the hulls clipped and projected in one compiled
pass, with numpy's arithmetic (products.py); OpenCV hulls and draws each polygon in turn."""

from __future__ import annotations

import cv2
import numba
import numpy as np

from cdr.synthetic.products import fma, gemm4
from cdr.synthetic.scene import Scene

#: shadows of things farther than this are a pixel or two: not drawn
SHADOW_RANGE_M = 150.0
#: fractional bits of the polygons' fixed-point vertices
SHIFT = 4


def shadow_masks(scene: Scene, part_corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sun shadows of every box, and contact shadows under agents, on the ground."""
    rig, light = scene.rig, scene.light
    n = rig.ground_normal
    sun = np.zeros((rig.height, rig.width), dtype=np.uint8)
    contact = np.zeros_like(sun)
    toward = -(n @ light.sun_dir)  # > 0: the sun is above the ground
    # shadows of things behind the camera or beyond SHADOW_RANGE_M are not drawn
    z = part_corners[..., 2]
    casting = (z.max(axis=1) >= 1.0) & (z.min(axis=1) <= SHADOW_RANGE_M)
    if toward > 0.05 and casting.any():
        corners = part_corners[casting]
        steps = (rig.cam_height - corners @ n) / toward
        _fill(sun, corners - steps[..., None] * light.sun_dir, scene)
    if scene.objects:
        corners = np.stack([obj.corners() for obj in scene.objects])
        centre = corners.mean(axis=1, keepdims=True)
        _fill(contact, centre + (corners - centre) * 1.15, scene)
    sigma = max(light.shadow_blur_px, 0.1)
    return _softened(sun, sigma), _softened(contact, 2 * sigma)


#: OpenCV's filters run in SIMD blocks from a row's start: a window whose columns start at a
#: multiple of this (and span a multiple of it, or reach the image's edge) is filtered with
#: the same arithmetic at each pixel as the whole image
BLOCK = 64


def _softened(mask: np.ndarray, sigma: float) -> np.ndarray:
    """cv2.GaussianBlur(mask / 255, sigma) (float32), blurred only where the mask is drawn
    and two kernel radii around it: elsewhere the blur of zeros is zero, and the window's own
    borders reflect zeros that are there anyway."""
    out = np.zeros(mask.shape, dtype=np.float32)
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if not len(rows):
        return out
    H, W = mask.shape
    margin = 2 * (int(np.ceil(4 * sigma)) + 1)
    y0, y1 = max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, H)
    x0 = max(cols[0] - margin, 0) // BLOCK * BLOCK
    x1 = min(x0 + -(-(cols[-1] + 1 + margin - x0) // BLOCK) * BLOCK, W)
    out[y0:y1, x0:x1] = cv2.GaussianBlur(mask[y0:y1, x0:x1].astype(np.float32) / 255.0,
                                         (0, 0), sigma)
    return out


def _fill(mask: np.ndarray, points: np.ndarray, scene: Scene) -> None:
    """Draw into `mask`, in order, the polygons on the ground under each of K sets of points
    (K, 8, 3) on the ground plane."""
    rig = scene.rig
    ground = np.stack([points @ rig.e1, points @ rig.e2], axis=-1).astype(np.float32)
    hulls = [cv2.convexHull(p).reshape(-1, 2) for p in ground]
    start = np.concatenate([[0], np.cumsum([len(h) for h in hulls])]).astype(np.int64)
    # camera-2 z of a ground point is linear in (a, b): in front where it is >= 1
    z0 = rig.cam_height * rig.ground_normal[2] - rig.cam_centre[2]
    polygons, first = _image_polygons(
        np.concatenate(hulls).astype(np.float64), start, (rig.e1[2], rig.e2[2]), 1.0 - z0,
        rig.e1, rig.e2, rig.cam_height * rig.ground_normal, rig.P["P2"])
    for k in range(len(hulls)):
        if first[k + 1] - first[k] >= 3:
            cv2.fillConvexPoly(mask, polygons[first[k]:first[k + 1]], 255,
                               lineType=cv2.LINE_AA, shift=SHIFT)


@numba.njit(cache=True)
def _image_polygons(hulls, start, normal, offset, e1, e2, height_normal, P):
    """The hulls (ground coordinates a, b; hull k is rows start[k]..start[k + 1]) clipped to
    the half-plane normal·x >= offset and projected by P into fixed-point image polygons:
    polygon k is rows first[k]..first[k + 1] of the (N, 2) int32 result."""
    # a clipped hull gains at most one vertex per vertex
    out = np.empty((2 * len(hulls), 2), dtype=np.int32)
    first = np.zeros(len(start), dtype=np.int64)
    clipped = np.empty((2 * len(hulls), 2))
    for k in range(len(start) - 1):
        hull = hulls[start[k]:start[k + 1]]
        m = _clip(hull, normal, offset, clipped)
        polygon = hull if m < 0 else clipped[:m]
        count = len(polygon) if len(polygon) >= 3 else 0
        for i in range(count):
            a, b = polygon[i, 0], polygon[i, 1]
            # rig.ground_point, then geometry.project: (a, b) -> X -> (X, 1) @ P.T
            x = (a * e1[0] + b * e2[0]) + height_normal[0]
            y = (a * e1[1] + b * e2[1]) + height_normal[1]
            z = (a * e1[2] + b * e2[2]) + height_normal[2]
            h0 = gemm4(x, y, z, 1.0, P[0, 0], P[0, 1], P[0, 2], P[0, 3])
            h1 = gemm4(x, y, z, 1.0, P[1, 0], P[1, 1], P[1, 2], P[1, 3])
            h2 = gemm4(x, y, z, 1.0, P[2, 0], P[2, 1], P[2, 2], P[2, 3])
            row = first[k] + i
            out[row, 0] = np.int32(np.rint(_clip_np(h0 / h2, -1e4, 1e4) * (1 << 4)))
            out[row, 1] = np.int32(np.rint(_clip_np(h1 / h2, -1e4, 1e4) * (1 << 4)))
        first[k + 1] = first[k] + count
    return out[:first[-1]], first


@numba.njit(cache=True)
def _clip_np(x, lo, hi):
    """np.clip of one value (a nan stays nan)."""
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True)
def _dot2(a0, a1, b0, b1, rows):
    """A row of numpy's (rows, 2) @ (2,): a dot product for one row, else dgemv's."""
    return (0.0 + a0 * b0) + a1 * b1 if rows == 1 else 0.0 + fma(a0, b0, a1 * b1)


@numba.njit(cache=True)
def _clip(poly, normal, offset, out):
    """Sutherland-Hodgman: clip a polygon (N, 2) to the half-plane normal·x >= offset into
    `out`; the number of vertices written, or -1 where the polygon is safely inside."""
    n0, n1 = normal
    rows = len(poly)
    inside = True
    for i in range(rows):
        margin = 1e-9 * (_dot2(abs(poly[i, 0]), abs(poly[i, 1]), abs(n0), abs(n1), rows)
                         + abs(offset))
        inside &= _dot2(poly[i, 0], poly[i, 1], n0, n1, rows) - offset > margin
    if inside:
        return -1
    m = 0
    for i in range(rows):
        j = (i + 1) % rows
        da = (0.0 + n0 * poly[i, 0]) + n1 * poly[i, 1] - offset
        db = (0.0 + n0 * poly[j, 0]) + n1 * poly[j, 1] - offset
        if da >= 0:
            out[m, 0], out[m, 1] = poly[i, 0], poly[i, 1]
            m += 1
        if da * db < 0:
            w = da / (da - db)
            out[m, 0] = poly[i, 0] + (poly[j, 0] - poly[i, 0]) * w
            out[m, 1] = poly[i, 1] + (poly[j, 1] - poly[i, 1]) * w
            m += 1
    return m
