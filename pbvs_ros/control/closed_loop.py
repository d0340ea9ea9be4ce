"""Kinematic closed loop: signal -> law -> camera moves by the true rigid motion -> signal.

The camera is a perfect robot (the paper's hypothesis for its convergence proofs): a twist held
for one period moves it by the SE(3) exponential, so the target is seen at
c_M_o <- se3_exp(-c_T dt) @ c_M_o. The paper's linear update of theta (eq. 21, first line) is not
used: it holds only when Omega is parallel to theta.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.control.delay import check_delay_frames
from pbvs_ros.control.laws import LawConfig, camera_twist
from pbvs_ros.control.rate_limit import AccelerationLimits, rate_limited


def move_camera(c_M_o: np.ndarray, c_T: np.ndarray, dt: float) -> np.ndarray:
    """The target pose seen after the camera followed the twist c_T (6,) for dt [s]; (4, 4)."""
    return se3.se3_exp(-np.asarray(c_T, float) * dt) @ c_M_o


def translation_closed_form(X0: np.ndarray, c_T: np.ndarray, t: float) -> np.ndarray:
    """X(t) of eq. (23) for a screw held constant, written for our sign convention of X = c_t_o.

    With dX/dt = -V - Omega x X the paper's eq. (21) becomes
    X(t) = exp(-AS(Omega) t) X0 - int_0^t exp(-AS(Omega) t') dt' V, and with Rodrigues' formula
    (eq. 22, v = Omega / |Omega|):
    X(t) = [cos I - sin AS(v) + (1 - cos) v v^t] X0
           - [sin/W I - (1 - cos)/W AS(v) + (t - sin/W) v v^t] V,  angles W t, W = |Omega|.
    """
    V, Omega = np.asarray(c_T[:3], float), np.asarray(c_T[3:], float)
    W = float(np.linalg.norm(Omega))
    if W == 0.0:
        return X0 - V * t
    v, x = Omega / W, W * t
    A, vvt = se3.skew(v), np.outer(v, v)
    rotation = np.cos(x) * np.eye(3) - np.sin(x) * A + x * x * se3.one_minus_cos_over_x2(x) * vvt
    # sin/W, (1 - cos)/W and t - sin/W through x = W t, free of cancellation at small W t
    integral = t * (se3.sin_over_x(x) * np.eye(3) - x * se3.one_minus_cos_over_x2(x) * A + x * x * se3.x_minus_sin_over_x3(x) * vvt)
    return rotation @ X0 - integral @ V


def noisy_signal(S: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """S with each component perturbed by up to `noise` times its magnitude (uniform, the paper's 30 %)."""
    if noise == 0.0:
        return S
    return S + noise * np.abs(S) * rng.uniform(-1.0, 1.0, size=S.shape)


@dataclass
class LoopResult:
    """A closed-loop run: per-iteration signals, errors and twists, and how it ended."""

    law: str
    scenario: str
    converged: bool
    iterations: int
    signals: np.ndarray
    errors: np.ndarray
    twists: np.ndarray
    poses: list[np.ndarray] = field(repr=False, default_factory=list)

    @property
    def final_translation_error_m(self) -> float:
        return float(np.linalg.norm(self.errors[-1, :3]))

    @property
    def final_rotation_error_rad(self) -> float:
        return float(self.errors[-1, 3])

    def summary(self) -> dict:
        linear = np.linalg.norm(self.twists[:, :3], axis=1) if len(self.twists) else np.zeros(1)
        angular = np.linalg.norm(self.twists[:, 3:], axis=1) if len(self.twists) else np.zeros(1)
        return {
            "law": self.law,
            "scenario": self.scenario,
            "iterations": self.iterations,
            "converged": self.converged,
            "final_translation_error_m": self.final_translation_error_m,
            "final_rotation_error_rad": self.final_rotation_error_rad,
            "max_linear_speed": float(linear.max()),
            "max_angular_speed": float(angular.max()),
        }


def run_loop(
    c_M_o: np.ndarray,
    cd_M_o: np.ndarray,
    config: LawConfig,
    dt: float,
    iterations: int,
    *,
    noise: float = 0.0,
    seed: int = 0,
    translation_tolerance: float = 1e-4,
    rotation_tolerance: float = 1e-4,
    stop_at_convergence: bool = True,
    scenario: str = "",
    delay_frames: int = 0,
    acceleration_limits: AccelerationLimits = AccelerationLimits(),
) -> LoopResult:
    """Servo from c_M_o toward cd_M_o for at most `iterations` periods of dt.

    errors[k] = (X - X* [m], the rotation angle of R*^T R [rad]), shape (4,), at iteration k,
    measured on the true pose. `delay_frames` d: the twist computed from the pose of iteration k
    moves the camera during period k + d, none moves it before d (pbvs_ros.control.delay);
    twists[k] is the twist applied in period k. `acceleration_limits`: each command is rate
    limited from the one before (pbvs_ros.control.rate_limit), as the controller does, before the
    delay. Converged: both errors within their tolerances at this iteration and the d before it,
    whose twists are still to be applied.
    """
    config.validate()
    check_delay_frames(delay_frames)
    rng = np.random.default_rng(seed)
    signals, errors, twists, poses = [], [], [], [c_M_o]
    S_desired = se3.signal_from_pose(cd_M_o)
    pending = deque(np.zeros(6) for _ in range(delay_frames))
    within = deque(maxlen=delay_frames + 1)
    last_command = np.zeros(6)
    converged = False
    for k in range(iterations + 1):
        translation, rotation = se3.pose_error(c_M_o, cd_M_o)
        errors.append([*(c_M_o[:3, 3] - cd_M_o[:3, 3]), rotation])
        signals.append(se3.signal_from_pose(c_M_o))
        within.append(translation <= translation_tolerance and rotation <= rotation_tolerance)
        converged = len(within) == within.maxlen and all(within)
        if k == iterations or (converged and stop_at_convergence):
            break
        measured = se3.pose_from_signal(noisy_signal(signals[-1], noise, rng)) if noise else c_M_o
        command = camera_twist(measured, cd_M_o, config, dt, S_desired)
        if not acceleration_limits.off:
            command = rate_limited(command, last_command, acceleration_limits, dt)
        pending.append(command)
        last_command = command
        c_T = pending.popleft()
        twists.append(c_T)
        c_M_o = move_camera(c_M_o, c_T, dt)
        poses.append(c_M_o)
    return LoopResult(
        law=config.law,
        scenario=scenario,
        converged=bool(converged),
        iterations=len(twists),
        signals=np.array(signals),
        errors=np.array(errors),
        twists=np.array(twists).reshape(-1, 6),
        poses=poses,
    )
