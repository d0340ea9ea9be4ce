"""The robot kinematic model: camera pose, camera Jacobian, twist -> joint velocities, limits, IK.

This is "the robot model" that a controller holds: it knows the URDF and the hand-eye transform,
and computes from joint positions alone (the `/joint_states` it receives), never from a simulator's
private state. Forward kinematics is the URDF's joint chain, computed in numpy (no simulator).

Frames (docs/design.md, Frames and units): `w_M_c` is camera_optical_frame in the world (= the robot base frame),
`f_M_c` the hand-eye transform (camera in the flange link), and `c_T` a camera twist in
camera_optical_frame: linear = velocity of the camera origin, angular = angular velocity, both
expressed in the camera frame, so that a twist held for dt moves the camera to
`w_M_c @ se3.se3_exp(c_T * dt)`. The camera Jacobian `c_J`, shape (6, N), maps joint velocities to
that twist: `c_T = c_J @ qdot`.
"""
from __future__ import annotations


import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.robot.urdf import RobotSpec, chain, robot_spec

# Below this smallest singular value of c_J, damped least squares takes over (Nakamura & Hanafusa:
# the damping grows from 0 to DLS_MAX_DAMPING as sigma_min goes from DLS_THRESHOLD to 0), so the
# inverse is exact away from singularities and bounded near them.
DLS_THRESHOLD = 0.02
DLS_MAX_DAMPING = 0.02

# Singularity slow-down on the condition number of the camera Jacobian, as MoveIt Servo does (its
# parameters lower_singularity_threshold and hard_stop_singularity_threshold): full speed below
# the lower threshold, a linear decrease to a stop at the hard-stop one. MoveIt Servo's defaults
# (17, 30) would stop the panda at the goal of the panda-approach scenario, where the number is 64
# (a Jacobian of m/s and rad/s rows: the number depends on the robot's size); damped least squares
# starts at sigma_min = DLS_THRESHOLD, a condition number of about 95 on the panda. Hence 100 and 200.
LOWER_SINGULARITY_THRESHOLD = 100.0
HARD_STOP_SINGULARITY_THRESHOLD = 200.0


class RobotModel:
    """Kinematics of one robot of the catalogue with a given hand-eye transform f_M_c (4, 4).

    Forward kinematics is the URDF joint chain in double precision numpy (PyBullet's link states
    are single precision, ~1e-7 m, too coarse for an exact IK and a Jacobian check).
    """

    def __init__(self, robot: str | RobotSpec = "cartesian6", f_M_c: np.ndarray | None = None) -> None:
        self.spec = robot if isinstance(robot, RobotSpec) else robot_spec(robot)
        self.f_M_c = self.spec.f_M_c if f_M_c is None else np.asarray(f_M_c, float)
        self._chain = chain(self.spec.urdf_path(), self.spec.flange_link)
        movable = {j.name: j for j in self._chain if j.kind in ("revolute", "prismatic", "continuous")}
        missing = [name for name in self.spec.joint_names if name not in movable]
        if missing or len(movable) != len(self.spec.joint_names):
            raise ValueError(f"{self.spec.urdf}: chain joints {sorted(movable)} != {self.spec.joint_names}")
        # position in q of each chain joint (None: fixed)
        self._q_index = [self.spec.joint_names.index(j.name) if j.name in movable else None for j in self._chain]
        joints = [movable[name] for name in self.spec.joint_names]
        self._is_prismatic = np.array([j.kind == "prismatic" for j in joints])
        self.lower = np.array([j.lower for j in joints])
        self.upper = np.array([j.upper for j in joints])
        self.velocity_limits = np.array([j.velocity for j in joints])
        self.home = np.array(self.spec.home, float)

    @property
    def joint_names(self) -> list[str]:
        return list(self.spec.joint_names)

    @property
    def dof(self) -> int:
        return len(self.spec.joint_names)

    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.spec.name} has {self.dof} joints, got q of shape {q.shape}")
        return q

    def forward_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(w_M_c (4, 4), c_J (6, N)): c_J @ qdot is the camera twist in camera_optical_frame.

        Column i, in the world: a revolute joint of axis a through p gives (a x (p_c - p), a),
        a prismatic one (a, 0); both rotated into the camera frame by c_R_w.
        """
        q = self._check(q)
        # the chain as (R, p) pairs, not 4x4 products: this runs 40 times per frame in the sim
        R, p = np.eye(3), np.zeros(3)
        axes, points = np.zeros((self.dof, 3)), np.zeros((self.dof, 3))
        for joint, i in zip(self._chain, self._q_index):
            p = p + R @ joint.origin[:3, 3]
            R = R @ joint.origin[:3, :3]
            if i is None:
                continue
            axes[i], points[i] = R @ joint.axis, p
            if joint.kind == "prismatic":
                p = p + axes[i] * q[i]
            else:  # Rodrigues about the unit axis: cos I + sin AS(a) + (1 - cos) a a^T
                c, s = np.cos(q[i]), np.sin(q[i])
                R = R @ (c * np.eye(3) + s * joint.skew + (1.0 - c) * joint.outer)
        w_M_c = se3.transform(R, p) @ self.f_M_c
        w_J = np.zeros((6, self.dof))
        arm = w_M_c[:3, 3] - points
        w_J[:3] = np.where(self._is_prismatic[:, None], axes, np.cross(axes, arm)).T
        w_J[3:] = np.where(self._is_prismatic[:, None], 0.0, axes).T
        c_R_w = w_M_c[:3, :3].T
        return w_M_c, np.vstack([c_R_w @ w_J[:3], c_R_w @ w_J[3:]])

    def forward(self, q: np.ndarray) -> np.ndarray:
        """w_M_c, camera_optical_frame in the world at joint positions q (N,), (4, 4)."""
        return self.forward_and_jacobian(q)[0]

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        """w_M_f, the flange link frame in the world, (4, 4)."""
        return self.forward(q) @ se3.inverse(self.f_M_c)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """c_J (6, N), the camera Jacobian in camera_optical_frame."""
        return self.forward_and_jacobian(q)[1]

    def joint_velocities(self, q: np.ndarray, c_T: np.ndarray) -> np.ndarray:
        """Joint velocities (N,) that move the camera with twist c_T (6,): DLS, then velocity limits."""
        return scale_to_limits(damped_least_squares(self.jacobian(q), c_T), self.velocity_limits)

    def servo_joint_velocities(
        self, q: np.ndarray, c_T: np.ndarray, period: float,
        lower_singularity: float = LOWER_SINGULARITY_THRESHOLD, hard_stop_singularity: float = HARD_STOP_SINGULARITY_THRESHOLD,
    ) -> tuple[np.ndarray, float, float]:
        """(qdot (N,), singularity factor, position-limit factor): a controller's joint command for twist c_T (6,).

        joint_velocities (DLS, velocity limits), slowed near singularities when the motion brings
        the Jacobian's condition number up (singularity_scale; moving away from a singularity is
        never slowed, so the robot can leave one), then scaled down so that no joint crosses its
        position limit within `period` [s] (position_limit_scale). Both factors keep the direction.
        """
        q = self._check(q)
        J = self.jacobian(q)  # once: joint_velocities would compute it again (a third of the time)
        qdot = scale_to_limits(damped_least_squares(J, c_T), self.velocity_limits)
        condition = condition_number(J)
        singularity = 1.0
        if condition > lower_singularity and condition_number(self.jacobian(q + qdot * period)) > condition:
            singularity = singularity_scale(condition, lower_singularity, hard_stop_singularity)
        qdot = qdot * singularity
        limits = position_limit_scale(q, qdot, self.lower, self.upper, period)
        return qdot * limits, singularity, limits

    def clamp_positions(self, q: np.ndarray) -> np.ndarray:
        """q (N,) clipped to the URDF position limits."""
        return np.clip(q, self.lower, self.upper)


def damped_least_squares(J: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """qdot = J^T (J J^T + d^2 I)^-1 xi, with d = 0 unless J's smallest singular value is small.

    J (6, N), xi (6,) -> (N,). Exactly the pseudo-inverse solution away from singularities.
    """
    U, sigma, Vt = np.linalg.svd(J, full_matrices=False)
    sigma_min = sigma[-1] if len(sigma) == J.shape[0] else 0.0
    damping2 = 0.0
    if sigma_min < DLS_THRESHOLD:
        damping2 = DLS_MAX_DAMPING**2 * (1.0 - (sigma_min / DLS_THRESHOLD) ** 2)
    gains = sigma / (sigma**2 + damping2)
    gains[sigma < 1e-12] = 0.0
    return Vt.T @ (gains * (U.T @ xi))


def scale_to_limits(qdot: np.ndarray, velocity_limits: np.ndarray) -> np.ndarray:
    """qdot scaled down uniformly (direction kept) so that every |qdot_i| <= its limit."""
    ratio = float(np.max(np.abs(qdot) / velocity_limits)) if len(qdot) else 0.0
    return qdot / ratio if ratio > 1.0 else qdot


def condition_number(J: np.ndarray) -> float:
    """sigma_max / sigma_min of J (6, N), N >= 6; inf when J has lost rank."""
    sigma = np.linalg.svd(J, compute_uv=False)
    if len(sigma) < 6 or sigma[-1] <= sigma[0] * 1e-15:
        return float("inf")
    return float(sigma[0] / sigma[-1])


def singularity_scale(condition: float, lower: float, hard_stop: float) -> float:
    """The speed factor in [0, 1] at a Jacobian condition number: 1 up to `lower`, linear to 0 at `hard_stop`."""
    if condition <= lower:
        return 1.0
    if condition >= hard_stop:
        return 0.0
    return (hard_stop - condition) / (hard_stop - lower)


def position_limit_scale(q: np.ndarray, qdot: np.ndarray, lower: np.ndarray, upper: np.ndarray, period: float) -> float:
    """The largest s in [0, 1] such that q + s qdot period stays within [lower, upper] (N,).

    One factor for every joint, so the direction of qdot (and of the camera's motion) is kept; a
    joint at its limit and moving outwards gives 0. A q already beyond a limit counts as at it.
    """
    step = np.asarray(qdot, float) * period
    room = np.where(step > 0.0, upper - q, np.where(step < 0.0, lower - q, np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(step != 0.0, np.maximum(room / step, 0.0), np.inf)
    return float(min(1.0, np.min(ratios))) if len(ratios) else 1.0


def inverse_kinematics(
    model: RobotModel, w_M_c: np.ndarray, q0: np.ndarray | None = None, tolerance: float = 1e-10,
    max_iterations: int = 200,
) -> np.ndarray:
    """Joint positions (N,) within limits whose camera pose is w_M_c (4, 4); Newton on the camera Jacobian.

    Each step solves c_J dq = log(c_M_goal) (the twist that reaches the goal in unit time), clamps to
    the position limits, and halves the step when the error grows. ValueError if not reached.
    """
    q = model.clamp_positions(np.array(model.home if q0 is None else q0, float))

    def error(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        current, J = model.forward_and_jacobian(q)
        return se3.se3_log(se3.inverse(current) @ w_M_c), J

    xi, J = error(q)
    for _ in range(max_iterations):
        if np.linalg.norm(xi) < tolerance:
            return q
        dq = damped_least_squares(J, xi)
        step = 1.0
        while step > 1e-4:
            candidate = model.clamp_positions(q + step * dq)
            xi_new, J_new = error(candidate)
            if np.linalg.norm(xi_new) < np.linalg.norm(xi):
                q, xi, J = candidate, xi_new, J_new
                break
            step *= 0.5
        else:
            break
    if np.linalg.norm(xi) < max(tolerance, 1e-9):
        return q
    raise ValueError(
        f"{model.spec.name}: camera pose not reachable within the joint limits (residual twist {np.linalg.norm(xi):.3g})"
    )
