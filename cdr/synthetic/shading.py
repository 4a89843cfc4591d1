"""The light each pixel receives: Lambertian shading under the frame's sun and sky, the sky's
gradient and clouds, cast shadows on the ground (shadows.py), and the mirror of glossy paint
and windows. The pixel loops are compiled with numpy's arithmetic, operation for operation
(surface.py, products.py); numpy's power function stays numpy's, over the pixels that need
it."""

from __future__ import annotations

import numba
import numpy as np

from cdr.synthetic.products import dot3, gemm3, gemv3
from cdr.synthetic.raycast import GROUND, SKY, Caster, PartRays
from cdr.synthetic.scene import Scene
from cdr.synthetic.shadows import shadow_masks
from cdr.synthetic.surface import (
    NOISE_COARSE,
    PATTERN_CODES,
    box_point,
    clip_scalar,
    ground_surface,
    material_row,
    texel,
)

#: the six faces of a box: outward normals in box coordinates, indexed by 2 * axis + (sign > 0)
FACE_NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]],
                        dtype=np.float64)
#: paint that mirrors its surroundings
GLOSSY_PATTERNS = frozenset({"body", "cabin", "truck_cab", "bus", "rail"})


def shade_sky(linear, ident, cast: Caster, scene: Scene):
    light = scene.light
    vv, uu, d, up, steep = _sky_rays(ident, cast.dx, cast.dy, scene.rig.ground_normal)
    _sky_pixels(linear, vv, uu, d, up, steep ** 0.7, light.sky_horizon, light.sky_zenith,
                np.float32(0.3 if light.overcast else 1.0))


@numba.njit(cache=True)
def _count_label(ident, label):
    """How many pixels of the identity image show `label` (the size of a pass's arrays)."""
    count = 0
    for v in range(ident.shape[0]):
        for u in range(ident.shape[1]):
            count += ident[v, u] == label
    return count


@numba.njit(cache=True)
def _sky_rays(ident, dx, dy, n):
    """The sky pixels (row by row), their unit ray directions d, the rays' upward component
    clip(-d·n, 0, 1) and clip(3 · that, 0, 1), the base of the horizon-to-zenith blend."""
    H, W = ident.shape
    count = _count_label(ident, SKY)
    vv, uu = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    d, up, steep = np.empty((count, 3)), np.empty(count), np.empty(count)
    i = 0
    for v in range(H):
        for u in range(W):
            if ident[v, u] != SKY:
                continue
            norm = np.sqrt((dx[u] * dx[u] + dy[v] * dy[v]) + 1.0)
            d0, d1, d2 = dx[u] / norm, dy[v] / norm, 1.0 / norm
            # numpy's (N, 3) @ (3,) rounds one row as a dot product, more as dgemv
            dn = gemv3(d0, d1, d2, n[0], n[1], n[2]) if count > 1 else dot3(
                d0, d1, d2, n[0], n[1], n[2])
            vv[i], uu[i], d[i, 0], d[i, 1], d[i, 2] = v, u, d0, d1, d2
            up[i] = clip_scalar(-dn, 0.0, 1.0)
            steep[i] = clip_scalar(up[i] * 3.0, 0.0, 1.0)
            i += 1
    return vv, uu, d, up, steep


@numba.njit(cache=True)
def _sky_pixels(linear, vv, uu, d, up, blend, horizon, zenith, cloudiness):
    """The sky's gradient from the horizon to the zenith (blend), and clouds: coarse noise on
    a plane overhead, so they shrink towards the horizon."""
    for i in range(len(vv)):
        height = up[i] if up[i] >= 0.02 else 0.02
        cloud = texel(NOISE_COARSE, 40 * d[i, 0] / height + 50, 40 * d[i, 2] / height)
        cover = clip_scalar((cloud - np.float32(0.3)) * np.float32(0.6), np.float32(0.0),
                            np.float32(1.0)) * cloudiness
        for c in range(3):
            colour = horizon[c] * (1 - blend[i]) + zenith[c] * blend[i]
            # (1 - cover) in float32, as numpy computes 1 - a float32 array
            linear[vv[i], uu[i], c] = np.float32(colour * (np.float32(1) - cover)
                                                 + horizon[c] * 1.15 * cover)


def shade_ground(linear, ident, depth, cast: Caster, scene: Scene, part_corners):
    """The ground's look (surface.ground_surface) under the sun, but in the boxes' shadows,
    and the sky, but where something stands on the ground."""
    rig, light, road = scene.rig, scene.light, scene.road
    sun_mask, contact_mask = shadow_masks(scene, part_corners)
    up = -rig.ground_normal
    sun_up = max(float(up @ light.sun_dir), 0.0)
    # ground coordinates a = e1·X, b = e2·X of X = C + t (dx, dy, 1), separably
    basis = tuple((e @ cast.C, e[0] * cast.dx, e[1] * cast.dy, e[2]) for e in (rig.e1, rig.e2))
    vv, uu, r, s, footprint = _ground_rays(ident, depth, basis, float(road.r_cam),
                                           0.5 * road.curvature, cast.f)
    albedo, _ = ground_surface(road, r, s, footprint)
    _light_ground(linear, vv, uu, albedo, sun_mask, contact_mask, np.float32(sun_up),
                  light.sky_ambient, light.sun)


@numba.njit(cache=True)
def _ground_rays(ident, depth, basis, r_cam, half_curvature, f):
    """The ground pixels (row by row), the road coordinates (r, s) they see (road.to_road)
    and a pixel's width on the ground there, which antialiases the painted lines."""
    (a0, ax, ay, az), (b0, bx, by, bz) = basis
    H, W = ident.shape
    count = _count_label(ident, GROUND)
    vv, uu = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    r, s, footprint = np.empty(count), np.empty(count), np.empty(count)
    i = 0
    for v in range(H):
        for u in range(W):
            if ident[v, u] != GROUND:
                continue
            t = depth[v, u]
            a = a0 + t * (ax[u] + ay[v] + az)
            b = b0 + t * (bx[u] + by[v] + bz)
            width = t / f
            vv[i], uu[i] = v, u
            r[i], s[i] = a + r_cam - half_curvature * (b * b), b
            footprint[i] = width if width >= 1e-3 else 1e-3
            i += 1
    return vv, uu, r, s, footprint


@numba.njit(cache=True)
def _light_ground(linear, vv, uu, albedo, sun_mask, contact_mask, sun_up, sky_ambient, sun):
    for i in range(len(vv)):
        v, u = vv[i], uu[i]
        direct = sun_up * (np.float32(1) - sun_mask[v, u])
        ambient = np.float32(1.0) - np.float32(0.6) * contact_mask[v, u]
        for c in range(3):
            linear[v, u, c] = np.float32(albedo[i, c] * (sky_ambient[c] * ambient
                                                         + sun[c] * direct))


@numba.njit(cache=True)
def _face_light(cos, sin, up, sun_dir, sky_ambient, sun):
    """(J, 6, 3) irradiance of the faces (FACE_NORMALS order) of boxes turned by rot_y (cos,
    sin) under the sun and sky, and (J, 3) the up direction in each box's coordinates: numpy's
    FACE_NORMALS @ R.T, normals @ up, normals @ sun_dir and R.T @ up, rounded as it does."""
    irradiance, up_local = np.empty((len(cos), 6, 3)), np.empty((len(cos), 3))
    for j in range(len(cos)):
        c, s = cos[j], sin[j]
        rows = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
        for f in range(6):
            fx, fy, fz = FACE_NORMALS[f, 0], FACE_NORMALS[f, 1], FACE_NORMALS[f, 2]
            normal = (gemm3(fx, fy, fz, rows[0][0], rows[0][1], rows[0][2]),
                      gemm3(fx, fy, fz, rows[1][0], rows[1][1], rows[1][2]),
                      gemm3(fx, fy, fz, rows[2][0], rows[2][1], rows[2][2]))
            facing_up = gemv3(normal[0], normal[1], normal[2], up[0], up[1], up[2])
            facing_sun = gemv3(normal[0], normal[1], normal[2], sun_dir[0], sun_dir[1],
                               sun_dir[2])
            lit = facing_sun if facing_sun >= 0.0 else 0.0
            for ch in range(3):
                irradiance[j, f, ch] = sky_ambient[ch] * (0.7 + 0.3 * facing_up) + sun[ch] * lit
        for m in range(3):
            up_local[j, m] = dot3(rows[0][m], rows[1][m], rows[2][m], up[0], up[1], up[2])
    return irradiance, up_local


def shade_parts(linear, ident, depth, rays: PartRays, scene: Scene):
    """Lambertian shading of every pixel where a part is the nearest surface, all parts in
    one pass; paint and windows mirror their surroundings."""
    light, up = scene.light, -scene.rig.ground_normal
    slot = np.zeros(len(scene.part_obj), dtype=np.int64)
    slot[rays.parts] = np.arange(len(rays.parts))
    irradiance, up_local = _face_light(rays.cos, rays.sin, up, light.sun_dir,
                                       light.sky_ambient, light.sun)
    table = scene.material_table
    glossy = np.isin(table.pattern, [PATTERN_CODES[name] for name in GLOSSY_PATTERNS])
    vv, uu, colour, r_up, cos_i, glass = _part_pixels(
        linear, ident, depth, slot, rays.rects, rays.col_start, rays.row_start, rays.o,
        (rays.dir_x, rays.dir_y, rays.dir_z), (rays.near_x, rays.near_y, rays.near_z),
        table.arrays, scene.part_lo, scene.part_hi, irradiance, up_local, glossy)
    if len(vv):
        # the road a mirror shows below the horizon, lit by the sun and the sky
        road = scene.road.asphalt * (light.sky_ambient + light.sun * max(
            float(up @ light.sun_dir), 0.0))
        _mirror(linear, vv, uu, colour, r_up, np.clip(r_up * 3.0, 0.0, 1.0) ** 0.7,
                (1 - cos_i) ** 3, glass, light.sky_horizon, light.sky_zenith, road,
                light.paint_gloss)


@numba.njit(cache=True)
def _mirror(linear, vv, uu, colour, r_up, blend, grazing, glass, horizon, zenith, road,
            paint_gloss):
    """Mirror the environment in glossy pixels: along the reflected ray (upward component
    r_up) the sky's gradient above the horizon (blend), the lit road below, blended over a
    few degrees; windows and paint mirror more towards grazing angles."""
    for i in range(len(vv)):
        above = clip_scalar(r_up[i] * 20.0 + 0.5, 0.0, 1.0)
        gloss = paint_gloss * (0.15 + 0.85 * grazing[i])
        mirror = 0.08 + 0.5 * grazing[i] if glass[i] else gloss
        for c in range(3):
            sky = horizon[c] * (1 - blend[i]) + zenith[c] * blend[i]
            env = sky * above + road[c] * (1 - above)
            linear[vv[i], uu[i], c] = np.float32(colour[i, c] * (1 - mirror) + env * mirror)


@numba.njit(cache=True)
def _part_pixels(linear, ident, depth, slot, rects, col_start, row_start, o, dirs, nears,
                 materials, part_lo, part_hi, irradiance, up_local, glossy):
    """Shade the part pixels into `linear`; windows and glossy paint are left to the caller
    (their mirror needs numpy's power function): their pixels, Lambertian colour, the up
    component of the reflected ray and the cosine of incidence, and which are glass."""
    H, W = ident.shape
    n = 0
    for v in range(H):
        for u in range(W):
            n += ident[v, u] >= 0
    vv, uu = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    colour, r_up, cos_i = np.empty((n, 3)), np.empty(n), np.empty(n)
    glass = np.empty(n, dtype=np.bool_)
    m = 0
    for v in range(H):
        for u in range(W):
            k = ident[v, u]
            if k < 0:
                continue
            j = slot[k]
            ci, ri = col_start[j] + u - rects[j, 0], row_start[j] + v - rects[j, 2]
            t = depth[v, u]
            d = (dirs[0][ci], dirs[1][ri], dirs[2][ci])
            ex, ey, ez = nears[0][ci], nears[1][ri], nears[2][ci]
            a = 0 if ex >= ey and ex >= ez else (1 if ey >= ez else 2)
            d_axis = d[a]
            # -np.sign(d_axis); the face's outward normal is `sign` along axis a
            sign = 1.0 if d_axis < 0 else (-1.0 if d_axis > 0 else 0.0)
            face = 2 * a + (1 if sign > 0 else 0)
            rgb, is_glass, _ = box_point(
                material_row(materials, k), a, sign, o[j, 0] + t * d[0], o[j, 1] + t * d[1],
                o[j, 2] + t * d[2], (part_lo[k, 0], part_lo[k, 1], part_lo[k, 2]),
                (part_hi[k, 0], part_hi[k, 1], part_hi[k, 2]))
            lit = (rgb[0] * irradiance[j, face, 0], rgb[1] * irradiance[j, face, 1],
                   rgb[2] * irradiance[j, face, 2])
            if not (is_glass or glossy[k]):
                for c in range(3):
                    linear[v, u, c] = np.float32(lit[c])
                continue
            norm = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            cos = abs(d_axis) / norm
            d_up = (d[0] * up_local[j, 0] + d[1] * up_local[j, 1] + d[2] * up_local[j, 2]) / norm
            # the face normal's up component: one axis of up_local, signed (n · up exactly)
            n_up = up_local[j, a] if sign > 0 else -up_local[j, a]
            vv[m], uu[m], glass[m], cos_i[m] = v, u, is_glass, cos
            r_up[m] = d_up + 2.0 * cos * n_up
            for c in range(3):
                colour[m, c] = lit[c]
            m += 1
    return vv[:m], uu[:m], colour[:m], r_up[:m], cos_i[:m], glass[:m]
