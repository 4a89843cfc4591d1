"""The frame record: one camera frame with everything preparation needs, whichever layout
(KITTI object split, KITTI raw, synthetic) it came from."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Frame:
    #: unique across drives: object split "000123"; raw "2011_09_26/2011_09_26_drive_0001_sync/0000000123"
    frame_key: str
    #: the frame's name as in its file names ("000123", "0000000123")
    frame: str
    #: raw layout: the drive folder ("2011_09_26_drive_0001_sync"); object split: ""
    drive: str
    image_path: Path
    velodyne_path: Path
    #: the calibration file(s) the matrices came from, for error messages
    calib_path: Path
    #: 3x4 rectified projection of the left colour camera (P2 / P_rect_02)
    P: np.ndarray
    #: 3x3 rectifying rotation (R0_rect / R_rect_00)
    R0: np.ndarray
    #: 3x4 velodyne -> camera (Tr_velo_to_cam / [R|T] of calib_velo_to_cam)
    velo_to_cam: np.ndarray
    #: (width, height) the LIDAR is projected into; None: the decoded image's own size
    image_size: tuple[int, int] | None = None
    label_path: Path | None = None
    #: "pool" or "test": the frame's role in the experiment (split lists)
    source_split: str = "pool"
    #: where the frame was listed: the split-list file ("eigen/test_files.txt") or the layout
    #: folder ("training") when no list is given
    split: str = "training"

    @property
    def fx(self) -> float:
        """Focal length in pixels along x (P[0, 0])."""
        return float(self.P[0, 0])

    @property
    def fy(self) -> float:
        return float(self.P[1, 1])

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in pixels: P[0, 2], P[1, 2] of the rectified projection (its last row is
        (0, 0, 1, t))."""
        return float(self.P[0, 2]), float(self.P[1, 2])

    def velo_to_image(self) -> np.ndarray:
        """3x4 matrix taking homogeneous velodyne points to image coordinates:
        P · R0 · T_velo->cam (Monodepth2's P_velo2im)."""
        R0 = np.eye(4)
        R0[:3, :3] = self.R0
        T = np.vstack([self.velo_to_cam, [0.0, 0.0, 0.0, 1.0]])
        return self.P @ R0 @ T

