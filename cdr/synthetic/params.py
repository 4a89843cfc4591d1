"""The generator's parameters: a schema that checks the `data.synthetic` config node.

The values live in the config only (conf/data/synthetic.yaml, documented there); this module
knows their names, kinds and ranges. A missing, unknown or out-of-range key stops with one
line that names it (`data.synthetic.detector.jitter_frac: must be >= 0, got -1`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from omegaconf import OmegaConf

from cdr.classes import KITTI_TYPE_TO_CLASS
from cdr.errors import ConfigError, check_choice

PREFIX = "data.synthetic"
#: the generator's version: bumped whenever the same parameters draw other frames (new
#: shapes, placement or shading), so a regenerated data set gets a new folder and key
GENERATOR_VERSION = 2

#: where objects of a type may stand (scene.py places them)
ZONES = ("lane", "oncoming", "parking", "sidewalk", "crossing", "roadside", "track")
#: how cars stand in a parking strip: along the kerb, at 45-60 degrees, or at 90 degrees
PARKING_LAYOUTS = ("parallel", "angled", "perpendicular")
#: colour palettes of shapes.py
PALETTES = ("vehicle", "commercial", "rail", "clothing")
#: COCO class names a detector may output for a labelled type (cdr.data.boxes.COCO_NAMES)
DETECTOR_CLASSES = ("person", "bicycle", "car", "motorcycle", "bus", "train", "truck")
OBJECT_TYPES = tuple(KITTI_TYPE_TO_CLASS)


class ParamsError(ConfigError):
    """A bad generator parameter; the message is one line starting with its key (a
    ConfigError, so the entry points print it as one line)."""


class Node(dict):
    """A checked parameter block with attribute access (`p.camera.focal_px.mean`)."""

    def __getattr__(self, name: str):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


# ---------------------------------------------------------------------------------------------
# Leaf kinds: each checks one value and returns it as a plain Python value.


def _number(key: str, value, lo: float | None, hi: float | None, integer: bool):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{key}: must be a number, got {value!r}")
    if integer and (not float(value).is_integer()):
        raise ParamsError(f"{key}: must be an integer, got {value!r}")
    value = int(value) if integer else float(value)
    if not math.isfinite(value):
        raise ParamsError(f"{key}: must be finite, got {value!r}")
    if lo is not None and value < lo:
        raise ParamsError(f"{key}: must be >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ParamsError(f"{key}: must be <= {hi}, got {value!r}")
    return value


def real(lo=None, hi=None):
    return lambda key, v: _number(key, v, lo, hi, integer=False)


def integer(lo=None, hi=None):
    return lambda key, v: _number(key, v, lo, hi, integer=True)


def boolean():
    def check(key, v):
        if not isinstance(v, bool):
            raise ParamsError(f"{key}: must be true or false, got {v!r}")
        return v
    return check


def interval(lo=None, hi=None):
    """[a, b] with lo <= a <= b <= hi: a uniform draw."""
    def check(key, v):
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ParamsError(f"{key}: must be a pair [low, high], got {v!r}")
        a, b = (_number(f"{key}[{i}]", x, lo, hi, integer=False) for i, x in enumerate(v))
        if a > b:
            raise ParamsError(f"{key}: low {a} is above high {b}")
        return (a, b)
    return check


def vector(n: int):
    def check(key, v):
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ParamsError(f"{key}: must be a list of {n} numbers, got {v!r}")
        return tuple(_number(f"{key}[{i}]", x, None, None, integer=False)
                     for i, x in enumerate(v))
    return check


def normal(lo=None, hi=None):
    """{mean, sd, min, max}: a normal draw clipped to [min, max]."""
    def check(key, v):
        node = _block(key, v, {"mean": real(lo, hi), "sd": real(0.0), "min": real(lo, hi),
                               "max": real(lo, hi)})
        if not node.min <= node.mean <= node.max:
            raise ParamsError(f"{key}: needs min <= mean <= max, got {node.min}, {node.mean}, "
                              f"{node.max}")
        return node
    return check


def choice(*options: str):
    def check(key, v):
        try:
            return check_choice(key, v, options)
        except ValueError as err:
            raise ParamsError(str(err)) from None
    return check


def weights(allowed: tuple[str, ...], min_total: float = 0.0):
    """{name: weight >= 0}; names from `allowed`; weights are normalised by the user of it."""
    def check(key, v):
        if not isinstance(v, Mapping) or not v:
            raise ParamsError(f"{key}: must be a non-empty mapping of name: weight")
        out = {}
        for name, w in v.items():
            choice(*allowed)(f"{key}.{name}", name)
            out[str(name)] = _number(f"{key}.{name}", w, 0.0, None, integer=False)
        if sum(out.values()) <= min_total:
            raise ParamsError(f"{key}: the weights must not all be 0")
        return out
    return check


def table(allowed: tuple[str, ...], row):
    """{name: block}: one block per name from `allowed`."""
    def check(key, v):
        if not isinstance(v, Mapping) or not v:
            raise ParamsError(f"{key}: must be a non-empty mapping")
        out = Node()
        for name, block in v.items():
            choice(*allowed)(f"{key}.{name}", name)
            out[str(name)] = row(f"{key}.{name}", block)
        return out
    return check


def _block(key: str, value, schema: dict) -> Node:
    if not isinstance(value, Mapping):
        raise ParamsError(f"{key}: must be a mapping, got {value!r}")
    for name in value:
        if name not in schema:
            raise ParamsError(f"{key}.{name}: unknown parameter")
    node = Node()
    for name, check in schema.items():
        if name not in value:
            raise ParamsError(f"{key}.{name}: missing")
        sub = f"{key}.{name}"
        node[name] = _block(sub, value[name], check) if isinstance(check, dict) else check(
            sub, value[name])
    return node


def _size_row(key, v):
    return _block(key, v, {"share": real(0.0), "h": normal(0.05), "w": normal(0.05),
                           "l": normal(0.05), "distance_m": interval(0.5, 500.0),
                           "zones": weights(ZONES), "palette": choice(*PALETTES)})


# ---------------------------------------------------------------------------------------------
# The schema. Its meaning is documented beside the values in conf/data/synthetic.yaml.

def _version(key, v):
    v = integer(1)(key, v)
    if v != GENERATOR_VERSION:
        raise ParamsError(f"{key}: this generator makes version {GENERATOR_VERSION} data sets, "
                          f"got {v} (set data.synthetic.version={GENERATOR_VERSION})")
    return v


SCHEMA: dict[str, Any] = {
    "version": _version,
    "seed": integer(0),
    "frames": integer(1),
    "test_fraction": real(0.0, 1.0),
    "image": {"width": integer(64), "height": integer(32), "png_compression": integer(1, 9)},
    "camera": {
        "focal_px": normal(100.0), "cx_px": normal(), "cy_px": normal(),
        "height_m": normal(0.3), "pitch_deg": normal(-10.0, 10.0), "roll_deg": normal(-10.0, 10.0),
        "rectification_sd_deg": real(0.0, 5.0), "stereo_baseline_m": real(0.0),
        "cam2_offset_m": vector(3), "velodyne_offset_m": vector(3),
        "velodyne_rotation_sd_deg": real(0.0, 5.0), "imu_offset_m": vector(3),
    },
    "road": {
        "lanes_same": interval(1, 4), "lanes_oncoming": interval(0, 4),
        "lane_width_m": interval(2.0, 5.0), "ego_offset_sd_m": real(0.0),
        "curvature_sd_per_m": real(0.0, 0.05), "curvature_max_per_m": real(0.0, 0.05),
        "parking_probability": real(0.0, 1.0), "parking_width_m": interval(1.5, 4.0),
        "parking_layouts": weights(PARKING_LAYOUTS), "bay_depth_m": interval(3.0, 7.0),
        "sidewalk_width_m": interval(0.5, 10.0), "track_probability": real(0.0, 1.0),
        "dash_m": interval(0.5, 20.0), "gap_m": interval(0.5, 30.0),
        "line_width_m": interval(0.05, 0.5),
    },
    "roadside": {
        "kinds": weights(("building", "trees", "hedge", "wall", "open")),
        "block_length_m": interval(1.0, 200.0), "setback_m": interval(0.0, 50.0),
        "building_height_m": interval(1.0, 100.0), "tree_height_m": interval(1.0, 50.0),
        "hedge_height_m": interval(0.2, 10.0), "wall_height_m": interval(0.2, 10.0),
        "pole_spacing_m": interval(2.0, 500.0), "sign_spacing_m": interval(2.0, 500.0),
        "extent_m": interval(-100.0, 1000.0),
        "backdrop_distance_m": interval(50.0, 5000.0),
    },
    "objects": {
        "per_frame": real(0.0), "distance_power": real(0.2, 5.0),
        "min_corner_depth_m": real(0.1), "placement_tries": integer(1),
        "footprint_margin_m": real(0.0), "headway_m": interval(0.0, 100.0),
        "size_correlation": real(0.0, 1.0),
        "heading_sd_deg": real(0.0, 180.0),
        "types": table(OBJECT_TYPES, _size_row),
    },
    "labels": {
        "min_height_px": real(0.0), "min_visible_px": integer(1),
        "occlusion_levels": interval(0.0, 1.0), "max_occluded_fraction": real(0.0, 1.0),
    },
    "lighting": {
        "overcast_probability": real(0.0, 1.0), "sun_elevation_deg": interval(0.0, 90.0),
        "sun_intensity": interval(0.0), "sky_intensity": interval(0.0),
        "exposure": interval(0.01), "white_balance_sd": real(0.0, 0.5),
        "visibility_m": interval(1.0), "shadow_blur_px": real(0.0),
        "paint_gloss": interval(0.0, 1.0),
    },
    "camera_noise": {
        "blur_sd_px": interval(0.0, 5.0), "read_noise": interval(0.0, 0.2),
        "shot_noise": interval(0.0, 0.2), "vignetting": interval(0.0, 1.0),
        "contrast": interval(0.5, 3.0),
    },
    "lidar": {
        "full_360": boolean(), "upper_beams_deg": interval(-30.0, 30.0),
        "lower_beams_deg": interval(-30.0, 30.0), "beams_per_block": integer(1, 256),
        "horizontal_step_deg": real(0.01, 5.0), "max_range_m": real(1.0),
        "range_noise_m": real(0.0), "dropout": real(0.0, 1.0),
        "glass_dropout": real(0.0, 1.0), "glass_transmission": real(0.0, 1.0),
        "reflectance_noise": real(0.0),
        "fov_margin_deg": real(0.0, 45.0),
    },
    "detector": {
        "min_confidence": real(0.0, 1.0), "max_confidence": real(0.0, 1.0),
        "size_50_px": real(1.0), "size_scale": real(0.01),
        "hidden_scale": real(0.001),
        "score_sd": real(0.0), "rider_probability": real(0.0, 1.0),
        "jitter_frac": real(0.0), "jitter_px": real(0.0),
        "false_positives_per_frame": real(0.0), "false_positive_height_px": interval(1.0),
        "confusion": table(OBJECT_TYPES, weights(DETECTOR_CLASSES)),
    },
    "disparity": {
        "width": integer(16), "height": integer(16), "scale_sd": real(0.0, 1.0),
        "relative_sd_near": real(0.0, 2.0), "relative_sd_per_m": real(0.0, 1.0),
        "noise_cell_px": interval(1.0, 512.0), "edge_blur_px": real(0.0),
        "sky_depth_m": interval(1.0, 1000.0), "far_depth_m": interval(1.0, 540.0),
    },
}


def check_params(params) -> Node:
    """Validate a `data.synthetic` node (DictConfig or mapping) against the schema."""
    if params is None:
        raise ParamsError(f"{PREFIX}: missing")
    if OmegaConf.is_config(params):
        params = OmegaConf.to_container(params, resolve=True)
    p = _block(PREFIX, params, SCHEMA)
    for name, row in p.objects.types.items():
        if name not in p.detector.confusion:
            raise ParamsError(f"{PREFIX}.detector.confusion.{name}: missing (every type in "
                              "objects.types needs a confusion row)")
        if row.share > 0 and "track" in row.zones and set(row.zones) != {"track"}:
            raise ParamsError(f"{PREFIX}.objects.types.{name}.zones: 'track' cannot be mixed "
                              "with other zones")
    if sum(row.share for row in p.objects.types.values()) <= 0:
        raise ParamsError(f"{PREFIX}.objects.types: every share is 0")
    if p.detector.min_confidence >= p.detector.max_confidence:
        raise ParamsError(f"{PREFIX}.detector.min_confidence: must be below max_confidence")
    return p


def as_plain(node) -> Any:
    """A checked node as JSON-ready plain data (tuples become lists)."""
    if isinstance(node, Mapping):
        return {k: as_plain(v) for k, v in node.items()}
    if isinstance(node, (list, tuple)):
        return [as_plain(v) for v in node]
    return node
