"""The physics prior reported beside every result: the pinhole distance of a box,

    d = f_y · H_c / h_box,

with f_y the focal length in pixels (each object's own calibration), h_box the box height in
pixels and H_c a real-world height per class. A model that does not beat it has learnt less
than the box height already tells.

Two sets of heights:
- fitted on the training split (`fit_heights`): per class the median of d · h_box / f_y over
  the training objects (originals, not oversampled copies), so the prior uses exactly the
  data the model was trained on; a class absent from training takes KITTI's height;
- KITTI's (`KITTI_HEIGHTS`), fixed: the class means of KITTI's 3D labels (car 1.53 m,
  pedestrian 1.76 m, cyclist 1.74 m, truck 3.25 m, tram 3.53 m; van 2.21 m counts as car
  here, as the class table maps it). KITTI has no bus or motorcycle class: those take
  nuScenes' mean box heights (bus 3.47 m, motorcycle 1.47 m, the anchor sizes of its
  detection benchmark)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from cdr.classes import CLASS_NAMES, NUM_CLASSES

#: metres per class, in class-id order of cdr.classes (see the module docstring)
KITTI_HEIGHTS: dict[str, float] = {"person": 1.76, "bicycle": 1.74, "car": 1.53,
                                   "motorcycle": 1.47, "bus": 3.47, "train": 3.53,
                                   "truck": 3.25}
#: the names the priors carry in metrics, predictions and logs
PRIOR_NAMES = {"prior": "pinhole prior (training heights)",
               "prior_kitti": "pinhole prior (KITTI heights)"}


def kitti_heights() -> list[float]:
    """KITTI_HEIGHTS as a list in class-id order."""
    return [KITTI_HEIGHTS[name] for name in CLASS_NAMES]


def fit_heights(distance: np.ndarray, box_height: np.ndarray, fy: np.ndarray,
                cls: np.ndarray) -> list[float]:
    """Per class the median of d · h_box / f_y (metres); KITTI's height for a class without
    objects. Inputs are the training objects (one entry per original)."""
    distance, box_height, fy, cls = (np.asarray(a, dtype=np.float64).reshape(-1)
                                     for a in (distance, box_height, fy, cls))
    if not len(distance) == len(box_height) == len(fy) == len(cls):
        raise ValueError("fit_heights: distance, box_height, fy and cls differ in length")
    implied = distance * box_height / fy
    heights = kitti_heights()
    for c in range(NUM_CLASSES):
        of_class = (cls == c) & np.isfinite(implied) & (box_height > 0)
        if of_class.any():
            heights[c] = float(np.median(implied[of_class]))
    return heights


def prior_distance(heights: Sequence[float] | torch.Tensor, box_height: torch.Tensor,
                   fy: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
    """d = f_y · H_c / h_box in metres, per object (NaN where the box has no height)."""
    table = torch.as_tensor(heights, dtype=torch.float64, device=box_height.device)
    if table.shape != (NUM_CLASSES,):
        raise ValueError(f"heights: need {NUM_CLASSES} values, got {tuple(table.shape)}")
    h = box_height.double()
    d = fy.double() * table[cls.long()] / h
    return torch.where(h > 0, d, torch.full_like(d, float("nan"))).float()
