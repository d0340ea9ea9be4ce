"""kinematics.py against independent truths: PyBullet's own FK, finite differences, se3_exp."""
import numpy as np
import pybullet
import pytest

from pbvs_ros.control import se3
from pbvs_ros.robot.kinematics import RobotModel, condition_number, damped_least_squares, inverse_kinematics, position_limit_scale, scale_to_limits, singularity_scale
from pbvs_ros.robot.urdf import ROBOTS, robot_spec

ROBOT_NAMES = sorted(ROBOTS)


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def model(request) -> RobotModel:
    return RobotModel(request.param)


def random_q(model: RobotModel, rng: np.random.Generator, spread: float = 0.3) -> np.ndarray:
    return model.clamp_positions(model.home + rng.uniform(-spread, spread, model.dof))


def pybullet_link_pose(model: RobotModel, q: np.ndarray, link: str) -> np.ndarray:
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(model.spec.urdf_path(), useFixedBase=True, physicsClientId=client)
        infos = [pybullet.getJointInfo(body, j, physicsClientId=client) for j in range(pybullet.getNumJoints(body, physicsClientId=client))]
        joints = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        for name, value in zip(model.joint_names, q):
            pybullet.resetJointState(body, joints[name], float(value), physicsClientId=client)
        state = pybullet.getLinkState(body, links[link], computeForwardKinematics=1, physicsClientId=client)
        return se3.transform(se3.quaternion_to_matrix(state[5]), state[4])
    finally:
        pybullet.disconnect(client)


def test_forward_kinematics_matches_pybullet_flange_pose(model):
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = random_q(model, rng)
        # PyBullet's link states are single precision
        assert np.abs(model.flange_pose(q) - pybullet_link_pose(model, q, model.spec.flange_link)).max() < 1e-6


def test_cartesian6_default_hand_eye_is_the_urdf_camera_link():
    model = RobotModel("cartesian6")
    q = np.array([0.2, -0.3, 0.8, 0.4, -0.5, 0.6])
    assert np.abs(model.forward(q) - pybullet_link_pose(model, q, "camera_optical_frame")).max() < 1e-6


def test_cartesian6_camera_looks_along_world_x_at_home():
    w_M_c = RobotModel("cartesian6").forward(ROBOTS["cartesian6"].home)
    assert np.allclose(w_M_c[:3, 2], [1.0, 0.0, 0.0])  # optical z forward
    assert np.allclose(w_M_c[:3, 1], [0.0, 0.0, -1.0])  # optical y down


def test_cartesian6_limits_allow_the_paper_speeds():
    model = RobotModel("cartesian6")
    assert np.all(model.velocity_limits[:3] >= 1.0)
    assert np.all(model.velocity_limits[3:] >= 1.99)
    assert model.joint_names == ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]


def test_jacobian_matches_finite_differences_of_forward_kinematics(model):
    rng = np.random.default_rng(2)
    q = random_q(model, rng)
    J = model.jacobian(q)
    h = 1e-6
    numeric = np.zeros_like(J)
    for i in range(model.dof):
        dq = np.zeros(model.dof)
        dq[i] = h
        numeric[:, i] = se3.se3_log(se3.inverse(model.forward(q - dq)) @ model.forward(q + dq)) / (2 * h)
    assert np.abs(J - numeric).max() < 1e-7


def test_twist_through_jacobian_moves_camera_by_se3_exp_to_first_order(model):
    rng = np.random.default_rng(3)
    q = random_q(model, rng)
    c_T = np.array([0.1, -0.2, 0.15, 0.3, -0.1, 0.2])
    dt = 1e-4
    moved = model.forward(q + dt * model.joint_velocities(q, c_T))
    expected = model.forward(q) @ se3.se3_exp(c_T * dt)
    translation, rotation = se3.pose_error(moved, expected)
    assert translation < 1e-8 and rotation < 1e-8


def test_damped_least_squares_is_exact_away_from_singularities():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    xi = rng.normal(size=6)
    assert np.allclose(J @ damped_least_squares(J, xi), xi, atol=1e-12)


def test_damped_least_squares_stays_bounded_at_a_singularity():
    J = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    qdot = damped_least_squares(J, np.ones(6))
    assert np.all(np.isfinite(qdot)) and np.allclose(qdot, [1, 1, 1, 1, 1, 0], atol=1e-3)
    J[5, 5] = 1e-6  # nearly singular: damping keeps the velocity small instead of 1e6
    assert abs(damped_least_squares(J, np.ones(6))[5]) < 1e-2


def test_scale_to_limits_keeps_direction_and_respects_every_limit():
    limits = np.array([1.0, 2.0, 0.5])
    qdot = np.array([3.0, -1.0, 0.2])
    scaled = scale_to_limits(qdot, limits)
    assert np.all(np.abs(scaled) <= limits + 1e-15)
    assert np.allclose(np.cross(scaled, qdot), 0.0)
    assert np.array_equal(scale_to_limits(0.1 * limits, limits), 0.1 * limits)


def test_inverse_kinematics_reaches_pose_within_1e_minus_9(model):
    rng = np.random.default_rng(5)
    goal = model.forward(random_q(model, rng, spread=0.4))
    q = inverse_kinematics(model, goal, model.home, tolerance=1e-12)
    translation, rotation = se3.pose_error(model.forward(q), goal)
    assert translation < 1e-9 and rotation < 1e-9
    assert np.all(q >= model.lower) and np.all(q <= model.upper)


def test_inverse_kinematics_refuses_an_unreachable_pose():
    model = RobotModel("cartesian6")
    looking_up = se3.transform(np.eye(3), [0.0, 0.0, 1.0])  # optical z = world z: pitch beyond +-1.4 rad
    with pytest.raises(ValueError, match="not reachable"):
        inverse_kinematics(model, looking_up)


def test_unknown_robot_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="cartesian6"):
        robot_spec("puma560")


def test_wrong_length_joint_vector_is_refused():
    with pytest.raises(ValueError, match="6 joints"):
        RobotModel("cartesian6").forward(np.zeros(5))


def test_hand_eye_transform_is_applied_on_the_flange_side():
    f_M_c = se3.transform(se3.so3_exp([0.1, -0.2, 0.3]), [0.01, 0.02, 0.03])
    model = RobotModel("cartesian6", f_M_c)
    q = model.home
    assert np.allclose(model.forward(q), model.flange_pose(q) @ f_M_c, atol=1e-15)
    # the truth: PyBullet's flange link (single precision) carrying the camera at f_M_c
    for q in (model.home, np.array([0.2, -0.3, 0.8, 0.4, -0.5, 0.6])):
        truth = pybullet_link_pose(model, q, model.spec.flange_link) @ f_M_c
        assert np.abs(model.forward(q) - truth).max() < 1e-6


def jacobian_of_condition(kappa: float, seed: int = 0, columns: int = 6) -> np.ndarray:
    """A (6, columns) Jacobian with singular values from 1 down to 1/kappa: condition number kappa."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(columns, columns)))
    sigma = np.geomspace(1.0, 1.0 / kappa, 6)
    return U @ np.diag(sigma) @ V[:6]


@pytest.mark.parametrize("kappa,columns", [(1.0, 6), (17.0, 6), (250.0, 7), (1e6, 7)])
def test_condition_number_of_a_constructed_jacobian(kappa, columns):
    assert condition_number(jacobian_of_condition(kappa, columns=columns)) == pytest.approx(kappa, rel=1e-9)


def test_condition_number_of_a_rank_deficient_jacobian_is_infinite():
    J = jacobian_of_condition(10.0)
    J[:, 5] = J[:, 4]
    J[:, 3] = J[:, 4]
    assert condition_number(np.vstack([J[:5], J[4:5]])) == np.inf


@pytest.mark.parametrize("condition,scale", [(1.0, 1.0), (17.0, 1.0), (20.0, 10 / 13), (23.5, 0.5), (30.0, 0.0), (1e9, 0.0), (np.inf, 0.0)])
def test_singularity_scale_is_full_then_linear_to_zero_at_the_hard_stop(condition, scale):
    assert singularity_scale(condition, 17.0, 30.0) == pytest.approx(scale, abs=1e-15)


def test_position_limit_scale_stops_a_joint_exactly_at_its_limit_and_keeps_direction():
    lower, upper = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    q = np.array([0.9, 0.0, -0.5])
    qdot = np.array([5.0, -2.0, 1.0])
    s = position_limit_scale(q, qdot, lower, upper, 0.04)
    assert s == pytest.approx(0.1 / (5.0 * 0.04), rel=1e-12)  # joint 0 reaches 1.0 within one period
    np.testing.assert_allclose((q + s * qdot * 0.04)[0], 1.0, atol=1e-15)
    assert position_limit_scale(q, 0.1 * qdot, lower, upper, 0.04) == 1.0  # no limit within a period
    # at the limit and moving outwards: nothing moves; moving inwards: full speed
    assert position_limit_scale(np.array([1.0, 0.0, 0.0]), qdot, lower, upper, 0.04) == 0.0
    assert position_limit_scale(np.array([1.0, 0.0, 0.0]), -qdot, lower, upper, 0.04) == pytest.approx(1.0)
    assert position_limit_scale(np.array([1.2, 0.0, 0.0]), qdot, lower, upper, 0.04) == 0.0  # beyond counts as at


def test_servo_joint_velocities_hold_a_joint_at_its_position_limit(model):
    q = model.home.copy()
    finite = np.flatnonzero(np.isfinite(model.upper))[0]
    q[finite] = model.upper[finite]
    J = model.jacobian(q)
    c_T = J[:, finite] * 0.1  # the twist that moves only that joint outwards
    qdot, singularity, limits = model.servo_joint_velocities(q, c_T, 0.04)
    assert limits == 0.0 and np.all(qdot == 0.0)
    qdot, _, limits = model.servo_joint_velocities(q, -c_T, 0.04)  # inwards: as resolved
    assert limits == 1.0
    np.testing.assert_allclose(J @ qdot, -c_T, atol=1e-9)


def test_servo_joint_velocities_slow_towards_a_singularity_not_away_from_it():
    model = RobotModel("cartesian6")
    q = model.home.copy()
    # joint_5 (about y) towards pi/2 aligns the wrist axes 4 and 6; its limit (1.4 rad) keeps the
    # condition number below MoveIt Servo's thresholds, so this takes lower ones around it
    q[4] = 1.3
    kappa = condition_number(model.jacobian(q))
    lower, hard_stop = 5.0, 20.0
    assert lower < kappa < hard_stop
    towards = np.zeros(6)
    towards[4] = 0.1
    c_T = model.jacobian(q) @ towards
    qdot, singularity, limits = model.servo_joint_velocities(q, c_T, 0.04, lower, hard_stop)
    expected = (hard_stop - kappa) / (hard_stop - lower)
    assert singularity == pytest.approx(expected, rel=1e-12) and limits == 1.0
    np.testing.assert_allclose(qdot, expected * model.joint_velocities(q, c_T), atol=1e-12)
    qdot, singularity, _ = model.servo_joint_velocities(q, -c_T, 0.04, lower, hard_stop)
    assert singularity == 1.0
    np.testing.assert_allclose(qdot, -model.joint_velocities(q, c_T), atol=1e-12)


def test_servo_joint_velocities_are_unscaled_at_both_robots_homes(model):
    c_T = np.array([0.1, -0.05, 0.2, 0.05, 0.1, -0.1])
    qdot, singularity, limits = model.servo_joint_velocities(model.home, c_T, 0.04)
    assert singularity == 1.0 and limits == 1.0
    np.testing.assert_array_equal(qdot, model.joint_velocities(model.home, c_T))
