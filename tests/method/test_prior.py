"""The pinhole prior (cdr.method.prior): heights fitted as the median of d · h / f_y, KITTI's heights
for absent classes, d = f_y · H_c / h_box, and its metrics beside the model's."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cdr.classes import CLASS_NAMES
from cdr.method.metrics import metrics_from_rows, scalars
from cdr.method.prior import KITTI_HEIGHTS, fit_heights, kitti_heights, prior_distance

CAR, PERSON, TRUCK = (CLASS_NAMES.index(n) for n in ("car", "person", "truck"))


def test_kitti_heights_are_the_documented_table_in_class_order():
    assert kitti_heights() == [KITTI_HEIGHTS[n] for n in CLASS_NAMES]
    assert KITTI_HEIGHTS["car"] == 1.53 and KITTI_HEIGHTS["person"] == 1.76
    assert KITTI_HEIGHTS["truck"] == 3.25 and KITTI_HEIGHTS["train"] == 3.53


def test_fitted_heights_are_per_class_medians_and_absent_classes_take_kittis():
    # cars: d·h/f_y = 20·50/700 = 1.4286, 10·105/700 = 1.5, 30·40/700 = 1.7143 -> median 1.5
    # persons: 14·60/600 = 1.4, 7·120/600 = 1.4 -> 1.4
    distance = np.array([20.0, 10.0, 30.0, 14.0, 7.0])
    box_h = np.array([50.0, 105.0, 40.0, 60.0, 120.0])
    fy = np.array([700.0, 700.0, 700.0, 600.0, 600.0])
    cls = np.array([CAR, CAR, CAR, PERSON, PERSON])
    heights = fit_heights(distance, box_h, fy, cls)
    assert heights[CAR] == pytest.approx(1.5)
    assert heights[PERSON] == pytest.approx(1.4)
    assert heights[TRUCK] == KITTI_HEIGHTS["truck"]  # no truck in training


def test_the_prior_is_focal_times_height_over_box_height():
    heights = kitti_heights()
    d = prior_distance(heights, torch.tensor([51.0, 0.0]), torch.tensor([721.5, 721.5]),
                       torch.tensor([CAR, CAR]))
    assert float(d[0]) == pytest.approx(721.5 * 1.53 / 51.0)  # 21.645 m
    assert math.isnan(float(d[1]))  # a box without height has no prior


def test_metrics_report_the_priors_on_the_same_objects():
    distance = torch.tensor([10.0, 20.0, 40.0])
    cls = torch.tensor([CAR, CAR, PERSON])
    rows = {"prediction": torch.tensor([11.0, 18.0, 40.0]), "distance": distance, "cls": cls,
            "baseline": torch.full((3,), float("nan")), "sigma": torch.full((3,), float("nan")),
            "prior": distance.clone(),  # a perfect prior
            "prior_kitti": distance + torch.tensor([1.0, 2.0, -3.0])}
    results = metrics_from_rows(rows, with_sigma=False)
    assert results["prior"]["n"] == results["n"] == 3
    assert results["prior"]["mae_weighted"] == 0.0
    assert results["prior_kitti"]["mae_weighted"] == pytest.approx(2.0)
    assert results["prior_kitti"]["mae_unweighted"] == pytest.approx((1.5 + 3.0) / 2)
    assert results["prior_kitti"]["per_class"]["person"] == {"mae": 3.0, "count": 1}
    assert results["prior_kitti"]["per_bin"]["40-50"] == {"mae": 3.0, "count": 1}
    flat = scalars(results, "test")
    assert flat["test/prior_kitti/mae_weighted"] == pytest.approx(2.0)
    assert flat["test/prior/mae/car"] == 0.0
    # without training heights (NaN rows) there is no "prior" entry, never a 0
    rows["prior"] = torch.full((3,), float("nan"))
    assert "prior" not in metrics_from_rows(rows, with_sigma=False)
