"""The LIDAR: a simulated Velodyne HDL-64E ray-cast against the ground and every box.

64 beams in two blocks of fixed elevations (upper +2.0 to -8.33 degrees, lower -8.83 to
-24.9), one firing per azimuth step; each ray's nearest hit wins, within the maximum range.
Points are written in velodyne coordinates (x forward, y left, z up) as float32 x, y, z,
reflectance, like KITTI's .bin files. By default only rays in the camera's field of view are
cast and only points that project into the image are kept (KITTI's `velodyne_reduced`).

The rays are cast box by box in compiled loops, with numpy's arithmetic (products.py);
the random draws are numpy's (the normal ones compiled, normal_draws.py), in the order they
have always been drawn."""

from __future__ import annotations

import math

import numba
import numpy as np

from cdr.synthetic.geometry import all_box_corners, ray_box
from cdr.synthetic.normal_draws import normal
from cdr.synthetic.products import gemm3, gemv3, rotated_back, row_dot, times_rot_y
from cdr.synthetic.scene import Scene
from cdr.synthetic.surface import box_surface, ground_surface


def beam_elevations(lp) -> np.ndarray:
    """Elevations in radians, top beam first."""
    upper = np.linspace(lp.upper_beams_deg[1], lp.upper_beams_deg[0], lp.beams_per_block)
    lower = np.linspace(lp.lower_beams_deg[1], lp.lower_beams_deg[0], lp.beams_per_block)
    return np.radians(np.concatenate([upper, lower]))


def _azimuths(scene: Scene, lp) -> np.ndarray:
    """Firing azimuths (radians, velodyne: 0 forward, positive to the left)."""
    step = math.radians(lp.horizontal_step_deg)
    if lp.full_360:
        return np.arange(-math.pi, math.pi, step)
    rig = scene.rig
    f, cx = rig.K[0, 0], rig.K[0, 2]
    edges = np.array([[-cx / f, 0.0, 1.0], [(rig.width - cx) / f, 0.0, 1.0]])
    velo = edges @ rig.velo_rotation  # R^T d for each row
    az = np.arctan2(velo[:, 1], velo[:, 0])
    margin = math.radians(lp.fov_margin_deg)
    lo, hi = az.min() - margin, az.max() + margin
    # whole steps from 0, so the firing pattern does not move with the calibration
    return np.arange(math.floor(lo / step), math.ceil(hi / step) + 1) * step


def _angular_windows(corners_velo: np.ndarray, az: np.ndarray, elev: np.ndarray):
    """(K, columns) and (K, beams) flags: the rays that can meet each of K boxes (corners in
    velodyne coordinates, (K, 8, 3)). The angles of the boxes' centres and edges are Python's
    math.atan2 of each box, as they have always been."""
    xy = corners_velo[..., :2]
    centre = xy.mean(axis=1)
    rho_c = np.hypot(centre[:, 0], centre[:, 1])
    reach = np.hypot(*(xy - centre[:, None, :]).transpose(2, 0, 1)).max(axis=1)
    around = rho_c <= reach  # the box stands around the sensor's axis: every column
    az_c = np.array([math.atan2(y, x) for x, y in centre])
    delta = np.angle(np.exp(1j * (np.arctan2(xy[..., 1], xy[..., 0]) - az_c[:, None])))
    lo, hi = delta.min(axis=1) - 1e-9, delta.max(axis=1) + 1e-9
    # the columns whose wrapped azimuth rel = angle(exp(i (az - az_c))) lies in lo..hi: from
    # az - az_c wrapped by 2 pi, numpy's rel only where that is within 1e-9 of an edge
    cols, boxes, columns = _column_windows(az, az_c, lo, hi, around)
    if len(boxes):
        rel = np.angle(np.exp(1j * (az[columns] - az_c[boxes])))
        cols[boxes, columns] = (rel >= lo[boxes]) & (rel <= hi[boxes])
    rho_min = np.where(around, 0.05, np.maximum(rho_c - reach, 0.05))
    rho_max = rho_c + reach
    z_lo, z_hi = corners_velo[..., 2].min(axis=1), corners_velo[..., 2].max(axis=1)
    top = np.array([math.atan2(z, r_min if z > 0 else r_max)
                    for z, r_min, r_max in zip(z_hi, rho_min, rho_max)])
    bottom = np.array([math.atan2(z, r_min if z < 0 else r_max)
                       for z, r_min, r_max in zip(z_lo, rho_min, rho_max)])
    beams = (elev[None, :] <= (top + 1e-9)[:, None]) & (elev[None, :] >= (bottom - 1e-9)[:, None])
    return cols, beams


@numba.njit(cache=True)
def _column_windows(az, az_c, lo, hi, around):
    """(K, columns) flags lo[k] <= wrap(az - az_c[k]) <= hi[k] (every column where around),
    and the (box, column) pairs too near an edge or the wrap at +-pi to tell without numpy's
    own wrap (1e-9; numpy's and this wrap differ by a few 1e-16)."""
    K, C = len(az_c), len(az)
    cols = np.zeros((K, C), dtype=np.bool_)
    unsure_k, unsure_c = np.empty(K * C, dtype=np.int64), np.empty(K * C, dtype=np.int64)
    m = 0
    for k in range(K):
        for c in range(C):
            if around[k]:
                cols[k, c] = True
                continue
            rel = az[c] - az_c[k]
            if rel > np.pi:
                rel -= 2 * np.pi
            elif rel < -np.pi:
                rel += 2 * np.pi
            if (abs(rel - lo[k]) < 1e-9 or abs(rel - hi[k]) < 1e-9
                    or abs(rel) > np.pi - 1e-9):
                unsure_k[m], unsure_c[m], m = k, c, m + 1
            else:
                cols[k, c] = rel >= lo[k] and rel <= hi[k]
    return cols, unsure_k[:m], unsure_c[:m]


def _returns(scene: Scene, X: np.ndarray, dirs_ref: np.ndarray, part: np.ndarray,
             axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance and glass flag of hits at X (reference coordinates) along dirs_ref, on
    part `part` (-1: the ground) entered through a face of `axis`."""
    rig, road = scene.rig, scene.road
    refl = np.zeros(len(X))
    glass = np.zeros(len(X), dtype=bool)
    ground = np.nonzero(part < 0)[0]
    if len(ground):
        r, s, incidence = _ground_hits(X, dirs_ref, ground, rig.e1, rig.e2, rig.ground_normal,
                                       float(road.r_cam), 0.5 * road.curvature)
        _, refl_ground = ground_surface(road, r, s, np.full(len(r), 0.02))
        refl[ground] = refl_ground * incidence
    boxes = np.nonzero(part >= 0)[0]
    if len(boxes):
        # each part's points in turn (in index order), rotated by the part's own matrix
        order = boxes[np.argsort(part[boxes], kind="stable")]
        _, starts = np.unique(part[order], return_index=True)
        q, d_axis = _box_local(X, dirs_ref, order, starts.astype(np.int64), part, axis,
                               np.cos(scene.part_ry), np.sin(scene.part_ry), scene.part_loc)
        k, ax = part[order], axis[order]
        _, glass[order], r_k = box_surface(scene.material_table, k, ax, -np.sign(d_axis), q,
                                           scene.part_lo[k], scene.part_hi[k])
        refl[order] = r_k * (0.4 + 0.6 * np.abs(d_axis))
    return refl, glass


@numba.njit(cache=True)
def _ground_hits(X, dirs, ground, e1, e2, n, r_cam, half_curvature):
    """Road coordinates (road.to_road of e1·X, e2·X) of the ground hits X[ground] and their
    incidence factor 0.4 + 0.6 |d·n|."""
    rows = len(ground)
    r, s, incidence = np.empty(rows), np.empty(rows), np.empty(rows)
    for i in range(rows):
        x = X[ground[i]]
        d = dirs[ground[i]]
        a = row_dot(x[0], x[1], x[2], e1[0], e1[1], e1[2], rows)
        b = row_dot(x[0], x[1], x[2], e2[0], e2[1], e2[2], rows)
        r[i], s[i] = a + r_cam - half_curvature * (b * b), b
        incidence[i] = 0.4 + 0.6 * abs(row_dot(d[0], d[1], d[2], n[0], n[1], n[2], rows))
    return r, s, incidence


@numba.njit(cache=True)
def _box_local(X, dirs, order, starts, part, axis, cos, sin, loc):
    """The hits X[order] in their parts' coordinates, and the component of the rays along
    the axis of the face they enter; order groups the hits by part, the groups at starts."""
    q, d_axis = np.empty((len(order), 3)), np.empty(len(order))
    for g in range(len(starts)):
        end = starts[g + 1] if g + 1 < len(starts) else len(order)
        rows = end - starts[g]
        for i in range(starts[g], end):
            h = order[i]
            k = part[h]
            c, s = cos[k], sin[k]
            q[i, 0], q[i, 1], q[i, 2] = times_rot_y(c, s, X[h, 0] - loc[k, 0],
                                                    X[h, 1] - loc[k, 1], X[h, 2] - loc[k, 2],
                                                    rows)
            d_axis[i] = times_rot_y(c, s, dirs[h, 0], dirs[h, 1], dirs[h, 2], rows)[axis[h]]
    return q, d_axis


@numba.njit(cache=True)
def _cast_boxes(d, best, parts, col_flags, beam_flags, cos, sin, origin, loc, lo, hi):
    """Cast every ray of each part's angular window (its flagged columns and beams) at the
    part, in order, keeping the nearest hit (the first of equal ones) in `best`; the part
    and entry axis of each ray's hit (-1: none), and the parts' windows (c0, c1, b0, b1)."""
    B, C = best.shape
    best_part = np.full((B, C), -1, dtype=np.int64)
    best_axis = np.zeros((B, C), dtype=np.int64)
    windows = np.empty((len(parts), 4), dtype=np.int64)
    has_window = np.zeros(len(parts), dtype=np.bool_)
    cols, beams = np.empty(C, dtype=np.int64), np.empty(B, dtype=np.int64)
    for j in range(len(parts)):
        nc, nb = 0, 0
        for c in range(C):
            if col_flags[j, c]:
                cols[nc], nc = c, nc + 1
        for b in range(B):
            if beam_flags[j, b]:
                beams[nb], nb = b, nb + 1
        if nc == 0 or nb == 0:
            continue
        k = parts[j]
        windows[j] = (cols[0], cols[nc - 1], beams[0], beams[nb - 1])
        has_window[j] = True
        o = rotated_back(cos[k], sin[k], origin[0] - loc[k, 0], origin[1] - loc[k, 1],
                         origin[2] - loc[k, 2])
        box_lo, box_hi = (lo[k, 0], lo[k, 1], lo[k, 2]), (hi[k, 0], hi[k, 1], hi[k, 2])
        for bi in range(nb):
            b = beams[bi]
            for ci in range(nc):
                c = cols[ci]
                dl = times_rot_y(cos[k], sin[k], d[b, c, 0], d[b, c, 1], d[b, c, 2], nc * nb)
                t, a = ray_box(o, dl, box_lo, box_hi)
                if t < best[b, c]:
                    best[b, c], best_part[b, c], best_axis[b, c] = t, k, a
    return best_part, best_axis, windows[has_window], parts[has_window]


@numba.njit(cache=True)
def _hits_beyond(dirs, beams, cols, windows, window_parts, part_obj, obj, cos, sin, origin,
                 loc, lo, hi, n, height):
    """(t, part, axis) of the nearest hits of rays (beam, column indices) on the ground and on
    every part but those of agent `obj` (windows: each part's column and beam range);
    height: the velodyne's height above the ground, h - n·origin."""
    rows = len(dirs)
    best = np.empty(rows)
    part = np.full(rows, -1, dtype=np.int64)
    axis = np.zeros(rows, dtype=np.int64)
    for i in range(rows):
        denom = row_dot(dirs[i, 0], dirs[i, 1], dirs[i, 2], n[0], n[1], n[2], rows)
        best[i] = height / denom if denom > 1e-9 else np.inf
    inside = np.empty(rows, dtype=np.int64)
    for w in range(len(window_parts)):
        k = window_parts[w]
        c0, c1, b0, b1 = windows[w, 0], windows[w, 1], windows[w, 2], windows[w, 3]
        m = 0
        for i in range(rows):
            if b0 <= beams[i] <= b1 and c0 <= cols[i] <= c1:
                inside[m], m = i, m + 1
        if m == 0 or part_obj[k] == obj:
            continue
        o = rotated_back(cos[k], sin[k], origin[0] - loc[k, 0], origin[1] - loc[k, 1],
                         origin[2] - loc[k, 2])
        box_lo, box_hi = (lo[k, 0], lo[k, 1], lo[k, 2]), (hi[k, 0], hi[k, 1], hi[k, 2])
        for r in range(m):
            i = inside[r]
            dl = times_rot_y(cos[k], sin[k], dirs[i, 0], dirs[i, 1], dirs[i, 2], m)
            t, a = ray_box(o, dl, box_lo, box_hi)
            if t < best[i]:
                best[i], part[i], axis[i] = t, k, a
    return best, part, axis


@numba.njit(cache=True)
def _gather_hits(best, best_part, best_axis, d, dv, max_range):
    """The rays that hit within the range, beam by beam: (beam, column, t, part, axis,
    direction in reference and in velodyne coordinates)."""
    B, C = best.shape
    count = 0
    for b in range(B):
        for c in range(C):
            count += best[b, c] <= max_range
    beam_of, col_of = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    t = np.empty(count)
    part, axis = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    dirs_ref, dirs_velo = np.empty((count, 3)), np.empty((count, 3))
    i = 0
    for b in range(B):
        for c in range(C):
            if best[b, c] <= max_range:
                beam_of[i], col_of[i], t[i] = b, c, best[b, c]
                part[i], axis[i] = best_part[b, c], best_axis[b, c]
                for j in range(3):
                    dirs_ref[i, j], dirs_velo[i, j] = d[b, c, j], dv[b, c, j]
                i += 1
    return beam_of, col_of, t, part, axis, dirs_ref, dirs_velo


@numba.njit(cache=True, error_model="numpy")
def _points(t, range_noise, refl, refl_noise, dirs_velo, keep, in_view, origin, rotation,
            cam_centre, K, width, height):
    """The kept returns as float32 velodyne points (t + range noise along the ray, x, y, z,
    and the reflectance plus its noise clipped to 0..0.99); with in_view only those that
    camera 2 sees inside its image (origin + points @ rotation.T, relative to the camera,
    projected)."""
    rows = 0
    for i in range(len(t)):
        rows += keep[i]
    points = np.empty((rows, 4))
    j = 0
    for i in range(len(t)):
        if keep[i]:
            distance = t[i] + range_noise[i]
            for k in range(3):
                points[j, k] = distance * dirs_velo[i, k]
            r = refl[i] + refl_noise[i]
            points[j, 3] = 0.0 if r < 0.0 else (0.99 if r > 0.99 else r)
            j += 1
    if not in_view:
        return points.astype(np.float32)
    inside = np.zeros(rows, dtype=np.bool_)
    cam = np.empty(3)
    for i in range(rows):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for k in range(3):
            r0, r1, r2 = rotation[k, 0], rotation[k, 1], rotation[k, 2]
            turned = gemm3(x, y, z, r0, r1, r2) if rows >= 2 else gemv3(r0, r1, r2, x, y, z)
            cam[k] = origin[k] + turned - cam_centre[k]
        u = K[0, 0] * cam[0] / cam[2] + K[0, 2]
        v = K[1, 1] * cam[1] / cam[2] + K[1, 2]
        inside[i] = cam[2] > 0 and u >= 0 and u < width and v >= 0 and v < height
    return points[inside].astype(np.float32)


@numba.njit(cache=True)
def _rays(cos_elev, sin_elev, cos_az, sin_az, rotation, n, height):
    """(beams, columns, 3) ray directions in velodyne and in reference coordinates
    (rotation @ each, numpy's dv @ rotation.T), and the distance to the ground along each
    (inf: the ray does not go down)."""
    B, C = len(cos_elev), len(cos_az)
    dv, d, ground = np.empty((B, C, 3)), np.empty((B, C, 3)), np.empty((B, C))
    for b in range(B):
        for c in range(C):
            x, y, z = cos_elev[b] * cos_az[c], cos_elev[b] * sin_az[c], sin_elev[b]
            dv[b, c, 0], dv[b, c, 1], dv[b, c, 2] = x, y, z
            for j in range(3):
                r0, r1, r2 = rotation[j, 0], rotation[j, 1], rotation[j, 2]
                # a beam's columns are the rows of one product: a vector's when alone
                d[b, c, j] = gemm3(x, y, z, r0, r1, r2) if C >= 2 else gemv3(r0, r1, r2, x, y, z)
            denom = row_dot(d[b, c, 0], d[b, c, 1], d[b, c, 2], n[0], n[1], n[2], C)
            ground[b, c] = height / denom if denom > 1e-9 else np.inf
    return dv, d, ground


def scan(scene: Scene, p, rng: np.random.Generator) -> np.ndarray:
    """(N, 4) float32 velodyne points (x, y, z, reflectance)."""
    lp = p.lidar
    rig = scene.rig
    elev = beam_elevations(lp)
    az = _azimuths(scene, lp)
    origin = rig.velo_origin
    n = rig.ground_normal
    height = rig.cam_height - n @ origin
    dv, d, best = _rays(np.cos(elev), np.sin(elev), np.cos(az), np.sin(az),
                        rig.velo_rotation, n, height)
    corners = (all_box_corners(scene.part_lo, scene.part_hi, scene.part_ry, scene.part_loc)
               - origin) @ rig.velo_rotation
    # boxes beyond the range, or (in the camera's view only) wholly behind the sensor
    nearest = np.linalg.norm(corners.mean(axis=1), axis=1) - np.linalg.norm(
        corners - corners.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    reachable = nearest <= lp.max_range_m
    if not lp.full_360:
        reachable &= corners[..., 0].max(axis=1) > 0
    parts = np.nonzero(reachable)[0]
    col_flags, beam_flags = _angular_windows(corners[parts], az, elev)
    cos, sin = np.cos(scene.part_ry), np.sin(scene.part_ry)
    best_part, best_axis, windows, window_parts = _cast_boxes(
        d, best, parts, col_flags, beam_flags, cos, sin, origin, scene.part_loc,
        scene.part_lo, scene.part_hi)
    beam_of, col_of, t, part, axis, dirs_ref, dirs_velo = _gather_hits(
        best, best_part, best_axis, d, dv, lp.max_range_m)
    keep = rng.random(len(t)) >= lp.dropout
    refl, glass = _returns(scene, origin + t[:, None] * dirs_ref, dirs_ref, part, axis)
    # a vehicle's windows let most of the laser through: it returns from what lies beyond the
    # vehicle (seats aside), so a car's box holds background points, as on KITTI
    agent_glass = glass & (scene.part_obj[np.maximum(part, 0)] >= 0) & (part >= 0)
    through = agent_glass & (rng.random(len(t)) < lp.glass_transmission)
    for obj in np.unique(scene.part_obj[part[through]]):
        sel = np.nonzero(through & (scene.part_obj[np.maximum(part, 0)] == obj))[0]
        t[sel], part[sel], axis[sel] = _hits_beyond(
            dirs_ref[sel], beam_of[sel], col_of[sel], windows, window_parts, scene.part_obj,
            obj, cos, sin, origin, scene.part_loc, scene.part_lo, scene.part_hi, n, height)
    beyond = through & (t <= lp.max_range_m)
    if beyond.any():
        refl[beyond], glass[beyond] = _returns(
            scene, origin + t[beyond, None] * dirs_ref[beyond], dirs_ref[beyond],
            part[beyond], axis[beyond])
    keep &= ~through | beyond  # through the vehicle into the sky or out of range: no return
    t[through & ~beyond] = 0.0
    keep[glass] &= rng.random(int(glass.sum())) >= lp.glass_dropout
    range_noise = normal(rng, 0.0, lp.range_noise_m, len(t))
    refl_noise = normal(rng, 0.0, lp.reflectance_noise, len(t))
    return _points(t, range_noise, refl, refl_noise, dirs_velo, keep, not lp.full_360, origin,
                   rig.velo_rotation, rig.cam_centre, rig.K, rig.width, rig.height)
