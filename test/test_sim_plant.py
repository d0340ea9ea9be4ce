"""The sim's plant: PyBullet joint dynamics, acceleration limits and the look-and-move delay.

The truths are independent of the code under test: accelerations from the URDF's efforts and
masses (read here with ElementTree) and g, the SE(3) exponential of the commands, and the
kinematic closed form of a delayed command sequence.
"""
import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros import names, scenario
from pbvs_ros.nodes._start_checks import check_run_parameters
from pbvs_ros.control import se3
from pbvs_ros.robot.urdf import robot_spec
from pbvs_ros.sim.robot import Command
from pbvs_ros.sim.world import World, WorldConfig

PAPER = scenario.load("paper-exp")
CONFIG = Path(__file__).resolve().parents[1] / "config" / "pbvs.yaml"
G = 9.81
PERIOD = 0.04  # the default 25 Hz
H = PERIOD / 10  # the default 10 substeps


def urdf_of(robot: str = "cartesian6") -> ET.Element:
    return ET.parse(robot_spec(robot).urdf_path()).getroot()


def moved_mass(root: ET.Element, joint: str) -> float:
    """Sum of the masses of every link downstream of `joint` [kg], from the URDF."""
    children = {}
    for element in root.iter("joint"):
        children.setdefault(element.find("parent").get("link"), []).append(element.find("child").get("link"))
    masses = {link.get("name"): float(link.find("inertial/mass").get("value")) for link in root.iter("link")}
    start = next(j.find("child").get("link") for j in root.iter("joint") if j.get("name") == joint)
    total, todo = 0.0, [start]
    while todo:
        link = todo.pop()
        total += masses[link]
        todo += children.get(link, [])
    return total


def effort(root: ET.Element, joint: str) -> float:
    return float(next(j for j in root.iter("joint") if j.get("name") == joint).find("limit").get("effort"))


def substep_velocities(world: World, qdot: np.ndarray, substeps: int, of: str = "qdot") -> np.ndarray:
    """The robot's `of` (qdot: measured; target: the motor target) (substeps + 1, N) after each
    physics substep under a joint command qdot."""
    command = Command("joint", np.asarray(qdot, float), 0.0)
    out = [getattr(world.robot, of).copy()]
    for _ in range(substeps):
        world.robot.step(command, H)
        out.append(getattr(world.robot, of).copy())
    return np.array(out)


@pytest.fixture
def dynamic_world():
    world = World(WorldConfig(robot_dynamics="dynamic"), PAPER)
    yield world
    world.close()


def test_dynamic_joint_velocity_step_is_tracked_with_lag_then_within_1_percent(dynamic_world):
    world = dynamic_world
    qdot = np.array([0.8, -0.6, 0.5, 1.2, -0.8, 1.5])
    measured = []
    for _ in range(15):
        world.command_joint_velocities(qdot)
        world.step_frame()
        measured.append(world.robot.qdot.copy())
    measured = np.array(measured)
    # the gantry's axes lag: after one frame each is below the command by what its effort allows
    root = urdf_of()
    for i, joint in enumerate(["joint_1", "joint_2"]):
        reached = effort(root, joint) / moved_mass(root, joint) * PERIOD
        assert abs(measured[0, i]) == pytest.approx(reached, rel=0.02)
        assert abs(measured[0, i]) < 0.99 * abs(qdot[i])
    first_within = [int(np.argmax(np.abs(measured[:, i] - qdot[i]) <= 0.01 * abs(qdot[i]))) for i in range(6)]
    assert first_within[0] >= 3  # 0.8 m/s at 6.2 m/s^2: 0.13 s, past the fourth frame
    # and once reached, held within 1 % on every joint
    assert np.all(np.abs(measured[5:] - qdot) <= 0.01 * np.abs(qdot))
    # the state is PyBullet's body: what /joint_states reports, what ground truth and render use
    robot = world.robot
    states = pybullet.getJointStates(robot._body, robot._indices, physicsClientId=robot._client)
    assert np.array_equal(robot.q, [s[0] for s in states]) and np.array_equal(robot.qdot, [s[1] for s in states])
    assert np.array_equal(world.w_M_c(), world.model.forward(robot.q))


@pytest.mark.parametrize("joint,sign,gravity", [
    ("joint_1", 1.0, 0.0), ("joint_2", -1.0, 0.0),  # horizontal: F / m
    ("joint_3", 1.0, -G), ("joint_3", -1.0, G),  # vertical: up (F - m g) / m, down (F + m g) / m
])
def test_dynamic_acceleration_is_the_effort_over_the_moved_mass_with_gravity(dynamic_world, joint, sign, gravity):
    root = urdf_of()
    i = int(joint[-1]) - 1
    expected = effort(root, joint) / moved_mass(root, joint) + gravity
    qdot = np.zeros(6)
    qdot[i] = sign * 1.4  # within the velocity limit, far beyond one substep's reach
    velocities = substep_velocities(dynamic_world, qdot, 20)
    rates = np.diff(velocities[:, i]) / H * sign
    assert rates.max() <= expected * (1 + 1e-6)
    assert rates[:10] == pytest.approx(np.full(10, expected), rel=1e-3)  # saturated: the whole effort


def test_dynamic_axis_weaker_than_gravity_sinks_while_commanded_to_hold(tmp_path):
    """The z ram with 20 N of effort against 4.1 kg * g = 40 N: a zero velocity is not reached."""
    root = urdf_of()
    for element in root.iter("joint"):
        if element.get("name") == "joint_3":
            element.find("limit").set("effort", "20")
    path = tmp_path / "weak_z.urdf"
    ET.ElementTree(root).write(path)
    weak = dataclasses.replace(robot_spec("cartesian6"), urdf=str(path))
    world = World(WorldConfig(robot=weak, robot_dynamics="dynamic"), PAPER)
    try:
        velocities = substep_velocities(world, np.zeros(6), 25)
    finally:
        world.close()
    falling = (G * moved_mass(root, "joint_3") - 20.0) / moved_mass(root, "joint_3")
    assert np.diff(velocities[:, 2]) / H == pytest.approx(np.full(25, -falling), rel=1e-3)


def test_dynamic_joint_position_limit_stops_the_axis(dynamic_world):
    world = dynamic_world
    for _ in range(25):  # joint_5 at 2.5 rad/s for 1 s would reach 2.5 rad; PyBullet's limit holds at 1.4
        world.command_joint_velocities(np.array([0.0, 0.0, 0.0, 0.0, 2.5, 0.0]))
        world.step_frame()
    assert world.robot.q[4] == pytest.approx(world.model.upper[4], abs=1e-5)
    assert abs(world.robot.qdot[4]) < 1e-6


def test_dynamic_twist_moves_camera_by_se3_exp_after_the_transient(dynamic_world):
    world = dynamic_world
    c_T = np.array([0.1, -0.05, 0.12, 0.2, -0.3, 0.25])
    for _ in range(5):  # the transient: every joint reaches its rate within 0.1 s
        world.command_twist(c_T)
        world.step_frame()
    w_M_c0 = world.w_M_c()
    for _ in range(25):
        world.command_twist(c_T)
        world.step_frame()
    translation, rotation = se3.pose_error(world.w_M_c(), w_M_c0 @ se3.se3_exp(c_T * 1.0))
    # measured 7e-5 m and 2e-4 rad over the second (of 0.17 m and 0.44 rad): the twist is resolved
    # at the start of each substep and held over it, explicit Euler, whose error the kinematic
    # test quotes as 9e-5 m and 3e-4 rad; the motors follow the slowly changing joint rates with a
    # lag of a substep. Three times Euler's figure bounds it.
    assert translation < 3e-4 and rotation < 1e-3


def test_panda_runs_in_dynamic_mode_and_follows_a_twist():
    world = World(WorldConfig(robot="panda", robot_dynamics="dynamic"), scenario.load("panda-approach"))
    try:
        c_T = np.array([0.02, 0.0, 0.05, 0.0, 0.0, 0.1])
        w_M_c0 = world.w_M_c()
        for _ in range(25):
            world.command_twist(c_T)
            world.step_frame()
        assert np.all(np.isfinite(world.robot.q)) and np.all(np.isfinite(world.robot.qdot))
        translation, rotation = se3.pose_error(world.w_M_c(), w_M_c0 @ se3.se3_exp(c_T * 1.0))
        # the arm's inertia and 12 N m wrist lag the first frames: measured 1.1e-4 m and 2.8e-4 rad over
        # 5.4 cm and 0.1 rad; five times that (the former 5e-3 m and 2e-2 rad let motors 7 % slow pass)
        assert translation < 5e-4 and rotation < 1.5e-3
    finally:
        world.close()


@pytest.mark.parametrize("dynamics", ["kinematic", "dynamic"])
def test_max_acceleration_bounds_every_substep_change_of_qdot(dynamics):
    limits = np.array([2.0, 3.0, 1.5, 10.0, 0.0, 20.0])  # joint_5 unlimited
    world = World(WorldConfig(robot_dynamics=dynamics, max_acceleration=tuple(limits)), PAPER)
    try:
        qdot = np.array([0.5, -0.5, 0.4, 2.0, 0.4, -2.0])
        velocities = substep_velocities(world, qdot, 200)  # 0.8 s: the slowest ramp, -1 -> 1 m/s at 2 m/s^2, takes 0.5 s
        velocities = np.vstack([velocities, substep_velocities(world, -qdot, 200)[1:]])  # and reversing
        targets = substep_velocities(world, qdot, 200, of="target")
    finally:
        world.close()
    changes = np.abs(np.diff(velocities, axis=0))
    limited = limits > 0
    # kinematic: qdot is the ramp itself. Dynamic: the motor target ramps by a h exactly, and the
    # measured qdot follows it up to the residual of PyBullet's constraint solver (50 iterations for
    # six coupled motors), measured at most 0.11 % of a h in one substep and caught up in the next
    # (kinematic: qdot = (q_new - q) / h rounds to ~1e-14 m/s, hence 1e-9 rather than 0)
    slack = 1e-9 if dynamics == "kinematic" else 2e-3
    assert np.all(changes[:, limited] <= limits[limited] * H * (1 + slack))
    assert np.all(np.abs(np.diff(targets, axis=0))[:, limited] <= limits[limited] * H * (1 + 1e-9))
    # the limit is what the ramp takes: the first substep changes qdot by exactly a h
    assert changes[0, limited] == pytest.approx(limits[limited] * H, rel=1e-4)
    assert np.allclose(velocities[-1], -qdot, rtol=1e-3)  # reached in the end
    if dynamics == "kinematic":  # the unlimited joint steps at once
        assert velocities[1, 4] == pytest.approx(qdot[4], rel=1e-12)


def test_max_acceleration_of_the_wrong_length_or_negative_is_refused():
    with pytest.raises(ValueError, match="expected 6 values"):
        World(WorldConfig(max_acceleration=(1.0, 2.0)), PAPER)
    with pytest.raises(ValueError, match=">= 0"):
        World(WorldConfig(max_acceleration=(1.0, -2.0, 0, 0, 0, 0)), PAPER)


@pytest.mark.parametrize("robot, limits, why", [
    ("cartesian6", [1.0, 2.0], "expected 6 values"),
    ("cartesian6", [1.0, -2.0, 0.0, 0.0, 0.0, 0.0], ">= 0"),
    ("panda", [1.0] * 6, "expected 7 values"),
])
def test_max_acceleration_refused_by_the_pre_start_check_as_by_the_node(robot, limits, why):
    # `pbvs launch -p sim.max_acceleration:=...` must refuse what the sim refuses at start, not start
    # a graph whose sim exits at once
    with pytest.raises(ValueError, match=f"sim: max_acceleration: .*{why}"):
        check_run_parameters({"sim": {"robot": robot, "max_acceleration": limits}}, str(CONFIG))


def test_a_refused_world_leaves_no_pybullet_client_connected():
    before = connected_clients()
    for config in (WorldConfig(max_acceleration=(1.0, 2.0)), WorldConfig(command_delay_frames=-1),
                   WorldConfig(robot_dynamics="rigid")):
        with pytest.raises(ValueError):
            World(config, PAPER)
    assert connected_clients() == before


def connected_clients() -> list[int]:
    return [client for client in range(1024) if pybullet.isConnected(client)]


def camera_after_growing_twists(max_acceleration: tuple[float, ...]) -> np.ndarray:
    """w_M_c after five frames of ever larger twists on a kinematic robot with these limits."""
    world = World(WorldConfig(max_acceleration=max_acceleration), PAPER)
    try:
        for k in range(5):
            world.command_twist(np.array([0.1, -0.05, 0.12, 0.2, -0.3, 0.25]) * (k + 1))
            world.step_frame()
        return world.w_M_c()
    finally:
        world.close()


def test_one_acceleration_limit_is_every_joints():
    one, each, none = (camera_after_growing_twists(limits) for limits in ((2.0,), (2.0,) * 6, (0.0,)))
    assert np.array_equal(one, each)
    assert not np.allclose(one, none, atol=1e-3)  # the limit bites


def test_without_acceleration_limits_the_kinematic_robot_is_unchanged():
    # a zero-length limit, one zero and all-zero limits are the same perfect robot, bit for bit
    poses = [camera_after_growing_twists(limits) for limits in ((), (0.0,), (0.0,) * 6)]
    assert all(np.array_equal(poses[0], pose) for pose in poses[1:])


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_the_command_answering_frame_k_moves_the_robot_from_step_k_plus_d(delay):
    world = World(WorldConfig(command_delay_frames=delay), PAPER)
    try:
        base = np.array([0.05, -0.02, 0.1, 0.1, -0.15, 0.2])
        commands = [base * (1 + 0.3 * k) for k in range(12)]  # each frame's answer differs
        poses = [world.w_M_c()]
        for c_T in commands:
            world.command_twist(c_T)  # the answer to the current frame, as in lockstep
            world.step_frame()
            poses.append(world.w_M_c())
    finally:
        world.close()
    expected = poses[0]
    for j, w_M_c in enumerate(poses):
        if j > delay:  # step j - 1 (from frame j - 1 to j) executes the answer to frame j - 1 - d
            expected = expected @ se3.se3_exp(commands[j - 1 - delay] * PERIOD)
        translation, rotation = se3.pose_error(w_M_c, expected)
        assert translation < 1e-9 and rotation < 1e-9, j
    for j in range(delay + 1):  # still for the first d frames, bit for bit
        assert np.array_equal(poses[j], poses[0])


def test_free_run_delayed_commands_take_effect_d_frames_after_the_frame_they_arrived_in():
    delay = 2
    world = World(WorldConfig(command_delay_frames=delay), PAPER)
    try:
        q0 = world.robot.q.copy()
        world.command_joint_velocities(np.array([0.3, 0, 0, 0, 0, 0]))
        world.command_joint_velocities(np.array([0.1, 0, 0, 0, 0, 0]))  # the same frame: the latest wins
        world.step_frame()
        world.command_joint_velocities(np.array([0.2, 0, 0, 0, 0, 0]))
        q = [world.robot.q.copy()]
        for _ in range(4):
            world.step_frame()
            q.append(world.robot.q.copy())
    finally:
        world.close()
    travelled = np.array(q)[:, 0] - q0[0]
    # frames 1, 2: still; step 2 -> 3 runs frame 0's 0.1 m/s, step 3 -> 4 and on frame 1's 0.2 m/s
    assert travelled == pytest.approx([0.0, 0.0, 0.1 * PERIOD, 0.3 * PERIOD, 0.5 * PERIOD], abs=1e-12)


def test_a_delayed_command_runs_command_timeout_after_it_comes_into_force_no_longer():
    """The source sends once at t = 0 and dies: with d = 2 the robot moves from 0.08 s to 0.28 s,
    i.e. it stops command_timeout + d periods after the source's last command."""
    world = World(WorldConfig(command_delay_frames=2, command_timeout=0.2), PAPER)
    try:
        q0 = world.robot.q[0]
        world.command_joint_velocities(np.array([0.1, 0, 0, 0, 0, 0]))
        q = []
        for _ in range(10):
            world.step_frame()
            q.append(world.robot.q[0] - q0)
        assert world.command is None and not world.queued
    finally:
        world.close()
    expected = [0.1 * min(max(0.0, (k + 1) * PERIOD - 0.08), 0.2) for k in range(10)]
    assert q == pytest.approx(expected, abs=1e-12)


def test_stop_and_refused_commands_take_effect_at_once_and_empty_the_queue():
    world = World(WorldConfig(command_delay_frames=3), PAPER)
    try:
        for _ in range(4):  # in force from frame 3 on, three more queued
            world.command_joint_velocities(np.full(6, 0.05))
            world.step_frame()
        assert world.command is not None and len(world.queued) == 3
        world.stop()
        assert world.command is None and not world.queued
        q = world.robot.q.copy()
        for _ in range(5):
            world.step_frame()
        assert np.array_equal(world.robot.q, q)
        world.command_joint_velocities(np.full(6, 0.05))
        with pytest.raises(ValueError):
            world.command_twist(np.array([np.nan, 0, 0, 0, 0, 0]))
        assert world.command is None and not world.queued
    finally:
        world.close()


# --- through the sim node over DDS --------------------------------------------------------------

def run_joint_lockstep(params: dict, qdot: np.ndarray, frames: int, log: str) -> list:
    """Answer every frame with the joint command qdot in lockstep; the /joint_states received."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from rosproc import listening, running_node

    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    params = {"lockstep": True, "lockstep_timeout": 5.0, "max_frames": frames, **params}
    with listening(name="plant_lockstep") as listener:
        listener.subscribe(names.IMAGE, Image, reliable)  # the sim starts once an image subscriber is matched
        listener.subscribe(names.JOINT_STATES, JointState, reliable)
        publisher = listener.publisher(names.JOINT_COMMANDS, Float64MultiArray, reliable)
        with running_node("sim", params=params, log_path=log) as process:
            listener.answer_joint_frames(publisher, Float64MultiArray(data=[float(v) for v in qdot]), frames, timeout=90.0)
            process.wait(30.0)
        return listener.received(names.JOINT_STATES)


@pytest.mark.dds
def test_sim_node_joint_states_show_the_motion_command_delay_frames_late(tmp_path):
    qdot, frames, delay = np.array([0.1, -0.05, 0.02, 0.1, -0.1, 0.2]), 8, 3
    states = run_joint_lockstep({"command_delay_frames": delay}, qdot, frames, str(tmp_path / "sim.log"))
    assert len(states) == frames
    q0 = np.array(states[0].position)
    for k, state in enumerate(states):
        assert np.allclose(state.position, q0 + qdot * PERIOD * max(0, k - delay), atol=1e-12), k


@pytest.mark.dds
def test_sim_node_dynamic_joint_states_report_the_ramped_velocity(tmp_path):
    qdot, frames = np.array([0.5, -0.5, 0.0, 0.0, 0.0, 0.0]), 6
    params = {"robot_dynamics": "dynamic", "max_acceleration": [2.5, 0.0, 0.0, 0.0, 0.0, 0.0]}
    states = run_joint_lockstep(params, qdot, frames, str(tmp_path / "sim.log"))
    assert len(states) == frames
    # 2.5 m/s^2 (below the effort's 6.2): 0.1 m/s per frame, reaching 0.5 m/s at frame 5
    velocities = [state.velocity[0] for state in states]
    assert velocities == pytest.approx([min(0.1 * k, 0.5) for k in range(frames)], abs=1e-6)
    # joint_2 has no acceleration limit: a kinematic robot would report -0.5 m/s at frame 1, the
    # dynamic one what its effort gives the moved mass in a period (the URDF's figures)
    root = urdf_of()
    reached = effort(root, "joint_2") / moved_mass(root, "joint_2") * PERIOD
    assert -states[1].velocity[1] == pytest.approx(reached, rel=0.02) and reached < 0.4
