"""The built-in synthetic data set: driving scenes in the KITTI object layout, with YOLO
detection files and Monodepth2 disparity files beside them (conf/data/synthetic*.yaml).

Scenes are sampled (`scene`, `shapes`), seen by a pinhole camera (`render`, `surface`), a
64-beam LIDAR (`scanner`), a detector (`detector`) and a depth network (`monodepth`), and
written as KITTI files (`formats`, `dataset`). `ensure_dataset` is the entry point; the CLI is
`python -m cdr.synthetic <preset>`."""

from cdr.synthetic.dataset import ensure_dataset
from cdr.synthetic.params import ParamsError, check_params

__all__ = ["ParamsError", "check_params", "ensure_dataset"]
