"""Which frames a data set has, and their roles (pool / test), for each layout.

Split lists: Monodepth2's format for the raw layout (`2011_09_26/2011_09_26_drive_0001_sync
123 l`; `r` lines are the right camera and are skipped, counted), KITTI ImageSets-style id
lists (`000123`) for the object layout. Without any list every frame is pool."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cdr.data.kitti_object import (
    LAYOUT_FOLDER,
    images_by_stem,
    list_frame_ids,
    object_frame,
    object_frame_files,
    split_root,
)
from cdr.data.kitti_raw import (
    FRAME_DIGITS,
    list_raw_frames,
    raw_frame,
    raw_frame_files,
    raw_frame_key,
)
from cdr.data.readers import read_text_lines
from cdr.errors import DataError

LAYOUTS = ("kitti_object", "kitti_raw")


@dataclass(frozen=True)
class FrameRef:
    """A frame to prepare, before its files are read (cheap to list and to pickle)."""
    layout: str
    root: str
    frame_key: str
    source_split: str
    split: str
    #: the names of the frame's image files where its folder holds more than one (it is then
    #: left out, `check_one_image`); empty for every healthy frame
    images: tuple[str, ...] = ()

    @property
    def parts(self) -> list[str]:
        return self.frame_key.split("/")


def load_frame(ref: FrameRef):
    """The Frame of a reference (reads its calibration; DataError on bad files)."""
    if ref.layout == "kitti_object":
        return object_frame(ref.root, ref.frame_key, ref.source_split, ref.split)
    date, drive, frame = ref.parts
    return raw_frame(ref.root, date, drive, frame, ref.source_split, ref.split)


def frame_files(ref: FrameRef) -> dict:
    """The paths a frame is read from, without reading them: "image", "velodyne", "calib"
    (a list) and, for the object layout, "label"."""
    if ref.layout == "kitti_object":
        return object_frame_files(ref.root, ref.frame_key)
    return raw_frame_files(ref.root, *ref.parts)


def layout_folders(ref: FrameRef) -> list[Path]:
    """The folders whose presence decides where a frame's files are looked for: the object
    layout's `<root>/training/image_2` (`split_root`); the raw layout has none."""
    if ref.layout == "kitti_object":
        return [Path(ref.root) / LAYOUT_FOLDER / "image_2"]
    return []


def check_one_image(ref: FrameRef) -> None:
    """DataError when the frame's folder holds two images for it (000003.png and
    000003.jpg): which one is the frame cannot be told, so it is left out. Scans (.bin),
    labels and calibrations (.txt) have one name each."""
    if len(ref.images) > 1:
        raise DataError(image_folder(ref.layout, ref.root, ref.frame_key),
                        f"frame {ref.frame_key} has {len(ref.images)} images, "
                        f"{' and '.join(ref.images)}; left out (keep one of them)",
                        "two_images")


def _list_name(path: Path) -> str:
    """How a list is named in the table: its last two path parts ('eigen/test_files.txt')."""
    return "/".join(path.parts[-2:])


def _read_list(layout: str, path: Path, report: dict) -> list[str]:
    """Frame keys of one split list, in file order."""
    keys = []
    for n, line in enumerate(read_text_lines(path, "missing_list"), start=1):
        fields = line.split()
        if not fields:
            continue
        if layout == "kitti_object":
            if len(fields) != 1 or not fields[0].isdigit():
                raise DataError(path, f"line {n} is not a frame id ('000123')", "bad_list")
            keys.append(fields[0].zfill(6))
            continue
        if len(fields) != 3 or not fields[1].isdigit() or fields[2] not in ("l", "r"):
            raise DataError(path, f"line {n} is not '<date>/<drive> <frame> l|r'", "bad_list")
        if fields[2] == "r":
            report["skipped_right_camera"] += 1
            continue
        date_drive = fields[0].strip("/").split("/")
        if len(date_drive) != 2:
            raise DataError(path, f"line {n}: '{fields[0]}' is not '<date>/<drive>'", "bad_list")
        keys.append(raw_frame_key(*date_drive, fields[1].zfill(FRAME_DIGITS)))
    return keys


def image_folder(layout: str, root: str, key: str) -> Path:
    """The folder holding a frame's image."""
    if layout == "kitti_object":
        return split_root(root) / "image_2"
    date, drive, _ = key.split("/")
    return Path(root) / date / drive / "image_02" / "data"


class _ImageIndex:
    """The image files of each image folder, listed once (cheaper than a stat per frame and
    suffix): whether a frame is on disk, and whether it has two images."""

    def __init__(self, layout: str, root: str):
        self.layout, self.root, self.folders = layout, root, {}
        #: the object layout's one image folder
        self.image_2 = split_root(root) / "image_2" if layout == "kitti_object" else None

    def images(self, key: str) -> list[str]:
        folder = self.image_2 or image_folder(self.layout, self.root, key)
        if folder not in self.folders:
            self.folders[folder] = images_by_stem(folder) if folder.is_dir() else {}
        return self.folders[folder].get(key.split("/")[-1], [])

    def ref(self, key: str, source_split: str, split: str) -> FrameRef:
        images = self.images(key)
        return FrameRef(self.layout, self.root, key, source_split, split,
                        tuple(images) if len(images) > 1 else ())


def list_frames(spec) -> tuple[list[FrameRef], dict]:
    """The frames of a data set with their roles, and a report of what the lists held:
    right-camera lines skipped, listed frames missing on disk, frames listed twice."""
    report = {"skipped_right_camera": 0, "missing_frames": 0, "listed_twice": 0,
              "missing_examples": []}
    root = str(spec.root)
    index = _ImageIndex(spec.layout, root)
    if not (spec.pool_lists or spec.test_lists):
        if spec.layout == "kitti_object":
            keys = list_frame_ids(root)
        else:
            keys = [raw_frame_key(*t) for t in list_raw_frames(root)]
        split = LAYOUT_FOLDER if spec.layout == "kitti_object" else "all"
        return [index.ref(k, "pool", split) for k in keys], report
    refs, seen = [], set()
    for source_split, lists in (("test", spec.test_lists), ("pool", spec.pool_lists)):
        # test lists first: a frame listed on both sides is test, never trained on
        for path in map(Path, lists):
            for key in _read_list(spec.layout, path, report):
                if key in seen:
                    report["listed_twice"] += 1
                    continue
                seen.add(key)
                if not index.images(key):
                    report["missing_frames"] += 1
                    if len(report["missing_examples"]) < 20:
                        report["missing_examples"].append(f"{path}: {key}")
                    continue
                refs.append(index.ref(key, source_split, _list_name(path)))
    return refs, report
