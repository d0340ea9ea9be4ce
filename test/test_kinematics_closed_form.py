"""The closed form of a held twist (kinematics.CartesianWrist, SimulatedRobot.hold_twist) against
independent truths: scipy's matrix exponential of the twist, the SVD of the camera Jacobian, dense
sampling of the motion, and the Runge-Kutta substeps it replaces (and falls back to at limits)."""
import dataclasses

import numpy as np
import pybullet
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from pbvs_ros import scenario
from pbvs_ros.control import se3
from pbvs_ros.robot.kinematics import DLS_THRESHOLD, RobotModel, held_twist_path, rotating_component_bounds
from pbvs_ros.sim.robot import Command, SimulatedRobot
from pbvs_ros.sim.world import World, WorldConfig

PAPER = scenario.load("paper-exp")
PERIOD, SUBSTEPS = 0.04, 10
H = PERIOD / SUBSTEPS
# hand-eye mounts: the default one, and one far off the wrist centre and turned
MOUNTS = [None, se3.transform(se3.so3_exp([0.3, -0.5, 0.2]), [0.1, -0.3, 0.2])]


def twist_matrix(c_T: np.ndarray) -> np.ndarray:
    """The (4, 4) se(3) matrix [[w^, v], [0, 0]] of a twist (v, w), for scipy's expm."""
    xi = np.zeros((4, 4))
    xi[:3, :3] = se3.skew(c_T[3:])
    xi[:3, 3] = c_T[:3]
    return xi


def random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """Joint positions well inside the limits (pitch within +-1)."""
    return model.home + rng.uniform([-0.5, -0.5, -0.5, -2.5, -1.0, -2.5], [0.5, 0.5, 0.5, 2.5, 1.0, 2.5])


def random_twist(rng: np.random.Generator) -> np.ndarray:
    """Up to the paper's speed limits, 1 m/s and 1.99 rad/s, in a random direction."""
    direction = rng.standard_normal(6)
    return np.concatenate([direction[:3] / np.linalg.norm(direction[:3]) * rng.uniform(0.0, 1.0),
                           direction[3:] / np.linalg.norm(direction[3:]) * rng.uniform(0.0, 1.99)])


@pytest.fixture
def robots():
    """Two kinematic cartesian6 robots in a PyBullet client: one steps in closed form, one substep by substep."""
    client = pybullet.connect(pybullet.DIRECT)
    model = RobotModel("cartesian6")
    exact, integrated = SimulatedRobot(model, model.home, client), SimulatedRobot(model, model.home, client)
    integrated.closed_form = False
    yield exact, integrated
    pybullet.disconnect(client)


def integrate(robot: SimulatedRobot, c_T: np.ndarray, substeps: int = SUBSTEPS) -> None:
    for _ in range(substeps):
        robot.step(Command("twist", c_T, 0.0), H)


@pytest.mark.parametrize("f_M_c", MOUNTS, ids=["default_mount", "offset_mount"])
def test_closed_form_inverse_kinematics_recovers_the_joint_positions(f_M_c):
    model = RobotModel("cartesian6", f_M_c)
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = random_q(model, rng)
        assert np.abs(model.wrist.inverse(model.forward(q), q + rng.uniform(-1.0, 1.0, 6)) - q).max() < 1e-12


def test_only_the_cartesian_robot_has_a_closed_form():
    assert RobotModel("cartesian6").wrist is not None and RobotModel("panda").wrist is None
    panda = RobotModel("panda")
    assert held_twist_path(panda, panda.home, np.full(6, 0.01), [PERIOD]) is None


@pytest.mark.parametrize("f_M_c", MOUNTS, ids=["default_mount", "offset_mount"])
def test_jacobian_smallest_singular_value_is_at_least_the_wrist_bound(f_M_c):
    model = RobotModel("cartesian6", f_M_c)
    rng = np.random.default_rng(5)
    for _ in range(300):
        q = rng.uniform(model.lower, model.upper)
        sigma_min = np.linalg.svd(model.jacobian(q), compute_uv=False)[-1]
        assert sigma_min >= model.wrist.shear_sigma_min * np.sqrt(1.0 - np.sin(abs(q[4]))) * (1.0 - 1e-12)


def test_rotating_component_bounds_are_the_maximum_over_the_motion():
    rng = np.random.default_rng(6)
    for _ in range(100):
        w_R_c0, w, u = se3.so3_exp(rng.standard_normal(3)), rng.standard_normal(3) * 3.0, rng.standard_normal(3)
        duration = rng.uniform(0.01, 2.0)
        turns = Rotation.from_rotvec(np.outer(np.linspace(0.0, duration, 20001), w))
        sampled = np.abs(turns.apply(u) @ w_R_c0.T)
        bounds = rotating_component_bounds(w_R_c0, w, u, duration)
        assert np.all(bounds >= sampled.max(axis=0) - 1e-12) and np.allclose(bounds, sampled.max(axis=0), atol=1e-5)


@pytest.mark.parametrize("f_M_c", MOUNTS, ids=["default_mount", "offset_mount"])
def test_held_twist_path_is_the_se3_exponential_of_scipy(f_M_c):
    model = RobotModel("cartesian6", f_M_c)
    rng = np.random.default_rng(7)
    found = 0
    for _ in range(40):
        q0, c_T = random_q(model, rng), random_twist(rng)
        path = held_twist_path(model, q0, c_T, [0.5 * PERIOD, PERIOD])
        if path is None:
            continue
        found += 1
        for q, t in zip(path, [0.5 * PERIOD, PERIOD]):
            translation, rotation = se3.pose_error(model.forward(q), model.forward(q0) @ expm(twist_matrix(c_T) * t))
            assert translation < 1e-12 and rotation < 1e-12
    assert found >= 20  # most of these motions are far from every limit


def test_closed_form_frame_equals_the_runge_kutta_substeps(robots):
    exact, integrated = robots
    rng = np.random.default_rng(8)
    for _ in range(30):
        q0, c_T = random_q(exact.model, rng), random_twist(rng)
        exact.q, integrated.q = q0.copy(), q0.copy()
        if not exact.hold_twist(c_T, SUBSTEPS, H):
            continue
        integrate(integrated, c_T)
        # RK4's own error over a frame at these speeds, and the velocity of the last substep
        assert np.abs(exact.q - integrated.q).max() < 1e-11
        assert np.abs(exact.qdot - integrated.qdot).max() < 1e-9


@pytest.mark.parametrize("why,q_change,c_T", [
    ("a joint velocity limit", np.zeros(6), [0.0, 0.0, 5.0, 0.0, 0.0, 0.0]),  # joint_1 would need 5 m/s > 1.5
    ("a prismatic position limit", [0.0, 0.0, -0.99, 0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]),  # z down to 0
    ("a revolute position limit", [0.0, 0.0, 0.0, 3.13, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, -1.0, 0.0]),  # yaw past 3.1416
    # pitch up at 2.4 rad/s (camera x is tool -y, so about camera -x) from 1.39: past the limit 1.4
    ("the pitch limit", [0.0, 0.0, 0.0, 0.0, 1.39, 0.0], [0.0, 0.0, 0.0, -2.4, 0.0, 0.0]),
])
def test_the_substeps_integrate_where_the_motion_meets_a_limit(robots, why, q_change, c_T):
    exact, _ = robots
    q0 = exact.model.home + np.asarray(q_change, float)
    exact.q = q0.copy()
    assert not exact.hold_twist(np.asarray(c_T, float), SUBSTEPS, H), why
    assert np.array_equal(exact.q, q0)  # nothing done: the caller steps the substeps


def test_the_substeps_integrate_where_damped_least_squares_acts():
    # a camera 60 m off the wrist centre: the Jacobian's smallest singular value is below
    # DLS_THRESHOLD everywhere (cartesian6's own mount never gets there within its limits)
    model = RobotModel("cartesian6", se3.transform(np.eye(3), [60.0, 0.0, 0.0]))
    U, sigma, _ = np.linalg.svd(model.jacobian(model.home))
    assert sigma[-1] < DLS_THRESHOLD
    client = pybullet.connect(pybullet.DIRECT)
    try:
        robot = SimulatedRobot(model, model.home, client)
        c_T = 0.01 * U[:, -1]  # slow, within every limit, along the direction the damping shortens
        assert not robot.hold_twist(c_T, SUBSTEPS, H)
        integrate(robot, c_T)  # damped: the camera lags the exponential
        exact = model.forward(model.home) @ expm(twist_matrix(c_T) * PERIOD)
        assert se3.pose_error(model.forward(robot.q), exact)[0] > 1e-6
    finally:
        pybullet.disconnect(client)


def test_a_world_at_a_limit_moves_exactly_as_the_substep_world():
    worlds = [World(WorldConfig(), PAPER) for _ in range(2)]
    worlds[1].robot.closed_form = False
    try:
        for _ in range(5):
            for world in worlds:
                world.command_twist(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]))  # beyond joint_1's velocity limit
                world.step_frame()
        assert np.array_equal(worlds[0].robot.q, worlds[1].robot.q)
        assert np.array_equal(worlds[0].robot.qdot, worlds[1].robot.qdot)
    finally:
        for world in worlds:
            world.close()


@pytest.mark.parametrize("changes", [{"robot_dynamics": "dynamic"}, {"max_acceleration": (5.0,)}])
def test_no_closed_form_for_the_dynamic_or_acceleration_limited_robot(changes):
    world = World(dataclasses.replace(WorldConfig(), **changes), PAPER)
    try:
        q0 = world.robot.q.copy()
        assert not world.robot.hold_twist(np.array([0.01, 0.0, 0.02, 0.0, 0.01, 0.0]), SUBSTEPS, H)
        assert np.array_equal(world.robot.q, q0)
    finally:
        world.close()


def test_a_frame_with_the_command_timing_out_within_it_holds_still_after_the_timeout():
    worlds = [World(WorldConfig(command_timeout=0.03), PAPER) for _ in range(2)]  # times out after 8 substeps
    worlds[1].robot.closed_form = False
    c_T = np.array([0.1, 0.0, 0.2, 0.0, 0.1, 0.0])
    try:
        for world in worlds:
            world.command_twist(c_T)
            world.step_frame()
        assert worlds[0].command is None and worlds[1].command is None
        assert np.array_equal(worlds[0].robot.q, worlds[1].robot.q) and np.all(worlds[0].robot.qdot == 0.0)
        moved = se3.inverse(worlds[0].model.forward(worlds[0].model.home)) @ worlds[0].w_M_c()
        assert se3.pose_error(moved, expm(twist_matrix(c_T) * 8 * H))[0] < 1e-11
    finally:
        for world in worlds:
            world.close()
