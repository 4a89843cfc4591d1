"""The learning curve's x axis names the sizes that were asked for (3000, 14000, all), not
the object counts whole frames round them to (2999, 13998)."""

from __future__ import annotations

import json

from cdr.experiment.plots import CurvePoint, curve_plot
from cdr.experiment.sweep import BIN_NAMES, collect


def _job(sweep, number, value, objects, weighted):
    block = {"n": 10, "mae_weighted": weighted, "mae_unweighted": weighted + 1,
             "per_class": {"car": {"mae": weighted, "count": 10}},
             "per_bin": {b: {"mae": weighted if b == BIN_NAMES[1] else None,
                             "count": 10 if b == BIN_NAMES[1] else 0} for b in BIN_NAMES}}
    folder = sweep / str(number)
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text(
        f"- sampling.train_objects={value}\n- seed={number % 2}\n")
    (folder / "metrics.json").write_text(json.dumps({
        "metrics": {**block, "baseline": {"n": 0}, "prior": block, "prior_kitti": block},
        "run": {"trained": True, "balancing": {"train_objects": objects}}}))


def test_ticks_are_the_requested_sizes(tmp_path):
    runs = [("3000", 2999, 5.0), ("3000", 2999, 5.2), ("14000", 13998, 4.0),
            ("14000", 13998, 4.2), ("null", 26744, 3.0), ("null", 26744, 3.1)]
    for k, (value, objects, weighted) in enumerate(runs):
        _job(tmp_path, k, value, objects, weighted)
    summary = collect(tmp_path)
    assert [p.label for p in summary.curve] == ["3000", "14000", "all (26744)"]
    assert [p.objects for p in summary.curve] == [2999, 13998, 26744]  # drawn where they are
    fig, _ = curve_plot({"CDR": summary.curve}, "t")
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["3000", "14000",
                                                                     "all (26744)"]


def test_a_point_without_a_label_shows_its_objects():
    fig, _ = curve_plot({"CDR": [CurvePoint(1490.0, (5.0, 0.1), (6.0, 0.1), 2)]}, "t")
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["1490"]


def test_a_point_above_the_top_is_written_at_the_edge_with_its_value():
    points = [CurvePoint(1500.0, (9.0, 6.0), (9.5, 6.0), 3), CurvePoint(3000.0, (3.0, 0.1),
                                                                         (3.5, 0.1), 3)]
    fig, drawn = curve_plot({"both": points}, "t", kinds=("weighted",), top=6.0)
    ax = fig.axes[0]
    assert ax.get_ylim() == (0.0, 6.0)
    texts = [t.get_text() for t in ax.texts]
    assert "both: 9.00 ± 6.00 (n=3), off the axis" in texts and "n=3" in texts
    assert drawn["both weighted"] == [(1500.0, 9.0), (3000.0, 3.0)]  # the value, not the edge
