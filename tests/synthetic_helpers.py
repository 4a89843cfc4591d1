"""Helpers of tests/test_synthetic.py: the presets' parameters, measurements made through the
project's own preparation (so synthetic and real frames are measured alike), and the look
picture.

    python tests/synthetic_helpers.py SYNTHETIC_ROOT OUT.png   # 3 synthetic beside 3 real
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from omegaconf import OmegaConf

from cdr.classes import CLASS_NAMES
from cdr.data.crops import CropSpec
from cdr.data.kitti_object import list_frame_ids, split_root
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_image_rgb
from cdr.synthetic.presets import load_data_preset

ROOT = Path(__file__).resolve().parents[1]
SHARED_KITTI = ROOT.parent / "shared" / "data" / "kitti" / "object"

#: class-mean object heights in metres, the prior's H_class: KITTI training-set label means
#: (car: Car and Van by their counts, 28 742 x 1.53 m and 2 914 x 2.21 m; truck: Truck;
#: person: Pedestrian; bicycle: Cyclist with rider; train: Tram); bus and motorcycle (with
#: rider) from vehicle data, as the synthetic sizes
CLASS_MEAN_HEIGHT = {"person": 1.76, "bicycle": 1.74, "car": 1.59, "motorcycle": 1.55,
                     "bus": 3.15, "train": 3.53, "truck": 3.25}


def preset_params(name: str = "synthetic_tiny", **changes) -> dict:
    """A preset's `synthetic` block as a plain dict, with top-level keys changed."""
    params = OmegaConf.to_container(load_data_preset(name).synthetic, resolve=True)
    params.update(changes)
    return params


def prepared_table(root: Path, cache: Path, boxes: str, name: str):
    """The object table that `prepare` builds from a KITTI-layout root; synthetic roots bring
    their detections and disparities."""
    training = split_root(root)
    spec = DataSpec(name=name, root=str(root), boxes=boxes,
                    detections=str(training / "yolo") if (training / "yolo").is_dir() else None,
                    disparities=(str(training / "monodepth2")
                                 if (training / "monodepth2").is_dir() else None),
                    cache_dir=str(cache), num_workers=0)
    return prepare(spec, CropSpec()).load_table()


def pinhole_errors(table) -> np.ndarray:
    """|d - LIDAR distance| of the pinhole prior d = f_y · H_class / h_box per object."""
    heights = np.array([CLASS_MEAN_HEIGHT[CLASS_NAMES[c]] for c in table["cls"]])
    prior = table["fy"] * heights / (table["y2"] - table["y1"])
    return np.abs(prior - table["distance"])


def baseline_errors(table) -> tuple[np.ndarray, np.ndarray]:
    """(LIDAR distance, |Monodepth2 baseline - distance|) of the objects that have both."""
    ok = np.isfinite(table["baseline"])
    return table["distance"][ok], np.abs(table["baseline"][ok] - table["distance"][ok])


def write_look_picture(synthetic_root: Path, real_root: Path, out: Path, n: int = 3,
                       ids: list[str] | None = None) -> Path:
    """n synthetic frames (left) beside n real KITTI frames (right), one PNG, labelled."""
    synthetic_ids = ids or list_frame_ids(synthetic_root)[:n]
    real_ids = list_frame_ids(real_root)[1:n + 1]
    rows = []
    for sid, rid in zip(synthetic_ids, real_ids):
        pair = []
        for root, fid, title in ((synthetic_root, sid, "synthetic"), (real_root, rid, "KITTI")):
            img = read_image_rgb(split_root(root) / "image_2" / f"{fid}.png")
            img = cv2.resize(img, (1242, 375), interpolation=cv2.INTER_AREA)
            cv2.putText(img, f"{title} {fid}", (12, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9,
                        (255, 255, 0), 2, cv2.LINE_AA)
            pair.append(img)
        rows.append(np.concatenate([pair[0], np.full((375, 8, 3), 255, np.uint8), pair[1]],
                                   axis=1))
    picture = np.concatenate(rows, axis=0)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    return out


if __name__ == "__main__":
    print(write_look_picture(Path(sys.argv[1]), SHARED_KITTI, Path(sys.argv[2])))
