"""The kinematic closed-loop simulator: true rigid motion, eq. (23), the paper's runs, noise."""
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_ros import cli, exit_status, scenario

from pbvs_ros.control import laws, se3
from pbvs_ros.control.closed_loop import move_camera, noisy_signal, run_loop, translation_closed_form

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
