"""The target's motion in the world frame: its pose w_M_o(t) from the initial one, in closed form.

The target translates; its orientation stays that of w_M_o(0). With p0 the initial position,
d the unit `direction` (world frame) and t the sim time [s] of a frame:

- none: p(t) = p0.
- linear: p(t) = p0 + speed t d.
- sinusoid: p(t) = p0 + amplitude sin(2 pi frequency t) d (a peak speed of 2 pi f amplitude).
- circle: a circle of `radius` through p0 in the plane whose normal is d, travelled at `speed`
  (angular rate speed / radius), right-handed about d, from p0 at t = 0. Its start direction is
  chosen deterministically (`circle_frame`): the radial unit vector at p0, e_r, is the world axis
  least aligned with d (x, then y, then z on a tie) projected into the plane and normalised; the
  centre is p0 - radius e_r and the velocity at t = 0 is speed (d x e_r). For d = z the target
  starts moving along +y round a centre radius behind p0 along x.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MOTIONS = ("none", "linear", "circle", "sinusoid")


@dataclass(frozen=True)
class TargetMotion:
    """One motion of the target (the sim's target.motion, target.speed, ... parameters)."""

    motion: str = "none"
    speed: float = 0.0  # [m/s], linear and circle
    direction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))  # world, unit
    radius: float = 0.1  # [m], circle
    amplitude: float = 0.0  # [m], sinusoid
    frequency: float = 0.0  # [Hz], sinusoid

    @classmethod
    def from_parameters(cls, motion: str, speed: float, direction, radius: float, amplitude: float,
                        frequency: float) -> "TargetMotion":
        """The motion with `direction` normalised; ValueError with the reason if a value is unusable."""
        d = np.asarray(direction, float).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise ValueError(f"target.direction must be 3 finite numbers, got {list(d)}")
        scale = float(np.max(np.abs(d)))
        if scale == 0.0:
            raise ValueError("target.direction must not be the zero vector")
        d = d / scale  # largest component 1: its norm neither overflows (1e200) nor underflows (1e-300)
        result = cls(str(motion), float(speed), d / np.linalg.norm(d), float(radius), float(amplitude), float(frequency))
        result.validate()
        return result

    def validate(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"target.motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")
        values = (self.speed, self.radius, self.amplitude, self.frequency)
        if not all(math.isfinite(v) and v >= 0.0 for v in values):
            raise ValueError("target.speed, radius, amplitude and frequency must be finite and >= 0")
        if self.radius <= 0.0:
            raise ValueError("target.radius must be > 0 (the circle's angular rate is speed / radius)")


def circle_frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(e_r, e_t): the radial and tangent unit vectors at the circle's start, for the normal d (3,).

    e_r is the world axis least aligned with d projected into the plane normal to d; e_t = d x e_r,
    so that (e_r, e_t, d) is right-handed.
    """
    d = np.asarray(direction, float)
    axis = np.eye(3)[int(np.argmin(np.abs(d)))]  # argmin takes the first of ties: x, y, z
    e_r = axis - (axis @ d) * d
    e_r /= np.linalg.norm(e_r)
    return e_r, np.cross(d, e_r)


def linear_offset(speed: float, direction: np.ndarray, t: float) -> np.ndarray:
    """p(t) - p0 = speed t d (3,)."""
    return speed * t * np.asarray(direction, float)


def sinusoid_offset(amplitude: float, frequency: float, direction: np.ndarray, t: float) -> np.ndarray:
    """p(t) - p0 = amplitude sin(2 pi f t) d (3,)."""
    return amplitude * math.sin(2.0 * math.pi * frequency * t) * np.asarray(direction, float)


def circle_offset(radius: float, speed: float, direction: np.ndarray, t: float) -> np.ndarray:
    """p(t) - p0 = radius ((cos(w t) - 1) e_r + sin(w t) e_t), w = speed / radius (3,)."""
    e_r, e_t = circle_frame(direction)
    angle = speed / radius * t
    return radius * ((math.cos(angle) - 1.0) * e_r + math.sin(angle) * e_t)


def target_offset(motion: TargetMotion, t: float) -> np.ndarray:
    """The target's displacement p(t) - p0 (3,) [m, world frame] at sim time t [s]."""
    if motion.motion == "linear":
        return linear_offset(motion.speed, motion.direction, t)
    if motion.motion == "sinusoid":
        return sinusoid_offset(motion.amplitude, motion.frequency, motion.direction, t)
    if motion.motion == "circle":
        return circle_offset(motion.radius, motion.speed, motion.direction, t)
    return np.zeros(3)


def target_pose(motion: TargetMotion, w_M_o0: np.ndarray, t: float) -> np.ndarray:
    """w_M_o(t) (4, 4): the initial pose w_M_o0 translated by the motion's offset at time t [s]."""
    w_M_o = np.array(w_M_o0, float)
    w_M_o[:3, 3] += target_offset(motion, t)
    return w_M_o
