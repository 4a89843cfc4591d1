"""The camera: exact pinhole ray casting of the scene into image_2, with a depth buffer.

Every pixel's ray (from camera 2's centre through the pixel centre, KITTI's P2) is
intersected with the ground plane and with every box; the nearest hit wins (occlusion in
depth order; raycast.py). Shading is Lambertian under a per-frame sun and sky, with cast
shadows on the ground (shading.py, shadows.py), then the camera's response (camera.py: haze,
blur, noise, gamma, 8 bits). The per-pixel loops are compiled (numba) with numpy's
arithmetic, operation for operation (see surface.py), so the frames keep their bits."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from cdr.synthetic.camera import camera
from cdr.synthetic.geometry import all_box_corners
from cdr.synthetic.raycast import (
    SKY,
    Caster,
    Silhouettes,
    cast_parts,
    ground_depth,
    part_rays,
    part_rects,
)
from cdr.synthetic.scene import ROLE_CODES, Scene
from cdr.synthetic.shading import shade_ground, shade_parts, shade_sky


@dataclass
class ObjectView:
    """How an agent appears in the image."""
    #: pixels the agent would cover without occluders (inside the image)
    silhouette_px: int
    #: pixels where it is the nearest surface
    visible_px: int
    #: tight boxes (x1, y1, x2, y2, pixel edges) of the visible pixels: "all", "vehicle",
    #: "rider" (keys only where there are such pixels)
    boxes: dict
    #: the tight box of the silhouette (occluders ignored, inside the image), in continuous
    #: pixel coordinates (pixel centres at integers): what an annotator draws; None when the
    #: agent covers no pixel
    silhouette_box: tuple | None = None


@dataclass
class Rendered:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float64 camera-2 z in metres, inf for sky
    views: list[ObjectView]


# compiled as the module is imported (an explicit signature): the worker pool's server
# imports the generator before it forks the workers, so they start with numba's compiler
# ready (a quarter of a second each otherwise)
@numba.njit("float32[:, ::1](int32[:, ::1], float64[:, ::1], float32[:, ::1], float32)",
            cache=True)
def _haze_exponent(ident, depth, ray_scale, rate):
    """The exponent of the air's transmittance: -(ray length) / visibility, in float32 (the
    sky: 0, its colour is the haze's)."""
    H, W = ident.shape
    out = np.empty((H, W), dtype=np.float32)
    for v in range(H):
        for u in range(W):
            length = np.float32(0.0 if ident[v, u] == SKY else depth[v, u]) * ray_scale[v, u]
            out[v, u] = length * rate
    return out


def render(scene: Scene, p, rng: np.random.Generator) -> Rendered:
    rig, light = scene.rig, scene.light
    H, W = rig.height, rig.width
    cast = Caster(scene)
    n = rig.ground_normal
    depth, ident, ray_scale = ground_depth(cast.dx, cast.dy, n, rig.cam_height - n @ cast.C)
    corners = all_box_corners(scene.part_lo, scene.part_hi, scene.part_ry, scene.part_loc)
    rects = part_rects(scene, cast, corners)
    rays = part_rays(scene, cast, rects)
    silhouettes = cast_parts(scene, rects, rays, depth, ident)
    # every pixel is the sky's, the ground's or a part's: each shade_* writes its own
    linear = np.empty((H, W, 3), dtype=np.float32)
    shade_sky(linear, ident, cast, scene)
    shade_ground(linear, ident, depth, cast, scene, corners)
    shade_parts(linear, ident, depth, rays, scene)
    # haze: light scattered in the air towards the camera over the ray's length
    trans = np.exp(_haze_exponent(ident, depth, ray_scale, np.float32(-1.0 / light.visibility)))
    views = _object_views(scene, ident, silhouettes)
    return Rendered(image=camera(linear, trans, p.camera_noise, light, rng), depth=depth,
                    views=views)


#: the boxes an ObjectView keeps, by part role (None: every part)
VIEW_BOXES = (("all", None), ("vehicle", ROLE_CODES["vehicle"]), ("rider", ROLE_CODES["rider"]))


def _object_views(scene: Scene, ident, silhouettes: Silhouettes) -> list[ObjectView]:
    roles = np.array([-1 if role is None else role for _, role in VIEW_BOXES], dtype=np.int64)
    counts, boxes, sil_counts, sil_boxes = _view_boxes(
        ident, scene.part_obj, scene.part_role, roles, silhouettes.rect, silhouettes.offset,
        silhouettes.mask)
    views = []
    for o in range(len(scene.objects)):
        u0, u1 = silhouettes.rect[o, :2]
        if u1 <= u0:
            views.append(ObjectView(0, 0, {}))
            continue
        found = {name: tuple(boxes[o, i]) for i, (name, _) in enumerate(VIEW_BOXES)
                 if counts[o, i]}
        x1, y1, x2, y2 = sil_boxes[o]
        box = (x1 - 0.5, y1 - 0.5, x2 + 0.5, y2 + 0.5) if sil_counts[o] else None
        views.append(ObjectView(int(sil_counts[o]), int(counts[o, 0]), found, box))
    return views


@numba.njit(cache=True)
def _view_boxes(ident, part_obj, part_role, roles, rect, offset, mask):
    """Per agent: the pixels where its parts (of each role in `roles`, -1: any) are the
    nearest surface, and their tight boxes (x1, y1, x2, y2, pixel edges); the pixels of its
    silhouette and their box of pixel centres (x1, y1, x2, y2)."""
    objects = len(rect)
    counts = np.zeros((objects, len(roles)), dtype=np.int64)
    boxes = np.zeros((objects, len(roles), 4), dtype=np.int64)
    sil_counts = np.zeros(objects, dtype=np.int64)
    sil_boxes = np.zeros((objects, 4), dtype=np.int64)
    for o in range(objects):
        u0, u1, v0, v1 = rect[o, 0], rect[o, 1], rect[o, 2], rect[o, 3]
        for v in range(v0, v1):
            for u in range(u0, u1):
                if mask[offset[o] + (v - v0) * (u1 - u0) + (u - u0)]:
                    _grow(sil_boxes[o], sil_counts[o] == 0, u, v, u, v)
                    sil_counts[o] += 1
                k = ident[v, u]
                if k < 0 or part_obj[k] != o:
                    continue
                for i in range(len(roles)):
                    if roles[i] < 0 or part_role[k] == roles[i]:
                        _grow(boxes[o, i], counts[o, i] == 0, u, v, u + 1, v + 1)
                        counts[o, i] += 1
    return counts, boxes, sil_counts, sil_boxes


@numba.njit(cache=True)
def _grow(box, first, x1, y1, x2, y2):
    """Widen box (x1, y1, x2, y2) to hold the given one (first: become it)."""
    if first:
        box[0], box[1], box[2], box[3] = x1, y1, x2, y2
    else:
        box[0], box[1] = min(box[0], x1), min(box[1], y1)
        box[2], box[3] = max(box[2], x2), max(box[3], y2)
