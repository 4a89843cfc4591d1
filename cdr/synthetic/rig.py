"""The sensors and the light of one frame: the camera rig (KITTI's calibration: P0..P3,
R0_rect, Tr_velo_to_cam, Tr_imu_to_velo, the ground plane under the camera) and the sun and
sky, drawn from the parameters."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

#: velodyne axes (x forward, y left, z up) in camera axes (x right, y down, z forward)
VELO_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float (x where it equals a bound; a nan stays nan)."""
    return min(max(x, lo), hi)


def draw(rng: np.random.Generator, spec) -> float:
    """A value of a {mean, sd, min, max} parameter: normal, clipped."""
    return float(clip(rng.normal(spec.mean, spec.sd), spec.min, spec.max))


def cumulative(weights) -> list[float]:
    """The cumulative distribution that rng.choice(n, p=w / w.sum()) bisects, for choose."""
    w = np.asarray(weights, dtype=np.float64)
    cdf = (w / w.sum()).cumsum()
    cdf /= cdf[-1]
    return cdf.tolist()


def choose(rng: np.random.Generator, cdf: list[float]) -> int:
    """rng.choice(len(cdf), p=...) for the distribution `cdf` (cumulative): numpy's one
    uniform draw, bisected, without its per-call checks of p."""
    return bisect.bisect_right(cdf, rng.random())


def uniform(rng: np.random.Generator, pair) -> float:
    return float(rng.uniform(pair[0], pair[1]))


def small_rotation(rng: np.random.Generator, sd_deg: float) -> np.ndarray:
    """A rotation by small random angles about the three axes (calibration residue)."""
    ax, ay, az = np.radians(rng.normal(0.0, sd_deg, 3))
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class Rig:
    """Camera and LIDAR of one frame, KITTI style: P_i = K [I | t_i] in the rectified frame,
    the velodyne mapped into it by R0_rect · Tr_velo_to_cam."""
    width: int
    height: int
    K: np.ndarray
    P: dict  # "P0".."P3" -> 3x4
    R0: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray
    #: camera 2 (the left colour camera, image_2) centre in reference coordinates
    cam_centre: np.ndarray
    #: velodyne origin and axes in reference coordinates (X_ref = R · X_velo + origin)
    velo_origin: np.ndarray
    velo_rotation: np.ndarray
    #: ground plane n·X = cam_height
    ground_normal: np.ndarray
    cam_height: float
    #: ground basis: e1 right, e2 forward (both in the plane)
    e1: np.ndarray
    e2: np.ndarray

    def ground_point(self, a: float, b: float) -> np.ndarray:
        """The point at ground coordinates (a, b): a e1 + b e2 + h n."""
        return a * self.e1 + b * self.e2 + self.cam_height * self.ground_normal


def sample_rig(p, rng: np.random.Generator) -> Rig:
    cam = p.camera
    f = draw(rng, cam.focal_px)
    K = np.array([[f, 0.0, draw(rng, cam.cx_px)], [0.0, f, draw(rng, cam.cy_px)], [0, 0, 1.0]])
    off2 = np.array(cam.cam2_offset_m)
    base = np.array([cam.stereo_baseline_m, 0.0, 0.0])
    # t_i: reference -> camera i translation; camera 1/3 sit one baseline right of 0/2
    ts = {"P0": np.zeros(3), "P1": -base, "P2": off2, "P3": off2 - base}
    P = {k: K @ np.hstack([np.eye(3), t[:, None]]) for k, t in ts.items()}
    R0 = small_rotation(rng, cam.rectification_sd_deg)
    velo_rotation = small_rotation(rng, cam.velodyne_rotation_sd_deg) @ VELO_AXES
    velo_origin = np.array(cam.velodyne_offset_m)
    # R0 · Tr maps velodyne to rectified coordinates; KITTI stores Tr for the unrectified camera
    Tr = R0.T @ np.hstack([velo_rotation, velo_origin[:, None]])
    imu = np.hstack([small_rotation(rng, 0.2), np.array(cam.imu_offset_m)[:, None]])
    pitch, roll = np.radians(draw(rng, cam.pitch_deg)), np.radians(draw(rng, cam.roll_deg))
    # positive pitch: the camera looks down, the horizon rises above the principal point
    n = np.array([math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch),
                  math.sin(pitch)])
    n /= np.linalg.norm(n)
    e2 = np.array([0.0, 0.0, 1.0]) - n[2] * n
    e2 /= np.linalg.norm(e2)
    e1 = np.cross(n, e2)
    return Rig(width=p.image.width, height=p.image.height, K=K, P=P, R0=R0, Tr_velo_to_cam=Tr,
               Tr_imu_to_velo=imu, cam_centre=-off2, velo_origin=velo_origin,
               velo_rotation=velo_rotation, ground_normal=n,
               cam_height=draw(rng, cam.height_m), e1=e1, e2=e2)


@dataclass(frozen=True)
class Light:
    """Per-frame illumination and camera response (linear RGB)."""
    sun_dir: np.ndarray  # unit vector towards the sun, camera coordinates
    sun: np.ndarray  # irradiance of the sun
    sky_ambient: np.ndarray  # irradiance from the sky on an upward surface
    sky_zenith: np.ndarray  # sky radiance overhead
    sky_horizon: np.ndarray  # sky radiance at the horizon (also the haze colour)
    overcast: bool
    exposure: float
    white_balance: np.ndarray
    visibility: float
    shadow_blur_px: float
    #: mirror share of car paint at normal incidence (it grows towards grazing angles)
    paint_gloss: float


def sample_light(p, rig: Rig, rng: np.random.Generator) -> Light:
    lp = p.lighting
    overcast = bool(rng.random() < lp.overcast_probability)
    el = math.radians(uniform(rng, lp.sun_elevation_deg))
    az = rng.uniform(0.0, 2 * math.pi)
    up = -rig.ground_normal
    sun_dir = math.cos(el) * (math.cos(az) * rig.e2 + math.sin(az) * rig.e1) + math.sin(el) * up
    # a low sun is warmer; clouds take most of the direct light
    warm = np.array([1.0, 0.93 + 0.05 * math.sin(el), 0.82 + 0.15 * math.sin(el)])
    sun = uniform(rng, lp.sun_intensity) * warm * (0.12 if overcast else 1.0)
    sky = uniform(rng, lp.sky_intensity)
    tint = np.array([0.85, 0.87, 0.9]) if overcast else np.array([0.55, 0.68, 0.95])
    zenith = sky * (np.array([1.5, 1.52, 1.55]) if overcast else np.array([0.55, 0.75, 1.25]))
    horizon = sky * (np.array([1.75, 1.75, 1.75]) if overcast else np.array([1.45, 1.5, 1.6]))
    wb = np.exp(rng.normal(0.0, lp.white_balance_sd, 3))
    return Light(sun_dir=sun_dir, sun=sun, sky_ambient=sky * tint * (1.6 if overcast else 1.0),
                 sky_zenith=zenith, sky_horizon=horizon, overcast=overcast,
                 exposure=uniform(rng, lp.exposure), white_balance=wb / wb.mean(),
                 visibility=uniform(rng, lp.visibility_m), shadow_blur_px=lp.shadow_blur_px,
                 paint_gloss=uniform(rng, lp.paint_gloss))
