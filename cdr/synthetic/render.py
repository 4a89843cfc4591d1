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


@numba.njit(cache=True)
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
    linear = np.zeros((H, W, 3), dtype=np.float32)
    shade_sky(linear, ident, cast, scene)
    shade_ground(linear, ident, depth, cast, scene, corners)
    shade_parts(linear, ident, depth, rays, scene)
    # haze: light scattered in the air towards the camera over the ray's length
    trans = np.exp(_haze_exponent(ident, depth, ray_scale, np.float32(-1.0 / light.visibility)))
    views = _object_views(scene, ident, silhouettes)
    return Rendered(image=camera(linear, trans, p.camera_noise, light, rng), depth=depth,
                    views=views)


def _object_views(scene: Scene, ident, silhouettes: Silhouettes) -> list[ObjectView]:
    views = []
    role = scene.part_role
    for o, obj in enumerate(scene.objects):
        u0, u1, v0, v1 = (int(x) for x in silhouettes.rect[o])
        if u1 <= u0:
            views.append(ObjectView(0, 0, {}))
            continue
        win = ident[v0:v1, u0:u1]
        parts = np.array(obj.parts)
        boxes = {}
        visible = 0
        for name, sel in (("all", parts), ("vehicle", parts[role[parts] == ROLE_CODES["vehicle"]]),
                          ("rider", parts[role[parts] == ROLE_CODES["rider"]])):
            if len(sel) == 0:
                continue
            m = np.isin(win, sel)
            if name == "all":
                visible = int(m.sum())
            if m.any():
                ys, xs = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
                boxes[name] = (u0 + xs[0], v0 + ys[0], u0 + xs[-1] + 1, v0 + ys[-1] + 1)
        sil = silhouettes.of(o)
        rows, cols = np.nonzero(sil.any(axis=1))[0], np.nonzero(sil.any(axis=0))[0]
        box = None if not len(rows) else (u0 + cols[0] - 0.5, v0 + rows[0] - 0.5,
                                          u0 + cols[-1] + 0.5, v0 + rows[-1] + 0.5)
        views.append(ObjectView(int(sil.sum()), visible, boxes, box))
    return views


