"""Metrics on hand-made predictions: per class, weighted and unweighted MAE with an absent
class, per bin including [70, 80], the baseline on its common subset only, σ coverage."""

import math

import pytest
import torch

from cdr.method.metrics import DistanceMetrics, distance_bin, scalars

nan = float("nan")
# class, target, prediction, baseline, sigma
ROWS = [
    (0, 5.0, 6.0, 4.0, 2.0),  # person: error 1; baseline error 1
    (0, 15.0, 13.0, nan, 1.0),  # person: error 2; no baseline
    (2, 25.0, 25.5, 27.0, 1.0),  # car: 0.5; baseline 2
    (2, 35.0, 34.0, 36.5, 2.0),  # car: 1; baseline 1.5
    (2, 75.0, 71.0, 69.0, 3.0),  # car: 4; baseline 6  (bin [70, 80])
    (2, 80.0, 77.0, nan, 1.0),  # car: 3; no baseline (80 is in the closed last bin)
    (6, 62.0, 68.0, 60.0, 5.0),  # truck: 6; baseline 2
]


def compute(with_sigma=True):
    cls, target, pred, base, sigma = (torch.tensor(c) for c in zip(*ROWS))
    m = DistanceMetrics(with_sigma=with_sigma)
    # two updates, as two batches
    m.update(pred[:3], target[:3], cls[:3], base[:3], sigma[:3])
    m.update(pred[3:], target[3:], cls[3:], base[3:], sigma[3:])
    return m.compute()


def test_per_class_weighted_and_unweighted():
    r = compute()
    assert r["n"] == 7
    assert r["per_class"] == {"person": {"mae": 1.5, "count": 2},
                              "car": {"mae": 2.125, "count": 4},
                              "truck": {"mae": 6.0, "count": 1}}
    # weighted = plain MAE: (1 + 2 + 0.5 + 1 + 4 + 3 + 6) / 7 = 17.5 / 7 = 2.5
    assert r["mae_weighted"] == pytest.approx(2.5)
    # unweighted over the three present classes (bicycle etc. are absent, not zero):
    # (1.5 + 2.125 + 6) / 3 = 3.2083
    assert r["mae_unweighted"] == pytest.approx((1.5 + 2.125 + 6.0) / 3)
    assert "bicycle" not in r["per_class"]


def test_bins_including_70_80():
    r = compute()
    bins = r["per_bin"]
    assert list(bins) == ["0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80"]
    assert bins["0-10"] == {"mae": 1.0, "count": 1}
    assert bins["10-20"] == {"mae": 2.0, "count": 1}
    assert bins["40-50"] == {"mae": None, "count": 0}
    assert bins["60-70"] == {"mae": 6.0, "count": 1}
    # 75 m and exactly 80 m: (4 + 3) / 2
    assert bins["70-80"] == {"mae": 3.5, "count": 2}
    assert distance_bin(torch.tensor([0.0, 9.99, 10.0, 69.9, 70.0, 80.0, 80.5])).tolist() == [
        0, 0, 1, 6, 7, 7, 8]


def test_abs_rel_and_rmse():
    r = compute()
    errs = [abs(p - t) for _, t, p, _, _ in ROWS]
    assert r["abs_rel"] == pytest.approx(sum(e / t for e, (_, t, *_) in zip(errs, ROWS)) / 7)
    assert r["rmse"] == pytest.approx(math.sqrt(sum(e * e for e in errs) / 7))


def test_baseline_on_the_common_subset_only():
    b = compute()["baseline"]
    # five objects have a baseline: errors 1, 2, 1.5, 6, 2
    assert b["n"] == 5
    assert b["mae_weighted"] == pytest.approx(12.5 / 5)
    assert b["per_class"] == {"person": {"mae": 1.0, "count": 1},
                              "car": {"mae": 9.5 / 3, "count": 3},
                              "truck": {"mae": 2.0, "count": 1}}
    # CDR on the same five objects: errors 1, 0.5, 1, 4, 6
    same = b["cdr_on_same_objects"]
    assert same["n"] == 5 and same["mae_weighted"] == pytest.approx(12.5 / 5)
    assert same["per_class"]["car"]["mae"] == pytest.approx(5.5 / 3)


def test_sigma_coverage_and_nll():
    s = compute()["sigma"]
    # |error| <= σ: 1<=2 yes, 2<=1 no, .5<=1 yes, 1<=2 yes, 4<=3 no, 3<=1 no, 6<=5 no -> 3/7
    assert s["within_1sigma"] == pytest.approx(3 / 7)
    # <= 2σ: yes, yes (2<=2), yes, yes, yes (4<=6), no (3>2), yes (6<=10) -> 6/7
    assert s["within_2sigma"] == pytest.approx(6 / 7)
    assert s["mean_m"] == pytest.approx(15 / 7)
    nll = sum(0.5 * math.log(2 * math.pi * sg * sg) + (p - t) ** 2 / (2 * sg * sg)
              for _, t, p, _, sg in ROWS) / 7
    assert s["nll"] == pytest.approx(nll)
    assert "sigma" not in compute(with_sigma=False)


def test_scalar_names_are_stable():
    names = scalars(compute(), "test")
    for name in ("test/mae_weighted", "test/mae_unweighted", "test/mae/car", "test/mae/person",
                 "test/mae_bin/70-80", "test/baseline/mae_weighted", "test/baseline/mae/truck",
                 "test/sigma/within_1sigma"):
        assert name in names
    assert "test/mae/bicycle" not in names and "test/mae_bin/40-50" not in names
    assert all(math.isfinite(v) for v in names.values())


@pytest.mark.filterwarnings("ignore:The ``compute`` method")
def test_empty_metrics():
    r = DistanceMetrics().compute()
    assert r["n"] == 0 and r["baseline"] == {"n": 0}
