"""One frame's processing, in a worker process: ground truth, boxes, baseline and crops of
its objects (`process_frame`), and the identity of every file it reads (`FrameInputs`),
which keys its saved result."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cdr.data import layouts
from cdr.data.baseline import DISPARITY_SUFFIXES, baseline_depth
from cdr.data.boxes import Box, frame_boxes
from cdr.data.crops import CropSpec, crop_frames
from cdr.data.frame import Frame
from cdr.data.lidar import band_mean, box_distance, lidar_pixels, non_finite_points
from cdr.data.memo import settled, signatures
from cdr.data.readers import read_image_rgb, read_velodyne
from cdr.data.spec import DataSpec
from cdr.errors import DataError
from cdr.io import file_identity

#: the frames' inputs found in this process (`FrameInputs`): (the spec's file settings,
#: frame) -> (layout folders' signatures, files, their signatures, inputs)
_FOUND: dict = {}


@dataclass
class FrameResult:
    """What one worker returns for one frame."""
    frame_key: str
    rows: list[dict] = field(default_factory=list)
    crops: np.ndarray | None = None
    #: per dropped object: (reason, message)
    drops: list[tuple[str, str]] = field(default_factory=list)
    #: the frame was left out: (reason, message)
    error: tuple[str, str] | None = None
    #: problems that leave the frame in: (reason, message)
    warnings: list[tuple[str, str]] = field(default_factory=list)
    n_lidar_in_image: int = 0
    #: LIDAR points dropped for a NaN or infinite coordinate
    lidar_not_finite: int = 0
    baseline_invalid: int = 0


def side_file(image_path: Path, frame_key: str, folder: str | None, suffix: str
              ) -> Path | None:
    """A per-frame file in a tree that mirrors the frame keys, or beside the image."""
    if not folder:
        return None
    if folder == "beside":
        return image_path.with_name(image_path.stem + suffix)
    return Path(folder) / f"{frame_key}{suffix}"


def disparity_file(image_path: Path, frame_key: str, folder: str | None) -> Path | None:
    return disparity_lookup(image_path, frame_key, folder)[0]


def disparity_lookup(image_path: Path, frame_key: str, folder: str | None
                     ) -> tuple[Path | None, list[Path]]:
    """The frame's Monodepth2 file (the first of DISPARITY_SUFFIXES found; None without one)
    and the files looked for, in order, up to it."""
    looked_for = []
    for suffix in DISPARITY_SUFFIXES:
        path = side_file(image_path, frame_key, folder, suffix)
        if path is None:
            break
        looked_for.append(path)
        if path.is_file():
            return path, looked_for
    return None, looked_for


class FrameInputs:
    """What each frame's result depends on besides the settings, for one preparation of a
    data set: its role and the identity of every file `process_frame` reads (None for a
    missing one, so adding it is a change too). A stat call per file, and a hash of each
    small text file (those shared by frames, e.g. a raw drive day's calibration, once).

    Within one process a frame whose files (`frame_sources`) all have the signatures they
    had when its inputs were found (cdr.data.memo) gets those inputs again, without looking
    for its files or hashing them again; the layout's folders, which decide where the files
    are looked for, are stat'ed once per preparation."""

    def __init__(self, spec: DataSpec):
        self.spec = spec
        self.text_hashes: dict[Path, str | None] = {}
        #: (layout, root) -> the signatures of its layout folders
        self.folders: dict[tuple[str, str], tuple] = {}

    def __call__(self, ref: layouts.FrameRef) -> dict:
        spec = self.spec
        key = (spec.root, spec.layout, spec.boxes, spec.detections, spec.disparities, ref)
        folders = self._layout_folders(ref)
        found = _FOUND.get(key)
        if found is not None and found[0] == folders and signatures(found[1]) == found[2]:
            return found[3]
        started = time.time_ns()
        sources = frame_sources(spec, ref)
        files = tuple(str(path) for role, value in sources.items() if role != "disparity"
                      for path in (value if isinstance(value, list) else [value])
                      if path is not None)
        stats = signatures(files)
        inputs = self._inputs(ref, sources, dict(zip(files, stats)))
        if settled(folders + stats, started):
            _FOUND[key] = (folders, files, stats, inputs)
        else:
            _FOUND.pop(key, None)
        return inputs

    def _layout_folders(self, ref: layouts.FrameRef) -> tuple:
        where = (ref.layout, ref.root)
        if where not in self.folders:
            self.folders[where] = signatures(layouts.layout_folders(ref))
        return self.folders[where]

    def _inputs(self, ref: layouts.FrameRef, sources: dict, stats: dict) -> dict:
        def stat(path: Path | None):  # file_identity, from the signature taken
            sig = None if path is None else stats[str(path)]
            return None if sig is None else (path.name, sig[2], sig[3])

        def text(path: Path | None):
            if path is None:
                return None
            if path not in self.text_hashes:
                self.text_hashes[path] = file_identity(path, content=True)
            return self.text_hashes[path]

        identity = {"image": stat(sources["image"]), "velodyne": stat(sources["velodyne"]),
                    "calib": [text(p) for p in sources["calib"]]}
        if ref.images:  # two images: left out while it lasts, and removing one is a change
            identity["images"] = [stat(path) for path in sources["images"]]
        if self.spec.boxes == "labels":
            identity["label"] = text(sources["label"])
        else:
            identity["detections"] = text(sources["detections"])
        if self.spec.disparities:
            identity["disparity"] = stat(sources["disparity"])
        return {"frame": [ref.frame_key, ref.source_split, ref.split], "files": identity}


def frame_sources(spec: DataSpec, ref: layouts.FrameRef) -> dict:
    """A frame's files by role, found as `process_frame` finds them: "image", "velodyne",
    "calib" (a list), "images" (those of a frame with two images), "label" or "detections"
    (None without a folder for them), "disparity" and "disparity_candidates"
    (`disparity_lookup`)."""
    files = layouts.frame_files(ref)
    image = files["image"]
    sources = {"image": image, "velodyne": files["velodyne"], "calib": files["calib"],
               "images": [image.with_name(name) for name in ref.images]}
    if spec.boxes == "labels":
        sources["label"] = files.get("label")
    else:
        sources["detections"] = side_file(image, ref.frame_key, spec.detections, ".txt")
    if spec.disparities:
        sources["disparity"], sources["disparity_candidates"] = disparity_lookup(
            image, ref.frame_key, spec.disparities)
    return sources


def check_image_fits_calibration(frame: Frame, width: int, height: int) -> None:
    """DataError when the decoded image cannot be the one the calibration describes.

    The raw layout's calibration states the size (S_rect_02): it must match exactly. In any
    layout the principal point must lie in the middle half of the image along each axis,
    |cx - W/2| <= W/4 and |cy - H/2| <= H/4: real cameras put it within a few per cent of the
    centre (KITTI: under 4 %, cropped frames included), while an image of another size or
    camera (a 640x480 image with KITTI's cx = 609.6) puts it far off or outside."""
    if frame.image_size is not None and frame.image_size != (width, height):
        raise DataError(frame.image_path, f"image is {width}x{height}, calibration says "
                        f"{frame.image_size[0]}x{frame.image_size[1]}", "size_mismatch")
    cx, cy = frame.principal_point
    if abs(cx - width / 2) > width / 4 or abs(cy - height / 2) > height / 4:
        raise DataError(frame.image_path, f"image is {width}x{height} but the principal point "
                        f"({cx:.1f}, {cy:.1f}) of {frame.calib_path} is not in its middle half "
                        "(|cx - W/2| <= W/4, |cy - H/2| <= H/4): image and calibration do not "
                        "belong together", "size_mismatch")


def process_frame(spec: DataSpec, crop: CropSpec, ref: layouts.FrameRef) -> FrameResult:
    """Ground truth, baseline and crops of one frame's objects. Never raises on bad data:
    problems come back in the result."""
    result = FrameResult(frame_key=ref.frame_key)
    try:
        layouts.check_one_image(ref)
        frame = layouts.load_frame(ref)
        image = read_image_rgb(frame.image_path)
        height, width = image.shape[:2]
        check_image_fits_calibration(frame, width, height)
        points = _finite_points(read_velodyne(frame.velodyne_path), frame.velodyne_path,
                                result)

        boxes = _frame_boxes(spec, frame, width, height, result)
        lidar = lidar_pixels(points, frame.velo_to_image(), width, height, spec.depth_value)
        result.n_lidar_in_image = int((lidar.value > 0).sum())
        base = None
        disp_path = disparity_file(frame.image_path, frame.frame_key, spec.disparities)
        if disp_path is not None:
            base = baseline_depth(disp_path, width, height)
            result.baseline_invalid = base.n_invalid
        kept: list[Box] = []
        for box in boxes:
            gt = band_mean(lidar.in_box(box.x1, box.y1, box.x2, box.y2), spec.max_depth,
                           spec.min_depth, spec.margin)
            if gt.reason:
                result.drops.append((gt.reason, f"{frame.frame_key}: box ({box.x1}, {box.y1}, "
                                     f"{box.x2}, {box.y2}) has no ground truth ({gt.reason})"))
                continue
            baseline = float("nan")
            if base is not None:
                baseline = box_distance(base.depth, box.x1, box.y1, box.x2, box.y2,
                                        spec.max_depth, spec.min_depth, spec.margin).distance
            kept.append(box)
            result.rows.append({
                "frame_key": frame.frame_key, "frame": frame.frame, "drive": frame.drive,
                "source_split": frame.source_split, "split": frame.split,
                "image": frame.image_path.relative_to(Path(spec.root)).as_posix(),
                "width": width, "height": height, "cls": box.cls, "label_type": box.label_type,
                "box_source": box.box_source, "conf": box.conf, "truncated": box.truncated,
                "occluded": box.occluded, "label_z": box.label_z, "x1": box.x1, "y1": box.y1,
                "x2": box.x2, "y2": box.y2, "fx": frame.fx, "fy": frame.fy,
                "distance": gt.distance, "n_lidar": gt.n_values, "baseline": baseline})
        result.crops = crop_image_boxes(image, [(b.x1, b.y1, b.x2, b.y2) for b in kept], crop)
    except DataError as err:
        result.rows, result.crops = [], None
        result.error = (err.reason, str(err))
    return result


def _frame_boxes(spec: DataSpec, frame: Frame, width: int, height: int,
                 result: FrameResult) -> list[Box]:
    """The frame's boxes from its labels or detections; every object left out is a drop."""

    def on_drop(reason, message):
        result.drops.append((reason, message))

    if spec.boxes == "labels":
        if frame.label_path is None:
            raise DataError(frame.image_path, "this layout has no label files; use "
                            "data.boxes=detections", "missing_label")
        return frame_boxes("labels", frame.label_path, width, height, on_drop)
    det_path = side_file(frame.image_path, frame.frame_key, spec.detections, ".txt")
    boxes = frame_boxes("detections", det_path, width, height, on_drop, spec.conf_threshold)
    if boxes is None:
        result.drops.append(("frame_without_detections", f"{det_path}: no detections"))
    return boxes or []


def _finite_points(points: np.ndarray, path: Path, result: FrameResult) -> np.ndarray:
    """The scan without its points with a NaN or infinite coordinate, which are counted and
    listed as a problem; a scan without a finite point leaves the frame out."""
    bad = non_finite_points(points)
    if bad.size == 0:
        return points
    first = ", ".join(f"{v:g}" for v in points[bad[0], :3])
    if bad.size == len(points):
        raise DataError(path, f"all {len(points)} points have a NaN or infinite coordinate "
                        f"(first: ({first}))", "corrupt_velodyne")
    result.lidar_not_finite = int(bad.size)
    result.warnings.append(("lidar_not_finite", f"{path}: {bad.size} of {len(points)} points "
                            f"have a NaN or infinite coordinate (first: point {bad[0]}, "
                            f"({first})); dropped"))
    return np.delete(points, bad, axis=0)


def crop_image_boxes(image: np.ndarray, boxes: list[tuple[int, int, int, int]], crop: CropSpec
                     ) -> np.ndarray:
    """uint8 (N, 3, S, S) crops of integer boxes in one (H, W, 3) RGB image."""
    if not boxes:
        return np.zeros((0, 3, crop.side, crop.side), dtype=np.uint8)
    # a channels-last view, no copy: the uint8 resize kernel is fastest on it
    frame = torch.from_numpy(image).permute(2, 0, 1)[None]
    b = torch.tensor(boxes, dtype=torch.int64)
    with torch.no_grad():
        out = crop_frames(frame, b, torch.zeros(len(b), dtype=torch.int64), crop)
    return out.numpy()
