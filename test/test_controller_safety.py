"""The controller's safety rules, each test with a controller process of its own over DDS.

Fresh poses only (stale, from the future, out of order, wrong frame), one pose source (two real
publisher processes, the followed one killed), bad joint states, watchdog_rate at run time. A
controller of its own per test: a second controller on the domain would answer the same poses.
"""
import contextlib
import subprocess
import sys
import threading
import time
from typing import Callable

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros.msgconv import twist_to_array
from pbvs_ros.robot.kinematics import RobotModel
from rosproc import ROOT, Listener, listening, running_node, settled, stop
from test_controller_node import C_M_O, RELIABLE, expected_twist, pose_msg, stamp_ns

pytestmark = pytest.mark.dds

S = 1_000_000_000


def time_of(ns: int) -> Time:
    return Time(sec=ns // S, nanosec=ns % S)


def answer(listener, msg: PoseStamped, timeout: float = 5.0) -> TwistStamped:
    """The command stamped like `msg`, publishing `msg` (unchanged) every 0.2 s until it comes."""
    stamp = stamp_ns(msg)
    answered = lambda: any(stamp_ns(m) == stamp for m in listener.received("/cmd_twist"))  # noqa: E731
    deadline = time.monotonic() + timeout
    while not answered() and time.monotonic() < deadline:
        listener.poses.publish(msg)
        listener.wait_for(answered, 0.2)
    assert answered(), f"no command stamped {stamp}"
    return next(m for m in listener.received("/cmd_twist") if stamp_ns(m) == stamp)


@contextlib.contextmanager
def controller_on_test_clock(log, clock_ns: Callable[[], int]):
    """A use_sim_time controller, and a listener that publishes /clock = clock_ns() every 10 ms (the
    sim publishes it every frame) and poses on `listener.poses`."""
    with running_node("controller", params={"use_sim_time": True}, log_path=str(log)), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        listener.poses = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        clock = listener.publisher("/clock", Clock, RELIABLE)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0 and clock.get_subscription_count() > 0, 20.0)
        settled(listener, "/cmd_twist")
        ticking = threading.Event()

        def tick() -> None:
            while not ticking.wait(0.01):
                clock.publish(Clock(clock=time_of(clock_ns())))

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            yield listener
        finally:
            ticking.set()
            ticker.join()


@contextlib.contextmanager
def controller_and_parameters(log, clock_ns: Callable[[], int]):
    """controller_on_test_clock, and a parameter client of the controller, its services found."""
    with controller_on_test_clock(log, clock_ns) as listener:
        params = AsyncParameterClient(listener.node, "/controller")
        assert params.wait_for_services(timeout_sec=20.0)
        yield listener, params


def act_on_pose_at(listener, stamp: int, every: float = 0.2) -> None:
    """Publish a pose stamped `stamp` [ns] until the controller acts on it (a nonzero twist stamped
    so): until it has taken the listener's /clock, such a pose is from the future, answered by a
    zero that acts on nothing."""
    msg = pose_msg(C_M_O)
    msg.header.stamp = time_of(stamp)
    acted = lambda: any(stamp_ns(m) == stamp and np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
    deadline = time.monotonic() + 10.0
    while not acted() and time.monotonic() < deadline:
        listener.poses.publish(msg)
        listener.wait_for(acted, every)
    assert acted(), f"no command acted on the pose stamped {stamp}"


def set_parameter(listener, params: AsyncParameterClient, name: str, value) -> None:
    """Set one parameter of the controller and check it was taken."""
    future = params.set_parameters([Parameter(name, value=value)])
    assert listener.wait_for(future.done, 5.0) and future.result().results[0].successful


def test_in_sim_time_only_fresh_ordered_camera_frame_poses_servo(tmp_path):
    """Lockstep's clock: the test holds /clock at T, as the sim holds it until a frame is answered."""
    log = tmp_path / "controller.log"
    now = [0]
    with controller_on_test_clock(log, lambda: now[0]) as listener:

        def at(clock_ns: int) -> None:
            now[0] = clock_ns
            # a settle (30 ticks of /clock): the controller's clock shows from outside only in its
            # answers to poses, and a probe pose would change what it has acted on
            time.sleep(0.3)

        def pose(stamp: int, frame: str = "camera_optical_frame") -> PoseStamped:
            msg = pose_msg(C_M_O)
            msg.header.stamp, msg.header.frame_id = time_of(stamp), frame
            return msg

        T = 50 * S
        at(T)
        expected = expected_twist("task_function")
        np.testing.assert_allclose(twist_to_array(answer(listener, pose(T)).twist), expected, atol=1e-6)  # age 0
        refused = {
            "stale": pose(T - S // 2),  # 0.5 s old
            "from the future": pose(T + S // 2),
            "wrong frame": pose(T, "base_link"),
        }
        for rule, msg in refused.items():
            if rule == "wrong frame":
                msg.header.stamp = time_of(T + 1)  # a stamp of its own, to tell its command apart
            assert not np.any(twist_to_array(answer(listener, msg).twist)), rule
        at(T + 40_000_000)
        np.testing.assert_allclose(twist_to_array(answer(listener, pose(T + 40_000_000)).twist), expected, atol=1e-6)
        # older than the last acted on, though within pose_max_age of the clock
        assert not np.any(twist_to_array(answer(listener, pose(T + 20_000_000)).twist))
        listener.messages["/cmd_twist"].clear()
        np.testing.assert_allclose(twist_to_array(answer(listener, pose(T + 40_000_000)).twist), expected, atol=1e-6)
    text = log.read_text()
    for rule in ("stale:", "from the future:", "wrong frame:", "out of order:"):
        assert f"/target/pose refused, {rule}" in text, rule


def test_system_time_stale_pose_commands_zero_and_fresh_servo(tmp_path):
    """Free-run on the system clock: the age is the transport's, well under pose_max_age (1 s here,
    for a loaded machine), a replayed pose of 5 s ago far above it."""
    with running_node("controller", params={"pose_max_age": 1.0}, log_path=str(tmp_path / "c.log")), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        listener.poses = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0, 20.0)
        now = listener.node.get_clock().now().nanoseconds
        stale = pose_msg(C_M_O)
        stale.header.stamp = time_of(now - 5 * S)  # a replayed pose of 5 s ago
        assert not np.any(twist_to_array(answer(listener, stale).twist))
        fresh = pose_msg(C_M_O)
        fresh.header.stamp = listener.node.get_clock().now().to_msg()
        np.testing.assert_allclose(twist_to_array(answer(listener, fresh, timeout=0.9).twist), expected_twist("task_function"), atol=1e-6)


def source_process(name: str, x: float, log) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-u", str(ROOT + "/test/pose_source.py"), name, str(x)], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


def test_one_source_followed_second_ignored_by_name_until_the_first_dies(tmp_path):
    """Two real publisher processes: A (target at x = +0.2 m: vx > 0) first, then B (x = -0.2 m: vx < 0)."""
    log = tmp_path / "controller.log"
    sources = []
    # pose_timeout 1 s: a shared machine can hold a 25 Hz Python publisher up for a few hundred ms
    with running_node("controller", params={"pose_timeout": 1.0}, log_path=str(log)), listening() as listener, \
            open(tmp_path / "sources.log", "w") as source_log:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        vx = lambda: [m.twist.linear.x for m in listener.received("/cmd_twist")]  # noqa: E731
        try:
            sources.append(source_process("source_a", 0.2, source_log))
            assert listener.wait_for(lambda: any(v > 0.25 for v in vx()), 20.0)
            sources.append(source_process("source_b", -0.2, source_log))
            assert listener.wait_for(lambda: listener.node.count_publishers("/target/pose") == 2, 20.0)
            # B publishes 25 poses a second meanwhile: the controller says it ignores them, and goes
            # on answering A's (waited for as events, not for a duration a loaded machine may stretch)
            assert listener.wait_for(lambda: "/target/pose from /source_b ignored: following /source_a" in log.read_text(), 20.0)
            answered = len(vx())
            assert listener.wait_for(lambda: sum(v > 0.25 for v in vx()[answered:]) >= 20, 20.0)
            while_a = vx()
            assert not any(v < 0.0 for v in while_a), while_a
            listener.messages["/cmd_twist"].clear()
            sources[0].kill()
            killed = time.monotonic()
            assert listener.wait_for(lambda: any(v < -0.25 for v in vx()), 10.0)
            # not before pose_timeout; after it, the kill, DDS and a loaded machine's scheduling
            assert 1.0 - 0.1 < time.monotonic() - killed < 1.0 + 3.0
            after = vx()
            switch = next(i for i, v in enumerate(after) if v < -0.25)
            assert not any(v > 0.0 for v in after[switch:])
            assert "/target/pose: following /source_b" in log.read_text()
        finally:
            for process in sources:
                stop(process)


@contextlib.contextmanager
def joint_velocity_controller(log):
    """A controller of output joint_velocity (pose_max_age 1 s: a loaded machine), and a listener of its
    joint commands that publishes poses on `listener.poses` and joint states on `listener.joints`."""
    with running_node("controller", params={"output": "joint_velocity", "pose_max_age": 1.0}, log_path=str(log)) as process, \
            listening() as listener:
        listener.subscribe("/joint_velocity_controller/commands", Float64MultiArray, RELIABLE)
        listener.poses = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        listener.joints = listener.publisher("/joint_states", JointState, RELIABLE)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0 and listener.joints.get_subscription_count() > 0, 20.0)
        yield process, listener


def joint_command_after(listener, state: JointState, accept: Callable[[np.ndarray], bool] = lambda qdot: True) -> np.ndarray:
    """The first joint command that `accept`s (e.g. np.any: the first non-zero one) answering a pose
    sent after `state`; both are sent again until it comes: the controller's subscriptions are best effort."""
    listener.messages["/joint_velocity_controller/commands"].clear()
    commands = lambda: [m for m in listener.received("/joint_velocity_controller/commands") if accept(np.array(m.data))]  # noqa: E731
    deadline = time.monotonic() + 5.0
    while not commands() and time.monotonic() < deadline:
        listener.joints.publish(state)
        time.sleep(0.05)
        msg = pose_msg(C_M_O)
        msg.header.stamp = listener.node.get_clock().now().to_msg()
        listener.poses.publish(msg)
        listener.wait_for(commands, 0.3)
    assert commands(), "no joint command"
    return np.array(commands()[0].data)


@pytest.mark.parametrize("position,field", [
    ([], "position: 0 values for 6 names"),
    ([0.0, 0.0, 1.0], "position: 3 values for 6 names"),
    ([-0.5, float("nan"), 1.0, 0.0, 0.0, 0.0], "position: non-finite value of joint_2"),
])
def test_bad_joint_state_is_refused_by_field_and_the_controller_goes_on(tmp_path, position, field):
    robot = RobotModel("cartesian6")
    log = tmp_path / "controller.log"
    with joint_velocity_controller(log) as (process, listener):
        bad = JointState(name=robot.joint_names, position=position)
        refused = f"/joint_states refused ({field})"
        deadline = time.monotonic() + 5.0
        while refused not in log.read_text() and time.monotonic() < deadline:
            listener.joints.publish(bad)
            time.sleep(0.1)
        assert refused in log.read_text()
        assert np.all(joint_command_after(listener, bad) == 0.0)
        assert process.poll() is None
        good = JointState(name=robot.joint_names, position=robot.home.tolist())
        qdot = joint_command_after(listener, good, np.any)
        np.testing.assert_allclose(robot.jacobian(robot.home) @ qdot, expected_twist("task_function"), atol=1e-6)


def test_watchdog_rate_set_at_run_time_takes_effect(tmp_path):
    params = {"pose_timeout": 0.1, "pose_max_age": 1.0}  # a loaded machine may deliver the pose late
    with running_node("controller", params=params, log_path=str(tmp_path / "c.log")), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        listener.poses = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        params = AsyncParameterClient(listener.node, "/controller")
        assert params.wait_for_services(timeout_sec=20.0)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0, 20.0)

        def zero_rate() -> float:
            """Rate [Hz] of the watchdog's zero commands over 1.5 s once no pose comes."""
            msg = pose_msg(C_M_O)
            msg.header.stamp = listener.node.get_clock().now().to_msg()
            answer(listener, msg)
            time.sleep(0.5)  # past pose_timeout
            start = len(listener.received("/cmd_twist"))
            time.sleep(1.5)
            return (len(listener.received("/cmd_twist")) - start) / 1.5

        assert 20.0 <= zero_rate() <= 27.0  # 25 Hz, the default
        future = params.set_parameters([Parameter("watchdog_rate", value=4.0)])
        assert listener.wait_for(future.done, 5.0) and future.result().results[0].successful
        assert 3.0 <= zero_rate() <= 5.0


def test_joint_state_of_other_joints_is_ignored_and_the_last_good_one_kept(tmp_path):
    """A gripper's /joint_states on the same topic: it names none of the arm's joints."""
    robot = RobotModel("cartesian6")
    log = tmp_path / "controller.log"
    with joint_velocity_controller(log) as (_, listener):
        good = JointState(name=robot.joint_names, position=robot.home.tolist())
        gripper = JointState(name=["finger_joint"], position=[0.01])
        deadline = time.monotonic() + 5.0
        while "/joint_states ignored (name: no joint_1" not in log.read_text() and time.monotonic() < deadline:
            listener.joints.publish(good)
            listener.joints.publish(gripper)
            time.sleep(0.1)
        assert "/joint_states ignored (name: no joint_1, joint_2, joint_3, joint_4, joint_5, joint_6)" in log.read_text()
        qdot = joint_command_after(listener, gripper)  # the gripper's the last message on the topic
        np.testing.assert_allclose(robot.jacobian(robot.home) @ qdot, expected_twist("task_function"), atol=1e-6)


def test_clock_going_back_after_a_pose_commands_zero(tmp_path):
    """A restarted sim: sim time jumps from 50 s back to 1 s and runs on; no pose comes. The last
    pose is of another run: the watchdog commands zero (its age is negative, never above
    pose_timeout)."""
    log = tmp_path / "controller.log"
    T = 50 * S
    restart = [None]  # wall time of the restart; from then on the clock runs from 1 s at wall pace
    clock_ns = lambda: T if restart[0] is None else S + round((time.monotonic() - restart[0]) * S)  # noqa: E731
    with controller_on_test_clock(log, clock_ns) as listener:
        act_on_pose_at(listener, T)
        restart[0] = time.monotonic()
        listener.messages["/cmd_twist"].clear()
        zero = lambda: any(not np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
        assert listener.wait_for(zero, 3.0), "no zero command after the clock went back"
    assert "the clock went back" in log.read_text()


def test_clock_timeout_off_commands_nothing_on_a_still_clock_and_set_at_run_time_zeroes(tmp_path):
    """Lockstep's clock stands still while a frame is being answered: with clock_timeout 0 (off, the
    default) a still clock never zeroes the command in force; set to 0.3 s at run time, the check
    starts and commands zero once the clock has stood still that long."""
    log = tmp_path / "controller.log"
    T = 50 * S
    with controller_and_parameters(log, lambda: T) as (listener, params):
        act_on_pose_at(listener, T)
        listener.messages["/cmd_twist"].clear()
        time.sleep(1.0)  # the clock stands at T all along
        assert listener.received("/cmd_twist") == [], "a command with clock_timeout off and no pose"
        set_parameter(listener, params, "clock_timeout", 0.3)
        zero = lambda: any(not np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
        assert listener.wait_for(zero, 3.0), "no zero command on a still clock after clock_timeout was set"
        # turned off again: the zeros at watchdog_rate stop
        set_parameter(listener, params, "clock_timeout", 0.0)
        time.sleep(0.2)  # a zero published before the set may still be on its way
        listener.messages["/cmd_twist"].clear()
        time.sleep(1.0)
        assert listener.received("/cmd_twist") == [], "zero commands with clock_timeout off"
    text = log.read_text()
    assert "the clock has not advanced" in text and text.count("the clock has not advanced") == 1


def test_a_clock_timeout_change_while_the_clock_stands_keeps_the_zeros_and_the_moves_again_line(tmp_path):
    """docs/design.md: zero commands at watchdog_rate once the clock has stood still
    clock_timeout, until it moves again. A run-time change of clock_timeout (0.3 -> 0.4 s) while the
    clock stands must not end those zeros, nor lose 'the clock moves again' when it moves."""
    log = tmp_path / "controller.log"
    now = [50 * S]
    with controller_and_parameters(log, lambda: now[0]) as (listener, params):
        set_parameter(listener, params, "clock_timeout", 0.3)
        act_on_pose_at(listener, now[0])
        assert listener.wait_for(lambda: "the clock has not advanced" in log.read_text(), 5.0)
        set_parameter(listener, params, "clock_timeout", 0.4)
        listener.messages["/cmd_twist"].clear()
        # 25 Hz zeros while the clock stands: some dozens within 1.5 s
        zeros = lambda: len(listener.received("/cmd_twist")) >= 10  # noqa: E731
        assert listener.wait_for(zeros, 1.5), f"{len(listener.received('/cmd_twist'))} zero commands after the change"
        now[0] += S // 25
        assert listener.wait_for(lambda: "the clock moves again" in log.read_text(), 3.0), "no 'the clock moves again' line"


def test_sets_of_clock_timeout_while_the_clock_stands_do_not_postpone_its_zero(tmp_path):
    """The zero is due clock_timeout after the clock's last change. A set of
    clock_timeout (here the same 0.5 s, every 0.2 s, as a tuning script or a param load would) must
    not restart that wait: the clock standing still 2 s with a command in force must give a zero."""
    log = tmp_path / "controller.log"
    now = [50 * S]
    with controller_and_parameters(log, lambda: now[0]) as (listener, params):
        set_parameter(listener, params, "clock_timeout", 0.5)
        act_on_pose_at(listener, now[0], every=0.1)
        listener.messages["/cmd_twist"].clear()  # the zeros for poses taken before the clock, if any
        zero = lambda: any(not np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
        stood = time.monotonic()
        while not zero() and time.monotonic() - stood < 2.0:
            set_parameter(listener, params, "clock_timeout", 0.5)
            listener.wait_for(zero, 0.2)
        assert zero(), "no zero: each set of clock_timeout restarted the wait"


def test_robot_changed_at_run_time_commands_zero_until_its_joint_states(tmp_path):
    """/joint_states still name cartesian6's joints after `robot` is set to panda: the 6 old
    positions are not the panda's 7. Zero joint commands of the panda's size, and no failure."""
    cartesian6, panda = RobotModel("cartesian6"), RobotModel("panda")
    log = tmp_path / "controller.log"
    with joint_velocity_controller(log) as (process, listener):
        params = AsyncParameterClient(listener.node, "/controller")
        assert params.wait_for_services(timeout_sec=20.0)
        state = JointState(name=cartesian6.joint_names, position=cartesian6.home.tolist())
        qdot = joint_command_after(listener, state, np.any)
        np.testing.assert_allclose(cartesian6.jacobian(cartesian6.home) @ qdot, expected_twist("task_function"), atol=1e-6)
        future = params.set_parameters([Parameter("robot", value="panda")])
        assert listener.wait_for(future.done, 5.0) and future.result().results[0].successful
        joint_command_after(listener, state, lambda qdot: qdot.shape == (panda.dof,))  # none came before the fix
        commands = [np.array(m.data) for m in listener.received("/joint_velocity_controller/commands")]
        assert all(not np.any(qdot) for qdot in commands if qdot.shape == (panda.dof,))
        assert process.poll() is None
    text = log.read_text()
    assert "no good /joint_states yet" in text and "callback of" not in text


def test_a_source_of_fresh_stamped_garbage_does_not_keep_a_good_one_out(tmp_path):
    """Publisher A, heard first, sends NaN poses stamped now (50 Hz); B good ones (25 Hz). A's poses
    are refused: they do not keep A followed, and B is followed within pose_timeout."""
    log = tmp_path / "controller.log"
    with running_node("controller", params={"pose_max_age": 1.0}, log_path=str(log)), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        garbage = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        good = listener.publisher("/target/pose", PoseStamped, RELIABLE)
        assert listener.wait_for(lambda: garbage.get_subscription_count() > 0 and good.get_subscription_count() > 0, 20.0)

        def pose(c_M_o: np.ndarray) -> PoseStamped:
            msg = pose_msg(c_M_o)
            msg.header.stamp = listener.node.get_clock().now().to_msg()
            return msg

        nan = C_M_O.copy()
        nan[0, 3] = np.nan
        moving = lambda: any(np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
        for _ in range(10):  # A alone first: it is the source followed
            garbage.publish(pose(nan))
            time.sleep(0.02)
        assert listener.wait_for(lambda: "/target/pose refused, non-finite" in log.read_text(), 2.0)
        deadline = time.monotonic() + 3.0
        while not moving() and time.monotonic() < deadline:
            garbage.publish(pose(nan))
            listener.wait_for(moving, 0.02)
            garbage.publish(pose(nan))
            good.publish(pose(C_M_O))
            listener.wait_for(moving, 0.02)
        assert moving(), "the good source was never followed"
        command = next(m for m in listener.received("/cmd_twist") if np.any(twist_to_array(m.twist)))
        np.testing.assert_allclose(twist_to_array(command.twist), expected_twist("task_function"), atol=1e-6)


def test_a_stale_source_then_a_fresh_one_are_both_logged_as_followed(tmp_path):
    """A (stale poses) is taken on first, B (fresh) at its first pose, well within a second: each
    handover is logged (per publisher, not one line a second for all)."""
    log = tmp_path / "controller.log"
    with running_node("controller", log_path=str(log)), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        stale, fresh = Listener("stale_source"), Listener("fresh_source")
        try:
            publishers = [source.publisher("/target/pose", PoseStamped, RELIABLE) for source in (stale, fresh)]
            assert listener.wait_for(lambda: all(p.get_subscription_count() > 0 for p in publishers), 20.0)
            old = pose_msg(C_M_O)
            old.header.stamp = time_of(listener.node.get_clock().now().nanoseconds - 5 * S)
            deadline = time.monotonic() + 5.0
            while "/target/pose refused, stale" not in log.read_text() and time.monotonic() < deadline:
                publishers[0].publish(old)  # best effort: sent until it is heard
                time.sleep(0.05)
            moving = lambda: any(np.any(twist_to_array(m.twist)) for m in listener.received("/cmd_twist"))  # noqa: E731
            deadline = time.monotonic() + 3.0
            while not moving() and time.monotonic() < deadline:
                msg = pose_msg(C_M_O)
                msg.header.stamp = listener.node.get_clock().now().to_msg()
                publishers[1].publish(msg)
                listener.wait_for(moving, 0.05)
            assert moving(), "the fresh source was not followed"
        finally:
            stale.close()
            fresh.close()
    text = log.read_text()
    # a line may name its source by gid: a node is discovered after its endpoints
    assert text.count("/target/pose: following ") == 2, text
    assert "callback of" not in text
