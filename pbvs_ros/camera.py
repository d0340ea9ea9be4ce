"""Pinhole camera intrinsics and projection (optical frame: z forward, x right, y down)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """fx, fy, cx, cy in pixels; width, height in pixels. Defaults: 640x480, f = 800 px."""

    fx: float = 800.0
    fy: float = 800.0
    cx: float = 319.5
    cy: float = 239.5
    width: int = 640
    height: int = 480

    @property
    def K(self) -> np.ndarray:
        """The (3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> "CameraIntrinsics":
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))


def project(intrinsics: CameraIntrinsics, c_points: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of points (N, 3) given in the camera optical frame (z > 0)."""
    c_points = np.atleast_2d(c_points)
    z = c_points[:, 2]
    return np.stack(
        [intrinsics.fx * c_points[:, 0] / z + intrinsics.cx, intrinsics.fy * c_points[:, 1] / z + intrinsics.cy],
        axis=1,
    )
