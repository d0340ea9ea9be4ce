"""The LED target: a regular tetrahedron with one LED at each vertex (docs/design.md, The target).

The model frame `target` has its origin at the tetrahedron's centroid and its apex (LED 0) on -z,
so that at the paper's desired pose (target straight ahead, axes parallel to the camera's) the apex
points at the camera and the image is the symmetric, centred one of the paper's second approach.

A regular tetrahedron of identical LEDs has 12 rotational symmetries. The cue that breaks them is
the LED size: LED 0 is the largest, LED 1 the second largest, LEDs 2 and 3 are equal and smaller.
Fixing two vertices leaves one proper rotation, so 0 and 1 found by size give 2 and 3 by chirality.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_SIDE = 0.1
# LED sphere radii [m]: area ratios about 1 : 0.56 : 0.25 in the image, clear at any depth spread
# of the target (0.1 m) between 0.5 and 2 m.
DEFAULT_LED_RADII = (0.008, 0.006, 0.004, 0.004)


def regular_tetrahedron(side: float = DEFAULT_SIDE) -> np.ndarray:
    """Vertices of a regular tetrahedron of edge `side` [m], centroid at 0, apex on -z; (4, 3)."""
    height = side * np.sqrt(2.0 / 3.0)
    radius = side / np.sqrt(3.0)
    angles = np.deg2rad([90.0, 210.0, 330.0])
    base = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.full(3, height / 4.0)], axis=1)
    apex = np.array([[0.0, 0.0, -0.75 * height]])
    return np.vstack([apex, base])


@dataclass(frozen=True)
class TargetModel:
    """LED centres `points` (4, 3) [m] in the target frame and LED sphere radii `led_radii` (4,) [m]."""

    points: np.ndarray
    led_radii: np.ndarray

    @classmethod
    def default(cls) -> "TargetModel":
        return cls(regular_tetrahedron(), np.array(DEFAULT_LED_RADII))

    @classmethod
    def from_parameters(cls, points: list[float], led_radii: list[float]) -> "TargetModel":
        """From the flat `target.points` (12 numbers, x y z per LED) and `target.led_radii` (4)."""
        if len(points) % 3:
            raise ValueError(f"target.points must be x y z per LED (a multiple of 3 numbers), got {len(points)} numbers")
        model = cls(np.asarray(points, float).reshape(-1, 3), np.asarray(led_radii, float))
        model.validate()
        return model

    def validate(self) -> None:
        """Raise ValueError unless there are >= 4 non-coplanar points with one positive radius each."""
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) < 4:
            raise ValueError(f"target.points must be >= 4 points of 3 coordinates, got shape {self.points.shape}")
        if self.led_radii.shape != (len(self.points),) or np.any(self.led_radii <= 0):
            raise ValueError("target.led_radii must give one positive radius per point")
        if not np.all(np.isfinite(self.points)):
            raise ValueError("target.points must be finite")
        centred = self.points - self.points.mean(axis=0)
        if np.linalg.matrix_rank(centred, tol=1e-6 * max(np.abs(centred).max(), 1e-12)) < 3:
            raise ValueError("target.points are coplanar or degenerate: POSIT needs a 3D model")
