"""File reading and atomic writing shared by the data layer.

Every reader raises `DataError` with one line that names the file and what is wrong, so
callers can skip the frame or object, list it in the summary, or stop under `strict`."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from cdr.errors import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_image_rgb(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file into an (H, W, 3) uint8 RGB array.

    OpenCV decodes to BGR; the conversion happens here, once, so every array in the project
    is RGB."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "image file is missing", "missing_image")
    buf = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise DataError(path, "not a decodable image (corrupt or unknown format)", "corrupt_image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI velodyne scan: float32 (x, y, z, reflectance) records, 16 bytes each."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "velodyne file is missing", "missing_velodyne")
    size = path.stat().st_size
    if size == 0:
        raise DataError(path, "velodyne file is empty (0 bytes)", "empty_velodyne")
    if size % 16:
        raise DataError(
            path, f"size {size} bytes is not a multiple of 16 (float32 x, y, z, r records)",
            "corrupt_velodyne")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def read_text_lines(path: str | os.PathLike, missing_reason: str = "missing_file") -> list[str]:
    """Lines of a text file without their endings; LF and CRLF both work."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file is missing", missing_reason)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise DataError(path, f"not UTF-8 text ({err.reason} at byte {err.start})") from None
    return text.splitlines()


def read_key_value_file(path: str | os.PathLike) -> dict[str, np.ndarray | str]:
    """Parse a KITTI calibration file (`key: v1 v2 ...` per line, as Monodepth2's
    `read_calib_file`): numeric values become float64 arrays, other values stay strings."""
    data: dict[str, np.ndarray | str] = {}
    for n, line in enumerate(read_text_lines(path, "missing_calib"), start=1):
        if not line.strip():
            continue
        if ":" not in line:
            raise DataError(path, f"line {n} has no 'key: values' form", "bad_calib")
        key, value = line.split(":", 1)
        value = value.strip()
        try:
            data[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            data[key.strip()] = value
    return data


def calib_matrix(calib: dict, key: str, shape: tuple[int, int], path: str | os.PathLike
                 ) -> np.ndarray:
    """`calib[key]` reshaped to `shape`, or a DataError naming the file and the key."""
    if key not in calib:
        raise DataError(path, f"calibration has no {key}", "bad_calib")
    value = calib[key]
    size = shape[0] * shape[1]
    if isinstance(value, str) or value.size != size:
        got = "text" if isinstance(value, str) else f"{value.size} numbers"
        raise DataError(path, f"{key} must have {size} numbers, got {got}", "bad_calib")
    if not np.isfinite(value).all():
        bad = value[~np.isfinite(value)][0]
        raise DataError(path, f"{key} has a non-finite value ({bad})", "bad_calib")
    return value.reshape(shape)


def projection_matrix(calib: dict, key: str, path: str | os.PathLike) -> np.ndarray:
    """The 3x4 camera projection `calib[key]`, with positive focal lengths P[0,0] (fx) and
    P[1,1] (fy): a zero or negative focal would turn every distance into nonsense."""
    P = calib_matrix(calib, key, (3, 4), path)
    for name, value in (("fx", P[0, 0]), ("fy", P[1, 1])):
        if not value > 0:
            raise DataError(path, f"{key} focal length {name} = {float(value)} is not "
                            "positive", "bad_calib")
    return P
