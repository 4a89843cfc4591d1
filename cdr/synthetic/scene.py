"""One random driving scene: the camera rig, the road, the light, the agents and the roadside.

Coordinates are KITTI's rectified reference camera (camera 0, x right, y down, z forward);
labels are written in them. The ground is the plane n·X = h (h the camera height, n the
ground's downward normal, tilted by the frame's pitch and roll). The rig and the light are
drawn in rig.py, the road and the roadside in road.py; here the agents are placed on the
road's zones (lanes, parking strips, sidewalks, crossings, tracks)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from cdr.synthetic.geometry import box_corners, label_box_extents
from cdr.synthetic.rig import (
    Light,
    Rig,
    choose,
    clip,
    cumulative,
    sample_light,
    sample_rig,
    uniform,
)
from cdr.synthetic.road import Road, pose, roadside, sample_road
from cdr.synthetic.shapes import Material, Part, agent_parts
from cdr.synthetic.surface import MaterialTable

ROLE_CODES = {"vehicle": 0, "rider": 1, "background": 2}


@dataclass
class SceneObject:
    """A road agent with a KITTI label (dimensions, bottom-centre location, rotation_y as
    written: rounded to the label file's two decimals, and rendered exactly so)."""
    type: str
    h: float
    w: float
    length: float
    loc: np.ndarray
    ry: float
    parts: list[int] = field(default_factory=list)

    def corners(self) -> np.ndarray:
        lo, hi = label_box_extents(self.h, self.w, self.length)
        return box_corners(lo, hi, self.ry, self.loc)


@dataclass
class Scene:
    rig: Rig
    road: Road
    light: Light
    objects: list[SceneObject]
    #: every box of the frame: obj index (-1: roadside), role code, pose, extents
    part_obj: np.ndarray
    part_role: np.ndarray
    part_loc: np.ndarray
    part_ry: np.ndarray
    part_lo: np.ndarray
    part_hi: np.ndarray
    materials: list[Material]

    @cached_property
    def material_table(self) -> MaterialTable:
        return MaterialTable.of(self.materials)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _dims(rng: np.random.Generator, row, rho: float) -> tuple[float, float, float]:
    """h, w, l: class-specific normals sharing a size factor (big cars are big all over)."""
    common = rng.normal()
    out = []
    for spec in (row.h, row.w, row.l):
        z = rho * common + math.sqrt(1.0 - rho * rho) * rng.normal()
        out.append(float(clip(spec.mean + spec.sd * z, spec.min, spec.max)))
    return tuple(out)


def _along(rng: np.random.Generator, s_range, power: float) -> float:
    """Distance along the road: lo + (hi - lo) · u^power, u uniform (power > 1: more agents
    near the camera, as a street seen from a car has: far ones hide behind near ones)."""
    return s_range[0] + (s_range[1] - s_range[0]) * rng.random() ** power


#: zones of moving traffic, which keeps a headway to the agents ahead and behind
MOVING_ZONES = ("lane", "oncoming")
#: bay angles of angled parking (degrees from the kerb's direction)
ANGLED_BAY_DEG = (45.0, 60.0)


def _parking_heading(layout: str, rng: np.random.Generator) -> float:
    """Heading relative to the traffic on the strip's side: parallel mostly with it, angled
    bays nose first with it, perpendicular bays nose in or out."""
    if layout == "parallel":
        return math.pi if rng.random() < 0.2 else 0.0
    if layout == "angled":
        angle = math.radians(ANGLED_BAY_DEG[rng.integers(len(ANGLED_BAY_DEG))])
        return angle + (math.pi if rng.random() < 0.3 else 0.0)
    return math.pi / 2 + (math.pi if rng.random() < 0.5 else 0.0)


def _zone_position(zone: str, road: Road, rng: np.random.Generator, s_range, power: float
                   ) -> tuple[float, float, float] | None:
    """(r, s, heading relative to the road) for an agent in `zone`, or None if the road has
    no such zone."""
    s = _along(rng, s_range, power)
    lw = road.lane_width
    if zone == "lane":
        lane = rng.integers(road.lanes_same)
        return (lane + 0.5) * lw + rng.normal(0, 0.25), s, 0.0
    if zone == "oncoming":
        if not road.lanes_oncoming:
            return None
        lane = rng.integers(road.lanes_oncoming)
        return -(lane + 0.5) * lw + rng.normal(0, 0.25), s, math.pi
    if zone == "parking":
        sides = [x for x, width in (("left", road.parking_left), ("right", road.parking_right))
                 if width]
        if not sides:
            return None
        side = sides[rng.integers(len(sides))]
        # parked cars mostly face the direction of the traffic on their side
        if side == "right":
            heading = _parking_heading(road.parking_layout_right, rng)
            return (road.right_edge + road.parking_right / 2 + rng.normal(0, 0.15), s, heading)
        heading = _parking_heading(road.parking_layout_left, rng)
        return (road.left_edge - road.parking_left / 2 + rng.normal(0, 0.15), s,
                heading + math.pi)
    if zone == "sidewalk":
        if rng.random() < 0.5:
            r = road.right_kerb + road.kerb_width + rng.uniform(0.3, max(
                0.31, road.sidewalk_right - 0.3))
        else:
            r = road.left_kerb - road.kerb_width - rng.uniform(0.3, max(
                0.31, road.sidewalk_left - 0.3))
        heading = (rng.choice([0.0, math.pi]) + rng.normal(0, 0.3) if rng.random() < 0.6
                   else rng.uniform(-math.pi, math.pi))
        return r, s, heading
    if zone == "crossing":
        r = rng.uniform(road.left_edge, road.right_edge)
        return r, s, rng.choice([-0.5, 0.5]) * math.pi + rng.normal(0, 0.3)
    if zone == "roadside":
        if road.lanes_oncoming and rng.random() < 0.35:
            return road.left_edge + 0.8 + rng.normal(0, 0.2), s, math.pi
        return road.right_edge - 0.8 + rng.normal(0, 0.2), s, 0.0
    if zone == "track":
        centres = road.track_centres
        if not centres:
            return None
        return centres[rng.integers(len(centres))], s, rng.choice([0.0, math.pi])
    raise ValueError(f"unknown zone {zone}")


def _footprint(r: float, s: float, heading: float, w: float, length: float, margin: float,
               headway: float = 0.0):
    """Axis-aligned (r, s) rectangle around a rotated footprint, `headway` longer at both
    ends (the gap moving traffic keeps)."""
    c, si = abs(math.cos(heading)), abs(math.sin(heading))
    half_s = length / 2 * c + w / 2 * si + margin + headway
    half_r = length / 2 * si + w / 2 * c + margin
    return (r - half_r, r + half_r, s - half_s, s + half_s)


def _overlaps(box, boxes) -> bool:
    return any(box[0] < b[1] and b[0] < box[1] and box[2] < b[3] and b[2] < box[3]
               for b in boxes)


def _zone_choice(row) -> tuple[list[str], list[float]]:
    names = list(row.zones)
    return names, cumulative([row.zones[z] for z in names])


def sample_scene(p, rng: np.random.Generator) -> Scene:
    """A complete random scene from the checked parameters `p`."""
    rig = sample_rig(p, rng)
    op = p.objects
    names = list(op.types)
    shares = np.array([op.types[n].share for n in names])
    kinds = [names[i] for i in rng.choice(len(names), size=rng.poisson(op.per_frame),
                                          p=shares / shares.sum())]
    road = sample_road(p, rng, needs_track=any("track" in op.types[k].zones for k in kinds))
    light = sample_light(p, rig, rng)

    parts: list[tuple[int, Part, np.ndarray, float]] = []
    objects: list[SceneObject] = []
    # the ego car: nothing may stand on it
    taken = [(road.r_cam - 1.1, road.r_cam + 1.1, -4.0, 2.2)]
    # each type's zones and their weights' distribution (rng.choice's)
    zones = {kind: _zone_choice(op.types[kind]) for kind in set(kinds)}
    for kind in kinds:
        row = op.types[kind]
        zone_names, zone_cdf = zones[kind]
        for _ in range(op.placement_tries):
            zone = zone_names[choose(rng, zone_cdf)]
            where = _zone_position(zone, road, rng, row.distance_m, op.distance_power)
            if where is None:
                continue
            r, s, heading = where
            heading += rng.normal(0.0, math.radians(op.heading_sd_deg))
            h, w, length = (round(x, 2) for x in _dims(rng, row, op.size_correlation))
            headway = uniform(rng, op.headway_m) / 2 if zone in MOVING_ZONES else 0.0
            box = _footprint(r, s, heading, w, length, op.footprint_margin_m, headway)
            if _overlaps(box, taken):
                continue
            loc, ry = pose(rig, road, r, s, heading)
            obj = SceneObject(kind, h, w, length, np.round(loc, 2), round(_wrap(ry), 2))
            if obj.corners()[:, 2].min() < op.min_corner_depth_m:
                continue
            taken.append(box)
            index = len(objects)
            for part in agent_parts(kind, h, w, length, rng, row.palette):
                obj.parts.append(len(parts))
                parts.append((index, part, obj.loc, obj.ry))
            objects.append(obj)
            break
    for part, loc, ry in roadside(p, rig, road, rng):
        parts.append((-1, part, loc, ry))
    return Scene(
        rig=rig, road=road, light=light, objects=objects,
        part_obj=np.array([x[0] for x in parts], dtype=np.int64),
        part_role=np.array([ROLE_CODES[x[1].role] for x in parts], dtype=np.int64),
        part_loc=np.array([x[2] for x in parts], dtype=np.float64).reshape(-1, 3),
        part_ry=np.array([x[3] for x in parts], dtype=np.float64),
        part_lo=np.array([x[1].lo for x in parts], dtype=np.float64).reshape(-1, 3),
        part_hi=np.array([x[1].hi for x in parts], dtype=np.float64).reshape(-1, 3),
        materials=[x[1].material for x in parts])


