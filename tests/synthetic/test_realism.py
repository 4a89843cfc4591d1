"""The synthetic world against the real KITTI frames in ../shared, measured as the
realism report measures it (cdr.synthetic.realism): the same preparation, LIDAR ground
truth and label boxes on both sides."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cdr.classes import CLASS_NAMES
from cdr.synthetic.realism import (
    compare,
    implied_height,
    ks_critical,
    ks_statistic,
    label_objects,
    prepare_root,
    realism_report,
)

#: classes with at least this many real objects are held to the realism bounds
MIN_REAL_OBJECTS = 10
#: the synthetic implied height d · h_box / f_y (label boxes) within this share of the real one
IMPLIED_HEIGHT_TOLERANCE = 0.10


@pytest.fixture(scope="module")
def objects(realism_world, kitti_object_root, tmp_path_factory):
    cache = tmp_path_factory.mktemp("realism_cache")
    synthetic = label_objects(realism_world, prepare_root(realism_world, "labels", cache, 0))
    real = label_objects(kitti_object_root, prepare_root(kitti_object_root, "labels", cache, 0))
    return synthetic, real


def test_ks_statistic_and_critical_value_by_hand():
    # F_a and F_b differ most after 1 and 2 (a: 2/3, b: 0): D = 2/3
    assert ks_statistic([1, 2, 3], [4, 5, 6, 7]) == 1.0
    assert ks_statistic([1, 2, 5], [3, 4, 6, 7]) == pytest.approx(2 / 3)
    assert ks_statistic([1, 2, 3], [1, 2, 3]) == 0.0
    # c(0.01) = sqrt(-ln(0.005) / 2) = 1.6276; n = m = 100: 1.6276 * sqrt(2 / 100)
    assert ks_critical(100, 100) == pytest.approx(1.6276 * math.sqrt(0.02), rel=1e-4)


def test_real_frames_are_what_the_thresholds_assume(objects):
    _, real = objects
    counts = {CLASS_NAMES[c]: int((real["cls"] == c).sum()) for c in set(real["cls"].tolist())}
    # 43 Car + 3 Van and 11 Pedestrian of the 20 frames reach the table (64 objects in all)
    assert counts["car"] == 46 and counts["person"] == 11 and len(real["cls"]) == 64


def held_classes(real) -> list[int]:
    return [c for c in sorted(set(real["cls"].tolist()))
            if (real["cls"] == c).sum() >= MIN_REAL_OBJECTS]


def test_implied_height_matches_the_real_frames(objects):
    """Per class with >= 10 real objects: mean d · h_box / f_y of label boxes within ±10 %.
    It is what the pinhole prior and the base decoder learn (PAPER.md: d = f_y · H / h_box)."""
    synthetic, real = objects
    for c in held_classes(real):
        syn = implied_height({k: v[synthetic["cls"] == c] for k, v in synthetic.items()
                              if isinstance(v, np.ndarray)}).mean()
        ref = implied_height({k: v[real["cls"] == c] for k, v in real.items()
                              if isinstance(v, np.ndarray)}).mean()
        assert abs(syn / ref - 1) <= IMPLIED_HEIGHT_TOLERANCE, (CLASS_NAMES[c], syn, ref)


def test_aspect_ratio_and_distance_distributions_pass_a_ks_test(objects):
    """KS statistic of box aspect ratio and LIDAR distance below its critical value at
    α = 0.01 for the two sample sizes (46 real cars, 11 real people: 0.25 and 0.55 against
    ~300 and ~15 synthetic ones): the real sample cannot tell the worlds apart at 1 %."""
    synthetic, real = objects
    report = compare(synthetic, real)
    for c in held_classes(real):
        entry = report[CLASS_NAMES[c]]
        for key in ("aspect_ratio", "distance_m"):
            assert entry["ks"][key] < entry["ks_critical"], (CLASS_NAMES[c], key, entry["ks"])


def test_report_files(realism_world, kitti_object_root, tmp_path):
    out = tmp_path / "report"
    realism_report(kitti_object_root, realism_world, out, tmp_path / "cache")
    data = json.loads((out / "realism.json").read_text())
    car = data["classes"]["car"]
    assert car["real"]["n"] == 46 and car["synthetic"]["n"] > 150
    assert sum(car["real"]["alpha_histogram"]) == 46
    assert len(car["real"]["distance_m"]) == 5 and car["ks_critical"] > 0
    text = (out / "realism.md").read_text()
    assert "## car: " in text and "implied height, detection boxes" in text
    assert (out / "crops.png").stat().st_size > 10_000
