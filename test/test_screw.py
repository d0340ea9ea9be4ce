"""The screw representation and M^lambda (the paper's second approach, Figure 7)."""
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.linalg import expm, logm

from pbvs_ros.control import se3
from pbvs_ros.control.screw import Screw, screw_from_transform, screw_power, screw_translation, transform_from_screw

unit = st.floats(-1.0, 1.0, allow_nan=False)
vectors = st.tuples(unit, unit, unit).map(np.array)
angles = st.one_of(
    st.floats(0.0, np.pi - 1e-6),
    st.floats(0.0, 1e-6),
    st.floats(np.pi - 1e-3, np.pi - 1e-6),
    st.just(0.0),
)
powers = st.floats(-2.0, 2.0, allow_nan=False)


def rigid(direction: np.ndarray, angle: float, t: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(direction)
    w = np.zeros(3) if norm < 1e-6 else direction / norm * angle
    return se3.transform(se3.so3_exp(w), 2.0 * t)


def close(A: np.ndarray, B: np.ndarray, atol: float = 1e-9) -> None:
    np.testing.assert_allclose(A, B, atol=atol)


@given(vectors, angles, vectors, powers, powers)
def test_screw_power_composes(direction, angle, t, a, b):
    M = rigid(direction, angle, t)
    close(screw_power(M, a) @ screw_power(M, b), screw_power(M, a + b))


@given(vectors, angles, vectors, st.floats(-1.0, 1.0), powers)
def test_screw_power_of_power_multiplies(direction, angle, t, a, b):
    # |a| <= 1 keeps |a theta| <= pi, inside the principal logarithm that M^a is defined with
    M = rigid(direction, angle, t)
    close(screw_power(screw_power(M, a), b), screw_power(M, a * b))


@given(vectors, angles, vectors)
def test_screw_power_zero_is_identity_and_one_is_itself(direction, angle, t):
    M = rigid(direction, angle, t)
    close(screw_power(M, 0.0), np.eye(4), atol=1e-12)
    close(screw_power(M, 1.0), M)
    close(screw_power(M, -1.0), se3.inverse(M))


@given(vectors, st.floats(0.05, 2.5), vectors, powers)
def test_screw_power_matches_matrix_exp_of_scaled_log(direction, angle, t, lam):
    M = rigid(direction, angle, t)
    close(screw_power(M, lam), expm(lam * np.real(logm(M))), atol=1e-8)


@given(vectors, powers)
def test_screw_power_of_pure_translation_scales_it(t, lam):
    M = se3.transform(np.eye(3), t)
    close(screw_power(M, lam), se3.transform(np.eye(3), lam * t), atol=1e-12)


@given(vectors, angles, vectors)
def test_screw_round_trips_and_axis_is_fixed(direction, angle, t):
    # between 0 and 1e-6 rad the axis point is ill-conditioned (screw_power scales the twist there)
    assume(angle == 0.0 or angle > 1e-6)
    M = rigid(direction, angle, t)
    screw = screw_from_transform(M)
    close(transform_from_screw(screw), M)
    assert abs(np.linalg.norm(screw.direction) - 1.0) < 1e-12
    if screw.theta > 1e-3:
        # points of the axis move only along it, by mu
        for s in (0.0, 1.0, -2.0):
            x = screw.point + s * screw.direction
            close(M[:3, :3] @ x + M[:3, 3], x + screw.mu * screw.direction)


@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(0.0, np.pi), st.floats(-1.0, 1.0))
def test_screw_translation_is_the_papers_T_t(xc, yc, theta, mu):
    # the paper's axis-aligned frame: z along the axis, the axis through (xc, yc, 0)
    screw = Screw(np.array([0.0, 0.0, 1.0]), np.array([xc, yc, 0.0]), theta, mu)
    paper = np.array(
        [xc * (1 - np.cos(theta)) + yc * np.sin(theta), -xc * np.sin(theta) + yc * (1 - np.cos(theta)), mu]
    )
    close(screw_translation(screw), paper, atol=1e-12)
    norm2 = 4 * np.sin(theta / 2) ** 2 * (xc**2 + yc**2) + mu**2
    assert np.linalg.norm(screw_translation(screw)) ** 2 == pytest.approx(norm2, abs=1e-12)


@pytest.mark.parametrize("angle", [1e-12, 1e-8, 1e-4, np.pi - 1e-9])
def test_screw_power_is_accurate_near_zero_and_pi(angle):
    M = se3.se3_exp(np.array([0.3, -0.2, 0.5, 0.0, angle, 0.0]))
    half = screw_power(M, 0.5)
    close(half @ half, M, atol=1e-10)


@pytest.mark.parametrize("scale", [1e-300, 5e-324, 1e-9])
def test_screw_of_tiny_translation_has_a_unit_axis(scale):
    # subnormal and tiny translations: the axis direction must still be a unit vector along t
    t = np.array([3.0, 1.0, -2.0]) * scale
    screw = screw_from_transform(se3.transform(np.eye(3), t))
    assert abs(np.linalg.norm(screw.direction) - 1.0) < 1e-15
    assert screw.theta == 0.0


@pytest.mark.parametrize("scale", [1e-300, 1e-9])
def test_screw_of_tiny_translation_keeps_its_length(scale):
    # |t| below ~1e-154 underflows when squared: mu must still be |t|
    t = np.array([3.0, 1.0, -2.0]) * scale
    screw = screw_from_transform(se3.transform(np.eye(3), t))
    np.testing.assert_allclose(screw.mu * screw.direction, t, rtol=1e-12, atol=0)
