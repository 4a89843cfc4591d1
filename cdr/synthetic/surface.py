"""What a surface point looks like: albedo (camera), glass (camera reflection, LIDAR dropout)
and reflectance (LIDAR), for box faces and for the ground. Both sensors call these, so the
camera and the LIDAR see the same lane markings, number plates and windows."""

from __future__ import annotations

import numpy as np

from cdr.synthetic.shapes import Material, srgb_to_linear

TEXTURE_SIZE = 256


def _tileable_noise(seed: int, sigma_texels: float) -> np.ndarray:
    """Zero-mean, unit-sd, tileable noise: white noise low-passed in Fourier space. A fixed
    seed: the texture is part of the code, the same in every process and run."""
    white = np.random.default_rng(seed).standard_normal((TEXTURE_SIZE, TEXTURE_SIZE))
    k = np.fft.fftfreq(TEXTURE_SIZE)
    gain = np.exp(-2.0 * (np.pi * sigma_texels) ** 2 * (k[:, None] ** 2 + k[None, :] ** 2))
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * gain))
    return np.clip((field - field.mean()) / field.std(), -3.0, 3.0).astype(np.float32)


NOISE_FINE = _tileable_noise(1, 0.7)
NOISE_COARSE = _tileable_noise(2, 6.0)


def sample_noise(texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Nearest-texel lookup at texel coordinates (u, v), wrapping (the size is a power of 2)."""
    iu = np.floor(u).astype(np.int64) & (TEXTURE_SIZE - 1)
    iv = np.floor(v).astype(np.int64) & (TEXTURE_SIZE - 1)
    return texture[iv, iu]


def _between(x, lo, hi):
    return (x >= lo) & (x <= hi)


WHITE = srgb_to_linear((230, 230, 225))
DARK = srgb_to_linear((30, 30, 32))
HEADLIGHT = srgb_to_linear((215, 215, 205))
TAILLIGHT = srgb_to_linear((160, 15, 15))


def box_surface(mat: Material, axis: np.ndarray, sign: np.ndarray, q: np.ndarray,
                lo: np.ndarray, hi: np.ndarray):
    """Albedo (N, 3), glass (N,) and LIDAR reflectance (N,) of points q (N, 3, box
    coordinates) on the faces `axis` (0 x, 1 y, 2 z) with outward sign `sign` of a box."""
    f = np.clip((q - lo) / np.maximum(hi - lo, 1e-9), 0.0, 1.0)
    # face coordinates: (u, v) normalised, (mu, mv) metres; v runs top -> bottom
    u = np.where(axis == 0, f[:, 2], f[:, 0])
    v = np.where(axis == 1, f[:, 2], f[:, 1])
    mu = np.where(axis == 0, q[:, 2], q[:, 0])
    mv = np.where(axis == 1, q[:, 2], q[:, 1])
    front, back = (axis == 0) & (sign > 0), (axis == 0) & (sign < 0)
    top, side = (axis == 1) & (sign < 0), axis == 2
    colour = np.asarray(mat.colour)
    n = len(q)
    tex_u = mu / mat.tex_scale + mat.tex_offset[0]
    tex_v = mv / mat.tex_scale + mat.tex_offset[1]
    grain = sample_noise(NOISE_FINE, tex_u, tex_v)
    albedo = np.broadcast_to(colour, (n, 3)) * (1.0 + mat.tex_amp * grain)[:, None]
    glass = np.zeros(n, dtype=bool)
    refl = np.full(n, mat.reflectance)
    pattern = mat.pattern

    def paint(mask, rgb, reflectance=None):
        albedo[mask] = rgb
        if reflectance is not None:
            refl[mask] = reflectance

    if pattern == "body":
        lights = _between(v, 0.1, 0.45) & ((u < 0.2) | (u > 0.8))
        plate = _between(v, 0.5, 0.78) & _between(u, 0.37, 0.63)
        paint(front & _between(v, 0.5, 0.82) & _between(u, 0.22, 0.78) & ~plate, DARK)
        paint(front & lights, HEADLIGHT, 0.6)
        paint(back & lights, TAILLIGHT, 0.6)
        paint((front | back) & plate, WHITE, 0.9)
        paint((front | back) & (v > 0.86), DARK * 2.0)
        # bumpers: a dark plastic band across the ends and along the sills
        paint((front | back) & _between(v, 0.6, 0.7) & ~plate, DARK * 1.6)
        paint(side & (_between(mu - lo[0], 0.0, 0.06) | _between(hi[0] - mu, 0.0, 0.06))
              & (v > 0.4), DARK * 1.6)
        albedo[side & (v > 0.85)] *= 0.55
        albedo[side & ((np.abs(mu) < 0.012) | (np.abs(mu - 0.22 * (hi[0] - lo[0])) < 0.012))] *= 0.4
    elif pattern == "cabin":
        glass = ((axis == 0) & _between(u, 0.06, 0.94) & (v > 0.1)) | (
            side & _between(u, 0.06, 0.94) & (v > 0.14) & (np.abs(u - 0.5) > 0.03))
    elif pattern == "truck_cab":
        glass = (front & _between(v, 0.05, 0.42) & _between(u, 0.05, 0.95)) | (
            side & _between(v, 0.05, 0.4) & _between(u, 0.5, 0.92))
        paint(front & _between(v, 0.55, 0.85) & _between(u, 0.2, 0.8), DARK)
        paint(front & _between(v, 0.8, 0.9) & ((u < 0.15) | (u > 0.85)), HEADLIGHT, 0.6)
    elif pattern == "bus":
        mullion = np.mod(mu + mat.tex_offset[0], 1.5) < 0.1
        glass = (side & _between(v, 0.1, 0.48) & ~mullion) | (
            front & _between(v, 0.05, 0.6) & _between(u, 0.04, 0.96)) | (
            back & _between(v, 0.1, 0.35) & _between(u, 0.1, 0.9))
        paint((front | back) & _between(v, 0.8, 0.9) & ((u < 0.15) | (u > 0.85)), HEADLIGHT, 0.6)
        paint(side & (v > 0.9), DARK)
    elif pattern == "rail":
        door = _between(np.mod(mu + mat.tex_offset[0], 7.0), 3.0, 4.3)
        mullion = np.mod(mu + mat.tex_offset[0], 2.0) < 0.15
        glass = (side & _between(v, 0.18, 0.55) & (~mullion | door)) | (
            (axis == 0) & _between(v, 0.08, 0.5) & _between(u, 0.08, 0.92))
        albedo[side & door & (v > 0.55)] *= 0.6
        paint(side & _between(v, 0.62, 0.67), DARK)
    elif pattern == "tyre":
        radius = np.hypot(u - 0.5, v - 0.5)
        paint(side & (radius < 0.28), np.asarray(mat.colour2), 0.3)
        albedo[side & (radius > 0.5)] *= 0.35
    elif pattern == "sleeve":
        paint(v > 0.45, np.asarray(mat.colour2))
    elif pattern in ("trousers", "skirt"):
        if pattern == "skirt":
            paint(_between(v, 0.45, 0.93), np.asarray(mat.colour2))
        paint(v > 0.93, DARK * 1.3)
    elif pattern == "head":
        hair = top | (v < 0.3) | (back & (v < 0.75))
        paint(hair, np.asarray(mat.colour2))
    elif pattern == "facade":
        period = 2.2 + 1.4 * (mat.tex_offset[0] % 1.0)
        height = -q[:, 1]
        in_floor = np.mod(height, 3.0)
        window = (~top) & _between(in_floor, 0.9, 2.3) & (
            np.mod(mu + mat.tex_offset[1], period) < 0.5 * period) & (height > 0.5)
        glass = window
        paint(top, DARK * 2.5)
    elif pattern == "foliage":
        coarse = sample_noise(NOISE_COARSE, tex_u * 0.5, tex_v * 0.5)
        albedo = np.broadcast_to(colour, (n, 3)) * np.clip(
            1.0 + mat.tex_amp * (0.7 * grain + 0.9 * coarse), 0.15, 3.0)[:, None]
        albedo[coarse < -1.2] *= 0.35
    elif pattern not in ("plain", "cloth"):
        raise ValueError(f"unknown surface pattern {pattern!r}")
    if glass.any():
        albedo[glass] = np.asarray(mat.colour2) * (1.0 + 0.3 * grain[glass, None])
        refl[glass] = 0.05
    return np.clip(albedo, 0.0, 1.0), glass, refl


# ---------------------------------------------------------------------------------------------
# The ground: lanes, markings, parking strips, tram tracks, kerbs, sidewalks, verges

MARKING = srgb_to_linear((215, 215, 210))
KERB = srgb_to_linear((165, 165, 160))
RAIL = srgb_to_linear((150, 150, 155))
SLEEPER = srgb_to_linear((85, 80, 75))
GRAVEL = srgb_to_linear((110, 100, 90))
#: lateral half-gauge of a standard-gauge track (1.435 m)
HALF_GAUGE = 0.7175


def _line(dist, half_width, footprint):
    """Coverage of a pixel by a painted line: antialiased over the pixel's ground footprint,
    so thin far-away lines fade rather than flicker."""
    return np.clip((half_width - np.abs(dist)) / footprint + 0.5, 0.0, 1.0)


def ground_surface(road, r: np.ndarray, s: np.ndarray, footprint: np.ndarray):
    """Albedo (N, 3) and LIDAR reflectance (N,) of ground points at road coordinates (r, s);
    `footprint` is the pixel's size on the ground in metres (the LIDAR passes a few cm)."""
    tex_u = r / 0.04 + road.tex_offset[0]
    tex_v = s / 0.04 + road.tex_offset[1]
    grain = sample_noise(NOISE_FINE, tex_u, tex_v)
    coarse = sample_noise(NOISE_COARSE, tex_u * 0.05, tex_v * 0.05)
    # the cross-section, left to right: (right edge of the zone, colour, reflectance, grain,
    # coarse-texture contrast)
    walk_l = road.left_kerb - road.kerb_width
    road_lo, road_hi = road.left_edge - road.parking_left, road.right_edge + road.parking_right
    walk_r = road.right_kerb + road.kerb_width
    zones = [(walk_l - road.sidewalk_left, road.verge, 0.4, 0.25, 0.3),
             (walk_l, road.sidewalk, 0.3, 0.12, 0.05),
             (road.left_kerb, KERB, 0.35, 0.1, 0.05)]
    if road.track_width:
        zones.append((road_lo, GRAVEL, 0.3, 0.35, 0.1))
    zones += [(road_hi, road.asphalt, 0.22, 0.08, 0.08),
              (walk_r, KERB, 0.35, 0.1, 0.05),
              (walk_r + road.sidewalk_right, road.sidewalk, 0.3, 0.12, 0.05),
              (np.inf, road.verge, 0.4, 0.25, 0.3)]
    edges = np.array([z[0] for z in zones[:-1]])
    zone = np.searchsorted(edges, r)
    colour, refl0, amp, amp_coarse = (np.array([z[i] for z in zones]) for i in range(1, 5))
    albedo = colour[zone] * (1.0 + amp[zone] * grain + amp_coarse[zone] * coarse)[:, None]
    refl = refl0[zone] + 0.05 * grain
    asphalt = zone == len(zones) - 4
    # tyres polish two bands in every lane; paving stones have joints
    lw = road.lane_width
    in_lane = np.mod(r, lw) / lw
    albedo[asphalt & (_between(in_lane, 0.2, 0.32) | _between(in_lane, 0.68, 0.8))] *= 0.92
    walk = (zone == 1) | (zone == len(zones) - 2)
    albedo[walk & ((np.mod(r, 0.3) < 0.015) | (np.mod(s, 0.3) < 0.015))] *= 0.75
    if road.track_width:
        bed = zone == 3
        for centre in road.track_centres:
            sleeper = bed & (np.abs(r - centre) < 1.3) & (np.mod(s, 0.65) < 0.25)
            albedo[sleeper] = SLEEPER
            for rail in (centre - HALF_GAUGE, centre + HALF_GAUGE):
                cover = (_line(r - rail, 0.035, footprint) * bed)[:, None]
                albedo = albedo * (1 - cover) + RAIL * cover
    # painted lines: solid edges, dashed lane dividers, a centre line
    idx = np.nonzero(asphalt)[0]
    ra, sa, fa = r[idx], s[idx], footprint[idx]
    period = road.dash + road.gap
    dashes = _line(np.mod(sa + road.dash_phase, period) - road.dash / 2, road.dash / 2,
                   np.maximum(fa * 3.0, 0.01))
    half = road.line_width / 2
    lines = [(road.right_edge - half, 1.0), (road.left_edge + half, 1.0)]
    lines += [(k * lw, dashes) for k in range(1, road.lanes_same)]
    lines += [(-k * lw, dashes) for k in range(1, road.lanes_oncoming)]
    if road.lanes_oncoming:
        lines.append((0.0, 1.0 if road.centre_solid else dashes))
    cover = np.zeros(len(idx))
    for position, pattern in lines:
        near = np.abs(ra - position) < half + fa
        if near.any():
            cover[near] = np.maximum(cover[near], _line(ra[near] - position, half, fa[near])
                                     * (pattern if np.isscalar(pattern) else pattern[near]))
    cover *= np.clip(0.85 + 0.3 * grain[idx], 0.0, 1.0)
    albedo[idx] = albedo[idx] * (1 - cover[:, None]) + MARKING * cover[:, None]
    refl[idx] = refl[idx] * (1 - cover) + 0.65 * cover
    return np.clip(albedo, 0.0, 1.0), np.clip(refl, 0.0, 0.99)
