"""comparison.md: the model beside the pinhole priors and the baseline, per class and per bin."""

from __future__ import annotations

from cdr.experiment.results import comparison_table


def _part(weighted, unweighted, n, per_class, per_bin):
    return {"n": n, "mae_weighted": weighted, "mae_unweighted": unweighted,
            "per_class": per_class, "per_bin": per_bin}


def test_rows_put_each_reference_beside_the_model():
    metrics = _part(2.0, 3.0, 5, {"person": {"mae": 4.0, "count": 1}, "car": {"mae": 1.5, "count": 4},
                                  "bus": {"mae": None, "count": 0}},
                    {"0-10": {"mae": 1.25, "count": 5}, "70-80": {"mae": None, "count": 0}})
    metrics["prior"] = _part(2.5, 3.5, 5, {"person": {"mae": 5.0, "count": 1},
                                           "car": {"mae": 1.875, "count": 4}},
                             {"0-10": {"mae": 2.5, "count": 5}})
    metrics["prior_kitti"] = {"n": 0}  # absent: no column
    # the baseline on 4 of the 5 objects (no person has one)
    metrics["baseline"] = _part(1.0, 1.0, 4, {"car": {"mae": 1.0, "count": 4}},
                                {"0-10": {"mae": 1.0, "count": 4}})
    lines = comparison_table(metrics).splitlines()
    assert lines[2] == ("|  | n | CDR | prior, training heights | n (baseline) | "
                        "Monodepth2-like |")
    body = lines[4:]
    assert body == ["| weighted | 5 | 2.00 | 2.50 | 4 | 1.00 |",
                    "| unweighted | 5 | 3.00 | 3.50 | 4 | 1.00 |",
                    "| person | 1 | 4.00 | 5.00 | 0 |  |",
                    "| car | 4 | 1.50 | 1.88 | 4 | 1.00 |",
                    "| 0-10 m | 5 | 1.25 | 2.50 | 4 | 1.00 |"]  # empty class and bin left out
