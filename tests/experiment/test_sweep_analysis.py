"""What a sweep's table and figures say beyond means: the paired comparison across seeds,
the learning curve over sampling.train_objects, n per bar. Sweep folders are laid
out by hand with metrics whose numbers are chosen here, so every expected value is
computed by hand."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from cdr.experiment.plots import Series, bar_plot
from cdr.experiment.sweep import BIN_NAMES, collect
from cdr.experiment.sweep.__main__ import main

CAR, BIN = "car", BIN_NAMES[1]


def block(weighted: float, unweighted: float, n: int = 20) -> dict:
    return {"n": n, "mae_weighted": weighted, "mae_unweighted": unweighted,
            "per_class": {CAR: {"mae": weighted, "count": n}},
            "per_bin": {b: {"mae": weighted, "count": n} if b == BIN else {"mae": None,
                                                                         "count": 0}
                        for b in BIN_NAMES}}


def write_job(sweep, number: int, overrides: list[str], weighted: float, unweighted: float,
              train_objects: int = 500, prior: float = 6.0) -> None:
    folder = sweep / str(number)
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    metrics = {**block(weighted, unweighted), "baseline": block(4.0, 5.0, n=15),
               "prior": block(prior, prior + 1), "prior_kitti": block(prior + 0.5, prior + 1.5)}
    (folder / "metrics.json").write_text(json.dumps({
        "metrics": metrics, "run": {"trained": True, "balancing": {"train_objects":
                                                                  train_objects}}}))


def test_the_table_pairs_each_series_with_the_first_seed_by_seed(tmp_path):
    # loss=wkld (the first series) and loss=mse on seeds 0, 1, 2; seed 2 of mse listed first
    # so that pairing by seed, not by position, is what is checked
    wkld, mse = [5.0, 5.2, 5.1], [4.8, 5.3, 4.9]
    k = 0
    for seed, value in enumerate(wkld):
        write_job(tmp_path, k, ["loss=wkld", f"seed={seed}"], value, value + 1)
        k += 1
    for seed in (2, 0, 1):
        write_job(tmp_path, k, ["loss=mse", f"seed={seed}"], mse[seed], mse[seed] + 1.3)
        k += 1
    summary = collect(tmp_path)
    paired = summary.paired["loss=mse"]
    # differences -0.2, +0.1, -0.2: mean -0.1, sample std sqrt((0.01 + 0.04 + 0.01) / 2)
    assert paired["against"] == "loss=wkld" and paired["seeds"] == 3
    assert paired["weighted"] == pytest.approx((-0.1, 0.03 ** 0.5))
    assert paired["weighted_lower"] == 2
    # unweighted: differences +0.1, +0.4, +0.1 -> mean 0.2, std sqrt((0.01 + 0.04 + 0.01) / 2)
    assert paired["unweighted"] == pytest.approx((0.2, 0.03 ** 0.5))
    assert paired["unweighted_lower"] == 0
    table = (tmp_path / "sweep_results.md").read_text()
    assert "| loss=mse | loss=wkld | 3 | -0.100 ± 0.173 | 2 | +0.200 ± 0.173 | 0 |" in table
    assert not (tmp_path / "learning_curve.png").exists()  # not a learning-curve sweep


def test_a_sweep_over_train_objects_ends_in_a_learning_curve(tmp_path):
    runs = [("1500", 1490, 6.0, 7.0, 6.3), ("1500", 1490, 5.6, 6.6, 6.3),
            ("null", 9000, 4.0, 5.0, 5.9), ("null", 9000, 4.4, 5.2, 5.7),
            ("3000", 2990, 5.0, 6.0, 6.1), ("3000", 3010, 5.2, 6.4, 6.1)]
    for k, (value, objects, weighted, unweighted, prior) in enumerate(runs):
        write_job(tmp_path, k, [f"sampling.train_objects={value}", f"seed={k % 2}"],
                  weighted, unweighted, train_objects=objects, prior=prior)
    summary = collect(tmp_path)
    assert (tmp_path / "learning_curve.png").stat().st_size > 0
    points = [(p.objects, p.n_runs) for p in summary.curve]
    assert points == [(1490, 2), (3000, 2), (9000, 2)]  # sorted by size, null = all
    assert summary.curve[0].weighted == pytest.approx((5.8, 0.08 ** 0.5))
    assert summary.curve[2].unweighted == pytest.approx((5.1, 0.02 ** 0.5))
    curve = (tmp_path / "learning_curve.md").read_text().splitlines()
    assert "| 1490 | 2 | 5.800 ± 0.283 | 6.800 ± 0.283 |" in curve
    assert "| 9000 | 2 | 4.200 ± 0.283 | 5.100 ± 0.141 |" in curve
    # the references: the baseline, and the prior of the largest training set (5.9, 5.7)
    assert "| Monodepth2 | | 4.000 | 5.000 |" in curve
    assert "| pinhole prior (training heights) | | 5.800 | 6.800 |" in curve


def test_bars_of_a_swept_setting_name_their_runs():
    one = Series("loss=mse", {CAR: 4.0}, {CAR: 0.1}, (4.0, 0.1), (5.0, 0.1), n_runs=5)
    prior = Series("pinhole prior", {CAR: 6.0}, {CAR: 0.0}, (6.0, 0.0), (7.0, 0.0), n_runs=5)
    fig, _ = bar_plot([one], [CAR], "t", "class", prior=prior)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["loss=mse (n=5)", "pinhole prior"]


def test_the_corner_text_gives_a_spread_only_over_several_runs():
    # a series of one run has no spread to give, nor has the baseline (one set of numbers)
    five = Series("loss=mse", {CAR: 4.0}, {CAR: 0.1}, (4.0, 0.1), (5.0, 0.2), n_runs=5)
    one = Series("loss=wkld", {CAR: 4.5}, {CAR: 0.0}, (4.5, 0.0), (5.5, 0.0), n_runs=1)
    baseline = Series("Monodepth2", {CAR: 3.0}, {CAR: 0.0}, (3.0, 0.0), (3.5, 0.0))
    fig, _ = bar_plot([five, one], [CAR], "t", "class", baseline=baseline)
    corner = fig.axes[0].texts[0].get_text().splitlines()
    assert corner == ["loss=mse: weighted 4.00 ± 0.10, unweighted 5.00 ± 0.20",
                      "loss=wkld: weighted 4.50, unweighted 5.50",
                      "Monodepth2: weighted 3.00, unweighted 3.50"]


def test_thumbnails_put_a_sweeps_figures_side_by_side_scaled_down(tmp_path):
    root, out = tmp_path / "sweeps", tmp_path / "figures"
    bars = root / "fig3b-clean"
    bars.mkdir(parents=True)
    # classwise 1000 × 400 (white), distancewise 2000 × 300 (black): side by side 3000 × 400,
    # the shorter padded white at the bottom, then scaled by 1500 / 3000 to 1500 × 200
    cv2.imwrite(str(bars / "classwise.png"), np.full((400, 1000, 3), 255, np.uint8))
    cv2.imwrite(str(bars / "distancewise.png"), np.zeros((300, 2000, 3), np.uint8))
    curve = root / "learning-curve-clean"
    curve.mkdir()
    for name in ("classwise.png", "distancewise.png"):  # a curve sweep has the bars too
        cv2.imwrite(str(curve / name), np.zeros((50, 50, 3), np.uint8))
    cv2.imwrite(str(curve / "learning_curve.png"), np.full((100, 600, 3), 7, np.uint8))
    (root / "no-figures").mkdir()
    assert main(["thumbnails", str(root), str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["fig3b-clean.png",
                                                    "learning-curve-clean.png"]
    thumb = cv2.imread(str(out / "fig3b-clean.png"))
    assert thumb.shape == (200, 1500, 3)
    assert thumb[10, 100].tolist() == [255] * 3  # classwise
    assert thumb[10, 1000].tolist() == [0] * 3  # distancewise
    assert thumb[190, 1000].tolist() == [255] * 3  # its padding
    curve_thumb = cv2.imread(str(out / "learning-curve-clean.png"))
    assert curve_thumb.shape == (100, 600, 3) and (curve_thumb == 7).all()  # not enlarged
    assert main(["thumbnails", str(tmp_path / "missing"), str(out)]) == 1
