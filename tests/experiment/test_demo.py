"""The demo (`make train`: frozen pretrained EfficientNet-Lite0 features, the CDR head) beats
the pinhole prior with class heights fitted on the training split, on the synthetic test
split, in each of three seeds. Slow: it generates the 1000-frame demo data set and trains three
times (CDR_TEST_CACHE=<dir> reuses generated data across sessions)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from cdr.classes import CLASS_NAMES, NUM_CLASSES
from cdr.data.table import read_table
from cdr.method.prior import KITTI_HEIGHTS


def training_heights_prior_mae(table, split: dict) -> float:
    """The prior recomputed from the run's own split: per class the median of d · h / f_y over
    the training originals, then d = f_y · H_c / h on the test objects (the plain MAE)."""
    row = {int(i): k for k, i in enumerate(table["object_id"])}
    train = [row[i] for i, copy in zip(split["train"], split["train_is_copy"]) if not copy]
    h = table["y2"] - table["y1"]
    implied = table["distance"] * h / table["fy"]
    heights = [KITTI_HEIGHTS[name] for name in CLASS_NAMES]
    for c in range(NUM_CLASSES):
        of_class = [r for r in train if table["cls"][r] == c]
        if of_class:
            heights[c] = float(np.median(implied[of_class]))
    test = [row[i] for i in split["test"]]
    prior = table["fy"][test] * np.array([heights[c] for c in table["cls"][test]]) / h[test]
    return float(np.mean(np.abs(prior - table["distance"][test])))


@pytest.mark.slow
# measured on the version-2 synthetic world: CDR 3.406 / 3.306 / 3.290 m against the prior's
# 3.411 / 3.417 / 3.416 m (seeds 0, 1, 2); seed 0's margin is 5 mm
def test_the_demo_beats_the_pinhole_prior_in_three_seeds(tmp_path, test_cache):
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "experiment=demo", "seed=0,1,2",
           f"paths.cache_dir={test_cache}", f"paths.log_dir={tmp_path / 'logs'}",
           f"hydra.sweep.dir={tmp_path / 'sweep'}", "trainer.enable_progress_bar=false"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for job in ("0", "1", "2"):
        result = json.loads((tmp_path / "sweep" / job / "metrics.json").read_text())
        metrics = result["metrics"]
        split = json.loads((tmp_path / "sweep" / job / "split.json").read_text())
        table = read_table(result["run"]["data"]["table"])
        prior = metrics["prior"]["mae_weighted"]
        assert metrics["prior"]["n"] == metrics["n"] == len(split["test"])
        assert prior == pytest.approx(training_heights_prior_mae(table, split), rel=1e-4)
        print(f"demo seed {job}: CDR {metrics['mae_weighted']:.3f} m, pinhole prior "
              f"{prior:.3f} m, Monodepth2-like {metrics['baseline']['mae_weighted']:.3f} m")
        assert metrics["per_class"]["car"]["mae"] < metrics["prior"]["per_class"]["car"]["mae"]
    # the sweep table carries the prior beside the runs
    assert "pinhole prior (training heights)" in (tmp_path / "sweep" / "sweep_results.md"
                                                  ).read_text()
    for job in ("0", "1", "2"):
        metrics = json.loads((tmp_path / "sweep" / job / "metrics.json").read_text())["metrics"]
        assert metrics["mae_weighted"] < metrics["prior"]["mae_weighted"]
