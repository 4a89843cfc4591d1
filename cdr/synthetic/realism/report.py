"""The realism report of two roots: both measured, compared, and written as realism.json,
realism.md and crops.png."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cdr.data.kitti_object import split_root
from cdr.io import atomic_write_json, atomic_write_text
from cdr.synthetic.realism.compare import compare
from cdr.synthetic.realism.markdown import format_markdown
from cdr.synthetic.realism.objects import detection_objects, label_objects, prepare_root
from cdr.synthetic.realism.picture import crops_picture, write_png
from cdr.synthetic.realism.stats import ANGLE_BINS, KS_ALPHA, QUANTILES


def realism_report(real_root: Path, synthetic_root: Path, out: Path, cache_dir: Path,
                   num_workers: int = 0) -> dict:
    """Measure both roots, write realism.json, realism.md and crops.png into `out`."""
    real_root, synthetic_root, out = Path(real_root), Path(synthetic_root), Path(out)
    real = label_objects(real_root, prepare_root(real_root, "labels", cache_dir, num_workers))
    syn = label_objects(synthetic_root, prepare_root(synthetic_root, "labels", cache_dir,
                                                     num_workers))
    detections = None
    if (split_root(synthetic_root) / "yolo").is_dir():
        detections = detection_objects(prepare_root(synthetic_root, "detections", cache_dir,
                                                    num_workers))
    report = compare(syn, real, detections)
    meta = {"real": str(real_root), "synthetic": str(synthetic_root),
            "distance": "LIDAR ground truth (prepare: band mean of velodyne x)",
            "ks_alpha": KS_ALPHA, "quantiles": list(QUANTILES),
            "angle_bins_deg": np.degrees(ANGLE_BINS).round(1).tolist()}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "realism.json", {"meta": meta, "classes": report})
    atomic_write_text(out / "realism.md", format_markdown(report, meta))
    write_png(out / "crops.png", crops_picture([("synthetic", synthetic_root, syn),
                                                ("KITTI", real_root, real)]))
    return report
