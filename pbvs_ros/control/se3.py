"""Rigid transforms as plain 4x4 numpy arrays: SO(3)/SE(3) exponentials, logarithms, quaternions.

Names carry frames (docs/design.md, Frames and units): `c_M_o` is the pose of frame o in frame c, so that
`c_M_o = c_M_w @ w_M_o` chains visibly. A twist `xi = (v, w)`, shape (6,), is linear part first,
as in geometry_msgs/Twist and the paper's T = (V, Omega). Every function is accurate near angle 0
(Taylor branches) and near pi (the logarithm goes through a quaternion).
"""
from __future__ import annotations

import numpy as np

# Below this angle the closed forms lose digits to cancellation; their Taylor series are exact to
# rounding there (the first neglected term is ~ angle^6 or smaller).
_SMALL_ANGLE = 1e-4


def skew(w: np.ndarray) -> np.ndarray:
    """AS(w) of the paper, shape (3, 3): skew(w) @ x == cross(w, x)."""
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The (4, 4) homogeneous matrix [[R, t], [0, 1]]."""
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = t
    return M


def inverse(a_M_b: np.ndarray) -> np.ndarray:
    """b_M_a from a_M_b, using R^T instead of a general matrix inverse."""
    R, t = a_M_b[:3, :3], a_M_b[:3, 3]
    return transform(R.T, -R.T @ t)


def sin_over_x(x: float) -> float:
    """sin(x) / x, exact to rounding at small x (the Taylor branches below serve every closed form here)."""
    return 1.0 - x * x / 6.0 + x**4 / 120.0 if x < _SMALL_ANGLE else np.sin(x) / x


def one_minus_cos_over_x2(x: float) -> float:
    return 0.5 - x * x / 24.0 + x**4 / 720.0 if x < _SMALL_ANGLE else (1.0 - np.cos(x)) / (x * x)


def x_minus_sin_over_x3(x: float) -> float:
    return 1.0 / 6.0 - x * x / 120.0 + x**4 / 5040.0 if x < _SMALL_ANGLE else (x - np.sin(x)) / x**3


def so3_exp(theta: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (eq. 6, Rodrigues' formula eq. 22), shape (3, 3)."""
    angle = float(np.linalg.norm(theta))
    W = skew(theta)
    return np.eye(3) + sin_over_x(angle) * W + one_minus_cos_over_x2(angle) * (W @ W)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 of a rotation matrix (Shepperd's method)."""
    trace = np.trace(R)
    diagonal = np.diag(R)
    k = int(np.argmax([trace, *diagonal]))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 0.0))
        q = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 0.25 * s * s])
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + 2.0 * R[i, i] - trace, 0.0))
        q = np.empty(4)
        q[i] = 0.25 * s * s
        q[j] = R[j, i] + R[i, j]
        q[m] = R[m, i] + R[i, m]
        q[3] = R[m, j] - R[j, m]
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first, shape (3, 3)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# A quaternion whose norm is outside this range is not a rotation that lost a little precision in
# transit but a bad message: normalising (1e200, 1e200, 0, 0) or (0, 0, 0, 1e-9) would make up a
# rotation the sender never meant.
QUATERNION_NORM_RANGE = (0.5, 2.0)


def checked_quaternion(q: np.ndarray) -> np.ndarray:
    """q (x, y, z, w) as a (4,) array; ValueError with its norm unless that is within QUATERNION_NORM_RANGE."""
    q = np.asarray(q, dtype=float)
    low, high = QUATERNION_NORM_RANGE
    with np.errstate(over="ignore", invalid="ignore"):
        norm = float(np.linalg.norm(q))
    if not low <= norm <= high:
        raise ValueError(f"quaternion norm {norm:.6g} is outside [{low:g}, {high:g}]: not a rotation")
    return q


def quaternion_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (angle in [0, pi]) of a quaternion (x, y, z, w)."""
    q = np.asarray(q, dtype=float) / np.linalg.norm(q)
    if q[3] < 0.0:
        q = -q
    s = float(np.linalg.norm(q[:3]))
    angle = 2.0 * np.arctan2(s, q[3])
    # angle / s -> 2 as s -> 0, and the series 2 (1 + s^2/6) is exact to rounding there
    scale = 2.0 * (1.0 + s * s / 6.0) if s < _SMALL_ANGLE else angle / s
    return scale * q[:3]


def rotvec_to_quaternion(theta: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation vector."""
    half = 0.5 * float(np.linalg.norm(theta))
    return np.concatenate([0.5 * sin_over_x(half) * np.asarray(theta, float), [np.cos(half)]])


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector theta of R, with |theta| in [0, pi] (the paper's exponential representation)."""
    return quaternion_to_rotvec(matrix_to_quaternion(R))


def so3_left_jacobian(theta: np.ndarray) -> np.ndarray:
    """J(theta) = sum_k AS(theta)^k / (k+1)!, shape (3, 3): exp(AS(theta)) = I + AS(theta) J(theta)."""
    angle = float(np.linalg.norm(theta))
    W = skew(theta)
    return np.eye(3) + one_minus_cos_over_x2(angle) * W + x_minus_sin_over_x3(angle) * (W @ W)


def so3_left_jacobian_inverse(theta: np.ndarray) -> np.ndarray:
    """J(theta)^-1, shape (3, 3); singular only at |theta| = 2 pi."""
    angle = float(np.linalg.norm(theta))
    W = skew(theta)
    if angle < _SMALL_ANGLE:
        coefficient = 1.0 / 12.0 + angle * angle / 720.0
    else:
        half = 0.5 * angle
        coefficient = (1.0 - half * np.cos(half) / np.sin(half)) / (angle * angle)
    return np.eye(3) - 0.5 * W + coefficient * (W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """exp of the twist xi = (v, w), shape (6,) -> (4, 4): the motion of a screw held for unit time."""
    v, w = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    return transform(so3_exp(w), so3_left_jacobian(w) @ v)


def se3_log(M: np.ndarray) -> np.ndarray:
    """Twist xi = (v, w) with se3_exp(xi) == M and |w| in [0, pi], shape (6,)."""
    w = so3_log(M[:3, :3])
    return np.concatenate([so3_left_jacobian_inverse(w) @ M[:3, 3], w])


def pose_from_signal(S: np.ndarray) -> np.ndarray:
    """c_M_o from the sensor signal S = (X, theta) of the first approach, shape (6,) -> (4, 4)."""
    return transform(so3_exp(S[3:]), S[:3])


def signal_from_pose(c_M_o: np.ndarray) -> np.ndarray:
    """S = (X, theta): position and rotation vector of the target frame o in the camera frame c."""
    return np.concatenate([c_M_o[:3, 3], so3_log(c_M_o[:3, :3])])


def rotation_angle(R: np.ndarray) -> float:
    """The angle in [0, pi] of a rotation matrix, accurate at 0 and at pi."""
    return float(np.linalg.norm(so3_log(R)))


def pose_error(a_M_o: np.ndarray, b_M_o: np.ndarray) -> tuple[float, float]:
    """(translation distance [m], rotation angle [rad]) between two poses of the same frame o."""
    translation = float(np.linalg.norm(a_M_o[:3, 3] - b_M_o[:3, 3]))
    return translation, rotation_angle(a_M_o[:3, :3].T @ b_M_o[:3, :3])


def adjoint(a_M_b: np.ndarray) -> np.ndarray:
    """Ad(a_M_b), shape (6, 6): a twist in frame b expressed in frame a, [[R, AS(t) R], [0, R]].

    a_M_b se3_exp(xi) b_M_a == se3_exp(adjoint(a_M_b) @ xi) for the (v, w) order of this module.
    """
    R, t = a_M_b[:3, :3], a_M_b[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R
    A[:3, 3:] = skew(t) @ R
    return A


# Q's last two coefficients cancel to x^4 and x^5 of their numerators: the closed forms lose
# digits as x falls (an absolute error of 8e-9 at 0.01, 6e-13 at 0.1, 4e-14 at 0.2), their series
# to x^6 are within 5e-15 up to 0.2 (against a 30-term series in exact fractions): the series below.
_SMALL_ANGLE_Q = 0.2


def _q_coefficients(x: float) -> tuple[float, float]:
    """(x^2 + 2 cos x - 2) / (2 x^4) and (2 x - 3 sin x + x cos x) / (2 x^5) of se3_left_jacobian."""
    if x < _SMALL_ANGLE_Q:
        x2 = x * x
        return (1.0 / 24.0 - x2 / 720.0 + x2 * x2 / 40320.0 - x2**3 / 3628800.0,
                1.0 / 120.0 - x2 / 2520.0 + x2 * x2 / 120960.0 - x2**3 / 9979200.0)
    return (x * x + 2.0 * np.cos(x) - 2.0) / (2.0 * x**4), (2.0 * x - 3.0 * np.sin(x) + x * np.cos(x)) / (2.0 * x**5)


def se3_left_jacobian(xi: np.ndarray) -> np.ndarray:
    """J_l(xi) = sum_k ad(xi)^k / (k+1)!, shape (6, 6): se3_exp(xi + d) ~ se3_exp(J_l(xi) d) se3_exp(xi).

    [[J(w), Q(v, w)], [0, J(w)]] with Q in closed form (Barfoot and Furgale, "Associating
    uncertainty with three-dimensional poses for use in estimation problems", IEEE T-RO 2014, eq. 102).
    """
    v, w = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    angle = float(np.linalg.norm(w))
    V, W = skew(v), skew(w)
    b, c = _q_coefficients(angle)
    Q = (
        0.5 * V
        + x_minus_sin_over_x3(angle) * (W @ V + V @ W + W @ V @ W)
        + b * (W @ W @ V + V @ W @ W - 3.0 * W @ V @ W)
        + c * (W @ V @ W @ W + W @ W @ V @ W)
    )
    J = so3_left_jacobian(w)
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = J
    out[:3, 3:] = Q
    return out


def se3_right_jacobian(xi: np.ndarray) -> np.ndarray:
    """J_r(xi) = J_l(-xi), shape (6, 6): se3_exp(xi + d) ~ se3_exp(xi) se3_exp(J_r(xi) d)."""
    return se3_left_jacobian(-np.asarray(xi, float))
