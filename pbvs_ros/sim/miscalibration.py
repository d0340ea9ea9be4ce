"""Calibration errors: the camera model the controller is told is not the true one.

The sim renders with the true intrinsics and mounts the camera at the true hand-eye transform;
what it publishes (/camera/camera_info) and what the controller is configured with (hand_eye.*)
are the nominal ones. Both errors are off (zero) by default.

- Intrinsics: the published focal lengths are true * (1 + focal), the published principal point
  the true one + (du, dv) px.
- Hand-eye: the true mount is the nominal one composed with the error pose,
  f_M_c_true = f_M_c_nominal @ pose(translation, rotation vector), i.e. the error is expressed in
  the nominal camera frame.
"""
from __future__ import annotations

import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics


def published_intrinsics(true: CameraIntrinsics, focal: float, principal_point: np.ndarray) -> CameraIntrinsics:
    """The intrinsics of /camera/camera_info: fx, fy scaled by (1 + focal), (cx, cy) + principal_point [px]."""
    du, dv = np.asarray(principal_point, float).reshape(2)
    return CameraIntrinsics(
        fx=true.fx * (1.0 + focal), fy=true.fy * (1.0 + focal), cx=true.cx + du, cy=true.cy + dv,
        width=true.width, height=true.height,
    )


def true_hand_eye(f_M_c_nominal: np.ndarray, translation: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """f_M_c_true = f_M_c_nominal @ pose(translation [m], rotation vector [rad]), (4, 4)."""
    error = se3.transform(se3.so3_exp(np.asarray(rotation, float)), np.asarray(translation, float))
    return np.asarray(f_M_c_nominal, float) @ error
