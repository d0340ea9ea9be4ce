"""The paper's two control laws: the task function (first approach) and the screw power (second).

Conventions (docs/design.md, The two control laws). `c_M_o` is the current pose of the target frame o in the camera frame c
(the paper's M_t, `/target/pose`); `cd_M_o` the desired one (M_*). The camera twist
`c_T = (V, Omega)`, shape (6,), is the camera's body velocity in `camera_optical_frame`: V is the
velocity of the camera origin and Omega its angular velocity, both expressed in the camera frame.
Held for dt it moves the camera by w_M_c <- w_M_c @ se3_exp(c_T dt), so the target, fixed in the
world, is then seen at c_M_o <- se3_exp(-c_T dt) @ c_M_o.

Sensor signal of the first approach: S = (X, theta) with X = c_t_o, the position of the target
origin in the camera frame, and theta = log(c_R_o), the rotation vector of the target frame in the
camera frame: both read straight off `/target/pose`.

Its exact kinematics (derived here; the paper's eq. 8-11 approximate them, see docs/design.md):
    dX/dt     = -V - Omega x X          = [-I, AS(X)] T
    dtheta/dt = -J(theta)^-1 Omega                       (c_R_o' = -AS(Omega) c_R_o)
with J the left Jacobian of SO(3). The paper's eq. 10 reads [I, -AS(X)] for its own sign of X, and
its eq. 11 takes dtheta/dt = Omega, exact only when Omega is parallel to theta; in our sign
convention the paper's simplified interaction matrix is [[-I, AS(X)], [0, -I]].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.control.gain_schedule import SCHEDULES, AdaptiveGain, scheduled_gain
from pbvs_ros.control.screw import screw_power

LAWS = ("task_function", "screw")
INTERACTION_AT = ("desired", "current")
INTERACTION_MODELS = ("paper", "exact")
# The paper's platform limits: 1 m/s and 114 deg/s (RESULTS, second approach). 114 deg/s is
# 1.9897 rad/s, rounded to 1.99 rad/s: the one value of the default, the docs and the tests.
DEFAULT_MAX_LINEAR_SPEED = 1.0
DEFAULT_MAX_ANGULAR_SPEED = 1.99


def task_error(S: np.ndarray, S_desired: np.ndarray) -> np.ndarray:
    """e = S - S* of eq. (1), shape (6,)."""
    return np.asarray(S, float) - np.asarray(S_desired, float)


def interaction_matrix_paper(S: np.ndarray) -> np.ndarray:
    """L^t of eq. (12) in our sign convention: [[-I, AS(X)], [0, -I]], shape (6, 6)."""
    L = -np.eye(6)
    L[:3, 3:] = se3.skew(S[:3])
    return L


def interaction_inverse_paper(S: np.ndarray) -> np.ndarray:
    """L^t^-1 of eq. (13) in our sign convention: [[-I, -AS(X)], [0, -I]], shape (6, 6)."""
    L_inv = -np.eye(6)
    L_inv[:3, 3:] = -se3.skew(S[:3])
    return L_inv


def interaction_matrix_exact(S: np.ndarray) -> np.ndarray:
    """The exact L^t of S = (X, theta): dS/dt = L^t T, [[-I, AS(X)], [0, -J(theta)^-1]]."""
    L = interaction_matrix_paper(S)
    L[3:, 3:] = -se3.so3_left_jacobian_inverse(S[3:])
    return L


def interaction_inverse_exact(S: np.ndarray) -> np.ndarray:
    """Inverse of the exact L^t in closed form: [[-I, -AS(X) J(theta)], [0, -J(theta)]]."""
    J = se3.so3_left_jacobian(S[3:])
    L_inv = -np.eye(6)
    L_inv[:3, 3:] = -se3.skew(S[:3]) @ J
    L_inv[3:, 3:] = -J
    return L_inv


def task_function_twist(
    S: np.ndarray, S_desired: np.ndarray, gain: float, interaction: str = "desired", model: str = "paper"
) -> np.ndarray:
    """Camera twist T = -lambda L^-1 (S - S*) of eq. (4) and (14), shape (6,).

    `interaction` is the signal L is taken at (the paper's experiments: the desired one);
    `model` is "paper" (eq. 12-13, orientation block -I) or "exact" (with J(theta)^-1).
    """
    if interaction not in INTERACTION_AT:
        raise ValueError(f"interaction must be one of {INTERACTION_AT}, got {interaction!r}")
    if model not in INTERACTION_MODELS:
        raise ValueError(f"interaction model must be one of {INTERACTION_MODELS}, got {model!r}")
    at = S_desired if interaction == "desired" else S
    inverse = interaction_inverse_paper if model == "paper" else interaction_inverse_exact
    return -gain * inverse(np.asarray(at, float)) @ task_error(S, S_desired)


def check_screw_lambda(lam: float) -> None:
    """Raise ValueError unless lambda is in ]0, 2[, where the paper proves convergence (eq. 24)."""
    if not (np.isfinite(lam) and 0.0 < lam < 2.0):
        raise ValueError(
            f"screw.lambda must be in ]0, 2[ (the paper's convergence condition), got {lam}; "
            "]0, 1[ gives a monotone decrease"
        )


def screw_command(c_M_o: np.ndarray, cd_M_o: np.ndarray, lam: float) -> np.ndarray:
    """C_t,lambda = (M_t M_*^-1)^lambda: the fraction lambda of the motion to the desired camera.

    C_t = c_M_o @ o_M_cd = c_M_cd is the desired camera pose in the current camera frame, so the
    camera moved by C becomes the desired camera (M_t+1 = C^-1 M_t, SECOND APPROACH).
    """
    check_screw_lambda(lam)
    return screw_power(c_M_o @ se3.inverse(cd_M_o), lam)


def screw_twist(c_M_o: np.ndarray, cd_M_o: np.ndarray, lam: float, dt: float) -> np.ndarray:
    """Camera twist log(C_t,lambda) / dt: the screw command spread over one sampling period, (6,)."""
    if not dt > 0.0:
        raise ValueError(f"the sampling period must be positive, got {dt}")
    return se3.se3_log(screw_command(c_M_o, cd_M_o, lam)) / dt


@dataclass(frozen=True)
class SpeedLimits:
    """Camera speed limits [m/s], [rad/s]; the paper's platform: 1 m/s, 114 deg/s."""

    linear: float = DEFAULT_MAX_LINEAR_SPEED
    angular: float = DEFAULT_MAX_ANGULAR_SPEED


def saturate(c_T: np.ndarray, limits: SpeedLimits) -> np.ndarray:
    """The twist scaled by one factor so that |V| <= linear and |Omega| <= angular: same direction.

    One common factor keeps the screw axis of the twist, so a saturated screw command is still a
    fraction of the same screw motion.
    """
    c_T = np.asarray(c_T, float)
    linear, angular = np.linalg.norm(c_T[:3]), np.linalg.norm(c_T[3:])
    scale = min(1.0, limits.linear / linear if linear > 0 else 1.0, limits.angular / angular if angular > 0 else 1.0)
    return c_T * scale


@dataclass(frozen=True)
class LawConfig:
    """Everything a law needs besides the poses: the controller's parameters."""

    law: str = "task_function"
    gain: float = 1.5
    gain_schedule: str = "constant"  # constant: `gain`; adaptive: `adaptive`(|e|_inf) (gain_schedule.py)
    adaptive: AdaptiveGain = AdaptiveGain()
    interaction: str = "desired"
    interaction_model: str = "paper"
    screw_lambda: float = 0.5
    limits: SpeedLimits = SpeedLimits()

    def validate(self) -> None:
        """Raise ValueError with the reason for the first unacceptable field."""
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if not (np.isfinite(self.gain) and self.gain > 0.0):
            raise ValueError(f"task_function.gain must be a positive number [1/s], got {self.gain}")
        if self.gain_schedule not in SCHEDULES:
            raise ValueError(f"task_function.gain_schedule must be one of {SCHEDULES}, got {self.gain_schedule!r}")
        self.adaptive.validate()
        if self.interaction not in INTERACTION_AT:
            raise ValueError(f"task_function.interaction must be one of {INTERACTION_AT}, got {self.interaction!r}")
        if self.interaction_model not in INTERACTION_MODELS:
            raise ValueError(
                f"task_function.interaction_model must be one of {INTERACTION_MODELS}, got {self.interaction_model!r}"
            )
        check_screw_lambda(self.screw_lambda)
        for name, value in (("max_linear_speed", self.limits.linear), ("max_angular_speed", self.limits.angular)):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive, got {value}")

    @property
    def largest_gain(self) -> float:
        """The task function's largest gain [1/s]: `gain`, or the adaptive gain at zero error."""
        return self.gain if self.gain_schedule == "constant" else self.adaptive.gain_at_zero


def camera_twist(c_M_o: np.ndarray, cd_M_o: np.ndarray, config: LawConfig, dt: float,
                 S_desired: np.ndarray | None = None, c_T_ff: np.ndarray | None = None) -> np.ndarray:
    """The saturated camera twist (6,) that the configured law commands for the pose c_M_o.

    The task function's gain is `config.gain`, or with gain_schedule adaptive lambda(|e|_inf)
    (pbvs_ros.control.gain_schedule).
    `S_desired`: signal_from_pose(cd_M_o), for a caller that keeps it while the goal stays.
    `c_T_ff`: a feed-forward twist (feedforward_twist) added to the law's before saturation.
    """
    if config.law == "task_function":
        S = se3.signal_from_pose(c_M_o)
        S_desired = se3.signal_from_pose(cd_M_o) if S_desired is None else S_desired
        gain = scheduled_gain(config.gain_schedule, config.gain, config.adaptive, task_error(S, S_desired))
        c_T = task_function_twist(S, S_desired, gain, config.interaction, config.interaction_model)
    elif config.law == "screw":
        c_T = screw_twist(c_M_o, cd_M_o, config.screw_lambda, dt)
    else:
        raise ValueError(f"law must be one of {LAWS}, got {config.law!r}")
    return saturate(c_T if c_T_ff is None else c_T + c_T_ff, config.limits)


def feedforward_twist(c_M_o: np.ndarray, o_xi: np.ndarray) -> np.ndarray:
    """T_ff = Ad(c_M_o) o_xi, shape (6,): the camera twist that keeps c_M_o constant while the
    target moves with its body twist o_xi (6,) (pbvs_ros.control.pose_filter estimates it).

    The camera moving with T and the target with o_xi change the pose as
        d/dt c_M_o = -T^ c_M_o + c_M_o o_xi^,
    zero exactly when T^ = c_M_o o_xi^ c_M_o^-1, i.e. T = Ad(c_M_o) o_xi. Added to a law's twist
    it cancels the target's own motion, so the law sees a still target: for the task function
    this is the classical tracking term -L^-1 de/dt of a moving target (with de/dt the part of
    dS/dt the target's motion makes, T = -lambda L^-1 e - L^-1 de/dt; Chaumette and Hutchinson,
    "Visual servo control, Part II: Advanced approaches", IEEE Robotics and Automation Magazine
    14(1), 2007, section "Target tracking"), here in the exact form whatever the model of L; for
    the screw law the command becomes log(C)/dt + T_ff.
    """
    return se3.adjoint(c_M_o) @ np.asarray(o_xi, float)
