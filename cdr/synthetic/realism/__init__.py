"""The realism report: the synthetic world beside real KITTI frames, statistic by statistic.

    python -m cdr.synthetic.realism --real KITTI_OBJECT_ROOT [--synthetic ROOT|PRESET]
        --out FOLDER [--cache DIR] [--workers N]

Both sides go through the project's own preparation (`cdr.data.prepare`): the same integer
boxes, the same LIDAR ground truth (PAPER.md's band mean of velodyne x, "distance" below; not
the label's z), so a difference in the report is a difference of the worlds, not of the
measurement. Per class (and over all objects): the label's 3D dimensions, the implied height
d · h_box / f_y from label boxes and (where the root has them) detection boxes, box width,
height, aspect ratio and distance (quantiles and the two-sample Kolmogorov-Smirnov statistic
with its critical value at α = 0.01), truncation and occlusion shares, histograms of the
viewing angle alpha and of rotation_y, and colour and contrast statistics of the box crops.
Writes realism.json, realism.md and crops.png into FOLDER (each atomically).

Modules: `stats` (KS test, quantiles, crop colour and contrast), `objects` (one root's
prepared objects), `compare` (the two sides per class), `markdown` and `picture` (realism.md
and crops.png), `report` (all of it for two roots); `__main__` is the command line."""

from cdr.synthetic.realism.compare import compare, side_summary
from cdr.synthetic.realism.markdown import format_markdown
from cdr.synthetic.realism.objects import (
    detection_objects,
    implied_height,
    label_objects,
    prepare_root,
)
from cdr.synthetic.realism.picture import crops_picture
from cdr.synthetic.realism.report import realism_report
from cdr.synthetic.realism.stats import crop_statistics, ks_critical, ks_statistic

__all__ = ["compare", "crop_statistics", "crops_picture", "detection_objects",
           "format_markdown", "implied_height", "ks_critical", "ks_statistic", "label_objects",
           "prepare_root", "realism_report", "side_summary"]
