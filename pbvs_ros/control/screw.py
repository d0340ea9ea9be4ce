"""The screw (Chasles) representation of a rigid transform and its fractional power M^lambda.

The paper's second approach (Figure 7) writes every rigid transform as a rotation by theta about
an axis with unit direction u through a point p, and a translation mu along that axis. A fraction
lambda of the motion keeps the axis and scales theta and mu: that is M^lambda, for every real lambda.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pbvs_ros.control import se3

# The axis point p = (w x v)/|w|^2 is ill-conditioned at small angles: rebuilding the translation
# from it costs |v| eps / angle. Below _TINY_ANGLE there is no axis to speak of (a translation);
# below _SMALL_ANGLE the power scales the twist itself, the same M^lambda without that loss.
_TINY_ANGLE = 1e-12
_SMALL_ANGLE = 1e-6


@dataclass(frozen=True)
class Screw:
    """Rotation `theta` [rad] about the axis (unit `direction`, through `point`) and `mu` [m] along it.

    `point` is the axis point closest to the origin of the frame the transform is written in.
    For a pure translation theta = 0, direction = t / |t| and point = 0; for the identity, also
    mu = 0 and direction = z.
    """

    direction: np.ndarray
    point: np.ndarray
    theta: float
    mu: float


def screw_from_transform(M: np.ndarray) -> Screw:
    """The screw of a (4, 4) rigid transform, theta in [0, pi] (Figure 7)."""
    return screw_of_twist(se3.se3_log(M))


def screw_of_twist(xi: np.ndarray) -> Screw:
    """The screw of the twist xi = log(M), (6,) linear first."""
    v, w = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    if theta < _TINY_ANGLE:
        largest = float(np.abs(v).max())
        if not largest > 0.0:
            return Screw(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0, 0.0)
        # scaled first: a subnormal v would lose digits in v / |v|, and |v| itself would underflow
        scaled = v / largest
        length = float(np.linalg.norm(scaled))
        return Screw(scaled / length, np.zeros(3), 0.0, largest * length)
    direction = w / theta
    # twist (v, w) of a screw: v = -w x p + (mu/theta) w, with p on the axis and p . w = 0
    return Screw(direction, np.cross(w, v) / theta**2, theta, float(direction @ v))


def screw_translation(screw: Screw) -> np.ndarray:
    """Translation of the screw motion, (3,): (I - R) p + mu u.

    In the paper's axis-aligned frame (z on the axis, the axis through (x_c, y_c)) this is its
    T_t = (x_c (1 - cos theta) + y_c sin theta, -x_c sin theta + y_c (1 - cos theta), mu).
    """
    R = se3.so3_exp(screw.theta * screw.direction)
    return (np.eye(3) - R) @ screw.point + screw.mu * screw.direction


def transform_from_screw(screw: Screw) -> np.ndarray:
    """The (4, 4) rigid transform of a screw."""
    return se3.transform(se3.so3_exp(screw.theta * screw.direction), screw_translation(screw))


def screw_power(M: np.ndarray, lam: float) -> np.ndarray:
    """M^lambda through the screw representation: same axis, lambda theta and lambda mu (Figure 7)."""
    xi = se3.se3_log(M)
    screw = screw_of_twist(xi)
    if screw.theta < _SMALL_ANGLE:
        return se3.se3_exp(lam * xi)
    return transform_from_screw(Screw(screw.direction, screw.point, lam * screw.theta, lam * screw.mu))
