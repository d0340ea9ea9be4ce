"""A constant-velocity filter of the target's pose c_M_o on SE(3), with an innovation gate.

An error-state (tangent-space) extended Kalman filter; no Euler angles. Its state is the pose
M = c_M_o, shape (4, 4), and the target's own body twist o_xi = (v, w), shape (6,): its velocity
in the target frame, constant for a target translating with a fixed orientation or turning
steadily about an axis fixed in it. The covariance P, shape (12, 12), is over (delta, dxi) with

    M_true = M se3_exp(delta),   o_xi_true = o_xi + dxi.

Prediction over dt, with the camera's own commanded twist c_T held over the period (the camera
moved by c_T sees c_M_o <- se3_exp(-c_T dt) c_M_o, pbvs_ros.control.laws; held_twist makes one
c_T of the several commands in force over the period):

    M    <- se3_exp(-c_T dt) M se3_exp(o_xi dt)
    F     = [[Ad(se3_exp(-o_xi dt)), J_r(o_xi dt) dt], [0, I]]
    P    <- F P F^T + G diag(q) G^T,  G = [[J_r(o_xi dt) dt^2 / 2], [I dt]]

(q: the variances of a white acceleration of o_xi, piecewise constant over the period: linear
[m/s^2]^2 three times, then angular [rad/s^2]^2). The camera's known motion multiplies M on the
left and so leaves the right error delta unchanged. Measurement z = the measured c_M_o:

    r = se3_log(M^-1 z),  S = P[:6, :6] + R,  d = sqrt(r^T S^-1 r)
    K = P[:, :6] S^-1,  (delta, dxi) = K r,  M <- M se3_exp(delta),  o_xi <- o_xi + dxi
    P <- (I - K H) P (I - K H)^T + K R K^T     (Joseph form, H = [I, 0])

with R = diag(translation^2 I, rotation^2 I). The gate: d > `gate` (sigmas of the 6-dof
innovation; d^2 is chi-square with 6 degrees of freedom for a pose that fits the model) rejects
the pose as an outlier (no update: the estimate is the prediction), and counts it; after
`max_rejections` consecutive rejections, or `max_gap` after the last pose fused, the next pose
beyond the gate re-initialises the filter on itself, since a real jump (the target moved, a new
labelling) must not be refused forever, nor the prediction run on longer than a pose may be missing.

The filter initialises on its first pose (o_xi = 0, P = diag(R, initial_twist_std^2)), and again
after a gap between poses longer than `max_gap` (the controller's pose_timeout: it went stale).
A pose stamped before the filter's time is refused (ValueError).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pbvs_ros.control import se3

FILTERS = ("none", "kalman")
# the standard deviation of o_xi at initialisation, linear [m/s] and angular [rad/s]: about the
# camera's speed limits (1 m/s, 1.99 rad/s), so that the first poses set the twist
INITIAL_TWIST_STD = (1.0, 2.0)
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class FilterConfig:
    """The filter's noise model and gate (the controller's pose_filter.* parameters)."""

    process_linear: float = 0.5  # white acceleration of o_xi, linear part [m/s^2]
    process_angular: float = 1.0  # angular part [rad/s^2]
    translation: float = 0.002  # measurement noise of the pose's position [m]
    rotation: float = 0.01  # and of its orientation [rad]
    gate: float = 5.0  # innovation gate [sigmas]
    max_rejections: int = 5  # consecutive rejections before the filter re-initialises
    max_gap: float = 0.2  # a longer gap between poses [s] re-initialises
    initial_twist_std: tuple[float, float] = INITIAL_TWIST_STD  # o_xi's at initialisation [m/s], [rad/s]

    def validate(self) -> None:
        """Raise ValueError with the reason for the first unacceptable field."""
        for name, value in (("process_noise.linear", self.process_linear), ("process_noise.angular", self.process_angular)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"pose_filter.{name} must be a non-negative number, got {value}")
        for name, value in (("measurement_noise.translation", self.translation), ("measurement_noise.rotation", self.rotation),
                            ("gate", self.gate), ("max_gap", self.max_gap)):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"pose_filter.{name} must be a positive number, got {value}")
        if not all(np.isfinite(value) and value > 0.0 for value in self.initial_twist_std):
            raise ValueError(f"the initial twist's standard deviations must be positive, got {self.initial_twist_std}")
        if self.max_rejections < 0:
            raise ValueError(f"pose_filter.max_rejections must be >= 0, got {self.max_rejections}")

    def measurement_covariance(self) -> np.ndarray:
        """R, shape (6, 6), of the innovation r = se3_log(M^-1 z)."""
        return np.diag([self.translation**2] * 3 + [self.rotation**2] * 3)


def predicted_pose(c_M_o: np.ndarray, o_xi: np.ndarray, c_T: np.ndarray, dt: float) -> np.ndarray:
    """se3_exp(-c_T dt) c_M_o se3_exp(o_xi dt): the camera moved by c_T, the target by o_xi, (4, 4)."""
    return se3.se3_exp(-np.asarray(c_T, float) * dt) @ c_M_o @ se3.se3_exp(np.asarray(o_xi, float) * dt)


def held_twist(commands: list[tuple[int, np.ndarray]], t0_ns: int, t1_ns: int) -> np.ndarray:
    """The constant camera twist (6,) over ]t0, t1] that moves the camera as `commands` did: each
    (start_ns, c_T), in start order, in force from its start to the next one's (none before the first).

    The camera moved by c0_M_c1 = product of se3_exp(c_T_i dt_i) over the overlaps dt_i of the
    commands with ]t0, t1] (a twist answering a refused pose, a command delayed by the plant), and
    the twist returned is se3_log(c0_M_c1) / (t1 - t0): what predicted_pose takes as c_T.
    """
    if t1_ns <= t0_ns:
        return np.zeros(6)
    c0_M_c1 = np.eye(4)
    for i, (start, c_T) in enumerate(commands):
        end = commands[i + 1][0] if i + 1 < len(commands) else t1_ns
        overlap = min(end, t1_ns) - max(start, t0_ns)
        if overlap > 0:
            c0_M_c1 = c0_M_c1 @ se3.se3_exp(np.asarray(c_T, float) * (overlap / NS_PER_S))
    return se3.se3_log(c0_M_c1) / ((t1_ns - t0_ns) / NS_PER_S)


def prediction_jacobian(o_xi: np.ndarray, dt: float, J_r: np.ndarray | None = None) -> np.ndarray:
    """F = d(delta', dxi') / d(delta, dxi), shape (12, 12), of predicted_pose (see the module docstring).

    M se3_exp(delta) se3_exp((o_xi + dxi) dt) = M se3_exp(o_xi dt) se3_exp(Ad(se3_exp(-o_xi dt)) delta)
    se3_exp(J_r(o_xi dt) dxi dt) to first order. `J_r`: se3_right_jacobian(o_xi dt), if the caller has it.
    """
    step = np.asarray(o_xi, float) * dt
    F = np.eye(12)
    F[:6, :6] = se3.adjoint(se3.se3_exp(-step))
    F[:6, 6:] = (se3.se3_right_jacobian(step) if J_r is None else J_r) * dt
    return F


def process_covariance(J_r: np.ndarray, dt: float, linear: float, angular: float) -> np.ndarray:
    """G diag(q) G^T, shape (12, 12): a white acceleration of o_xi held over dt (Bar-Shalom's
    piecewise-constant white acceleration), through G = [[J_r dt^2 / 2], [I dt]], J_r =
    se3_right_jacobian(o_xi dt)."""
    G = np.vstack([J_r * (0.5 * dt * dt), np.eye(6) * dt])
    return G @ np.diag([linear**2] * 3 + [angular**2] * 3) @ G.T


def innovation(c_M_o: np.ndarray, z: np.ndarray) -> np.ndarray:
    """r = se3_log(M^-1 z), shape (6,): the measured pose z in the tangent space at the estimate M."""
    return se3.se3_log(se3.inverse(c_M_o) @ z)


@dataclass(frozen=True)
class Estimate:
    """What the filter made of one pose: the pose and twist the law runs on, and what happened."""

    c_M_o: np.ndarray  # (4, 4) the estimate at the pose's stamp (the prediction when gated)
    o_xi: np.ndarray  # (6,) the target's body twist
    gated: bool  # the pose was rejected as an outlier
    distance: float | None  # its Mahalanobis distance [sigmas]; None when the filter initialised on it
    event: str | None  # "initialised", or why the filter re-initialised on this pose


class PoseFilter:
    """The filter of the module docstring; `outliers` counts the gated poses since construction."""

    def __init__(self, config: FilterConfig) -> None:
        config.validate()
        self.config = config
        self.outliers = 0
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next pose initialises (the outlier count is kept)."""
        self.c_M_o: np.ndarray | None = None
        self.o_xi = np.zeros(6)
        self.P = np.zeros((12, 12))
        self.time_ns: int | None = None
        self.fused_ns: int | None = None  # the stamp of the last pose fused (or initialised on)
        self.rejections = 0

    def initialise(self, z: np.ndarray, stamp_ns: int) -> None:
        """The state at the pose z: o_xi = 0 with a large covariance, the pose's own R."""
        self.c_M_o = np.array(z, float)
        self.o_xi = np.zeros(6)
        linear, angular = self.config.initial_twist_std
        self.P = np.zeros((12, 12))
        self.P[:6, :6] = self.config.measurement_covariance()
        self.P[6:, 6:] = np.diag([linear**2] * 3 + [angular**2] * 3)
        self.time_ns = self.fused_ns = stamp_ns
        self.rejections = 0

    def predict(self, c_T: np.ndarray, dt: float) -> None:
        """Move the state dt [s] ahead, the camera moving with c_T (6,) meanwhile."""
        J_r = se3.se3_right_jacobian(self.o_xi * dt)  # once for F and Q: the step's costliest part
        F = prediction_jacobian(self.o_xi, dt, J_r)
        Q = process_covariance(J_r, dt, self.config.process_linear, self.config.process_angular)
        self.c_M_o = predicted_pose(self.c_M_o, self.o_xi, c_T, dt)
        self.P = F @ self.P @ F.T + Q

    def update(self, z: np.ndarray) -> tuple[bool, float]:
        """Fuse the pose z (4, 4) unless it is beyond the gate; (accepted, Mahalanobis distance)."""
        R = self.config.measurement_covariance()
        r = innovation(self.c_M_o, z)
        S = self.P[:6, :6] + R
        distance = float(np.sqrt(max(r @ np.linalg.solve(S, r), 0.0)))
        if distance > self.config.gate:
            return False, distance
        K = np.linalg.solve(S, self.P[:6, :]).T  # P H^T S^-1, S and P symmetric
        correction = K @ r
        self.c_M_o = self.c_M_o @ se3.se3_exp(correction[:6])
        self.o_xi = self.o_xi + correction[6:]
        I_KH = np.eye(12)
        I_KH[:, :6] -= K
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
        return True, distance

    def step(self, z: np.ndarray, stamp_ns: int, c_T: np.ndarray) -> Estimate:
        """The estimate at a measured pose z (4, 4) stamped `stamp_ns`, the camera having moved with
        c_T (6,) since the last pose. ValueError for a pose stamped before the filter's time."""
        if self.time_ns is not None and stamp_ns < self.time_ns:
            raise ValueError(f"out of order: stamped {(self.time_ns - stamp_ns) / NS_PER_S:.3f} s before the filter's last pose")
        event = None
        if self.time_ns is None:
            event = "initialised"
        elif (stamp_ns - self.time_ns) / NS_PER_S > self.config.max_gap:
            event = f"re-initialised: {(stamp_ns - self.time_ns) / NS_PER_S:.3f} s without a pose (max_gap {self.config.max_gap:g} s)"
        if event is not None:
            self.initialise(z, stamp_ns)
            return Estimate(self.c_M_o.copy(), self.o_xi.copy(), False, None, event)
        self.predict(c_T, (stamp_ns - self.time_ns) / NS_PER_S)
        self.time_ns = stamp_ns
        accepted, distance = self.update(z)
        unfused_s = (stamp_ns - self.fused_ns) / NS_PER_S
        if accepted:
            self.rejections = 0
            self.fused_ns = stamp_ns
        elif self.rejections >= self.config.max_rejections or unfused_s > self.config.max_gap:
            rejected = self.rejections
            self.initialise(z, stamp_ns)
            event = (f"re-initialised on a pose {distance:.1f} sigmas from the prediction after {rejected} consecutive "
                     f"poses beyond the gate ({self.config.gate:g} sigmas), {unfused_s:.3f} s after the last pose fused "
                     f"(max_rejections {self.config.max_rejections}, max_gap {self.config.max_gap:g} s): "
                     "the target jumped, or the filter was wrong")
            return Estimate(self.c_M_o.copy(), self.o_xi.copy(), False, distance, event)
        else:
            self.rejections += 1
            self.outliers += 1
        return Estimate(self.c_M_o.copy(), self.o_xi.copy(), not accepted, distance, event)

    def target_velocity(self) -> np.ndarray:
        """c_R_o v, shape (3,): the target origin's own velocity in the camera frame [m/s] (zero before a pose)."""
        if self.c_M_o is None:
            return np.zeros(3)
        return self.c_M_o[:3, :3] @ self.o_xi[:3]
