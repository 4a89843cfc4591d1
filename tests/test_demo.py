"""The demo (`make train`) beats the synthetic Monodepth2 baseline and the pinhole prior on the
synthetic test split. Slow: it generates the 1000-frame demo data set and trains for a few
minutes (CDR_TEST_CACHE=<dir> reuses generated data across sessions)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest
from conftest import ROOT

from cdr.classes import KITTI_TYPE_TO_CLASS
from cdr.data.boxes import read_labels
from cdr.data.synthetic.params import GENERATOR_VERSION
from cdr.data.table import read_table


def pinhole_prior_mae(table, root) -> float:
    """d = f_y · H_class / h_box with the class-mean label heights of the pool frames,
    against the LIDAR ground truth of the test objects (the plain, weighted MAE)."""
    heights = defaultdict(list)
    for frame in sorted(set(table["frame"][table["source_split"] == "pool"])):
        for obj in read_labels(root / "training" / "label_2" / f"{frame}.txt"):
            if obj.type in KITTI_TYPE_TO_CLASS:
                heights[KITTI_TYPE_TO_CLASS[obj.type]].append(obj.dimensions[0])
    mean_height = {c: float(np.mean(h)) for c, h in heights.items()}
    test = table["source_split"] == "test"
    h_box = (table["y2"] - table["y1"])[test]
    prior = table["fy"][test] * np.array([mean_height[c] for c in table["cls"][test]]) / h_box
    return float(np.mean(np.abs(prior - table["distance"][test])))


@pytest.mark.slow
def test_demo_beats_the_baseline_and_the_pinhole_prior(tmp_path, test_cache):
    cmd = [sys.executable, str(ROOT / "train.py"), "experiment=demo",
           f"paths.cache_dir={test_cache}", f"paths.log_dir={tmp_path / 'logs'}",
           f"hydra.run.dir={tmp_path / 'run'}", "trainer.enable_progress_bar=false"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "run" / "metrics.json").read_text())
    metrics = result["metrics"]
    table = read_table(result["run"]["data"]["table"])
    root = test_cache / "synthetic" / f"synthetic_demo-v{GENERATOR_VERSION}-s0"
    prior = pinhole_prior_mae(table, root)
    baseline = metrics["baseline"]["mae_weighted"]
    cdr_on_baseline_objects = metrics["baseline"]["cdr_on_same_objects"]["mae_weighted"]
    print(f"demo: CDR {metrics['mae_weighted']:.3f} m, Monodepth2 baseline {baseline:.3f} m "
          f"(CDR on its objects {cdr_on_baseline_objects:.3f} m), pinhole prior {prior:.3f} m")
    assert metrics["mae_weighted"] < prior
    assert cdr_on_baseline_objects < baseline
