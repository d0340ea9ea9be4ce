"""SE(3) core against SciPy's independent rotation and matrix-exponential code."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from pbvs_ros.control import se3

finite = st.floats(-1.0, 1.0, allow_nan=False)
vectors = st.tuples(finite, finite, finite).map(np.array)


def rotvec(direction: np.ndarray, angle: float) -> np.ndarray:
    norm = np.linalg.norm(direction)
    return np.zeros(3) if norm < 1e-6 else direction / norm * angle


# angles in [0, pi], with weight at 0 and at pi where closed forms lose digits
angles = st.one_of(
    st.floats(0.0, np.pi),
    st.floats(0.0, 1e-5),
    st.floats(np.pi - 1e-5, np.pi),
    st.sampled_from([0.0, 1e-12, 1e-8, np.pi - 1e-12, np.pi]),
)


@given(vectors, angles)
def test_so3_exp_matches_scipy(direction, angle):
    theta = rotvec(direction, angle)
    np.testing.assert_allclose(se3.so3_exp(theta), Rotation.from_rotvec(theta).as_matrix(), atol=1e-12)


@given(vectors, angles)
def test_so3_log_inverts_exp_near_zero_and_pi(direction, angle):
    theta = rotvec(direction, angle)
    R = Rotation.from_rotvec(theta).as_matrix()
    recovered = se3.so3_log(R)
    assert np.linalg.norm(recovered) <= np.pi + 1e-12
    np.testing.assert_allclose(Rotation.from_rotvec(recovered).as_matrix(), R, atol=1e-12)
    if angle < np.pi - 1e-3:  # away from pi the rotation vector itself is unique
        np.testing.assert_allclose(recovered, theta, atol=1e-12)


@given(vectors, angles)
def test_quaternion_round_trips_match_scipy_xyzw(direction, angle):
    theta = rotvec(direction, angle)
    expected = Rotation.from_rotvec(theta).as_quat()  # (x, y, z, w)
    expected = -expected if expected[3] < 0 else expected
    q = se3.matrix_to_quaternion(se3.so3_exp(theta))
    if angle < np.pi - 1e-6:
        np.testing.assert_allclose(q, expected, atol=1e-12)
    np.testing.assert_allclose(se3.quaternion_to_matrix(q), Rotation.from_quat(expected).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(
        se3.quaternion_to_matrix(se3.rotvec_to_quaternion(theta)), se3.so3_exp(theta), atol=1e-12
    )


@given(vectors, vectors, angles)
def test_se3_exp_matches_matrix_exponential(v, direction, angle):
    w = rotvec(direction, angle)
    twist_matrix = np.zeros((4, 4))
    twist_matrix[:3, :3] = se3.skew(w)
    twist_matrix[:3, 3] = v
    np.testing.assert_allclose(se3.se3_exp(np.concatenate([v, w])), expm(twist_matrix), atol=1e-11)


@given(vectors, vectors, angles)
def test_se3_log_inverts_exp(v, direction, angle):
    xi = np.concatenate([v, rotvec(direction, angle)])
    M = se3.se3_exp(xi)
    np.testing.assert_allclose(se3.se3_exp(se3.se3_log(M)), M, atol=1e-10)
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(se3.se3_log(M), xi, atol=1e-10)


@given(vectors, vectors, angles)
def test_inverse_composes_to_identity(t, direction, angle):
    M = se3.transform(se3.so3_exp(rotvec(direction, angle)), t)
    np.testing.assert_allclose(M @ se3.inverse(M), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.inverse(M), np.linalg.inv(M), atol=1e-12)


@given(vectors, st.floats(0.0, 3.0))
def test_left_jacobian_is_the_derivative_of_exp(direction, angle):
    # exp(AS(theta + h d)) ~ exp(AS(h J d)) exp(AS(theta)): J by central differences
    theta = rotvec(direction, angle)
    R = se3.so3_exp(theta)
    h = 1e-6
    J_numeric = np.empty((3, 3))
    for i in range(3):
        d = np.eye(3)[i] * h
        J_numeric[:, i] = (se3.so3_log(se3.so3_exp(theta + d) @ R.T) - se3.so3_log(se3.so3_exp(theta - d) @ R.T)) / (2 * h)
    np.testing.assert_allclose(se3.so3_left_jacobian(theta), J_numeric, atol=1e-7)
    np.testing.assert_allclose(se3.so3_left_jacobian_inverse(theta) @ se3.so3_left_jacobian(theta), np.eye(3), atol=1e-10)


def test_signal_and_pose_are_inverse():
    S = np.array([-0.253, -0.101, 1.5, 0.3, -0.2, 0.1])
    np.testing.assert_allclose(se3.signal_from_pose(se3.pose_from_signal(S)), S, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, np.pi - 1e-9, np.pi])
def test_rotation_angle_is_accurate_at_both_ends(angle):
    R = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
    assert se3.rotation_angle(R) == pytest.approx(angle, abs=1e-12)


@pytest.mark.parametrize("q", [(1e200, 1e200, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.49), (0.0, 0.0, 2.01, 0.0),
                               (np.nan, 0.0, 0.0, 1.0), (np.inf, 0.0, 0.0, 1.0)])
def test_quaternion_far_from_unit_norm_is_refused_not_normalised(q):
    with pytest.raises(ValueError, match="quaternion norm"):
        se3.checked_quaternion(q)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.5), (0.0, 0.0, 0.0, 2.0), (0.1, -0.2, 0.3, 0.9)])
def test_quaternion_within_the_norm_range_is_taken_as_its_rotation(q):
    np.testing.assert_allclose(se3.quaternion_to_matrix(se3.checked_quaternion(q)), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def ad_matrix(xi: np.ndarray) -> np.ndarray:
    """ad(xi), shape (6, 6), from its definition [xi^, .]: [[AS(w), AS(v)], [0, AS(w)]]."""
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = se3.skew(xi[3:])
    A[:3, 3:] = se3.skew(xi[:3])
    return A


@given(vectors, vectors, vectors, vectors)
def test_adjoint_maps_a_twist_between_frames(v, w, t, theta):
    a_M_b, xi = se3.transform(se3.so3_exp(theta), t), np.concatenate([v, w])
    np.testing.assert_allclose(se3.se3_exp(se3.adjoint(a_M_b) @ xi), a_M_b @ expm(hat(xi)) @ np.linalg.inv(a_M_b), atol=1e-12)


def hat(xi: np.ndarray) -> np.ndarray:
    H = np.zeros((4, 4))
    H[:3, :3], H[:3, 3] = se3.skew(xi[3:]), xi[:3]
    return H


@given(vectors, vectors, angles)
def test_se3_left_jacobian_is_the_series_of_ad(v, direction, angle):
    # the integral of exp(s ad(xi)) over [0, 1], from SciPy's exponential of a block matrix
    xi = np.concatenate([v, rotvec(direction, angle)])
    block = np.zeros((12, 12))
    block[:6, :6], block[:6, 6:] = ad_matrix(xi), np.eye(6)
    np.testing.assert_allclose(se3.se3_left_jacobian(xi), expm(block)[:6, 6:], atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_se3_right_jacobian_is_the_derivative_of_exp(seed):
    rng = np.random.default_rng(seed)
    xi, h = rng.normal(size=6), 1e-6
    numeric = np.column_stack([(se3.se3_log(se3.inverse(se3.se3_exp(xi)) @ se3.se3_exp(xi + h * e))
                                - se3.se3_log(se3.inverse(se3.se3_exp(xi)) @ se3.se3_exp(xi - h * e))) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(se3.se3_right_jacobian(xi), numeric, atol=1e-8)


@pytest.mark.parametrize("angle", [1e-6, 1e-3, 5e-3, 9.999e-3, 0.0101, 0.05, 0.1999, 0.2001, 0.5])
@pytest.mark.parametrize("seed", range(3))
def test_se3_left_jacobian_small_angle_series_is_the_series_of_ad(angle, seed):
    # below 0.2, Q's last two coefficients come from their Taylor series: at these angles their
    # terms are 1e-7 .. 1e-2 of Q, under the 1e-12 of the test above at the tiny angles hypothesis
    # favours, so a wrong series constant passed it; just above 1e-2 the closed forms lost 1e-12.
    # SciPy's expm of the block matrix, to 1e-13
    rng = np.random.default_rng(seed)
    w = rng.normal(size=3)
    xi = np.concatenate([rng.normal(size=3), w / np.linalg.norm(w) * angle])
    block = np.zeros((12, 12))
    block[:6, :6], block[:6, 6:] = ad_matrix(xi), np.eye(6)
    np.testing.assert_allclose(se3.se3_left_jacobian(xi), expm(block)[:6, 6:], rtol=0, atol=1e-13)
