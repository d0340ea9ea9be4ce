"""Acceleration limits on the commanded twist: a direction-preserving rate limiter.

The law's twist can step from rest to the speed limit in one period (the paper's platform took
1 m/s at the first image). The limiter moves the command from the last one toward the law's
along the straight line between them, as far as the limits allow in one period:

    c_T = c_T_prev + s (c_T_law - c_T_prev),  s the largest in [0, 1] with
    |dV| <= max_linear_acceleration dt and |dOmega| <= max_angular_acceleration dt

(one common factor, as `laws.saturate` for the speeds: the change keeps its direction, and the
command reaches the law's twist as soon as the limits allow). c_T is a convex combination of two
twists within the speed limits, |V| <= v_max and |Omega| <= w_max being convex sets, so it is
within them too.

c_T_prev was commanded in the camera frame of the previous period; this period's camera is that
one moved by se3_exp(c_T_prev dt). No transport between the two frames is needed: a twist is
invariant under the adjoint of its own exponential, Ad(exp(xi dt)) xi = exp(dt ad_xi) xi = xi
since ad_xi xi = [xi, xi] = 0, so c_T_prev reads the same in the camera that executed it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AccelerationLimits:
    """Camera acceleration limits [m/s^2], [rad/s^2]; math.inf: no limit (the default)."""

    linear: float = math.inf
    angular: float = math.inf

    @property
    def off(self) -> bool:
        return math.isinf(self.linear) and math.isinf(self.angular)


def rate_limited(c_T: np.ndarray, c_T_previous: np.ndarray, limits: AccelerationLimits, dt: float) -> np.ndarray:
    """The twist (6,) that moves from c_T_previous toward c_T by at most limits * dt, along the line between them."""
    c_T, c_T_previous = np.asarray(c_T, float), np.asarray(c_T_previous, float)
    change = c_T - c_T_previous
    s = min(1.0, _fraction(np.linalg.norm(change[:3]), limits.linear * dt),
            _fraction(np.linalg.norm(change[3:]), limits.angular * dt))
    return c_T if s == 1.0 else c_T_previous + s * change


def _fraction(length: float, allowed: float) -> float:
    """The fraction of a change of `length` that stays within `allowed` (1 if it all does)."""
    return 1.0 if length <= allowed else allowed / length
