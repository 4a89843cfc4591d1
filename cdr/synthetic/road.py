"""The road of one frame: its cross-section and look (lanes, parking strips, tram tracks,
kerbs, sidewalks), where things stand on it, and the roadside along both sides (buildings,
trees, hedges, walls, street lights, signs, a far backdrop).

Positions along the road are (r, s): r across the road from its centre line (positive to
the right), s along it; the road bends with constant curvature c, its centre line at
a = -r_cam + c·s²/2 in ground coordinates (a right, b forward) where the camera stands at
a = 0."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cdr.synthetic.rig import Rig, choose, clip, cumulative, uniform
from cdr.synthetic.shapes import linear_colour, roadside_parts, srgb_to_linear


@dataclass(frozen=True)
class Road:
    """Cross-section and look of the road. Lateral positions r in metres from the centre
    line (between oncoming and same-direction lanes), positive to the right."""
    lane_width: float
    lanes_same: int
    lanes_oncoming: int
    r_cam: float
    curvature: float
    parking_left: float
    parking_right: float
    #: how cars stand in each parking strip (params.PARKING_LAYOUTS)
    parking_layout_left: str
    parking_layout_right: str
    track_width: float
    sidewalk_left: float
    sidewalk_right: float
    kerb_width: float
    dash: float
    gap: float
    dash_phase: float
    line_width: float
    centre_solid: bool
    asphalt: np.ndarray
    sidewalk: np.ndarray
    verge: np.ndarray
    tex_offset: tuple

    @property
    def right_edge(self) -> float:
        return self.lanes_same * self.lane_width

    @property
    def left_edge(self) -> float:
        return -self.lanes_oncoming * self.lane_width

    @property
    def right_kerb(self) -> float:
        return self.right_edge + self.parking_right

    @property
    def left_kerb(self) -> float:
        return self.left_edge - self.parking_left - self.track_width

    @property
    def track_centres(self) -> list[float]:
        if not self.track_width:
            return []
        inner = self.left_edge - self.parking_left
        n = int(round(self.track_width / TRACK_SPACING))
        return [inner - TRACK_SPACING * (i + 0.5) for i in range(n)]

    def to_ground(self, r, s):
        """(r, s) road coordinates -> (a, b) ground coordinates."""
        return r - self.r_cam + 0.5 * self.curvature * np.square(s), s

    def to_road(self, a, b):
        return a + self.r_cam - 0.5 * self.curvature * np.square(b), b


#: lateral space of one tram track (gauge 1.435 m plus clearance)
TRACK_SPACING = 3.6


def sample_road(p, rng: np.random.Generator, needs_track: bool) -> Road:
    rp = p.road
    lanes_same = int(rng.integers(rp.lanes_same[0], rp.lanes_same[1] + 1))
    lanes_oncoming = int(rng.integers(rp.lanes_oncoming[0], rp.lanes_oncoming[1] + 1))
    lw = uniform(rng, rp.lane_width_m)
    ego = int(rng.integers(lanes_same))
    track = needs_track or rng.random() < rp.track_probability
    grassy = rng.random() < 0.5
    layouts = list(rp.parking_layouts)
    layout_cdf = cumulative([rp.parking_layouts[k] for k in layouts])
    strips = []
    for _ in ("left", "right"):
        layout = layouts[choose(rng, layout_cdf)]
        # bays for angled or perpendicular parking are a car's length deep
        width = uniform(rng, rp.parking_width_m if layout == "parallel" else rp.bay_depth_m)
        strips.append((width if rng.random() < rp.parking_probability else 0.0, layout))
    asphalt = srgb_to_linear(np.full(3, rng.uniform(70, 125))) * np.exp(rng.normal(0, 0.03, 3))
    return Road(
        lane_width=lw, lanes_same=lanes_same, lanes_oncoming=lanes_oncoming,
        r_cam=(ego + 0.5) * lw + rng.normal(0.0, rp.ego_offset_sd_m),
        curvature=float(clip(rng.normal(0.0, rp.curvature_sd_per_m),
                             -rp.curvature_max_per_m, rp.curvature_max_per_m)),
        parking_left=strips[0][0], parking_right=strips[1][0],
        parking_layout_left=strips[0][1], parking_layout_right=strips[1][1],
        track_width=TRACK_SPACING * int(rng.integers(1, 3)) if track else 0.0,
        sidewalk_left=uniform(rng, rp.sidewalk_width_m),
        sidewalk_right=uniform(rng, rp.sidewalk_width_m),
        kerb_width=rng.uniform(0.15, 0.3), dash=uniform(rng, rp.dash_m), gap=uniform(rng, rp.gap_m),
        dash_phase=rng.uniform(0.0, 30.0), line_width=uniform(rng, rp.line_width_m),
        centre_solid=bool(rng.random() < 0.4), asphalt=asphalt,
        sidewalk=srgb_to_linear(rng.uniform(120, 175) * np.array([1.0, 0.97, 0.92])
                                 * np.exp(rng.normal(0, 0.03, 3))),
        verge=linear_colour((70, 95, 45) if grassy else (125, 115, 100)) * np.exp(
            rng.normal(0, 0.05, 3)),
        tex_offset=tuple(rng.uniform(0, 1000, 2)))


def pose(rig: Rig, road: Road, r: float, s: float, heading: float, absolute: bool = False
          ) -> tuple[np.ndarray, float]:
    """Bottom-centre location and rotation_y of something standing at (r, s) whose front
    points `heading` radians right of the road's direction (or of straight ahead)."""
    a, b = road.to_ground(r, s)
    theta = heading if absolute else math.atan(road.curvature * s) + heading
    # the front's x and z: math.sin(theta) * e1 + math.cos(theta) * e2, entry by entry
    front_x = math.sin(theta) * rig.e1[0] + math.cos(theta) * rig.e2[0]
    front_z = math.sin(theta) * rig.e1[2] + math.cos(theta) * rig.e2[2]
    return rig.ground_point(a, b), math.atan2(-front_z, front_x)


def roadside(p, rig: Rig, road: Road, rng: np.random.Generator):
    """Blocks along both sides (buildings, trees, hedges, walls, gaps), street lights at the
    kerb, and a far backdrop across the view."""
    rs = p.roadside
    kinds = list(rs.kinds)
    kind_cdf = cumulative([rs.kinds[k] for k in kinds])
    out = []
    for side in (-1, 1):
        # the outer edge of the sidewalk; blocks face the road (local z points outwards)
        base = (road.right_kerb + road.kerb_width + road.sidewalk_right if side > 0
                else road.left_kerb - road.kerb_width - road.sidewalk_left)
        heading = math.pi if side > 0 else 0.0
        s = rs.extent_m[0] - rng.uniform(0, 10)
        while s < rs.extent_m[1]:
            kind = kinds[choose(rng, kind_cdf)]
            length = uniform(rng, rs.block_length_m)
            if kind != "open":
                setback = uniform(rng, rs.setback_m)
                height = uniform(rng, {"building": rs.building_height_m,
                                       "trees": rs.tree_height_m, "hedge": rs.hedge_height_m,
                                       "wall": rs.wall_height_m}[kind])
                depth = {"building": rng.uniform(8, 15), "trees": 5.0,
                         "hedge": rng.uniform(0.8, 2.0), "wall": 0.3}[kind]
                loc, ry = pose(rig, road, base + side * setback, s + length / 2, heading)
                out += [(part, loc, ry) for part in roadside_parts(kind, length, depth, height,
                                                                   rng)]
            s += length + rng.uniform(0.0, 4.0)
        kerb = road.right_kerb + 0.45 if side > 0 else road.left_kerb - 0.45
        s = rs.extent_m[0] + rng.uniform(0, rs.pole_spacing_m[1])
        while s < rs.extent_m[1]:
            loc, ry = pose(rig, road, kerb, s, heading)
            out += [(part, loc, ry) for part in roadside_parts("pole", 0, 0, rng.uniform(6, 9),
                                                               rng)]
            s += uniform(rng, rs.pole_spacing_m)
        s = rs.extent_m[0] + rng.uniform(0, rs.sign_spacing_m[1])
        while s < rs.extent_m[1]:
            loc, ry = pose(rig, road, kerb + side * 0.25, s, heading)
            out += [(part, loc, ry) for part in roadside_parts("sign", 0, 0, rng.uniform(2.2, 3.2),
                                                               rng)]
            s += uniform(rng, rs.sign_spacing_m)
    for _ in range(16):
        dist = uniform(rng, rs.backdrop_distance_m)
        a = rng.uniform(-1.2, 1.2) * dist
        kind = "building" if rng.random() < 0.35 else "trees"
        height = rng.uniform(8, 30) if kind == "building" else rng.uniform(10, 25)
        loc, ry = pose(rig, road, *road.to_road(a, dist), math.pi / 2, absolute=True)
        out += [(part, loc, ry) for part in roadside_parts(kind, rng.uniform(30, 120), 10.0,
                                                           height, rng, tree_spacing=15.0)]
    return out
