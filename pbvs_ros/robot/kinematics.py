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

A twist held for a while is a known rigid motion, so a robot whose inverse kinematics has a closed
form follows it without integrating: cartesian6 (prismatic x, y, z, then a wrist of revolute z, y,
x axes through the flange origin) has `CartesianWrist`, which also bounds, over the whole motion,
what the integration would meet (velocity limits, position limits, damped least squares), so the
simulator knows when the closed form is the integration's exact answer (`held_twist_path`).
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
_EYE3 = np.eye(3)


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
        # per chain joint: whether its origin translates, rotates (the chain skips identity parts)
        self._origin_kinds = [(bool(np.any(j.origin[:3, 3] != 0.0)), not np.array_equal(j.origin[:3, :3], _EYE3))
                              for j in self._chain]
        self.wrist = CartesianWrist.of_chain(self._chain, self._q_index, self.f_M_c)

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
        R, p, axes, points = self._chain_pose(q, joints=True)
        w_M_c = se3.transform(R, p) @ self.f_M_c
        w_J = np.zeros((6, self.dof))
        arm = w_M_c[:3, 3] - points
        w_J[:3] = np.where(self._is_prismatic[:, None], axes, np.cross(axes, arm)).T
        w_J[3:] = np.where(self._is_prismatic[:, None], 0.0, axes).T
        c_R_w = w_M_c[:3, :3].T
        return w_M_c, np.vstack([c_R_w @ w_J[:3], c_R_w @ w_J[3:]])

    def _chain_pose(self, q: np.ndarray, joints: bool) -> tuple:
        """(w_R_f (3, 3), w_p_f (3,), joint axes (N, 3), joint points (N, 3)) along the chain; no axes
        nor points (None) unless `joints`. Identity origins are skipped: the products are the same."""
        # the chain as (R, p) pairs, not 4x4 products: this runs several times per frame in the sim
        R, p = np.eye(3), np.zeros(3)
        axes = points = None
        if joints:
            axes, points = np.zeros((self.dof, 3)), np.zeros((self.dof, 3))
        for joint, i, (moved, turned) in zip(self._chain, self._q_index, self._origin_kinds):
            if moved:
                p = p + R @ joint.origin[:3, 3]
            if turned:
                R = R @ joint.origin[:3, :3]
            if i is None:
                continue
            if joint.kind == "prismatic":
                axis = R @ joint.axis
                if joints:
                    axes[i], points[i] = axis, p
                p = p + axis * q[i]
            else:  # Rodrigues about the unit axis: cos I + sin AS(a) + (1 - cos) a a^T
                if joints:
                    axes[i], points[i] = R @ joint.axis, p
                c, s = np.cos(q[i]), np.sin(q[i])
                R = R @ (c * _EYE3 + s * joint.skew + (1.0 - c) * joint.outer)
        return R, p, axes, points

    def forward(self, q: np.ndarray) -> np.ndarray:
        """w_M_c, camera_optical_frame in the world at joint positions q (N,), (4, 4)."""
        R, p, _, _ = self._chain_pose(self._check(q), joints=False)
        return se3.transform(R, p) @ self.f_M_c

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


# Relative margin of CartesianWrist.follows_exactly's bounds: the integration's intermediate
# (Runge-Kutta) stages are off the exact path by O(h^2), so a motion that comes within 0.1 % of a
# limit is left to the integration, which then handles the limit as it always has.
CLOSED_FORM_MARGIN = 1e-3


class CartesianWrist:
    """Closed-form kinematics of a cartesian robot with a spherical wrist (cartesian6).

    The chain is prismatic joints along world x, y, z (origins without rotation), then revolute
    joints about z, y, x whose origins are the identity, so the flange is at p = p_offset + (q1, q2,
    q3) with w_R_f = Rz(q4) Ry(q5) Rx(q6) (yaw, pitch, roll). `index` maps those six chain joints
    to positions in q; limits are in chain order.
    """

    def __init__(self, offset: np.ndarray, index: list[int], f_M_c: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 velocity_limits: np.ndarray) -> None:
        self.offset = offset
        self.index = np.array(index)
        self.c_M_f = se3.inverse(f_M_c)
        self.lower, self.upper, self.velocity_limits = lower, upper, velocity_limits  # (6,) each, chain order
        # smallest singular value of [[I, -[r]x], [0, I]] for the lever r from the wrist centre to the camera
        lever = float(np.linalg.norm(self.c_M_f[:3, 3]))
        self.shear_sigma_min = (np.sqrt(lever**2 + 4.0) - lever) / 2.0

    @classmethod
    def of_chain(cls, chain_joints: list, q_index: list, f_M_c: np.ndarray) -> CartesianWrist | None:
        """The closed form of a chain of that structure (in chain order), None for any other chain (the panda)."""
        axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0)]
        kinds = ["prismatic"] * 3 + ["revolute"] * 3
        if len(chain_joints) != 6 or any(i is None for i in q_index):
            return None
        for joint, kind, axis in zip(chain_joints, kinds, axes):
            if joint.kind != kind or not np.array_equal(joint.axis, axis) or not np.array_equal(joint.origin[:3, :3], np.eye(3)):
                return None
            if kind == "revolute" and np.any(joint.origin[:3, 3] != 0.0):
                return None
        offset = sum(joint.origin[:3, 3] for joint in chain_joints)
        lower = np.array([j.lower for j in chain_joints])
        upper = np.array([j.upper for j in chain_joints])
        velocity = np.array([j.velocity for j in chain_joints])
        return cls(offset, list(q_index), f_M_c, lower, upper, velocity)

    def inverse(self, w_M_c: np.ndarray, q_near: np.ndarray) -> np.ndarray | None:
        """Joint positions (N,) with camera pose w_M_c (4, 4), yaw and roll the nearest to q_near's (N,).

        None when the pitch is beyond +-pi/2 minus 1e-6 (no unique yaw and roll near the
        singularity; the limits of cartesian6 keep it within +-1.4). Position limits are not checked.
        """
        w_M_f = w_M_c @ self.c_M_f
        R = w_M_f[:3, :3]
        pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
        if abs(pitch) > np.pi / 2 - 1e-6:
            return None
        yaw, roll = np.arctan2(R[1, 0], R[0, 0]), np.arctan2(R[2, 1], R[2, 2])
        near = np.asarray(q_near, float)[self.index]
        chain_q = np.concatenate([w_M_f[:3, 3] - self.offset, [yaw, pitch, roll]])
        for k in (3, 5):  # the angle nearest to the previous one: the motion does not jump by 2 pi
            chain_q[k] = near[k] + np.remainder(chain_q[k] - near[k] + np.pi, 2.0 * np.pi) - np.pi
        q = np.empty(len(chain_q))
        q[self.index] = chain_q
        return q

    def follows_exactly(self, q0: np.ndarray, q1: np.ndarray, w_R_c0: np.ndarray, c_T: np.ndarray, duration: float) -> bool:
        """Whether integrating twist c_T (6,) for `duration` [s] from q0 (N,) (pose rotation w_R_c0 (3, 3))
        to q1 (N,) meets no limit: every joint rate within its velocity limit, every joint within its
        position limits and the Jacobian's smallest singular value above DLS_THRESHOLD, at every
        instant of the motion, each bounded with CLOSED_FORM_MARGIN to spare.

        Then joint_velocities is exactly c_J^-1 c_T all along, and the integration follows
        w_M_c0 se3_exp(c_T t), which `inverse` gives in closed form. The bounds: the flange origin's
        velocity is w_R_c(t) u with u = v + w x c_p_f fixed in the camera frame, so each
        prismatic rate is a sinusoid of the rotation angle, maximised exactly over the motion; the
        world angular velocity W = w_R_c0 w is constant, so |pitch rate| <= rho = |(Wx, Wy)|,
        |roll rate| <= rho / cos(pitch), |yaw rate| <= |Wz| + rho |tan(pitch)|, with |pitch| at most
        (|pitch0| + |pitch1| + rho duration) / 2 between the two ends. c_J = blockdiag(c_R_w) [[I,
        -[r]x], [0, I]] blockdiag(I, E), E of singular values sqrt(1 -+ sin(pitch)) and 1, bounds
        sigma_min below by the product of the two factors'.
        """
        a0, a1 = np.asarray(q0, float)[self.index], np.asarray(q1, float)[self.index]
        v, w = np.asarray(c_T[:3], float), np.asarray(c_T[3:], float)
        u = v + _cross(w, self.c_M_f[:3, 3])
        W = w_R_c0 @ w
        rho = float(np.hypot(W[0], W[1]))
        pitch = (abs(a0[4]) + abs(a1[4]) + rho * duration) / 2.0
        if pitch >= np.pi / 2:
            return False
        speeds = np.empty(6)
        speeds[:3] = rotating_component_bounds(w_R_c0, w, u, duration)
        speeds[3] = abs(W[2]) + rho * np.tan(pitch)
        speeds[4] = rho
        speeds[5] = rho / np.cos(pitch)
        spare = 1.0 - CLOSED_FORM_MARGIN
        if np.any(speeds > spare * self.velocity_limits) or np.any(speeds[3:] * duration >= np.pi):
            return False  # (the second: a wrist turn of pi or more in one go would be ambiguous to `inverse`)
        reach = speeds * duration / spare
        if np.any((a0 + a1 + reach) / 2.0 > self.upper) or np.any((a0 + a1 - reach) / 2.0 < self.lower):
            return False
        return self.shear_sigma_min * np.sqrt(1.0 - np.sin(pitch)) * spare >= DLS_THRESHOLD


def rotating_component_bounds(w_R_c0: np.ndarray, w: np.ndarray, u: np.ndarray, duration: float) -> np.ndarray:
    """max over t in [0, duration] of |w_R_c0 exp([w] t) u| per world axis, (3,): a vector u (3,) fixed
    in a camera frame that turns at w (3,) [rad/s].

    Rodrigues: exp([w] t) u = u_par + cos(phi) u_perp + sin(phi) (w_hat x u), phi = |w| t, so each
    component is A + B cos(phi) + C sin(phi), at most A +- hypot(B, C) where phi reaches atan2(C, B)
    (+ pi), else at the ends.
    """
    speed = float(np.linalg.norm(w))
    if speed * duration < 1e-12:
        return np.abs(w_R_c0 @ u)
    axis = w / speed
    parallel = axis * (axis @ u)
    A, B, C = w_R_c0 @ parallel, w_R_c0 @ (u - parallel), w_R_c0 @ _cross(axis, u)
    phi = speed * duration
    ends = np.maximum(np.abs(A + B), np.abs(A + B * np.cos(phi) + C * np.sin(phi)))
    amplitude = np.hypot(B, C)
    crest = np.remainder(np.arctan2(C, B), 2.0 * np.pi)
    trough = np.remainder(crest + np.pi, 2.0 * np.pi)
    bound = ends
    bound = np.where(crest <= phi, np.maximum(bound, np.abs(A + amplitude)), bound)
    return np.where(trough <= phi, np.maximum(bound, np.abs(A - amplitude)), bound)


def held_twist_path(
    model: RobotModel, q0: np.ndarray, c_T: np.ndarray, times: list[float], w_M_c0: np.ndarray | None = None,
) -> list[np.ndarray] | None:
    """Joint positions (N,) at each of `times` [s] (the last the longest) of twist c_T (6,) held from
    q0 (N,), in closed form: those of the camera poses forward(q0) @ se3_exp(c_T t) (the path the
    integration of joint_velocities follows), or None where that integration would meet a limit or
    damping before the last time (CartesianWrist.follows_exactly) or the robot has no closed form (the panda).
    `w_M_c0` (4, 4): forward(q0) when the caller has it.
    """
    if model.wrist is None:
        return None
    c_T = np.asarray(c_T, float)
    if w_M_c0 is None:
        w_M_c0 = model.forward(q0)
    q1 = model.wrist.inverse(w_M_c0 @ se3.se3_exp(c_T * times[-1]), q0)
    if q1 is None or not model.wrist.follows_exactly(q0, q1, w_M_c0[:3, :3], c_T, times[-1]):
        return None
    # the earlier poses lie on the checked motion, their angles near the last's
    return [model.wrist.inverse(w_M_c0 @ se3.se3_exp(c_T * t), q1) for t in times[:-1]] + [q1]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two (3,) vectors (numpy.cross costs ten times more on these)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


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
