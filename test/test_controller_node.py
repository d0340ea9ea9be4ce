"""The controller node in its own process, over DDS: laws, run-time changes, safety."""
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.linalg import logm
from scipy.spatial.transform import Rotation
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import Log
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from pbvs_ros import exit_status

from pbvs_ros.control import laws, se3
from pbvs_ros.control.delay import stability_bound
from pbvs_ros.msgconv import matrix_to_pose, twist_to_array
from pbvs_ros.robot.kinematics import RobotModel

from rosproc import listening, parameter_values, running_node, ROOT

pytestmark = pytest.mark.dds
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
C_M_O = se3.transform(se3.so3_exp([0.05, -0.1, 0.02]), [-0.253, -0.101, 1.5])
CD_M_O = se3.transform(se3.so3_exp([np.deg2rad(15), 0.0, 0.0]), [0.0, 0.0, 0.75])


@pytest.fixture(scope="module")
def graph():
    # pose_max_age 1 s: these tests are about the laws, and a loaded machine can hold a pose up longer than 0.1 s
    with running_node("controller", params={"pose_timeout": 0.3, "pose_max_age": 1.0}), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        listener.subscribe("/joint_velocity_controller/commands", Float64MultiArray, RELIABLE)
        listener.subscribe("/controller/status", DiagnosticStatus, RELIABLE)
        listener.subscribe("/rosout", Log, RELIABLE)
        listener.poses = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        listener.joints = listener.publisher("/joint_states", JointState, RELIABLE)
        listener.params = AsyncParameterClient(listener.node, "/controller")
        assert listener.params.wait_for_services(timeout_sec=20.0)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0, 10.0)
        listener.initial = parameter_values(listener)
        yield listener


@pytest.fixture(autouse=True)
def node(graph):
    """The module's one controller process, every parameter back at its start-up value (tests
    change the law, the output, the goal, ...): each test starts from the same state, checked."""
    changed = {name: value for name, value in parameter_values(graph).items() if value != graph.initial[name]}
    if changed:
        future = graph.params.set_parameters_atomically(
            [Parameter.from_parameter_msg(ParameterMsg(name=name, value=graph.initial[name])) for name in changed]
        )
        assert graph.wait_for(future.done, 5.0) and future.result().result.successful, future.result()
    assert parameter_values(graph) == graph.initial
    return graph


def expected_twist(law: str, gain: float = 1.5, lam: float = 0.5, dt: float = 0.04) -> np.ndarray:
    """The default laws' twists for C_M_O in closed form, with SciPy's rotations and matrix log.

    task_function, the paper's L at S* in our sign convention: T = lambda (e_X + X* x e_theta, e_theta);
    screw: log((M_t M_*^-1)^lambda) / dt = lambda log(M_t M_*^-1) / dt. Then one common factor to
    1 m/s and 1.99 rad/s.
    """
    if law == "task_function":
        e_X = C_M_O[:3, 3] - CD_M_O[:3, 3]
        e_theta = Rotation.from_matrix(C_M_O[:3, :3]).as_rotvec() - Rotation.from_matrix(CD_M_O[:3, :3]).as_rotvec()
        c_T = gain * np.concatenate([e_X + np.cross(CD_M_O[:3, 3], e_theta), e_theta])
    else:
        log = np.real(logm(C_M_O @ np.linalg.inv(CD_M_O)))
        c_T = lam / dt * np.array([log[0, 3], log[1, 3], log[2, 3], log[2, 1], log[0, 2], log[1, 0]])
    return c_T * min(1.0, 1.0 / np.linalg.norm(c_T[:3]), 1.99 / np.linalg.norm(c_T[3:]))


def pose_msg(c_M_o: np.ndarray) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "camera_optical_frame"
    msg.pose = matrix_to_pose(c_M_o)
    return msg


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def command_for(graph, msg: PoseStamped) -> TwistStamped:
    """The command answering `msg`, stamped now (the controller runs on the system clock here and
    acts only on fresh poses); it is sent again, stamped anew, every 0.2 s, since the controller's
    best-effort subscription may not have matched this publisher yet when the first one goes."""
    graph.messages["/cmd_twist"].clear()
    sent: set[int] = set()
    answered = lambda: any(stamp_ns(m) in sent for m in graph.received("/cmd_twist"))  # noqa: E731
    deadline = time.monotonic() + 5.0
    while not answered() and time.monotonic() < deadline:
        msg.header.stamp = graph.node.get_clock().now().to_msg()
        sent.add(stamp_ns(msg))
        graph.poses.publish(msg)
        graph.wait_for(answered, 0.2)
    assert answered()
    return next(m for m in graph.received("/cmd_twist") if stamp_ns(m) in sent)


def set_params(graph, **values) -> list:
    future = graph.params.set_parameters([Parameter(k.replace("__", "."), value=v) for k, v in values.items()])
    assert graph.wait_for(future.done, 5.0)
    return future.result().results


def test_twist_answers_pose_with_its_stamp_and_the_law(graph):
    reply = command_for(graph, pose_msg(C_M_O))
    assert reply.header.frame_id == "camera_optical_frame"
    expected = expected_twist("task_function")
    np.testing.assert_allclose(twist_to_array(reply.twist), expected, atol=1e-6)


def test_law_swap_at_run_time_takes_effect_on_next_pose(graph):
    assert set_params(graph, law="screw")[0].successful
    reply = command_for(graph, pose_msg(C_M_O))
    expected = expected_twist("screw")
    np.testing.assert_allclose(twist_to_array(reply.twist), expected, atol=1e-6)
    # through the pbvs command, as a user without ros2cli would
    out = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "param", "set", "/controller", "law", "task_function"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    reply = command_for(graph, pose_msg(C_M_O))
    np.testing.assert_allclose(twist_to_array(reply.twist), expected_twist("task_function"), atol=1e-6)


@pytest.mark.parametrize("name,value,reason", [
    ("law", "ibvs", "law must be one of"),
    ("screw.lambda", 2.0, "]0, 2["),
    ("max_linear_speed", -1.0, ""),
    ("output", "torque", "output must be one of"),
    ("hard_stop_singularity_threshold", 50.0, "lower_singularity_threshold must be below hard_stop_singularity_threshold"),
    ("max_linear_acceleration", 0.0005, "max_linear_acceleration must be 0 (no limit) or within [0.001, 1000]"),
    # finite, but its exponential overflows: the goal was a NaN pose, every command then zero
    ("desired.rotation", [1e300, 0.0, 0.0], "desired.rotation: a rotation vector too large to make a rotation"),
])
def test_refused_parameter_keeps_old_value_and_says_why(graph, name, value, reason):
    before = graph.params.get_parameters([name])
    assert graph.wait_for(before.done, 5.0)
    result = set_params(graph, **{name.replace(".", "__"): value})[0]
    assert not result.successful and reason in result.reason and result.reason
    after = graph.params.get_parameters([name])
    assert graph.wait_for(after.done, 5.0)
    assert after.result().values[0] == before.result().values[0]
    # and the loop still answers with the old configuration
    reply = command_for(graph, pose_msg(C_M_O))
    np.testing.assert_allclose(twist_to_array(reply.twist), expected_twist("task_function"), atol=1e-6)


def test_an_undeclared_parameter_is_refused_with_its_name(graph):
    # through the parameter service, as `ros2 param set`: rclpy alone answers "undeclared parameter(s): []"
    result = set_params(graph, task_function__gian=2.0)[0]
    assert not result.successful
    assert "task_function.gian" in result.reason and "/controller" in result.reason, result.reason


def test_refusal_is_reported_by_pbvs_param_set(graph):
    out = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "param", "set", "/controller", "screw.lambda", "2.5"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    # a refused value is a usage error (exit 2), with the node's reason naming the parameter
    assert out.returncode == exit_status.USAGE and "failed" in out.stderr and "screw.lambda" in out.stderr


@pytest.mark.parametrize("bad", ["nan", "behind"])
def test_bad_pose_commands_zero(graph, bad):
    M = C_M_O.copy()
    if bad == "nan":
        msg = pose_msg(M)
        msg.pose.position.x = math.nan
    else:
        M[2, 3] = -5.0
        msg = pose_msg(M)
    reply = command_for(graph, msg)
    assert np.all(twist_to_array(reply.twist) == 0.0)


def test_no_pose_for_timeout_commands_zero(graph):
    answered = stamp_ns(command_for(graph, pose_msg(C_M_O)))
    start = time.monotonic()
    assert graph.wait_for(
        lambda: any(stamp_ns(m) != answered and not np.any(twist_to_array(m.twist)) for m in graph.received("/cmd_twist")), 3.0
    )
    assert time.monotonic() - start < 0.3 + 0.5  # pose_timeout plus one watchdog period and DDS latency


def test_commands_are_never_above_the_limits(graph):
    far = se3.transform(se3.so3_exp([1.0, -1.5, 0.7]), [2.0, -3.0, 8.0])
    for law in laws.LAWS:
        assert set_params(graph, law=law)[0].successful
        c_T = twist_to_array(command_for(graph, pose_msg(far)).twist)
        assert np.all(np.isfinite(c_T))
        assert np.linalg.norm(c_T[:3]) <= 1.0 + 1e-9 and np.linalg.norm(c_T[3:]) <= 1.99 + 1e-9
    assert set_params(graph, law="task_function")[0].successful


def test_learn_reference_makes_the_current_pose_the_goal(graph):
    command_for(graph, pose_msg(C_M_O))
    client = graph.node.create_client(Trigger, "/controller/learn_reference")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert graph.wait_for(future.done, 5.0) and future.result().success
    reply = command_for(graph, pose_msg(C_M_O))
    np.testing.assert_allclose(twist_to_array(reply.twist), 0.0, atol=1e-9)
    restore = se3.signal_from_pose(CD_M_O)
    assert set_params(graph, desired__translation=restore[:3].tolist(), desired__rotation=restore[3:].tolist())[0].successful


def test_joint_velocity_output_moves_the_camera_with_the_law_twist(graph):
    robot = RobotModel("cartesian6")
    q = robot.home.copy()
    state = JointState(name=robot.joint_names, position=q.tolist())
    assert set_params(graph, output="joint_velocity")[0].successful
    try:
        # the joint states and the poses are two topics, with no order between them: until the
        # controller holds a joint state it answers a pose with zero joint speeds, as designed;
        # both are sent, stamped anew, until an answer moves
        assert graph.wait_for(lambda: graph.joints.get_subscription_count() > 0, 10.0)
        topic = "/joint_velocity_controller/commands"
        graph.messages[topic].clear()
        moving = lambda: any(np.any(m.data) for m in graph.received(topic))  # noqa: E731
        deadline = time.monotonic() + 5.0
        while not moving() and time.monotonic() < deadline:
            graph.joints.publish(state)
            msg = pose_msg(C_M_O)
            msg.header.stamp = graph.node.get_clock().now().to_msg()
            graph.poses.publish(msg)
            graph.wait_for(moving, 0.2)
        assert moving(), "no joint command moved in 5 s"
        commands = graph.received(topic)
        first = next(i for i, m in enumerate(commands) if np.any(m.data))
        assert all(not np.any(m.data) for m in commands[:first])  # before the joint state: zero
        qdot = np.array(commands[first].data)
        expected = expected_twist("task_function")
        np.testing.assert_allclose(robot.jacobian(q) @ qdot, expected, atol=1e-6)
    finally:
        assert set_params(graph, output="twist")[0].successful


def test_quaternion_far_from_unit_norm_commands_zero_not_identity(graph):
    msg = pose_msg(C_M_O)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = 1e200, 1e200, 0.0, 0.0
    assert np.all(twist_to_array(command_for(graph, msg).twist) == 0.0)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = 0.0, 0.0, 0.0, 0.3
    assert np.all(twist_to_array(command_for(graph, msg).twist) == 0.0)
    reply = command_for(graph, pose_msg(C_M_O))  # and the next good pose servos
    np.testing.assert_allclose(twist_to_array(reply.twist), expected_twist("task_function"), atol=1e-6)


# --- command shaping: acceleration limits, enabled, the delay bound --------------------------


def answers(graph, msgs: list) -> list:
    """The commands answering each pose of `msgs`, sent one after the other, each once answered, in
    the order the controller published them. Told apart by stamp from the watchdog's zeros. A pose
    not answered within 1 s is sent again, stamped anew (best effort): every answer is kept, since
    every pose taken is one step of the controller."""
    sent: set[int] = set()
    for msg in msgs:
        mine: set[int] = set()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg.header.stamp = graph.node.get_clock().now().to_msg()
            mine.add(stamp_ns(msg))
            graph.poses.publish(msg)
            if graph.wait_for(lambda: any(stamp_ns(m) in mine for m in graph.received("/cmd_twist")), 1.0):
                break
        sent |= mine
        assert any(stamp_ns(m) in mine for m in graph.received("/cmd_twist")), "a pose not answered in 10 s"
    return [m for m in graph.received("/cmd_twist") if stamp_ns(m) in sent]


def bad_pose() -> PoseStamped:
    msg = pose_msg(C_M_O)
    msg.pose.position.x = math.nan
    return msg


def test_acceleration_limits_ramp_each_command_from_the_last_and_a_stop_is_at_once(graph):
    # the watchdog would stop (and restart the ramp) if a loaded machine held a pose up 0.3 s
    assert all(r.successful for r in set_params(graph, pose_timeout=30.0, max_linear_acceleration=2.0,
                                                max_angular_acceleration=5.0))
    steps = np.array([2.0 * 0.04, 5.0 * 0.04])  # the largest change per command [m/s], [rad/s], sample_period 0.04 s
    target = expected_twist("task_function")
    # the fraction of the law's twist gained per command: the binding one of the two limits
    alpha = min(steps[0] / np.linalg.norm(target[:3]), steps[1] / np.linalg.norm(target[3:]))
    assert 1.0 / alpha > 5  # the ramp takes several commands
    # a refused pose first: a stop, whatever the last command was, from which the ramp starts
    commands = [twist_to_array(m.twist) for m in answers(graph, [bad_pose()] + [pose_msg(C_M_O) for _ in range(int(1 / alpha) + 3)])]
    assert np.all(commands[0] == 0.0)
    expected = [min(1.0, k * alpha) * target for k in range(1, len(commands))]
    np.testing.assert_allclose(commands[1:], expected, atol=1e-9)
    changes = np.diff(commands, axis=0)
    assert np.all(np.linalg.norm(changes[:, :3], axis=1) <= steps[0] + 1e-9)
    assert np.all(np.linalg.norm(changes[:, 3:], axis=1) <= steps[1] + 1e-9)
    np.testing.assert_allclose(commands[-1], target, atol=1e-9)  # reached, held
    # at full speed a refused pose stops at once, and the ramp restarts from zero
    stop, restart = [twist_to_array(m.twist) for m in answers(graph, [bad_pose(), pose_msg(C_M_O)])][-2:]
    assert np.all(stop == 0.0)
    np.testing.assert_allclose(restart, alpha * target, atol=1e-9)


def status_for(graph, reply: TwistStamped) -> dict[str, str]:
    """The status published with the command `reply` (same stamp)."""
    stamp = f"{reply.header.stamp.sec}.{reply.header.stamp.nanosec:09d}"
    found = lambda: [m for m in graph.received("/controller/status") if {v.key: v.value for v in m.values}.get("stamp") == stamp]  # noqa: E731
    assert graph.wait_for(found, 5.0)
    return {v.key: v.value for v in found()[-1].values}


def test_disabled_controller_answers_every_pose_with_zero_and_still_reports_then_servos_again(graph):
    assert set_params(graph, enabled=False)[0].successful
    far = se3.transform(se3.so3_exp([0.3, 0.2, -0.1]), [0.4, -0.2, 2.0])
    for c_M_o in (C_M_O, far, C_M_O):
        reply = command_for(graph, pose_msg(c_M_o))
        assert np.all(twist_to_array(reply.twist) == 0.0)
        status = status_for(graph, reply)  # the pose is still checked and its error reported
        assert status["enabled"] == "false"
        translation, _ = se3.pose_error(c_M_o, CD_M_O)
        assert float(status["translation_error_m"]) == pytest.approx(translation, abs=1e-9)
    assert set_params(graph, enabled=True)[0].successful
    reply = command_for(graph, pose_msg(C_M_O))
    np.testing.assert_allclose(twist_to_array(reply.twist), expected_twist("task_function"), atol=1e-6)
    assert status_for(graph, reply)["enabled"] == "true"


def bound_warnings(graph) -> list[str]:
    return [m.msg for m in graph.received("/rosout") if m.name.endswith("controller") and "stability bound" in m.msg]


def test_a_lambda_beyond_the_delay_bound_is_taken_with_one_warning_per_change_and_the_bound_in_the_status(graph):
    before = len(bound_warnings(graph))
    assert set_params(graph, command_delay_frames=1)[0].successful
    # the default task function: gain * dt = 1.5 * 0.04 = 0.06, well inside the bound 1
    status = status_for(graph, command_for(graph, pose_msg(C_M_O)))
    assert float(status["delay_bound"]) == pytest.approx(stability_bound(1)) == pytest.approx(1.0)
    # screw.lambda 1.2: inside the paper's ]0, 2[, beyond 1: taken, with a warning naming both
    assert all(r.successful for r in set_params(graph, law="screw", screw__lambda=1.2))
    assert graph.wait_for(lambda: len(bound_warnings(graph)) == before + 1, 5.0)
    assert "screw.lambda = 1.2" in bound_warnings(graph)[-1] and "command_delay_frames = 1" in bound_warnings(graph)[-1]
    reply = command_for(graph, pose_msg(C_M_O))
    np.testing.assert_allclose(twist_to_array(reply.twist), expected_twist("screw", lam=1.2), atol=1e-6)
    # another parameter changes nothing of the bound: no second warning; two frames of delay: one more
    assert set_params(graph, converged__translation=0.002)[0].successful
    assert set_params(graph, command_delay_frames=2)[0].successful
    assert graph.wait_for(lambda: len(bound_warnings(graph)) == before + 2, 5.0)
    assert "0.618034" in bound_warnings(graph)[-1]
    assert float(status_for(graph, command_for(graph, pose_msg(C_M_O)))["delay_bound"]) == pytest.approx(2 * math.sin(math.pi / 10))
    # the task function's lambda is gain * sample_period: 20 * 0.04 = 0.8, beyond 0.618
    assert all(r.successful for r in set_params(graph, law="task_function", task_function__gain=20.0))
    assert graph.wait_for(lambda: len(bound_warnings(graph)) == before + 3, 5.0)
    assert "task_function.gain * sample_period = 20 * 0.04 = 0.8" in bound_warnings(graph)[-1]


def test_with_joint_output_the_ramp_goes_on_from_the_camera_twist_the_joints_were_given(graph):
    # near a position limit the joint speeds are scaled down; once the joint is away from it, the
    # next command may not step back up to the law's twist at once: the limit is on the camera's
    # motion, so the ramp goes on from the twist the joints actually gave (J qdot), not the law's
    robot = RobotModel("cartesian6")
    home = robot.home.copy()
    target = expected_twist("task_function")
    qdot = np.linalg.solve(robot.jacobian(home), target)
    joint = int(np.argmax(np.abs(qdot[:3])))  # a prismatic joint: the Jacobian does not depend on it
    near = home.copy()
    room = 0.1 * abs(qdot[joint]) * 0.04  # a tenth of one period's motion left before the limit
    near[joint] = robot.upper[joint] - room if qdot[joint] > 0 else robot.lower[joint] + room
    np.testing.assert_allclose(robot.jacobian(near), robot.jacobian(home), atol=1e-12)
    steps = np.array([2.0 * 0.04, 5.0 * 0.04])
    topic = "/joint_velocity_controller/commands"
    assert all(r.successful for r in set_params(graph, pose_timeout=30.0, max_linear_acceleration=2.0,
                                                max_angular_acceleration=5.0, output="joint_velocity"))
    assert graph.wait_for(lambda: graph.joints.get_subscription_count() > 0, 10.0)

    def camera_twist_after(q: np.ndarray, until, tries: int = 40) -> list[np.ndarray]:
        """Send the joint state q and one pose at a time (each answered by one joint command: no
        watchdog stop within pose_timeout) until `until(camera twist)`; the camera twists J qdot."""
        twists = []
        for _ in range(tries):
            graph.joints.publish(JointState(name=robot.joint_names, position=q.tolist()))
            count = len(graph.received(topic))
            msg = pose_msg(C_M_O)
            msg.header.stamp = graph.node.get_clock().now().to_msg()
            graph.poses.publish(msg)
            if not graph.wait_for(lambda: len(graph.received(topic)) > count, 1.0):
                continue
            twists.append(robot.jacobian(home) @ np.array(graph.received(topic)[-1].data))
            if until(twists[-1]):
                return twists
        raise AssertionError(f"no joint command as expected in {tries} poses")

    try:
        full = camera_twist_after(home, lambda c_T: np.allclose(c_T, target, atol=1e-9))[-1]  # ramped up to the law's
        scaled = camera_twist_after(near, lambda c_T: np.linalg.norm(c_T - target) > 0.5 * np.linalg.norm(target))[-1]
        np.testing.assert_allclose(scaled, 0.1 * target, atol=1e-6)  # the position limit's scaling
        after = camera_twist_after(home, lambda c_T: not np.allclose(c_T, scaled, atol=1e-9))
        change = after[-1] - scaled
        assert np.linalg.norm(change[:3]) <= steps[0] + 1e-9 and np.linalg.norm(change[3:]) <= steps[1] + 1e-9, (full, scaled, after)
    finally:
        assert set_params(graph, output="twist")[0].successful


def test_the_status_carries_the_gain_limits_period_and_goal_in_use_as_a_report_reads_them(graph):
    # a bag with the status alone must let `pbvs report` draw the theory and the speed limits
    status = status_for(graph, command_for(graph, pose_msg(C_M_O)))
    assert float(status["gain"]) == 1.5 and float(status["sample_period"]) == 0.04
    assert (float(status["max_linear_speed"]), float(status["max_angular_speed"])) == (1.0, 1.99)
    desired = np.array([float(v) for v in status["desired_signal"].split()])
    np.testing.assert_allclose(desired, np.r_[CD_M_O[:3, 3], Rotation.from_matrix(CD_M_O[:3, :3]).as_rotvec()], atol=1e-12)
    try:
        assert all(r.successful for r in set_params(graph, law="screw", screw__lambda=0.3, max_linear_speed=0.5))
        status = status_for(graph, command_for(graph, pose_msg(C_M_O)))
        assert (status["law"], float(status["gain"]), float(status["max_linear_speed"])) == ("screw", 0.3, 0.5)
    finally:
        assert all(r.successful for r in set_params(graph, law="task_function", screw__lambda=0.5, max_linear_speed=1.0))
