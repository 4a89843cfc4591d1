"""What a surface point looks like: albedo (camera), glass (camera reflection, LIDAR dropout)
and reflectance (LIDAR), for box faces and for the ground. Both sensors call these, so the
camera and the LIDAR see the same lane markings, number plates and windows.

The per-point work is compiled (numba): one pass over the points, with the arithmetic of the
array code it replaces, operation for operation and in the same precision (float32 where a
Python float met the float32 texture, as numpy computes it), so every frame keeps its bits.
Only operations that round the same everywhere: + - * /, sqrt, floor, fmod, comparisons (no
fused multiply-adds but an exact one in fmod: numba does not contract without fastmath), and
hypot, which calls the C library as numpy does. numpy's own power and exp stay numpy calls; the sensors' matrix
products are rounded as numpy's (products.py). numba caches each kernel by its own file:
after changing a per-point function here, remove the cached kernels of the other modules
that inline it (cdr/synthetic/__pycache__/*.nbi, *.nbc)."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from cdr.synthetic.products import c_fmod, fma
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


@numba.njit(cache=True)
def texel(texture, u, v):
    """Nearest-texel lookup at texel coordinates (u, v), wrapping (the size is a power of 2)."""
    return texture[np.int64(np.floor(v)) & (TEXTURE_SIZE - 1),
                   np.int64(np.floor(u)) & (TEXTURE_SIZE - 1)]


@numba.njit(cache=True)
def clip_scalar(x, lo, hi):
    """np.clip of one value (numpy's max then min, signed zeros included)."""
    x = x if x > lo else lo
    return x if x < hi else hi


@numba.njit(cache=True, error_model="numpy")
def _fmod(a, b):
    """C's fmod, exact: a - n·b for n = trunc(a / b), in one rounding (the remainder is a
    double, so that is it whenever n is the quotient's integer part, which the remainder's
    sign and size tell); the C library's loop only where n is off (a rounded quotient)."""
    r = fma(-np.trunc(a / b), b, a)
    if (r >= 0.0 if a >= 0.0 else r <= 0.0) and abs(r) < abs(b):
        return r if r != 0.0 else np.copysign(0.0, a)
    return c_fmod(a, b)


@numba.njit(cache=True)
def _mod(a, b):
    """np.mod of one float: the remainder with the divisor's sign (numpy's npy_divmod)."""
    m = _fmod(a, b)
    if m != 0.0:
        if (b < 0) != (m < 0):
            m += b
    else:
        m = np.copysign(0.0, b)
    return m


@numba.njit(cache=True)
def _between(x, lo, hi):
    return x >= lo and x <= hi


@numba.njit(cache=True)
def _scaled(rgb, x):
    return rgb[0] * x, rgb[1] * x, rgb[2] * x


@numba.njit(cache=True)
def _rgb(colour):
    return colour[0], colour[1], colour[2]


WHITE = srgb_to_linear((230, 230, 225))
DARK = srgb_to_linear((30, 30, 32))
HEADLIGHT = srgb_to_linear((215, 215, 205))
TAILLIGHT = srgb_to_linear((160, 15, 15))
DARK_2, DARK_16, DARK_13, DARK_25 = DARK * 2.0, DARK * 1.6, DARK * 1.3, DARK * 2.5

#: the face layouts a Material's `pattern` names (plain and cloth: the texture alone)
PATTERNS = ("plain", "cloth", "body", "cabin", "truck_cab", "bus", "rail", "tyre", "sleeve",
            "trousers", "skirt", "head", "facade", "foliage")
PATTERN_CODES = {name: i for i, name in enumerate(PATTERNS)}
(_PLAIN, _CLOTH, _BODY, _CABIN, _TRUCK_CAB, _BUS, _RAIL, _TYRE, _SLEEVE, _TROUSERS, _SKIRT,
 _HEAD, _FACADE, _FOLIAGE) = range(len(PATTERNS))


@dataclass(frozen=True)
class MaterialTable:
    """The materials of a scene's parts as arrays, one row a part, so that the points of all
    parts are shaded in one pass."""
    pattern: np.ndarray  # (K,) index into PATTERNS
    colour: np.ndarray  # (K, 3)
    colour2: np.ndarray  # (K, 3)
    #: float32: a Python float times the float32 texture is float32 arithmetic
    tex_amp: np.ndarray
    tex_scale: np.ndarray
    tex_offset: np.ndarray  # (K, 2)
    reflectance: np.ndarray
    #: a facade's window period in metres (the numpy scalar expression it has always been)
    window_period: np.ndarray

    @property
    def arrays(self) -> tuple:
        """The columns, for the compiled code."""
        return (self.pattern, self.colour, self.colour2, self.tex_amp, self.tex_scale,
                self.tex_offset, self.reflectance, self.window_period)

    @classmethod
    def of(cls, materials: list[Material]) -> MaterialTable:
        for m in materials:
            if m.pattern not in PATTERN_CODES:
                raise ValueError(f"unknown surface pattern {m.pattern!r}")
        return cls(
            pattern=np.array([PATTERN_CODES[m.pattern] for m in materials], dtype=np.int64),
            colour=np.array([m.colour for m in materials], dtype=np.float64).reshape(-1, 3),
            colour2=np.array([m.colour2 for m in materials], dtype=np.float64).reshape(-1, 3),
            tex_amp=np.array([m.tex_amp for m in materials], dtype=np.float32),
            tex_scale=np.array([m.tex_scale for m in materials], dtype=np.float64),
            tex_offset=np.array([m.tex_offset for m in materials],
                                dtype=np.float64).reshape(-1, 2),
            reflectance=np.array([m.reflectance for m in materials], dtype=np.float64),
            window_period=np.array([2.2 + 1.4 * (m.tex_offset[0] % 1.0) for m in materials],
                                   dtype=np.float64))


def box_surface(table: MaterialTable, part: np.ndarray, axis: np.ndarray, sign: np.ndarray,
                q: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Albedo (N, 3), glass (N,) and LIDAR reflectance (N,) of points q (N, 3, box
    coordinates) on the faces `axis` (0 x, 1 y, 2 z) with outward sign `sign` of the boxes
    `part` (rows of `table`; extents lo, hi (N, 3))."""
    return _box_surface(table.arrays, part.astype(np.int64), axis.astype(np.int64),
                        sign.astype(np.float64), q, lo, hi)


@numba.njit(cache=True)
def _box_surface(materials, part, axis, sign, q, lo, hi):
    n = len(q)
    albedo, glass, refl = np.empty((n, 3)), np.zeros(n, dtype=np.bool_), np.empty(n)
    for i in range(n):
        rgb, glass[i], refl[i] = box_point(
            material_row(materials, part[i]), axis[i], sign[i], q[i, 0], q[i, 1], q[i, 2],
            (lo[i, 0], lo[i, 1], lo[i, 2]), (hi[i, 0], hi[i, 1], hi[i, 2]))
        for j in range(3):
            albedo[i, j] = rgb[j]
    return albedo, glass, refl


@numba.njit(cache=True)
def material_row(materials, k):
    """Row k of MaterialTable.arrays as scalars, for box_point: (pattern, colour, colour2,
    tex_amp, tex_scale, tex_offset, reflectance, window_period), colours and offset tuples."""
    pattern, colour, colour2, tex_amp, tex_scale, tex_offset, reflectance, period = materials
    return (pattern[k], (colour[k, 0], colour[k, 1], colour[k, 2]),
            (colour2[k, 0], colour2[k, 1], colour2[k, 2]), tex_amp[k], tex_scale[k],
            (tex_offset[k, 0], tex_offset[k, 1]), reflectance[k], period[k])


# box_point, _paint and _body take scalars and tuples only: inlined into a loop (a call per
# point costs more than their work), an array argument would cost a reference count
# increment and decrement per point
@numba.njit(cache=True, inline="always")
def box_point(row, a, sign, x, y, z, lo, hi):
    """box_surface at one point (x, y, z) of a part (material_row; extents lo, hi as tuples)
    on a face of axis a: ((r, g, b) albedo, glass, reflectance)."""
    pattern, base, second, tex_amp, tex_scale, tex_offset, reflectance, period = row
    # face coordinates: (u, v) normalised, (mu, mv) metres; v runs top -> bottom
    u = _unit(z, lo[2], hi[2]) if a == 0 else _unit(x, lo[0], hi[0])
    v = _unit(z, lo[2], hi[2]) if a == 1 else _unit(y, lo[1], hi[1])
    mu = z if a == 0 else x
    mv = z if a == 1 else y
    tex_u = mu / tex_scale + tex_offset[0]
    tex_v = mv / tex_scale + tex_offset[1]
    grain = texel(NOISE_FINE, tex_u, tex_v)
    rgb = _scaled(base, np.float64(np.float32(1.0) + tex_amp * grain))
    rgb, glass, r = _paint(pattern, rgb, reflectance, base, second, tex_amp, tex_offset[0],
                           tex_offset[1], period, grain, tex_u, tex_v, u, v, mu, y, lo[0],
                           hi[0], a, sign)
    if glass:
        rgb = _scaled(second, np.float64(np.float32(1.0) + np.float32(0.3) * grain))
        r = 0.05
    return (clip_scalar(rgb[0], 0.0, 1.0), clip_scalar(rgb[1], 0.0, 1.0),
            clip_scalar(rgb[2], 0.0, 1.0)), glass, r


@numba.njit(cache=True)
def _unit(x, lo, hi):
    """A coordinate in a box's extent lo..hi, 0 at lo, 1 at hi."""
    extent = hi - lo
    return clip_scalar((x - lo) / (extent if extent >= 1e-9 else 1e-9), 0.0, 1.0)


@numba.njit(cache=True, inline="always")
def _paint(pattern, rgb, r, colour, colour2, tex_amp, offset_u, offset_v, window_period,
           grain, tex_u, tex_v, u, v, mu, y, lo_x, hi_x, axis, sign):
    """A point's albedo, glass flag and reflectance under its face layout."""
    front, back = axis == 0 and sign > 0, axis == 0 and sign < 0
    top, side = axis == 1 and sign < 0, axis == 2
    glass = False
    if pattern == _BODY:
        rgb, r = _body(rgb, r, u, v, mu, lo_x, hi_x, front, back, side)
    elif pattern == _CABIN:
        glass = (axis == 0 and _between(u, 0.06, 0.94) and v > 0.1) or (
            side and _between(u, 0.06, 0.94) and v > 0.14 and abs(u - 0.5) > 0.03)
    elif pattern == _TRUCK_CAB:
        glass = (front and _between(v, 0.05, 0.42) and _between(u, 0.05, 0.95)) or (
            side and _between(v, 0.05, 0.4) and _between(u, 0.5, 0.92))
        if front and _between(v, 0.55, 0.85) and _between(u, 0.2, 0.8):
            rgb = _rgb(DARK)
        if front and _between(v, 0.8, 0.9) and (u < 0.15 or u > 0.85):
            rgb, r = _rgb(HEADLIGHT), 0.6
    elif pattern == _BUS:
        mullion = _mod(mu + offset_u, 1.5) < 0.1
        glass = (side and _between(v, 0.1, 0.48) and not mullion) or (
            front and _between(v, 0.05, 0.6) and _between(u, 0.04, 0.96)) or (
            back and _between(v, 0.1, 0.35) and _between(u, 0.1, 0.9))
        if (front or back) and _between(v, 0.8, 0.9) and (u < 0.15 or u > 0.85):
            rgb, r = _rgb(HEADLIGHT), 0.6
        if side and v > 0.9:
            rgb = _rgb(DARK)
    elif pattern == _RAIL:
        door = _between(_mod(mu + offset_u, 7.0), 3.0, 4.3)
        mullion = _mod(mu + offset_u, 2.0) < 0.15
        glass = (side and _between(v, 0.18, 0.55) and (not mullion or door)) or (
            axis == 0 and _between(v, 0.08, 0.5) and _between(u, 0.08, 0.92))
        if side and door and v > 0.55:
            rgb = _scaled(rgb, 0.6)
        if side and _between(v, 0.62, 0.67):
            rgb = _rgb(DARK)
    elif pattern == _TYRE:
        radius = np.hypot(u - 0.5, v - 0.5)
        if side and radius < 0.28:
            rgb, r = colour2, 0.3
        if side and radius > 0.5:
            rgb = _scaled(rgb, 0.35)
    elif pattern == _SLEEVE and v > 0.45:
        rgb = colour2
    elif pattern == _TROUSERS or pattern == _SKIRT:
        if pattern == _SKIRT and _between(v, 0.45, 0.93):
            rgb = colour2
        if v > 0.93:
            rgb = _rgb(DARK_13)
    elif pattern == _HEAD and (top or v < 0.3 or (back and v < 0.75)):
        rgb = colour2
    elif pattern == _FACADE:
        height = -y
        glass = (not top) and _between(_mod(height, 3.0), 0.9, 2.3) and (
            _mod(mu + offset_v, window_period) < 0.5 * window_period) and height > 0.5
        if top:
            rgb = _rgb(DARK_25)
    elif pattern == _FOLIAGE:
        coarse = texel(NOISE_COARSE, tex_u * 0.5, tex_v * 0.5)
        rgb = _scaled(colour, np.float64(clip_scalar(
            np.float32(1.0) + tex_amp * (np.float32(0.7) * grain + np.float32(0.9) * coarse),
            np.float32(0.15), np.float32(3.0))))
        if coarse < np.float32(-1.2):
            rgb = _scaled(rgb, 0.35)
    return rgb, glass, r


@numba.njit(cache=True, inline="always")
def _body(rgb, r, u, v, mu, lo_x, hi_x, front, back, side):
    """A car body: lights, number plates, grilles, bumpers, sills, door seams."""
    lights = _between(v, 0.1, 0.45) and (u < 0.2 or u > 0.8)
    plate = _between(v, 0.5, 0.78) and _between(u, 0.37, 0.63)
    ends = front or back
    if front and _between(v, 0.5, 0.82) and _between(u, 0.22, 0.78) and not plate:
        rgb = _rgb(DARK)
    if front and lights:
        rgb, r = _rgb(HEADLIGHT), 0.6
    if back and lights:
        rgb, r = _rgb(TAILLIGHT), 0.6
    if ends and plate:
        rgb, r = _rgb(WHITE), 0.9
    if ends and v > 0.86:
        rgb = _rgb(DARK_2)
    # bumpers: a dark plastic band across the ends and along the sills
    if ends and _between(v, 0.6, 0.7) and not plate:
        rgb = _rgb(DARK_16)
    if side and (_between(mu - lo_x, 0.0, 0.06) or _between(hi_x - mu, 0.0, 0.06)) and v > 0.4:
        rgb = _rgb(DARK_16)
    if side and v > 0.85:
        rgb = _scaled(rgb, 0.55)
    if side and (abs(mu) < 0.012 or abs(mu - 0.22 * (hi_x - lo_x)) < 0.012):
        rgb = _scaled(rgb, 0.4)
    return rgb, r


# ---------------------------------------------------------------------------------------------
# The ground: lanes, markings, parking strips, tram tracks, kerbs, sidewalks, verges

MARKING = srgb_to_linear((215, 215, 210))
KERB = srgb_to_linear((165, 165, 160))
RAIL = srgb_to_linear((150, 150, 155))
SLEEPER = srgb_to_linear((85, 80, 75))
GRAVEL = srgb_to_linear((110, 100, 90))
#: lateral half-gauge of a standard-gauge track (1.435 m)
HALF_GAUGE = 0.7175


@numba.njit(cache=True)
def _line(dist, half_width, footprint):
    """Coverage of a pixel by a painted line: antialiased over the pixel's ground footprint,
    so thin far-away lines fade rather than flicker."""
    return clip_scalar((half_width - abs(dist)) / footprint + 0.5, 0.0, 1.0)


def ground_tables(road) -> tuple:
    """The road's cross-section and markings as arrays, for ground_surface's loop."""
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
    edges = np.array([z[0] for z in zones[:-1]], dtype=np.float64)
    colour, refl0, amp, amp_coarse = (np.array([z[i] for z in zones], dtype=np.float64)
                                      for i in range(1, 5))
    # the zones of asphalt, of the two sidewalks and of the track bed (-1: none)
    zone_codes = np.array([len(zones) - 4, 1, len(zones) - 2, 3 if road.track_width else -1])
    # painted lines: solid edges, dashed lane dividers, a centre line: (position, dashed)
    lw, half = road.lane_width, road.line_width / 2
    lines = [(road.right_edge - half, False), (road.left_edge + half, False)]
    lines += [(k * lw, True) for k in range(1, road.lanes_same)]
    lines += [(-k * lw, True) for k in range(1, road.lanes_oncoming)]
    if road.lanes_oncoming:
        lines.append((0.0, not road.centre_solid))
    return (float(road.tex_offset[0]), float(road.tex_offset[1]), edges, colour, refl0, amp,
            amp_coarse, zone_codes, np.array(road.track_centres, dtype=np.float64), float(lw),
            np.array([x[0] for x in lines], dtype=np.float64),
            np.array([x[1] for x in lines], dtype=np.bool_), float(half), float(road.dash),
            float(road.dash + road.gap), float(road.dash_phase))


def ground_surface(road, r: np.ndarray, s: np.ndarray, footprint: np.ndarray):
    """Albedo (N, 3) and LIDAR reflectance (N,) of ground points at road coordinates (r, s);
    `footprint` is the pixel's size on the ground in metres (the LIDAR passes a few cm)."""
    return _ground_surface(ground_tables(road), np.asarray(r, dtype=np.float64),
                           np.asarray(s, dtype=np.float64),
                           np.asarray(footprint, dtype=np.float64))


@numba.njit(cache=True)
def _ground_surface(tables, r, s, footprint):
    """ground_surface of every point, the arrays of `tables` bound once outside the loop."""
    (off_u, off_v, edges, colour, refl0, amp, amp_coarse, zone_codes, track_centres, lw,
     line_pos, line_dashed, half, dash, period, dash_phase) = tables
    asphalt, walk_l, walk_r, bed = zone_codes[0], zone_codes[1], zone_codes[2], zone_codes[3]
    n = len(r)
    albedo, refl = np.empty((n, 3)), np.empty(n)
    for i in range(n):
        ri, si, fi = r[i], s[i], footprint[i]
        tex_u, tex_v = ri / 0.04 + off_u, si / 0.04 + off_v
        grain = texel(NOISE_FINE, tex_u, tex_v)
        coarse = texel(NOISE_COARSE, tex_u * 0.05, tex_v * 0.05)
        z = 0  # np.searchsorted(edges, r): the edges left of r
        while z < len(edges) and edges[z] < ri:
            z += 1
        rgb = _scaled((colour[z, 0], colour[z, 1], colour[z, 2]),
                      1.0 + amp[z] * grain + amp_coarse[z] * coarse)
        rf = refl0[z] + np.float32(0.05) * grain
        # tyres polish two bands in every lane; paving stones have joints
        if z == asphalt:
            in_lane = _mod(ri, lw) / lw
            if _between(in_lane, 0.2, 0.32) or _between(in_lane, 0.68, 0.8):
                rgb = _scaled(rgb, 0.92)
        if (z == walk_l or z == walk_r) and (_mod(ri, 0.3) < 0.015 or _mod(si, 0.3) < 0.015):
            rgb = _scaled(rgb, 0.75)
        if z == bed:
            for c in range(len(track_centres)):
                rgb = _track(rgb, ri, si, fi, track_centres[c])
        if z == asphalt:
            cover = 0.0
            for j in range(len(line_pos)):
                if abs(ri - line_pos[j]) < half + fi:
                    paint = _line(ri - line_pos[j], half, fi)
                    if line_dashed[j]:
                        paint *= _line(_mod(si + dash_phase, period) - dash / 2, dash / 2,
                                       fi * 3.0 if fi * 3.0 >= 0.01 else 0.01)
                    cover = cover if cover >= paint else paint
            cover *= clip_scalar(np.float32(0.85) + np.float32(0.3) * grain, np.float32(0.0),
                                 np.float32(1.0))
            rgb = _blend(rgb, MARKING, cover)
            rf = rf * (1 - cover) + 0.65 * cover
        albedo[i, 0] = clip_scalar(rgb[0], 0.0, 1.0)
        albedo[i, 1] = clip_scalar(rgb[1], 0.0, 1.0)
        albedo[i, 2] = clip_scalar(rgb[2], 0.0, 1.0)
        refl[i] = clip_scalar(rf, 0.0, 0.99)
    return albedo, refl


@numba.njit(cache=True)
def _track(rgb, r, s, footprint, centre):
    """A tram track's sleepers and rails over the track bed."""
    if abs(r - centre) < 1.3 and _mod(s, 0.65) < 0.25:
        rgb = _rgb(SLEEPER)
    for rail in (centre - HALF_GAUGE, centre + HALF_GAUGE):
        rgb = _blend(rgb, RAIL, _line(r - rail, 0.035, footprint))
    return rgb


@numba.njit(cache=True)
def _blend(rgb, paint, cover):
    """rgb · (1 - cover) + paint · cover."""
    return (rgb[0] * (1 - cover) + paint[0] * cover, rgb[1] * (1 - cover) + paint[1] * cover,
            rgb[2] * (1 - cover) + paint[2] * cover)
