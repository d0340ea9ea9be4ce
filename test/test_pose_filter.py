"""pbvs_ros.control.pose_filter against independent truths: filterpy's linear Kalman filter, finite
differences of the true rigid motion, a target moving with a known twist, the chi-square law."""
import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import binom, chi2

from pbvs_ros.control import laws, se3
from pbvs_ros.control.pose_filter import (
    FilterConfig,
    PoseFilter,
    held_twist,
    innovation,
    predicted_pose,
    prediction_jacobian,
)

NS = 1_000_000_000
C_M_O = se3.transform(se3.so3_exp([0.3, -0.2, 0.1]), [0.05, -0.02, 0.8])


def noisy(rng: np.random.Generator, c_M_o: np.ndarray, config: FilterConfig) -> np.ndarray:
    """c_M_o se3_exp(n), n ~ N(0, R): a measurement as the filter's model says it is made."""
    return c_M_o @ se3.se3_exp(rng.multivariate_normal(np.zeros(6), config.measurement_covariance()))


def test_without_rotation_the_filter_is_filterpys_linear_kalman_filter():
    # No rotation anywhere and the orientation known (1e-9 rad): the SE(3) filter's translation and
    # linear twist are then a linear constant-velocity filter, as filterpy writes it independently.
    # (With an uncertain orientation they are not: a body-frame velocity couples an orientation
    # error into the position, delta_v' = delta_v - (v dt) x delta_w.)
    rng = np.random.default_rng(7)
    config = FilterConfig(process_linear=0.7, process_angular=0.0, translation=0.003, rotation=1e-9,
                          initial_twist_std=(1.5, 1e-9))
    ekf = PoseFilter(config)
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.eye(3) * config.translation**2
    t_ns, position, velocity = 0, np.array([0.1, -0.05, 0.9]), np.array([0.04, -0.03, 0.02])
    for k in range(60):
        camera_v = rng.normal(size=3) * 0.05  # the camera translates too, a known input
        if k:
            dt_ns = int(rng.integers(20, 60)) * 1_000_000
            dt = dt_ns / NS
            t_ns += dt_ns
            position = position + (velocity - camera_v) * dt
            kf.F = np.block([[np.eye(3), np.eye(3) * dt], [np.zeros((3, 3)), np.eye(3)]])
            kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=config.process_linear**2, block_size=3, order_by_dim=False)
            kf.predict(u=camera_v, B=np.vstack([-np.eye(3) * dt, np.zeros((3, 3))]))
        z = se3.transform(np.eye(3), position + rng.normal(size=3) * config.translation)
        estimate = ekf.step(z, t_ns, np.concatenate([camera_v, np.zeros(3)]))
        if k == 0:
            kf.x = np.concatenate([z[:3, 3], np.zeros(3)])
            kf.P = np.diag([config.translation**2] * 3 + [1.5**2] * 3)
        else:
            kf.update(z[:3, 3])
        assert not estimate.gated
        np.testing.assert_allclose(estimate.c_M_o[:3, 3], kf.x[:3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(estimate.o_xi[:3], kf.x[3:], rtol=0, atol=1e-9)
        linear = [0, 1, 2, 6, 7, 8]
        np.testing.assert_allclose(ekf.P[np.ix_(linear, linear)], kf.P, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_prediction_jacobian_is_the_finite_difference_of_the_true_motion(seed):
    rng = np.random.default_rng(seed)
    c_M_o = se3.se3_exp(rng.normal(size=6))
    o_xi, c_T, dt = rng.normal(size=6), rng.normal(size=6), 0.04 + rng.random() * 0.5
    predicted = predicted_pose(c_M_o, o_xi, c_T, dt)

    def error_after(x: np.ndarray) -> np.ndarray:
        """delta' of the truth M se3_exp(delta), o_xi + dxi after the motion, at the prediction."""
        truth = predicted_pose(c_M_o @ se3.se3_exp(x[:6]), o_xi + x[6:], c_T, dt)
        return np.concatenate([se3.se3_log(se3.inverse(predicted) @ truth), x[6:]])

    h = 1e-6
    numeric = np.column_stack([(error_after(h * e) - error_after(-h * e)) / (2 * h) for e in np.eye(12)])
    np.testing.assert_allclose(prediction_jacobian(o_xi, dt), numeric, atol=1e-7)


def test_the_twist_converges_to_a_targets_constant_body_twist():
    true_xi = np.array([0.05, -0.02, 0.03, 0.2, -0.1, 0.3])  # translating and turning
    c_T = np.array([0.01, 0.0, -0.02, 0.0, 0.05, 0.0])  # the camera moves too
    filt = PoseFilter(FilterConfig())
    c_M_o, dt_ns = C_M_O, 40_000_000
    for k in range(150):
        estimate = filt.step(c_M_o, k * dt_ns, c_T)  # noise-free
        assert not estimate.gated
        c_M_o = predicted_pose(c_M_o, true_xi, c_T, dt_ns / NS)
    np.testing.assert_allclose(estimate.o_xi, true_xi, atol=1e-6)
    np.testing.assert_allclose(filt.target_velocity(), estimate.c_M_o[:3, :3] @ true_xi[:3], atol=1e-6)


@pytest.mark.parametrize("offset", [se3.transform(np.eye(3), [0.1, 0.0, 0.0]),  # 10 cm
                                    se3.transform(se3.so3_exp([0.0, np.deg2rad(60), 0.0]), np.zeros(3))])  # 60 deg
def test_an_outlier_is_gated_counted_and_the_estimate_is_the_prediction(offset):
    rng = np.random.default_rng(3)
    config = FilterConfig()
    filt = PoseFilter(config)
    true_xi = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    c_M_o, dt_ns = C_M_O, 40_000_000
    for k in range(40):
        assert not filt.step(noisy(rng, c_M_o, config), k * dt_ns, np.zeros(6)).gated
        c_M_o = predicted_pose(c_M_o, true_xi, np.zeros(6), dt_ns / NS)
    before = PoseFilter(config)
    before.__dict__.update({k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in filt.__dict__.items()})
    estimate = filt.step(c_M_o @ offset, 40 * dt_ns, np.zeros(6))
    assert estimate.gated and estimate.distance > config.gate and filt.outliers == 1
    before.predict(np.zeros(6), dt_ns / NS)
    np.testing.assert_allclose(estimate.c_M_o, before.c_M_o, atol=1e-15)  # no update: the prediction
    translation, rotation = se3.pose_error(estimate.c_M_o, c_M_o)
    assert translation < 0.005 and rotation < 0.02
    # the next good pose is accepted, and the rejections start again from zero
    c_M_o = predicted_pose(c_M_o, true_xi, np.zeros(6), dt_ns / NS)
    assert not filt.step(noisy(rng, c_M_o, config), 41 * dt_ns, np.zeros(6)).gated and filt.rejections == 0


def distances_of_a_consistent_target(config: FilterConfig, n: int, seed: int) -> tuple[np.ndarray, PoseFilter]:
    """The Mahalanobis distances of n poses (after 50 to settle) of a target whose twist does the
    model's white acceleration, measured with the model's noise R."""
    rng = np.random.default_rng(seed)
    filt = PoseFilter(config)
    dt = 0.04
    c_M_o, o_xi = C_M_O, np.array([0.03, 0.01, -0.02, 0.1, 0.0, -0.1])
    sigma = np.array([config.process_linear] * 3 + [config.process_angular] * 3)
    distances = []
    for k in range(50 + n):
        estimate = filt.step(noisy(rng, c_M_o, config), round(k * dt * NS), np.zeros(6))
        if k >= 50:
            distances.append(estimate.distance)
        a = rng.normal(size=6) * sigma  # piecewise-constant over the period, as the model says
        c_M_o = c_M_o @ se3.se3_exp(o_xi * dt + a * dt * dt / 2)
        o_xi = o_xi + a * dt
    return np.array(distances), filt


def test_poses_drawn_with_R_pass_the_gate_at_the_chi_square_rate():
    # The innovation of a pose that fits the model is N(0, S): d^2 is chi-square with 6 dof, and a
    # gate of g sigmas rejects it with probability chi2.sf(g^2, 6). Measured without gating (a
    # gate no pose reaches), so that no rejection changes the filter the next distances come from.
    n = 4000
    d, filt = distances_of_a_consistent_target(FilterConfig(process_linear=0.2, process_angular=0.5, gate=1e6), n, seed=11)
    assert filt.outliers == 0
    for gate in (2.0, 3.0, 4.0):
        low, high = binom.ppf([1e-4, 1 - 1e-4], n, chi2.sf(gate**2, 6))
        assert low <= np.sum(d > gate) <= high, (gate, np.sum(d > gate), n * chi2.sf(gate**2, 6))
    assert abs(np.mean(d**2) - 6.0) < 4 * np.sqrt(12.0 / n)  # chi-square's mean 6, variance 12
    # with the default gate (5 sigmas: 3.4e-4 of the poses) the filter, now gating, rejects as few
    config = FilterConfig(process_linear=0.2, process_angular=0.5)
    d, filt = distances_of_a_consistent_target(config, n, seed=12)
    assert filt.outliers == np.sum(d > config.gate) <= binom.ppf(1 - 1e-4, n, chi2.sf(config.gate**2, 6))


def test_max_rejections_then_the_filter_reinitialises_on_a_real_jump():
    config = FilterConfig(max_rejections=3)
    filt = PoseFilter(config)
    dt_ns = 40_000_000
    for k in range(10):
        filt.step(C_M_O, k * dt_ns, np.zeros(6))
    jumped = se3.transform(np.eye(3), [0.2, 0.0, 0.0]) @ C_M_O
    results = [filt.step(jumped, (10 + k) * dt_ns, np.zeros(6)) for k in range(5)]
    assert [r.gated for r in results] == [True, True, True, False, False]
    assert results[3].event.startswith("re-initialised") and filt.outliers == 3
    np.testing.assert_allclose(results[3].c_M_o, jumped)
    np.testing.assert_allclose(results[4].c_M_o, jumped, atol=1e-12)


def test_a_gap_reinitialises_and_an_older_pose_is_refused():
    filt = PoseFilter(FilterConfig(max_gap=0.2))
    assert filt.step(C_M_O, 0, np.zeros(6)).event == "initialised"
    assert filt.step(C_M_O, 100_000_000, np.zeros(6)).event is None
    with pytest.raises(ValueError, match="out of order"):
        filt.step(C_M_O, 50_000_000, np.zeros(6))
    moved = se3.transform(np.eye(3), [0.3, 0.0, 0.0]) @ C_M_O
    estimate = filt.step(moved, 400_000_000, np.zeros(6))
    assert estimate.event.startswith("re-initialised") and not estimate.gated
    np.testing.assert_allclose(estimate.c_M_o, moved)
    np.testing.assert_allclose(estimate.o_xi, 0.0)


def test_innovation_is_the_log_of_the_relative_pose():
    rng = np.random.default_rng(5)
    M, d = se3.se3_exp(rng.normal(size=6)), rng.normal(size=6) * 0.3
    np.testing.assert_allclose(innovation(M, M @ se3.se3_exp(d)), d, atol=1e-12)


@pytest.mark.parametrize("field,value", [("process_linear", -1.0), ("translation", 0.0), ("gate", np.nan),
                                         ("max_rejections", -1), ("rotation", np.inf)])
def test_bad_config_is_refused_with_the_parameter_name(field, value):
    with pytest.raises(ValueError, match="pose_filter"):
        FilterConfig(**{field: value}).validate()


# --- the feed-forward term the filter's twist feeds (pbvs_ros.control.laws.feedforward_twist) ------


@pytest.mark.parametrize("seed", range(5))
def test_feedforward_twist_keeps_the_pose_still_and_is_the_tracking_term(seed):
    rng = np.random.default_rng(seed)
    c_M_o = se3.transform(se3.so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.2 + [0, 0, 1])
    o_xi = rng.normal(size=6) * 0.1
    c_T_ff = laws.feedforward_twist(c_M_o, o_xi)
    h = 1e-6
    drift = se3.se3_log(se3.inverse(c_M_o) @ predicted_pose(c_M_o, o_xi, c_T_ff, h))
    assert np.linalg.norm(drift) < 1e-10  # O(h^2): the pose's rate is zero
    # -L^-1 dS/dt, with the exact L and the signal's rate from the target's motion alone
    S = se3.signal_from_pose(c_M_o)
    dS = (se3.signal_from_pose(c_M_o @ se3.se3_exp(o_xi * h)) - se3.signal_from_pose(c_M_o @ se3.se3_exp(-o_xi * h))) / (2 * h)
    np.testing.assert_allclose(-laws.interaction_inverse_exact(S) @ dS, c_T_ff, atol=1e-8)


def tracking_error(law: str, use_filter: bool, steps: int = 250) -> float:
    """The position error |X - X*| [m] at the end of a kinematic loop (dt 0.04 s) on a target
    moving at 0.05 m/s in the world, the law on the raw pose or on the filter's with feedforward."""
    dt, dt_ns, speed = 0.04, 40_000_000, np.array([0.05, 0.0, 0.0])
    config = laws.LawConfig(law=law)
    cd_M_o = se3.transform(se3.so3_exp([np.deg2rad(15), 0.0, 0.0]), [0.0, 0.0, 0.75])
    w_M_c, w_M_o0 = np.eye(4), cd_M_o.copy()
    filt, c_T = PoseFilter(FilterConfig()), np.zeros(6)
    for k in range(steps):
        w_M_o = se3.transform(w_M_o0[:3, :3], w_M_o0[:3, 3] + speed * k * dt)
        c_M_o = se3.inverse(w_M_c) @ w_M_o
        if use_filter:
            estimate = filt.step(c_M_o, k * dt_ns, c_T)
            c_T = laws.camera_twist(estimate.c_M_o, cd_M_o, config, dt, c_T_ff=laws.feedforward_twist(estimate.c_M_o, estimate.o_xi))
        else:
            c_T = laws.camera_twist(c_M_o, cd_M_o, config, dt)
        w_M_c = w_M_c @ se3.se3_exp(c_T * dt)
    return float(np.linalg.norm(c_M_o[:3, 3] - cd_M_o[:3, 3]))


def test_feedforward_on_the_filtered_twist_removes_the_tracking_lag():
    # a proportional law lags a target moving at v by v / lambda (task function, lambda 1.5 1/s);
    # the screw law's lambda is per sample: v dt / lambda
    lag = tracking_error("task_function", use_filter=False)
    assert lag == pytest.approx(0.05 / 1.5, rel=0.02)
    assert tracking_error("screw", use_filter=False) == pytest.approx(0.05 * 0.04 / 0.5, rel=0.02)
    assert tracking_error("task_function", use_filter=True) < 1e-6
    assert tracking_error("screw", use_filter=True) < 1e-6


def test_held_twist_moves_the_camera_as_the_commands_did_over_the_interval():
    # brute force: the camera integrated in 1 ms steps with whichever command is in force then
    rng = np.random.default_rng(3)
    ms = 1_000_000
    commands = [(0, rng.normal(size=6) * 0.3), (30 * ms, np.zeros(6)), (70 * ms, rng.normal(size=6) * 0.3), (95 * ms, rng.normal(size=6))]
    t0, t1 = 20 * ms, 90 * ms
    c0_M_c1 = np.eye(4)
    for t in range(t0 + ms, t1 + 1, ms):
        c_T = [T for start, T in commands if start < t][-1]
        c0_M_c1 = c0_M_c1 @ se3.se3_exp(c_T * 1e-3)
    c_T = held_twist(commands, t0, t1)
    np.testing.assert_allclose(se3.se3_exp(c_T * (t1 - t0) / NS), c0_M_c1, atol=1e-12)
    # nothing before the first command, nothing over an empty interval
    np.testing.assert_array_equal(held_twist(commands[2:], t0, 50 * ms), np.zeros(6))
    np.testing.assert_array_equal(held_twist(commands, t1, t1), np.zeros(6))
    # one command over the whole interval: that twist itself
    np.testing.assert_allclose(held_twist(commands[:1], 0, 25 * ms), commands[0][1], atol=1e-12)


def test_poses_beyond_the_gate_for_longer_than_max_gap_reinitialise_whatever_max_rejections():
    # the law runs on the prediction of a gated pose: never on one extrapolated beyond max_gap (the
    # controller's pose_timeout, after which it would stop without a pose) from the last pose fused
    config = FilterConfig(max_rejections=1000, max_gap=0.2, process_linear=0.0, process_angular=0.0)
    filt = PoseFilter(config)
    dt_ns = 40_000_000
    for k in range(10):
        filt.step(C_M_O, k * dt_ns, np.zeros(6))
    jumped = se3.transform(np.eye(3), [0.2, 0.0, 0.0]) @ C_M_O
    results = [filt.step(jumped, (10 + k) * dt_ns, np.zeros(6)) for k in range(30)]
    # fused last at 0.36 s: the poses at 0.40 .. 0.56 s are within 0.2 s of it, the one at 0.60 s is not
    assert [r.gated for r in results] == [True] * 5 + [False] * 25
    assert "0.240 s" in results[5].event and filt.outliers == 5
    np.testing.assert_allclose(results[5].c_M_o, jumped)
    np.testing.assert_allclose(results[-1].c_M_o, jumped, atol=1e-12)
