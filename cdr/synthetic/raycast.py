"""The camera's rays against the ground and the boxes: a depth buffer, which surface each
pixel sees, and the agents' silhouettes.

Pixel (column u, row v) looks along (dx[u], dy[v], 1) from camera 2's centre. For boxes
turned about the y axis, the x and z slabs of a ray depend on its column only and the y
slab on its row only, so a box costs a few operations per pixel of its image rectangle."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from cdr.synthetic.geometry import visible_hull_points
from cdr.synthetic.scene import Scene

GROUND, SKY = -1, -2
#: rays that meet the ground farther than this see the sky (the horizon haze hides the seam)
FAR_M = 4000.0
NEAR_M = 0.1


class Caster:
    """Camera rays: pixel (col u, row v) looks along (dx[u], dy[v], 1) from camera 2's centre."""

    def __init__(self, scene: Scene):
        rig = scene.rig
        self.f = rig.K[0, 0]
        self.dx = (np.arange(rig.width) - rig.K[0, 2]) / self.f
        self.dy = (np.arange(rig.height) - rig.K[1, 2]) / self.f
        self.C = rig.cam_centre


def part_rects(scene: Scene, cast: Caster, corners: np.ndarray) -> np.ndarray:
    """(K, 4) image rectangles u0, u1, v0, v1 that the boxes with these corners can cover
    (empty, u0 = u1, where a box covers no pixel). A rectangle only bounds the pixels tested,
    with a pixel's margin: the pixels' values do not depend on it."""
    rig = scene.rig
    points, valid = visible_hull_points(corners - cast.C, NEAR_M)
    with np.errstate(divide="ignore", invalid="ignore"):
        homo = points @ rig.K.T
        u, v = homo[..., 0] / homo[..., 2], homo[..., 1] / homo[..., 2]
    seen = valid.any(axis=1)
    u, v = np.where(valid, u, np.nan)[seen], np.where(valid, v, np.nan)[seen]
    rects = np.zeros((len(corners), 4), dtype=np.int64)
    rects[seen, 0] = np.maximum(np.floor(np.nanmin(u, axis=1)) - 1, 0)
    rects[seen, 1] = np.minimum(np.ceil(np.nanmax(u, axis=1)) + 2, rig.width)
    rects[seen, 2] = np.maximum(np.floor(np.nanmin(v, axis=1)) - 1, 0)
    rects[seen, 3] = np.minimum(np.ceil(np.nanmax(v, axis=1)) + 2, rig.height)
    empty = (rects[:, 0] >= rects[:, 1]) | (rects[:, 2] >= rects[:, 3])
    rects[empty] = 0
    return rects


@dataclass
class PartRays:
    """The rays of the visible parts' image rectangles in each part's coordinates, all parts
    in one array pass. For a box turned about y, R^T (dx, dy, 1) = (c·dx - s, dy, s·dx + c):
    the columns of every part's rectangle are one run of the column arrays and its rows one
    run of the row arrays."""
    parts: np.ndarray  # (J,) the visible parts, in drawing order
    rects: np.ndarray  # (J, 4)
    cos: np.ndarray  # (J,) the rotations' cos and sin (rot_y)
    sin: np.ndarray
    o: np.ndarray  # (J, 3) camera centre in part coordinates
    col_start: np.ndarray  # (J + 1,) where each part's run starts in the column arrays
    row_start: np.ndarray
    dir_x: np.ndarray  # per column entry
    dir_z: np.ndarray
    dir_y: np.ndarray  # per row entry
    near_x: np.ndarray
    near_z: np.ndarray
    near_y: np.ndarray
    #: per column entry: the larger entry and smaller exit of the x and z slabs; per row: y
    enter: np.ndarray
    leave: np.ndarray
    enter_y: np.ndarray
    leave_y: np.ndarray


def _runs(starts: np.ndarray, stops: np.ndarray):
    """Concatenated ranges starts[j]..stops[j]: (values, owner j of each, run starts)."""
    lengths = stops - starts
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    owner = np.repeat(np.arange(len(starts)), lengths)
    return np.arange(offsets[-1]) - offsets[owner] + starts[owner], owner, offsets


def _slab(lo, hi, origin, direction: np.ndarray):
    """Entry and exit parameters of rays o + t·d through the slabs lo..hi (one axis; lo, hi
    and the origin o per ray or shared)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - origin) / direction
        t1 = (hi - origin) / direction
    near, far = np.fmin(t0, t1), np.fmax(t0, t1)
    parallel = direction == 0
    if parallel.any():
        inside = ((lo < origin) & (origin < hi))[parallel]
        near[parallel] = np.where(inside, -np.inf, np.inf)
        far[parallel] = np.where(inside, np.inf, -np.inf)
    return near, far


def part_rays(scene: Scene, cast: Caster, rects: np.ndarray) -> PartRays:
    parts = np.nonzero(rects[:, 1] > rects[:, 0])[0]
    rects = rects[parts]
    c, s = np.cos(scene.part_ry[parts]), np.sin(scene.part_ry[parts])
    w = cast.C - scene.part_loc[parts]
    # R^T w for R = rot_y: numpy's (3, 3).T @ (3,), a plain sum from zero per entry
    o = np.stack([((0.0 + c * w[:, 0]) + 0.0 * w[:, 1]) + -s * w[:, 2],
                  ((0.0 + 0.0 * w[:, 0]) + 1.0 * w[:, 1]) + 0.0 * w[:, 2],
                  ((0.0 + s * w[:, 0]) + 0.0 * w[:, 1]) + c * w[:, 2]], axis=1)
    lo, hi = scene.part_lo[parts], scene.part_hi[parts]
    u, cj, col_start = _runs(rects[:, 0], rects[:, 1])
    v, rj, row_start = _runs(rects[:, 2], rects[:, 3])
    dx = cast.dx[u]
    dir_x, dir_y, dir_z = c[cj] * dx - s[cj], cast.dy[v], s[cj] * dx + c[cj]
    near_x, far_x = _slab(lo[cj, 0], hi[cj, 0], o[cj, 0], dir_x)
    near_y, far_y = _slab(lo[rj, 1], hi[rj, 1], o[rj, 1], dir_y)
    near_z, far_z = _slab(lo[cj, 2], hi[cj, 2], o[cj, 2], dir_z)
    return PartRays(parts, rects, c, s, o, col_start, row_start, dir_x, dir_z, dir_y,
                    near_x, near_z, near_y, np.maximum(near_x, near_z),
                    np.minimum(far_x, far_z), near_y, far_y)


@dataclass
class Silhouettes:
    """The agents' silhouettes (their pixels, occluders ignored) within their image
    rectangles, one flat buffer: object o's rectangle rect[o] (u0, u1, v0, v1; all zero
    where the agent covers no rectangle) at offset[o], row by row."""
    rect: np.ndarray  # (objects, 4)
    offset: np.ndarray  # (objects + 1,)
    mask: np.ndarray  # (offset[-1],) bool


def object_rects(scene: Scene, rects: np.ndarray) -> np.ndarray:
    """(objects, 4): the union of each agent's part rectangles (zeros: none)."""
    out = np.zeros((len(scene.objects), 4), dtype=np.int64)
    first = np.ones(len(scene.objects), dtype=bool)
    for k in np.nonzero((scene.part_obj >= 0) & (rects[:, 1] > rects[:, 0]))[0]:
        o, rect = scene.part_obj[k], rects[k]
        if first[o]:
            out[o], first[o] = rect, False
        else:
            out[o] = (min(out[o, 0], rect[0]), max(out[o, 1], rect[1]),
                      min(out[o, 2], rect[2]), max(out[o, 3], rect[3]))
    return out


def cast_parts(scene: Scene, rects: np.ndarray, rays: PartRays, depth, ident) -> Silhouettes:
    """Depth test of every visible part, in order (the first of equally near parts wins), and
    the agents' silhouettes (rects: every part's image rectangle)."""
    rect = object_rects(scene, rects)
    sizes = (rect[:, 1] - rect[:, 0]) * (rect[:, 3] - rect[:, 2])
    offset = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    mask = np.zeros(offset[-1], dtype=np.bool_)
    _depth_test(rays.parts, rays.rects, rays.col_start, rays.row_start, rays.enter,
                rays.leave, rays.enter_y, rays.leave_y, depth, ident)
    _silhouettes(scene.part_obj[rays.parts], rays.rects, rays.col_start, rays.row_start,
                 rays.enter, rays.leave, rays.enter_y, rays.leave_y, rect, offset, mask)
    return Silhouettes(rect, offset, mask)


@numba.njit(cache=True)
def _depth_test(parts, rects, col_start, row_start, enter, leave, enter_y, leave_y, depth,
                ident):
    for j in range(len(parts)):
        u0, u1, v0, v1 = rects[j, 0], rects[j, 1], rects[j, 2], rects[j, 3]
        for v in range(v0, v1):
            ri = row_start[j] + v - v0
            for u in range(u0, u1):
                ci = col_start[j] + u - u0
                t_in = enter[ci] if enter[ci] >= enter_y[ri] else enter_y[ri]
                t_out = leave[ci] if leave[ci] <= leave_y[ri] else leave_y[ri]
                if t_in < t_out and t_in > 0 and t_in < depth[v, u]:
                    depth[v, u] = t_in
                    ident[v, u] = parts[j]


@numba.njit(cache=True)
def _silhouettes(owner, rects, col_start, row_start, enter, leave, enter_y, leave_y,
                 obj_rect, offset, mask):
    """Mark where each agent part's box meets the ray (in front of the camera), in its
    agent's silhouette (owner: the agent of each visible part, -1 for the roadside)."""
    for j in range(len(owner)):
        o = owner[j]
        if o < 0:
            continue
        u0, u1, v0, v1 = rects[j, 0], rects[j, 1], rects[j, 2], rects[j, 3]
        width = obj_rect[o, 1] - obj_rect[o, 0]
        for v in range(v0, v1):
            ri = row_start[j] + v - v0
            base = offset[o] + (v - obj_rect[o, 2]) * width - obj_rect[o, 0]
            for u in range(u0, u1):
                ci = col_start[j] + u - u0
                t_in = enter[ci] if enter[ci] >= enter_y[ri] else enter_y[ri]
                t_out = leave[ci] if leave[ci] <= leave_y[ri] else leave_y[ri]
                if t_in < t_out and t_in > 0:
                    mask[base + u] = True


@numba.njit(cache=True)
def ground_depth(dx, dy, n, height):
    """Camera-2 depth of the ground at every pixel (inf beyond FAR_M along the ray, or above
    the horizon), GROUND or SKY for each pixel, and each ray's length per unit depth."""
    H, W = len(dy), len(dx)
    depth, ident = np.empty((H, W)), np.empty((H, W), dtype=np.int32)
    ray_scale = np.empty((H, W), dtype=np.float32)
    for v in range(H):
        for u in range(W):
            denom = n[0] * dx[u] + n[1] * dy[v] + n[2]
            scale = np.sqrt(1 + dx[u] * dx[u] + dy[v] * dy[v])
            t = height / denom if denom > 1e-9 else np.inf
            depth[v, u] = np.inf if t * scale > FAR_M else t
            ident[v, u] = GROUND if np.isfinite(depth[v, u]) else SKY
            ray_scale[v, u] = np.float32(scale)
    return depth, ident, ray_scale
