"""Both control laws against the paper's theory: eq. (12)-(17) and (24), and exact kinematics."""
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from pbvs_ros import scenario

from pbvs_ros.control import laws, se3
from pbvs_ros.control.closed_loop import move_camera, run_loop
from pbvs_ros.control.screw import screw_from_transform, screw_power

UNLIMITED = laws.SpeedLimits(linear=1e9, angular=1e9)
PAPER_EXP = scenario.load("paper-exp")
unit = st.floats(-1.0, 1.0, allow_nan=False)
vectors = st.tuples(unit, unit, unit).map(np.array)


def random_pose(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    theta = axis / np.linalg.norm(axis) * rng.uniform(0.0, max_angle)
    return se3.transform(se3.so3_exp(theta), rng.uniform([-0.3, -0.3, 0.6], [0.3, 0.3, 1.8]))


# --- the interaction matrices -------------------------------------------------------------------

@given(vectors, vectors, st.floats(0.0, 2.5), vectors, vectors)
def test_exact_interaction_matrix_is_the_true_signal_rate(X, axis, angle, V, Omega):
    # dS/dt by central differences of the true rigid motion (SE(3) exponential), not of L itself
    theta = np.zeros(3) if np.linalg.norm(axis) < 1e-3 else axis / np.linalg.norm(axis) * angle
    S = np.concatenate([X + [0, 0, 2], theta])
    c_T = np.concatenate([V, Omega])
    h = 1e-6
    forward = se3.signal_from_pose(move_camera(se3.pose_from_signal(S), c_T, h))
    backward = se3.signal_from_pose(move_camera(se3.pose_from_signal(S), c_T, -h))
    np.testing.assert_allclose(laws.interaction_matrix_exact(S) @ c_T, (forward - backward) / (2 * h), atol=2e-7)


@given(vectors, vectors, st.floats(0.0, 2.5))
def test_interaction_inverses_are_inverses(X, axis, angle):
    theta = np.zeros(3) if np.linalg.norm(axis) < 1e-3 else axis / np.linalg.norm(axis) * angle
    S = np.concatenate([X, theta])
    np.testing.assert_allclose(laws.interaction_inverse_exact(S) @ laws.interaction_matrix_exact(S), np.eye(6), atol=1e-12)
    np.testing.assert_allclose(laws.interaction_inverse_paper(S) @ laws.interaction_matrix_paper(S), np.eye(6), atol=1e-14)


@given(vectors, st.floats(0.0, 3.0), st.floats(-2.0, 2.0))
def test_papers_interaction_is_exact_when_omega_parallel_to_theta(axis, angle, rate):
    # eq. (11) d theta/dt = Omega (our sign: -Omega) holds exactly for Omega parallel to theta
    assume(np.linalg.norm(axis) >= 1e-3)
    u = axis / np.linalg.norm(axis)
    S = np.concatenate([[0.1, -0.2, 1.0], angle * u])
    c_T = np.concatenate([[0.3, 0.1, -0.2], rate * u])
    np.testing.assert_allclose(laws.interaction_matrix_paper(S) @ c_T, laws.interaction_matrix_exact(S) @ c_T, atol=1e-12)


def test_papers_interaction_is_not_exact_in_general():
    S = np.array([0.1, -0.2, 1.0, 0.8, 0.0, 0.0])
    c_T = np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0])
    gap = laws.interaction_matrix_paper(S) @ c_T - laws.interaction_matrix_exact(S) @ c_T
    assert np.linalg.norm(gap) > 0.05


def test_positivity_of_eq_16_17_holds_exactly_when_estimate_error_under_2m():
    """Z^T L C Z > 0 (eq. 16). Eq. 17 drops <z, (X_est - X) x a>, which is not zero: the exact
    condition is that the symmetric part of [[I, AS(d)], [0, I]] has eigenvalues 1 +- |d|/2 and 1,
    so positivity holds for every Z iff |X_est - X| < 2 m (the paper's use: |X - X*| <= 1.8 m)."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        X, d = rng.normal(size=3), rng.normal(size=3)
        d *= rng.uniform(0.0, 1.99) / np.linalg.norm(d)
        S, S_est = np.concatenate([X, np.zeros(3)]), np.concatenate([X + d, np.zeros(3)])
        product = laws.interaction_matrix_paper(S) @ laws.interaction_inverse_paper(S_est)
        symmetric = 0.5 * (product + product.T)
        assert np.linalg.eigvalsh(symmetric).min() == pytest.approx(1 - np.linalg.norm(d) / 2, abs=1e-12)
        Z = rng.normal(size=6)
        assert Z @ product @ Z > 0
    # beyond 2 m a Z with Z^T L C Z < 0 exists: the paper's eq. 17 is an approximation
    d = np.array([2.5, 0.0, 0.0])
    product = laws.interaction_matrix_paper(np.zeros(6)) @ laws.interaction_inverse_paper(np.concatenate([d, np.zeros(3)]))
    assert np.linalg.eigvalsh(0.5 * (product + product.T)).min() < 0


# --- the task-function law ----------------------------------------------------------------------

def task_function_run(c_M_o, cd_M_o, model, at, gain, dt, iterations):
    config = laws.LawConfig(gain=gain, interaction=at, interaction_model=model, limits=UNLIMITED)
    return run_loop(c_M_o, cd_M_o, config, dt, iterations, stop_at_convergence=False)


@pytest.mark.parametrize("case", ["paper-exp", "random"])
def test_exact_interaction_at_current_gives_exponential_decay_of_every_component(case):
    rng = np.random.default_rng(11)
    pairs = (
        [(PAPER_EXP.with_theta_x(t).c_M_o, PAPER_EXP.with_theta_x(t).cd_M_o) for t in PAPER_EXP.theta_x_deg]
        if case == "paper-exp"
        else [(random_pose(rng, np.pi / 2), random_pose(rng, np.pi / 2)) for _ in range(5)]
    )
    gain, dt, steps = 1.0, 1e-3, 2000
    t = np.arange(steps + 1) * dt
    for c_M_o, cd_M_o in pairs:
        result = task_function_run(c_M_o, cd_M_o, "exact", "current", gain, dt, steps)
        e = result.signals - se3.signal_from_pose(cd_M_o)
        expected = e[0] * np.exp(-gain * t)[:, None]
        # holding the twist over dt departs from the continuous law by O(dt) relative
        assert np.abs(e - expected).max() <= 2 * gain * dt * np.abs(e[0]).max()


@pytest.mark.parametrize("theta_x", PAPER_EXP.theta_x_deg)
def test_papers_interaction_at_desired_decreases_error_monotonically_and_converges(theta_x):
    case = PAPER_EXP.with_theta_x(theta_x)
    config = laws.LawConfig()  # the documented default: the paper's L at the desired signal
    result = run_loop(case.c_M_o, case.cd_M_o, config, case.dt, case.max_iterations)
    e_norm = np.linalg.norm(result.signals - case.desired_signal, axis=1)
    assert np.all(np.diff(e_norm) < 0)
    assert result.converged and result.iterations <= 200


def test_papers_interaction_gives_exact_exponential_norm_of_position_error():
    # derived from eq. (15) in our convention: dX/dt = -lambda e_X + lambda e_X x e_theta, so
    # |e_X| = |e_X(0)| exp(-lambda t) while e_X itself turns
    case = PAPER_EXP.with_theta_x(-20)
    gain, dt, steps = 1.0, 1e-3, 2000
    result = task_function_run(case.c_M_o, case.cd_M_o, "paper", "desired", gain, dt, steps)
    norm = np.linalg.norm(result.signals[:, :3] - case.desired_signal[:3], axis=1)
    expected = norm[0] * np.exp(-gain * np.arange(steps + 1) * dt)
    assert np.abs(norm - expected).max() <= 2 * gain * dt * norm[0]


# --- the screw law ------------------------------------------------------------------------------

def perfect_robot_screw_run(c_M_o, cd_M_o, lam, steps):
    dt = 0.04
    config = laws.LawConfig(law="screw", screw_lambda=lam, limits=UNLIMITED)
    return run_loop(c_M_o, cd_M_o, config, dt, steps, stop_at_convergence=False).poses


@pytest.mark.parametrize("lam", [0.1, 0.5, 1.0, 1.5])
def test_screw_law_follows_eq_24(lam):
    rng = np.random.default_rng(int(lam * 10))
    for M_0, M_star in [(PAPER_EXP.c_M_o, PAPER_EXP.cd_M_o), (random_pose(rng, 2.5), random_pose(rng, 2.5))]:
        poses = perfect_robot_screw_run(M_0, M_star, lam, 50)
        for t, M_t in enumerate(poses):
            closed_form = screw_power(M_star @ se3.inverse(M_0), 1 - (1 - lam) ** t) @ M_0
            np.testing.assert_allclose(M_t, closed_form, atol=1e-9)


def test_screw_law_with_lambda_one_reaches_desired_in_one_step():
    poses = perfect_robot_screw_run(PAPER_EXP.c_M_o, PAPER_EXP.cd_M_o, 1.0, 1)
    np.testing.assert_allclose(poses[1], PAPER_EXP.cd_M_o, atol=1e-12)


def test_screw_lambda_two_oscillates_and_is_refused():
    # the limit case of the paper's ]0, 2[: M_t+1 = (M_* M_t^-1)^2 M_t alternates
    M_0, M_star = PAPER_EXP.c_M_o, PAPER_EXP.cd_M_o
    M = M_0
    for t in range(1, 7):
        M = screw_power(M_star @ se3.inverse(M), 2.0) @ M
        expected = M_0 if t % 2 == 0 else screw_power(M_star @ se3.inverse(M_0), 2.0) @ M_0
        np.testing.assert_allclose(M, expected, atol=1e-9)
    for bad in (0.0, 2.0, -0.5, 2.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"\]0, 2\["):
            laws.screw_twist(M_0, M_star, bad, 0.04)


@pytest.mark.parametrize("lam", [0.2, 0.5, 0.9])
def test_screw_angle_decays_exponentially_and_translation_stays_under_bound(lam):
    rng = np.random.default_rng(5)
    for M_0, M_star in [(PAPER_EXP.c_M_o, PAPER_EXP.cd_M_o)] + [(random_pose(rng, 2.5), random_pose(rng, 2.5)) for _ in range(3)]:
        first = screw_from_transform(M_0 @ se3.inverse(M_star))
        bound0 = np.sqrt(first.theta**2 * (first.point @ first.point) + first.mu**2)
        for t, M_t in enumerate(perfect_robot_screw_run(M_0, M_star, lam, 30)):
            C_t = M_t @ se3.inverse(M_star)
            assert se3.rotation_angle(C_t[:3, :3]) == pytest.approx((1 - lam) ** t * first.theta, abs=1e-9)
            assert np.linalg.norm(C_t[:3, 3]) <= (1 - lam) ** t * bound0 + 1e-9


# --- saturation ---------------------------------------------------------------------------------

@given(st.lists(st.floats(-50, 50), min_size=6, max_size=6).map(np.array), st.floats(0.01, 3.0), st.floats(0.01, 3.0))
def test_saturation_never_exceeds_limits_and_keeps_direction(c_T, linear, angular):
    limits = laws.SpeedLimits(linear, angular)
    out = laws.saturate(c_T, limits)
    assert np.linalg.norm(out[:3]) <= linear * (1 + 1e-12)
    assert np.linalg.norm(out[3:]) <= angular * (1 + 1e-12)
    norm = np.linalg.norm(c_T)
    if norm > 0:
        assert np.linalg.norm(np.cross(out[:3], c_T[:3])) <= 1e-9 * norm and np.linalg.norm(np.cross(out[3:], c_T[3:])) <= 1e-9 * norm
        scale = np.linalg.norm(out) / norm
        np.testing.assert_allclose(out, scale * c_T, atol=1e-9)
        if np.linalg.norm(c_T[:3]) <= linear and np.linalg.norm(c_T[3:]) <= angular:
            np.testing.assert_array_equal(out, c_T)


def test_law_config_refuses_bad_values_with_reasons():
    for bad, reason in [
        (dict(law="ibvs"), "law must be one of"),
        (dict(gain=-1.0), "gain"),
        (dict(interaction="middle"), "interaction must"),
        (dict(screw_lambda=2.0), "]0, 2["),
        (dict(limits=laws.SpeedLimits(linear=-1.0)), "max_linear_speed"),
    ]:
        with pytest.raises(ValueError, match=reason.replace("[", r"\[").replace("]", r"\]")):
            laws.LawConfig(**bad).validate()
