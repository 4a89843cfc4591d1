"""The sim-to-real summary of `make sim2real` (cdr.experiment.sim2real)."""

from __future__ import annotations

import json

import pytest

from cdr.errors import DataError
from cdr.experiment.sim2real import main, summarise


def _metrics(cdr: float, prior: float, kitti: float) -> dict:
    def part(w):
        return {"n": 3, "mae_weighted": w, "mae_unweighted": w + 1,
                "per_class": {"car": {"mae": w, "count": 3}, "bus": {"mae": None, "count": 0}},
                "per_bin": {"0-10": {"mae": w / 2, "count": 3}}}
    return {**part(cdr), "prior": part(prior), "prior_kitti": part(kitti)}


def test_summary_gives_each_seed_and_mean_and_sd(tmp_path):
    for seed, cdr in ((0, 4.0), (1, 5.0)):
        out = tmp_path / f"seed{seed}" / "real"
        out.mkdir(parents=True)
        (out / "metrics.json").write_text(json.dumps({"metrics": _metrics(cdr, 6.0, 7.0)}))
    text = summarise(tmp_path)
    assert "2 models trained on synthetic data, tested on 3 real objects" in text
    assert "| seed0 | 4.00 | 6.00 | 7.00 | 5.00 |" in text
    # mean ± sample sd over the two seeds: 4.5 ± 0.71
    assert "| mean | 4.50 ± 0.71 | 6.00 ± 0.00 | 7.00 ± 0.00 | 5.50 ± 0.71 |" in text
    assert "| car | 3 | 4.50 ± 0.71 | 6.00 ± 0.00 | 7.00 ± 0.00 |" in text
    assert "| bus |" not in text  # no objects: no row
    assert main([str(tmp_path)]) == 0
    assert (tmp_path / "summary.md").read_text() == text


def test_a_folder_without_results_is_one_clear_error(tmp_path):
    with pytest.raises(DataError, match="no seed\\*/real/metrics.json"):
        summarise(tmp_path)
