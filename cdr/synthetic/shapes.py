"""The 3D shapes of road agents and roadside things: unions of upright boxes with materials.

Each agent's parts fill its KITTI label box exactly: some part reaches every face of the
box (wheels the bottom and the sides, the roof the top, bumpers the ends), so the label's 3D
box is the shape's bounding box. Sizes come from the caller (class-specific distributions in
the config); the proportions here are those of ordinary cars, vans, trucks, buses, trams,
people and bicycles. Colours come from palettes that several classes share, so no colour
names a class."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from cdr.synthetic.rig import choose, clip, cumulative


def srgb_to_linear(rgb255) -> np.ndarray:
    c = np.asarray(rgb255, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@functools.cache
def linear_colour(rgb255: tuple) -> np.ndarray:
    """srgb_to_linear of a fixed colour, computed once (read-only)."""
    out = srgb_to_linear(rgb255)
    out.flags.writeable = False
    return out


#: (sRGB colour, weight). Car colours roughly as registered in Germany; people wear clothing
#: colours. White, black, greys and blues are in every palette.
PALETTES: dict[str, list[tuple[tuple[int, int, int], float]]] = {
    "vehicle": [((232, 232, 230), 0.21), ((22, 22, 25), 0.18), ((72, 74, 78), 0.14),
                ((165, 168, 172), 0.15), ((28, 48, 110), 0.08), ((150, 22, 20), 0.07),
                ((30, 70, 45), 0.03), ((185, 165, 130), 0.03), ((210, 170, 30), 0.02),
                ((90, 55, 35), 0.02), ((120, 150, 190), 0.04), ((90, 15, 20), 0.03)],
    "commercial": [((236, 236, 234), 0.40), ((210, 170, 30), 0.07), ((160, 25, 22), 0.11),
                   ((28, 60, 130), 0.12), ((165, 168, 172), 0.10), ((30, 90, 50), 0.06),
                   ((220, 110, 20), 0.06), ((25, 25, 28), 0.08)],
    "rail": [((236, 236, 234), 0.30), ((170, 25, 25), 0.20), ((220, 180, 30), 0.15),
             ((30, 70, 140), 0.15), ((120, 122, 126), 0.10), ((40, 110, 60), 0.10)],
    "clothing": [((20, 20, 24), 0.25), ((70, 70, 75), 0.15), ((25, 35, 70), 0.12),
                 ((60, 80, 120), 0.10), ((225, 225, 220), 0.08), ((150, 30, 30), 0.06),
                 ((170, 150, 115), 0.08), ((50, 80, 45), 0.05), ((85, 55, 35), 0.06),
                 ((200, 170, 40), 0.03), ((200, 120, 150), 0.02)],
}
SKIN = [(224, 180, 150), (200, 150, 115), (160, 110, 80), (110, 75, 55)]
HAIR = [(30, 22, 18), (70, 45, 25), (150, 110, 60), (120, 120, 118)]
BUILDING = [(225, 218, 200), (240, 238, 232), (200, 180, 150), (215, 170, 140),
            (180, 180, 178), (150, 80, 60), (230, 200, 160)]
FOLIAGE = [(40, 75, 25), (60, 100, 30), (30, 60, 22), (85, 105, 40)]
GLASS = (18, 22, 28)
SIGN = [(235, 235, 230), (190, 25, 25), (25, 70, 160), (235, 190, 20)]


@dataclass(frozen=True)
class Material:
    """What a surface looks like (to the camera) and returns (to the LIDAR).

    `pattern` selects the face layout in `cdr.synthetic.surface`; `colour2` is its second
    colour (glass, windows, hair, rim)."""
    pattern: str
    colour: tuple
    colour2: tuple = tuple(linear_colour(GLASS))
    #: texture contrast and scale (metres per texel)
    tex_amp: float = 0.04
    tex_scale: float = 0.05
    #: LIDAR reflectance of the main colour (0..1)
    reflectance: float = 0.3
    #: offset into the shared noise texture, so surfaces do not repeat each other
    tex_offset: tuple = (0.0, 0.0)


@dataclass(frozen=True)
class Part:
    """An upright box in its object's coordinates (x front, y down, z side)."""
    lo: tuple
    hi: tuple
    material: Material
    #: "vehicle" (what a detector boxes as car, bicycle ...), "rider" or "background"
    role: str = "vehicle"


#: each palette's colours and their weights' distribution (rng.choice's)
_PALETTE_CHOICE = {name: ([c for c, _ in entries], cumulative([w for _, w in entries]))
                   for name, entries in PALETTES.items()}


def pick_colour(rng: np.random.Generator, palette: str, jitter: float = 0.08) -> np.ndarray:
    colours, cdf = _PALETTE_CHOICE[palette]
    base = linear_colour(colours[choose(rng, cdf)])
    return np.clip(base * np.exp(rng.normal(0.0, jitter, 3)), 0.0, 1.0)


def _pick(rng, table) -> np.ndarray:
    return np.clip(linear_colour(table[rng.integers(len(table))]) * np.exp(
        rng.normal(0.0, 0.06, 3)), 0.0, 1.0)


def _offset(rng) -> tuple:
    # the two draws of rng.uniform(0.0, 1000.0, 2), as its array's numpy floats
    return np.float64(rng.uniform(0.0, 1000.0)), np.float64(rng.uniform(0.0, 1000.0))


def _paint_reflectance(colour: np.ndarray) -> float:
    """Car paint returns the laser about as bright as it looks (dark cars return little)."""
    return float(0.05 + 0.35 * colour.mean() ** 0.5)


def _wheels(xs, radius, w, thickness, tyre) -> list[Part]:
    parts = []
    for x in xs:
        for z0, z1 in ((w / 2 - thickness, w / 2), (-w / 2, -w / 2 + thickness)):
            parts.append(Part((x - radius, -2 * radius, z0), (x + radius, 0.0, z1), tyre))
    return parts


def _tyre(rng) -> Material:
    return Material("tyre", tuple(linear_colour((28, 28, 30))),
                    colour2=tuple(linear_colour((150, 150, 155))), tex_amp=0.02,
                    reflectance=0.08, tex_offset=_offset(rng))


def vehicle_parts(kind: str, h: float, w: float, length: float, rng: np.random.Generator,
                  palette: str) -> list[Part]:
    """Parts of Car, Van, Truck, Bus, Tram and Train."""
    paint = pick_colour(rng, palette)
    body = Material("body", tuple(paint), tex_amp=0.02, tex_scale=0.1,
                    reflectance=_paint_reflectance(paint), tex_offset=_offset(rng))
    dark = Material("plain", tuple(linear_colour((35, 35, 38))), tex_amp=0.03,
                    reflectance=0.1, tex_offset=_offset(rng))
    tyre = _tyre(rng)
    inset = 0.02  # the body sits just inside the wheels' outer faces
    if kind in ("Car", "Van"):
        r = float(clip(0.21 * min(h, 1.6), 0.26, 0.4))
        parts = _wheels((0.33 * length, -0.33 * length), r, w, 0.22, tyre)
        if kind == "Car":
            belt, sill, cab = 0.6 * h, 0.17 * h, (-0.36 * length, 0.2 * length, 0.43 * w)
        else:
            belt, sill, cab = 0.45 * h, 0.13 * h, (-0.5 * length, 0.32 * length, 0.48 * w)
        cabin = Material("cabin", tuple(paint), tex_amp=0.02, tex_scale=0.1,
                         reflectance=_paint_reflectance(paint), tex_offset=_offset(rng))
        # the glasshouse in two steps, the upper one shorter and narrower: a sloped windscreen
        # and rear window, and a roof narrower than the shoulders
        shoulder = belt + 0.55 * (h - belt)
        run = cab[1] - cab[0]
        parts += [Part((-length / 2, -belt, -w / 2 + inset), (length / 2, -sill, w / 2 - inset), body),
                  Part((cab[0], -shoulder, -cab[2]), (cab[1], -belt, cab[2]), cabin),
                  Part((cab[0] + 0.12 * run, -h, -cab[2] + 0.07 * w),
                       (cab[1] - 0.2 * run, -shoulder, cab[2] - 0.07 * w), cabin)]
        return parts
    if kind == "Truck":
        r = 0.5
        xs = (length / 2 - 1.3, -length / 2 + 1.6, -length / 2 + 2.9) if length >= 7.5 else (length / 2 - 1.3, -length / 2 + 1.4)
        cab_len = min(2.3, 0.35 * length)
        cab_colour = pick_colour(rng, palette)
        cab = Material("truck_cab", tuple(cab_colour), tex_amp=0.02, tex_scale=0.1,
                       reflectance=_paint_reflectance(cab_colour), tex_offset=_offset(rng))
        cargo_bottom = min(1.15, 0.4 * h)
        return _wheels(xs, r, w, 0.3, tyre) + [
            Part((length / 2 - cab_len, -0.88 * h, -w / 2 + inset), (length / 2, -0.35, w / 2 - inset), cab),
            Part((-length / 2, -h, -w / 2), (length / 2 - cab_len - 0.15, -cargo_bottom, w / 2), body),
            Part((-length / 2 + 0.4, -cargo_bottom, -0.4 * w), (length / 2 - 0.3, -0.45, 0.4 * w), dark)]
    if kind == "Bus":
        r = 0.5
        bus = Material("bus", tuple(paint), tex_amp=0.02, tex_scale=0.1,
                       reflectance=_paint_reflectance(paint), tex_offset=_offset(rng))
        return _wheels((length / 2 - 2.6, -length / 2 + 3.1), r, w, 0.3, tyre) + [
            Part((-length / 2, -h, -w / 2 + inset), (length / 2, -0.3, w / 2 - inset), bus)]
    if kind in ("Tram", "Train"):
        rail = Material("rail", tuple(paint), tex_amp=0.02, tex_scale=0.1,
                        reflectance=_paint_reflectance(paint), tex_offset=_offset(rng))
        floor = 0.45 if kind == "Tram" else 1.0
        bogie = min(2.6, 0.15 * length)
        return [Part((-length / 2, -h, -w / 2), (length / 2, -floor, w / 2), rail),
                Part((length / 2 - 1.0 - bogie, -floor, -0.4 * w), (length / 2 - 1.0, 0.0, 0.4 * w), dark),
                Part((-length / 2 + 1.0, -floor, -0.4 * w), (-length / 2 + 1.0 + bogie, 0.0, 0.4 * w), dark)]
    raise ValueError(f"not a vehicle type: {kind}")


def _person(h: float, w: float, length: float, rng, stride: float, seated: bool,
            reach: float = 0.0) -> list[Part]:
    """A person standing (walking, legs `stride` apart along x) or seated on a bike (arms
    reaching `reach` forward). Parts reach the box's top (head), sides (arms) and, standing,
    its ends (feet) and bottom."""
    jacket, trousers = pick_colour(rng, "clothing"), pick_colour(rng, "clothing")
    skin = _pick(rng, SKIN)
    # clothing: a jacket or shirt (short sleeves show the forearms), trousers or a skirt (the
    # legs show below it), dark shoes; sometimes a bag or backpack
    top = Material("cloth", tuple(jacket), tex_amp=0.12, tex_scale=0.03,
                   reflectance=0.2 + 0.3 * float(jacket.mean()), tex_offset=_offset(rng))
    sleeves = Material("sleeve" if rng.random() < 0.3 else "cloth", tuple(jacket),
                       colour2=tuple(skin), tex_amp=0.12, tex_scale=0.03,
                       reflectance=0.2 + 0.3 * float(jacket.mean()), tex_offset=_offset(rng))
    legs = Material("skirt" if rng.random() < 0.15 else "trousers", tuple(trousers),
                    colour2=tuple(skin), tex_amp=0.12, tex_scale=0.03,
                    reflectance=0.2 + 0.3 * float(trousers.mean()), tex_offset=_offset(rng))
    head = Material("head", tuple(skin), colour2=tuple(_pick(rng, HAIR)),
                    tex_amp=0.03, reflectance=0.35, tex_offset=_offset(rng))
    bag = rng.random() < 0.3
    role = "rider" if seated else "vehicle"
    arm = min(0.09, w / 4)
    shoulders = min(0.2, w / 2 - arm)
    parts = [Part((-0.1, -h, -0.085), (0.1, -0.87 * h, 0.085), head, role),
             Part((-0.04, -0.87 * h, -0.05), (0.06, -0.8 * h, 0.05), head, role)]
    if bag:
        carry = Material("plain", tuple(pick_colour(rng, "clothing") * 0.7), tex_amp=0.08,
                         reflectance=0.2, tex_offset=_offset(rng))
        back = -0.32 if seated else -0.13
        parts.append(Part((max(back - 0.14, -length / 2), -0.8 * h, -0.7 * shoulders),
                          (back, -0.55 * h, 0.7 * shoulders), carry, role))
    if seated:
        parts += [Part((-0.32, -0.8 * h, -shoulders), (0.02, -0.5 * h, shoulders), top, role),
                  Part((-0.05, -0.8 * h, w / 2 - arm), (reach, -0.66 * h, w / 2), sleeves, role),
                  Part((-0.05, -0.8 * h, -w / 2), (reach, -0.66 * h, -w / 2 + arm), sleeves, role),
                  Part((-0.2, -0.52 * h, 0.05), (0.15, -0.2, 0.17), legs, role),
                  Part((-0.2, -0.52 * h, -0.17), (0.15, -0.2, -0.05), legs, role)]
        return parts
    leg = 0.14
    swing = min(0.12, length / 4)
    parts += [Part((-0.13, -0.81 * h, -shoulders), (0.13, -0.47 * h, shoulders), top, role),
              Part((-swing - 0.05, -0.8 * h, w / 2 - arm), (-swing + 0.05, -0.44 * h, w / 2),
                   sleeves, role),
              Part((swing - 0.05, -0.8 * h, -w / 2), (swing + 0.05, -0.44 * h, -w / 2 + arm),
                   sleeves, role),
              Part((stride / 2 - leg / 2, -0.48 * h, 0.02), (length / 2, 0.0, 0.16), legs, role),
              Part((-length / 2, -0.48 * h, -0.16), (-stride / 2 + leg / 2, 0.0, -0.02), legs, role)]
    return parts


def agent_parts(kind: str, h: float, w: float, length: float, rng: np.random.Generator,
                palette: str) -> list[Part]:
    """All parts of an object of KITTI type `kind` with label dimensions h, w, l."""
    if kind in ("Pedestrian", "Person_sitting"):
        return _person(h, w, length, rng, stride=max(length - 0.14, 0.14), seated=False)
    if kind in ("Cyclist", "Motorcycle"):
        moto = kind == "Motorcycle"
        frame_colour = pick_colour(rng, "vehicle" if moto else palette)
        frame = Material("body" if moto else "plain", tuple(frame_colour), tex_amp=0.02,
                         reflectance=_paint_reflectance(frame_colour), tex_offset=_offset(rng))
        tyre = _tyre(rng)
        r = 0.32 if moto else 0.34
        half = 0.08 if moto else 0.02
        wheels = [Part((x - r, -2 * r, -half), (x + r, 0.0, half), tyre)
                  for x in (length / 2 - r, -length / 2 + r)]
        if moto:
            bike = [Part((-0.55, -0.95, -0.2), (0.5, -0.3, 0.2), frame),
                    Part((0.35, -1.15, -w / 2), (0.6, -0.85, w / 2), frame)]
        else:
            bike = [Part((-0.35, -0.82, -0.03), (0.32, -0.35, 0.03), frame),
                    Part((0.3, -1.02, -0.27), (0.4, -0.82, 0.27), frame)]
        rider = _person(h, w, length, rng, stride=0.0, seated=True, reach=0.5 if moto else 0.38)
        return wheels + bike + rider
    return vehicle_parts(kind, h, w, length, rng, palette)


# ---------------------------------------------------------------------------------------------
# Roadside: buildings, trees, hedges, walls, poles (local x along the road, z across it)


def roadside_parts(kind: str, length: float, depth: float, height: float,
                   rng: np.random.Generator, tree_spacing: float = 6.0) -> list[Part]:
    """Parts of a roadside block whose road-facing side is at z = 0 (the block lies at
    z in [0, depth] toward the outside; callers mirror it for the other side)."""
    if kind == "building":
        wall = _pick(rng, BUILDING)
        facade = Material("facade", tuple(wall), tex_amp=0.05, tex_scale=0.08,
                          reflectance=0.25 + 0.25 * float(wall.mean()), tex_offset=_offset(rng))
        return [Part((-length / 2, -height, 0.0), (length / 2, 0.0, depth), facade, "background")]
    if kind in ("trees", "hedge"):
        leaves = Material("foliage", tuple(_pick(rng, FOLIAGE)), tex_amp=0.45, tex_scale=0.12,
                          reflectance=0.45, tex_offset=_offset(rng))
        if kind == "hedge":
            return [Part((-length / 2, -height, 0.0), (length / 2, 0.0, depth), leaves,
                         "background")]
        bark = Material("plain", tuple(linear_colour((70, 55, 40))), tex_amp=0.1,
                        reflectance=0.3, tex_offset=_offset(rng))
        parts = []
        n = max(1, int(length // tree_spacing))
        for i in range(n):
            x = -length / 2 + (i + 0.5) * length / n + rng.uniform(-1, 1)
            top = height * rng.uniform(0.75, 1.0)
            crown = rng.uniform(0.45, 0.95) * tree_spacing
            zc = depth / 2
            parts += [Part((x - 0.18, -0.45 * top, zc - 0.18), (x + 0.18, 0.0, zc + 0.18), bark,
                           "background"),
                      Part((x - crown / 2, -0.8 * top, zc - crown / 2),
                           (x + crown / 2, -0.4 * top, zc + crown / 2), leaves, "background"),
                      Part((x - crown / 3, -top, zc - crown / 3),
                           (x + crown / 3, -0.78 * top, zc + crown / 3), leaves, "background")]
        return parts
    if kind == "wall":
        stone = _pick(rng, BUILDING) * 0.8
        return [Part((-length / 2, -height, 0.0), (length / 2, 0.0, min(depth, 0.4)),
                     Material("plain", tuple(stone), tex_amp=0.12, tex_scale=0.05,
                              reflectance=0.35, tex_offset=_offset(rng)), "background")]
    if kind == "pole":
        metal = Material("plain", tuple(linear_colour((110, 112, 115))), tex_amp=0.05,
                         reflectance=0.4, tex_offset=_offset(rng))
        return [Part((-0.09, -height, -0.09), (0.09, 0.0, 0.09), metal, "background"),
                Part((-0.12, -height - 0.15, -1.6), (0.12, -height, 0.09), metal, "background")]
    if kind == "sign":
        # a traffic sign: a thin post and a plate facing the traffic (height: the plate's top)
        metal = Material("plain", tuple(linear_colour((130, 132, 135))), tex_amp=0.05,
                         reflectance=0.4, tex_offset=_offset(rng))
        plate = Material("plain", tuple(_pick(rng, SIGN)), tex_amp=0.05, reflectance=0.8,
                         tex_offset=_offset(rng))
        size = rng.uniform(0.5, 0.75)
        return [Part((-0.03, -height + size, -0.03), (0.03, 0.0, 0.03), metal, "background"),
                Part((0.03, -height, -size / 2), (0.06, -height + size, size / 2), plate,
                     "background")]
    raise ValueError(f"not a roadside kind: {kind}")
