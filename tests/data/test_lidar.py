"""The LIDAR ground-truth conventions of docs/method.md §5, each on hand-made arrays.

The projection used here maps a velodyne point (x, y, z) to image coordinates
u = y / (x / 2), v = z / (x / 2) with projected depth (camera z) x / 2, so velodyne x and
camera z differ by a factor 2 and every expected value can be worked out by hand."""

import numpy as np
import pytest

from cdr.data.lidar import box_distance, depth_map

# rows: (u·w, v·w, w) = (y, z, x/2)
PROJ = np.array([[0.0, 1.0, 0.0, 0.0],
                 [0.0, 0.0, 1.0, 0.0],
                 [0.5, 0.0, 0.0, 0.0]])


def point_at(u: float, v: float, x: float) -> list[float]:
    """A velodyne point with forward distance x that projects to image coordinates (u, v)."""
    return [x, u * x / 2, v * x / 2, 0.5]


def dm(points, width=8, height=6, value="velodyne_x"):
    return depth_map(np.array(points, dtype=np.float32), PROJ, width, height, value)


def test_nearest_point_wins():
    # three points land on pixel (u, v) = (3, 2) -> after round - 1: column 2, row 1
    depth = dm([point_at(3, 2, 20.0), point_at(3, 2, 12.0), point_at(3, 2, 30.0)])
    assert depth[1, 2] == 12.0
    assert np.count_nonzero(depth) == 1


def test_nearest_point_wins_on_every_pixel_of_a_scrambled_scan():
    # pixels (2, 1) and (4, 3) each hit three times, interleaved in scan order: each keeps
    # its own smallest value (12 and 7), never the other pixel's
    depth = dm([point_at(3, 2, 20.0), point_at(5, 4, 9.0), point_at(3, 2, 12.0),
                point_at(5, 4, 7.0), point_at(3, 2, 30.0), point_at(5, 4, 8.0)])
    assert depth[1, 2] == 12.0
    assert depth[3, 4] == 7.0
    assert np.count_nonzero(depth) == 2


def test_rounding_is_half_to_even_then_minus_one():
    # u = 2.5 rounds to 2 (even) -> column 1; u = 3.5 rounds to 4 -> column 3;
    # v = 1.5 rounds to 2 -> row 1; v = 4.4 rounds to 4 -> row 3
    depth = dm([point_at(2.5, 1.5, 10.0), point_at(3.5, 4.4, 16.0)])
    assert depth[1, 1] == 10.0
    assert depth[3, 3] == 16.0
    assert np.count_nonzero(depth) == 2


def test_points_with_negative_x_are_dropped():
    # (-10, -15, -10) projects to (-15, -10, -5) -> u = 3, v = 2, inside the image; it must
    # not land there, since velodyne x < 0 is behind the sensor
    behind = [-10.0, 3 * -10.0 / 2, 2 * -10.0 / 2, 0.5]
    depth = dm([behind])
    assert np.count_nonzero(depth) == 0
    assert dm([point_at(3, 2, 10.0)])[1, 2] == 10.0


def test_value_is_velodyne_x_not_camera_z():
    # projected depth (camera z) of this point is 20 / 2 = 10; velodyne x is 20
    assert dm([point_at(3, 2, 20.0)])[1, 2] == 20.0
    assert dm([point_at(3, 2, 20.0)], value="camera_z")[1, 2] == 10.0


def test_points_outside_the_image_are_dropped():
    # u = 0.4 -> round 0 -> -1 (outside); u = 9 -> column 8 = width (outside)
    depth = dm([point_at(0.4, 2, 10.0), point_at(9, 2, 10.0), point_at(2, 7, 10.0)])
    assert np.count_nonzero(depth) == 0


def test_80m_cap_comes_before_the_mean():
    # [30, 30, 200] capped is [30, 30, 80]: mean 46.67, band (23.33, 93.33) keeps all three
    # -> 46.67. Without the cap: mean 86.67, band (43.3, 173.3) keeps nothing; capping after
    # the mean would keep only the 80.
    depth = np.array([[30.0, 30.0, 200.0]])
    result = box_distance(depth, 0, 0, 3, 1)
    assert result.distance == pytest.approx(140.0 / 3)
    assert result.n_values == 3


def test_band_is_strict_and_the_floor_applies():
    # values 0 and 0.001 are "no measurement" (<= 1e-3): dropped before the mean.
    # [0, 0.001, 10, 20, 5]: kept [10, 20, 5], mean 35/3 = 11.667, band (5.833, 23.33):
    # 5 is out, 10 and 20 in -> 15.
    depth = np.array([[0.0, 0.001, 10.0, 20.0, 5.0]])
    r = box_distance(depth, 0, 0, 5, 1)
    assert r.distance == pytest.approx(15.0)
    assert r.n_values == 2
    # strictness: [10, 30] -> mean 20, band (10, 40): 10 == m/2 is excluded -> 30
    r = box_distance(np.array([[10.0, 30.0]]), 0, 0, 2, 1)
    assert r.distance == 30.0 and r.n_values == 1
    # [5, 15, 40]: mean 20, band (10, 40): 40 == 2m is excluded, 5 excluded -> 15
    r = box_distance(np.array([[5.0, 15.0, 40.0]]), 0, 0, 3, 1)
    assert r.distance == 15.0 and r.n_values == 1


def test_box_rows_and_columns_are_half_open():
    depth = np.zeros((4, 4))
    depth[1, 1] = 10.0
    depth[2, 2] = 50.0  # row 2 / column 2 are outside a box with y2 = x2 = 2
    assert box_distance(depth, 1, 1, 2, 2).distance == 10.0
    assert box_distance(depth, 0, 0, 1, 4).reason == "no_depth_in_box"
