"""Gain schedules of the task-function law: the paper's constant lambda, or ViSP's adaptive gain.

The paper's law (eq. 4, 14) has one constant gain lambda [1/s], so |e| decays as exp(-lambda t)
and the number of periods to a tolerance grows with 1 / (lambda dt). Near the goal a gain close to
1 / dt would finish in a few periods, far from it the speed limits bound the motion anyway.
ViSP's vpAdaptiveGain (modules/vs/src/vpAdaptiveGain.cpp; Kermorgant and Chaumette, "Dealing with
constraints in sensor-based robot control", IEEE T-RO 30(1), 2014) makes lambda a function of the
size x of the error:

    lambda(x) = a exp(-b x) + c,   a = lambda(0) - lambda(inf),  b = lambda'_0 / a,  c = lambda(inf)

from three user values: the gain at zero lambda(0), the gain at infinity lambda(inf), and the
slope at zero lambda'_0, which ViSP names so and which is the gain's decrease there: the derivative
of lambda at 0 is -a b = -lambda'_0. When lambda(0) = lambda(inf) (within machine epsilon) ViSP
sets b = 0: the gain is constant and the slope plays no part.

x is the infinity norm of the task error e = S - S* of eq. 1 (the largest |component|), as
vpAdaptiveGain's operator()(vpColVector) takes it. e mixes metres (X) and radians (theta), so x
is in "units of e" and lambda'_0 in 1/s per unit of e: a metre of position error and a radian of
orientation error weigh the same. (vpServo calls it on J^+ e, the twist before the gain; here the
error itself is used, which with the paper's L at S* differs from it by the term X* x e_theta.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SCHEDULES = ("constant", "adaptive")
# the tuned adaptive gain of `pbvs bench convergence` (docs/design.md, The two control laws):
# lambda dt = 0.6 at the goal, the paper's 1.5 1/s far from it
DEFAULT_GAIN_AT_ZERO = 15.0
DEFAULT_GAIN_AT_INFINITY = 1.5
DEFAULT_SLOPE_AT_ZERO = 30.0


@dataclass(frozen=True)
class AdaptiveGain:
    """lambda(x) = a exp(-b x) + c from lambda(0), lambda(inf) [1/s] and the slope at 0 [1/s per unit of e]."""

    gain_at_zero: float = DEFAULT_GAIN_AT_ZERO
    gain_at_infinity: float = DEFAULT_GAIN_AT_INFINITY
    slope_at_zero: float = DEFAULT_SLOPE_AT_ZERO

    def validate(self) -> None:
        """Raise ValueError with the reason unless gain_at_zero >= gain_at_infinity > 0 and slope_at_zero >= 0."""
        names = ("gain_at_zero", "gain_at_infinity", "slope_at_zero")
        for name in names:
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"task_function.adaptive.{name} must be finite, got {getattr(self, name)}")
        if not self.gain_at_infinity > 0.0:
            raise ValueError(f"task_function.adaptive.gain_at_infinity must be positive [1/s], got {self.gain_at_infinity}")
        if not self.gain_at_zero >= self.gain_at_infinity:
            raise ValueError(
                f"task_function.adaptive.gain_at_zero ({self.gain_at_zero}) must be at least gain_at_infinity "
                f"({self.gain_at_infinity}): the gain grows as the error shrinks"
            )
        if not self.slope_at_zero >= 0.0:
            raise ValueError(f"task_function.adaptive.slope_at_zero must be >= 0 (the gain's decrease at 0), got {self.slope_at_zero}")

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """(a, b, c) of lambda(x) = a exp(-b x) + c, as vpAdaptiveGain::initStandard computes them."""
        a = self.gain_at_zero - self.gain_at_infinity
        b = 0.0 if abs(a) <= np.finfo(float).eps else self.slope_at_zero / a
        return a, b, self.gain_at_infinity

    def __call__(self, x: float) -> float:
        """lambda(x) [1/s] for an error of size x >= 0."""
        a, b, c = self.coefficients
        return a * math.exp(-b * x) + c


def error_size(e: np.ndarray) -> float:
    """x = |e|_inf, the largest |component| of the task error (6,): what the adaptive gain is a function of."""
    return float(np.max(np.abs(e)))


def scheduled_gain(schedule: str, constant: float, adaptive: AdaptiveGain, e: np.ndarray) -> float:
    """The task-function gain [1/s] for the error e (6,): `constant` or adaptive(|e|_inf)."""
    if schedule == "constant":
        return constant
    if schedule == "adaptive":
        return adaptive(error_size(e))
    raise ValueError(f"task_function.gain_schedule must be one of {SCHEDULES}, got {schedule!r}")
