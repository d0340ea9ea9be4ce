"""The kinematic closed-loop simulator: true rigid motion, eq. (23), the paper's runs, noise."""
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm, logm

from pbvs_ros import cli, exit_status, scenario

from pbvs_ros.control import laws, se3
from pbvs_ros.control.closed_loop import move_camera, noisy_signal, run_loop, translation_closed_form
from pbvs_ros.control.delay import delayed_error, stability_bound
from pbvs_ros.control.rate_limit import AccelerationLimits

unit = st.floats(-2.0, 2.0, allow_nan=False)
vectors = st.tuples(unit, unit, unit).map(np.array)


@given(vectors, vectors, vectors, st.floats(0.0, 2.0))
def test_closed_form_eq_23_agrees_with_se3_exponential(X0, V, Omega, t):
    c_M_o = se3.transform(np.eye(3), X0)
    moved = move_camera(c_M_o, np.concatenate([V, Omega]), t)
    np.testing.assert_allclose(translation_closed_form(X0, np.concatenate([V, Omega]), t), moved[:3, 3], atol=1e-12)


def test_papers_linear_theta_update_is_wrong_unless_omega_parallel_to_theta():
    # eq. (21), first line: theta(t) = theta(0) + Omega t (our sign: - Omega t)
    theta0 = np.array([0.6, 0.0, 0.0])
    c_M_o = se3.pose_from_signal(np.concatenate([[0, 0, 1.0], theta0]))
    for Omega, exact in ([np.array([0.3, 0.0, 0.0]), True], [np.array([0.0, 0.3, 0.0]), False]):
        truth = se3.signal_from_pose(move_camera(c_M_o, np.concatenate([np.zeros(3), Omega]), 1.0))[3:]
        gap = np.linalg.norm(truth - (theta0 - Omega))
        assert (gap < 1e-12) if exact else (gap > 1e-2)


def test_paper_simulation_eq_25_converges():
    case = scenario.load("paper-sim")
    result = run_loop(case.c_M_o, case.cd_M_o, laws.LawConfig(), case.dt, case.max_iterations)
    assert result.converged
    assert result.summary()["max_linear_speed"] <= laws.DEFAULT_MAX_LINEAR_SPEED + 1e-12


@pytest.mark.parametrize("law", laws.LAWS)
def test_paper_simulation_with_30_percent_noise_stays_in_the_noise_bound(law):
    """The loop is a first-order filter of unit DC gain (eq. 4), so once the transient is gone the
    error is bounded by the noise: |n_X| <= sigma |X| <= sigma (|X*| + |e_X|), hence
    |e_X| <= sigma |X*| / (1 - sigma), and likewise for theta. Asserted over the last 100 of 400
    periods, 20 seeds; noise-free the same run converges to 1e-4."""
    case = scenario.load("paper-sim")
    sigma = 0.3
    X_star, theta_star = case.desired_signal[:3], case.desired_signal[3:]
    for seed in range(20):
        result = run_loop(case.c_M_o, case.cd_M_o, laws.LawConfig(law=law), case.dt, 400, noise=sigma, seed=seed, stop_at_convergence=False)
        tail = result.signals[-100:] - case.desired_signal
        assert np.linalg.norm(tail[:, :3], axis=1).max() <= sigma * np.linalg.norm(X_star) / (1 - sigma)
        assert np.linalg.norm(tail[:, 3:], axis=1).max() <= sigma * np.linalg.norm(theta_star) / (1 - sigma)
        assert np.abs(result.twists).max() <= 2.0


def test_noise_is_seeded_and_proportional():
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    S = np.array([1.0, -2.0, 0.5, 0.0, 0.1, -0.2])
    a, b = noisy_signal(S, 0.3, rng_a), noisy_signal(S, 0.3, rng_b)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(a - S) <= 0.3 * np.abs(S))
    assert a[3] == 0.0


@pytest.mark.parametrize("law", laws.LAWS)
def test_cli_every_paper_experiment_converges_within_200_iterations(law, capsys):
    for theta_x in scenario.load("paper-exp").theta_x_deg:
        assert cli.main(["kinematic", "--law", law, "--theta-x", str(theta_x), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["converged"] and out["iterations"] <= 200
        assert out["final_translation_error_m"] <= 1e-4 and out["final_rotation_error_rad"] <= 1e-4
        assert out["max_linear_speed"] <= 1.0 + 1e-9 and out["max_angular_speed"] <= 1.99 + 1e-9
        assert out["law"] == law and out["scenario"] == "paper-exp"


def test_cli_refuses_screw_lambda_outside_0_2(capsys):
    assert cli.main(["kinematic", "--law", "screw", "--gain", "2.0"]) == exit_status.USAGE
    assert "]0, 2[" in capsys.readouterr().err


# --- a delay between a pose and its motion (pbvs_ros.control.delay) ---------------------------

UNSATURATED = laws.SpeedLimits(1e6, 1e6)


def test_a_delayed_twist_is_the_one_computed_d_iterations_before_and_none_moves_before():
    case = scenario.load("paper-exp")
    config = laws.LawConfig(law="screw")
    result = run_loop(case.c_M_o, case.cd_M_o, config, case.dt, 30, delay_frames=2, stop_at_convergence=False)
    assert np.all(result.twists[:2] == 0.0)
    for k in range(28):
        np.testing.assert_array_equal(result.twists[k + 2], laws.camera_twist(result.poses[k], case.cd_M_o, config, case.dt))


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("side", [0.9, 1.1])
def test_screw_law_with_delay_stays_on_one_screw_whose_power_follows_the_scalar_recursion(d, side):
    """Unsaturated, E_k = M_k M_*^-1 is exactly E_0^(a_k) with a_{k+1} = a_k - lambda a_{k-d}: each
    command is a power of the same screw, so they commute. The truth: SciPy's expm and logm."""
    case = scenario.load("paper-exp")
    lam = side * stability_bound(d)
    log_E0 = logm(case.c_M_o @ np.linalg.inv(case.cd_M_o)).real
    theta0 = np.linalg.norm([log_E0[2, 1], log_E0[0, 2], log_E0[1, 0]])
    a = delayed_error(lam, d, 400)
    # while the angles of E_k and of its command, a_k theta_0 and lambda a_k theta_0, stay below pi (log's branch)
    n = int(np.argmax(np.abs(a) * max(lam, 1.0) * theta0 > 2.5)) or 400
    result = run_loop(case.c_M_o, case.cd_M_o, laws.LawConfig(law="screw", screw_lambda=lam, limits=UNSATURATED),
                      case.dt, n, delay_frames=d, stop_at_convergence=False)
    for k, c_M_o in enumerate(result.poses):
        np.testing.assert_allclose(c_M_o, expm(a[k] * log_E0) @ case.cd_M_o, atol=1e-9)
    if side < 1:
        assert result.converged and np.abs(a[-1]) < 1e-4
    else:
        assert not result.converged and np.abs(a[:n]).max() > 2.0  # beyond the start, and growing


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("side", [0.9, 1.1])
def test_task_function_with_delay_follows_the_scalar_recursion_of_gain_times_dt(d, side):
    """A translation to the goal's orientation: e_theta = 0, so the paper's L at S* gives V = gain e_X
    and Omega = 0, and e_X,k+1 = e_X,k - gain dt e_X,k-d exactly."""
    case = scenario.load("paper-exp")
    lam = side * stability_bound(d)
    c_M_o = se3.transform(case.cd_M_o[:3, :3], case.cd_M_o[:3, 3] + [0.2, -0.1, 0.3])
    config = laws.LawConfig(gain=lam / case.dt, limits=UNSATURATED)
    result = run_loop(c_M_o, case.cd_M_o, config, case.dt, 200, delay_frames=d, stop_at_convergence=False)
    a = delayed_error(lam, d, 200)
    np.testing.assert_allclose(result.errors[:, :3], np.outer(a, [0.2, -0.1, 0.3]), rtol=1e-9, atol=1e-12)
    decay = np.linalg.norm(result.errors[-1, :3]) / np.linalg.norm(result.errors[0, :3])
    assert decay < 1e-2 if side < 1 else decay > 1e2


@pytest.mark.parametrize("law", laws.LAWS)
def test_paper_experiment_with_one_frame_of_delay_converges_below_the_bound_and_not_above_it(law):
    """With the paper's speed limits the loop is nonlinear while saturated (the screw law keeps its
    screw, with a smaller lambda); lambda = 0.9 still converges within the paper's 200 iterations for
    every theta_x. lambda = 1.1 does not converge in 1000: the linear loop grows until the speed
    limit caps it, a limit cycle of about max_linear_speed * dt = 4 cm; it passes through the goal
    (within tolerance at one iteration) without staying there, which the delayed convergence test
    (this iteration and the d before it) does not count as converged."""
    base = scenario.load("paper-exp")
    for theta_x in base.theta_x_deg:
        case = base.with_theta_x(theta_x)

        def run(lam: float, iterations: int):
            config = laws.LawConfig(law=law, screw_lambda=lam, gain=lam / case.dt)
            return run_loop(case.c_M_o, case.cd_M_o, config, case.dt, iterations, delay_frames=1)

        assert run(0.9, case.max_iterations).converged, theta_x
        unstable = run(1.1, 1000)
        assert not unstable.converged and unstable.iterations == 1000, theta_x
        tail = np.linalg.norm(unstable.errors[-200:, :3], axis=1)
        assert 0.01 < tail.max() <= 1.5 * laws.DEFAULT_MAX_LINEAR_SPEED * case.dt, theta_x


@pytest.mark.parametrize("law", laws.LAWS)
def test_paper_experiment_converges_with_acceleration_limits_that_hold_between_true_poses(law):
    """2 m/s^2 and 5 rad/s^2: the first command is 0.08 m/s instead of 1 m/s. The twist of each
    period is measured from the true poses, T = -log(c_M_o,k+1 c_M_o,k^-1) / dt."""
    base = scenario.load("paper-exp")
    limits = AccelerationLimits(2.0, 5.0)
    for theta_x in base.theta_x_deg:
        case = base.with_theta_x(theta_x)
        result = run_loop(case.c_M_o, case.cd_M_o, laws.LawConfig(law=law), case.dt, case.max_iterations,
                          acceleration_limits=limits)
        assert result.converged, theta_x
        moved = np.array([-se3.se3_log(b @ se3.inverse(a)) / case.dt for a, b in zip(result.poses, result.poses[1:])])
        np.testing.assert_allclose(moved, result.twists, atol=1e-9)
        changes = np.diff(np.vstack([np.zeros(6), moved]), axis=0)
        assert np.linalg.norm(changes[:, :3], axis=1).max() <= 2.0 * case.dt + 1e-9
        assert np.linalg.norm(changes[:, 3:], axis=1).max() <= 5.0 * case.dt + 1e-9
        assert np.linalg.norm(moved[0, :3]) == pytest.approx(2.0 * case.dt) or np.linalg.norm(moved[0, 3:]) == pytest.approx(5.0 * case.dt)
