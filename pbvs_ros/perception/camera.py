"""Pinhole camera intrinsics, lens distortion and projection (optical frame: z forward, x right, y down).

A sensor_msgs/CameraInfo is checked here before it is used: K must be a camera matrix (finite,
fx, fy > 0, no skew, last row 0 0 1), D finite and of a length its `distortion_model` takes in
OpenCV (plumb_bob and rational_polynomial are OpenCV's one pinhole model with 4, 5, 8, 12 or
14 coefficients; equidistant is its fisheye model, 4). D all zero (or empty) is no distortion,
whatever the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# coefficients OpenCV's undistortion takes per ROS distortion_model (cv2.undistortPoints refuses
# other lengths of its pinhole model; cv2.fisheye takes exactly k1..k4)
DISTORTION_LENGTHS = {"plumb_bob": (4, 5, 8, 12, 14), "rational_polynomial": (4, 5, 8, 12, 14), "equidistant": (4,)}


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


@dataclass(frozen=True, eq=False)
class Distortion:
    """Lens distortion: a ROS distortion_model and its non-zero OpenCV coefficients (n,)."""

    model: str
    coefficients: np.ndarray


def camera_matrix_intrinsics(K: np.ndarray, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics of a (3, 3) camera matrix; ValueError naming what makes it none."""
    K = np.asarray(K, dtype=float).reshape(3, 3)
    text = K.reshape(-1).tolist()
    if not np.all(np.isfinite(K)):
        raise ValueError(f"K is not finite: {text}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K needs fx > 0 and fy > 0: {text}")
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"K must be [fx 0 cx, 0 fy cy, 0 0 1] (skew is not modelled): {text}")
    return CameraIntrinsics.from_K(K, width, height)


def lens_distortion(model: str, coefficients) -> Distortion | None:
    """The Distortion of a CameraInfo's distortion_model and D; None when D is empty or all zero.

    ValueError naming the reason for non-finite coefficients, an unknown model with non-zero D,
    or a length OpenCV does not take for the model.
    """
    d = np.asarray(coefficients, dtype=float).reshape(-1)
    if not np.all(np.isfinite(d)):
        raise ValueError(f"D is not finite: {d.tolist()}")
    if not np.any(d):
        return None
    if model not in DISTORTION_LENGTHS:
        raise ValueError(f"distortion_model {model!r} is not one of {', '.join(DISTORTION_LENGTHS)} and D is not zero")
    lengths = DISTORTION_LENGTHS[model]
    if d.size not in lengths:
        allowed = str(lengths[0]) if len(lengths) == 1 else "one of " + ", ".join(str(n) for n in lengths)
        raise ValueError(f"D has {d.size} coefficients; {model} takes {allowed}")
    return Distortion(model, d)


def undistort_points(intrinsics: CameraIntrinsics, distortion: Distortion | None, uv: np.ndarray) -> np.ndarray:
    """Ideal pinhole pixels (N, 2) of distorted pixels (N, 2): OpenCV's inverse of its lens model.

    A non-finite pixel stays non-finite (NaN): OpenCV's fisheye undistortion can turn NaN or inf
    into a finite pixel, which would pass every later check on the blobs.
    """
    if distortion is None or len(uv) == 0:
        return uv
    K = intrinsics.K
    points = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
    if distortion.model == "equidistant":
        ideal = cv2.fisheye.undistortPoints(points, K, distortion.coefficients, P=K).reshape(-1, 2)
    else:
        ideal = cv2.undistortPoints(points, K, distortion.coefficients, P=K).reshape(-1, 2)
    ideal[~np.all(np.isfinite(points.reshape(-1, 2)), axis=1)] = np.nan
    return ideal


def project(intrinsics: CameraIntrinsics, c_points: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of points (N, 3) given in the camera optical frame (z > 0)."""
    c_points = np.atleast_2d(c_points)
    z = c_points[:, 2]
    return np.stack(
        [intrinsics.fx * c_points[:, 0] / z + intrinsics.cx, intrinsics.fy * c_points[:, 1] / z + intrinsics.cy],
        axis=1,
    )
