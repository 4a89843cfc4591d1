"""The data spec: everything preparation depends on, and the hash of its settings that keys
the object table's cache (with the frames' own inputs, `cdr.data.process.FrameInputs`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cdr.data import layouts
from cdr.data.boxes import DEFAULT_CONF_THRESHOLD
from cdr.data.lidar import DEPTH_VALUES, MARGIN, MAX_DEPTH, MIN_DEPTH
from cdr.errors import check_choice
from cdr.io import file_hash, stable_hash

#: in every table's key: bumping it rebuilds the tables made by older content rules
TABLE_CODE_VERSION = 2
BOX_SOURCES = ("labels", "detections")


@dataclass
class DataSpec:
    """Everything preparation depends on (plain Python; Hydra's `data` config maps onto it)."""
    name: str
    root: str
    layout: str = "kitti_object"
    boxes: str = "labels"
    #: folder of YOLO text files (mirroring the frame keys), or "beside" the images
    detections: str | None = None
    #: folder of Monodepth2 `_disp.npy` / `_depth.npy` files, or "beside"; None: no baseline
    disparities: str | None = None
    conf_threshold: float = DEFAULT_CONF_THRESHOLD
    #: split-list files; without any, every frame is pool
    pool_lists: list[str] = field(default_factory=list)
    test_lists: list[str] = field(default_factory=list)
    depth_value: str = "velodyne_x"
    max_depth: float = MAX_DEPTH
    min_depth: float = MIN_DEPTH
    margin: float = MARGIN
    cache_dir: str = "cache"
    num_workers: int = 2
    strict: bool = False

    def __post_init__(self):
        check_choice("layout", self.layout, sorted(layouts.LAYOUTS))
        check_choice("boxes", self.boxes, BOX_SOURCES)
        if self.boxes == "detections" and not self.detections:
            raise ValueError("detections: a folder (or 'beside') is needed with "
                             "data.boxes=detections")
        check_choice("depth_value", self.depth_value, DEPTH_VALUES)
        if self.num_workers < 0:
            raise ValueError(f"num_workers: must be >= 0, got {self.num_workers}")

    def settings_key(self) -> str:
        """Hash of the settings a frame's result depends on, and of the split lists' contents
        (the frames and their files are keyed per frame: `FrameInputs`)."""
        lists = {kind: [(str(p), file_hash(p) if Path(p).is_file() else None) for p in paths]
                 for kind, paths in (("pool", self.pool_lists), ("test", self.test_lists))}
        return stable_hash({
            "root": str(Path(self.root).resolve()), "layout": self.layout, "boxes": self.boxes,
            "detections": _resolved(self.detections), "disparities": _resolved(self.disparities),
            "conf_threshold": self.conf_threshold, "lists": lists,
            "depth": [self.depth_value, self.max_depth, self.min_depth, self.margin],
            "version": TABLE_CODE_VERSION})


def _resolved(folder: str | None) -> str | None:
    if folder in (None, "", "beside"):
        return folder or None
    return str(Path(folder).resolve())
