"""A node's first output waits for its readers (pbvs_ros.nodes._first_readers), on real DDS.

Each pipeline node gets one input while nobody reads its output; a reader subscribes a second
later. On a held sim clock, as in lockstep before frame 0 is answered, the reader still gets the
answer to that input: without the hold it was sent to nobody and lost, which is how a separate
lockstep run now and then lost frame 0. On a clock that moves on, the controller's held answer is dropped,
not sent late (a command computed from an old pose must not steer the robot), held points and
poses are sent, and the next input is answered; a stop is never dropped; a change of the controller's parameters makes its held
command a stop.
"""
import contextlib
import time

import numpy as np
import pytest
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rosproc import listening, running_node
from sensor_msgs.msg import CameraInfo, Image
from test_perception_nodes import INITIAL, camera_info, key, led_image, led_pixels, stamp

from pbvs_ros.msgconv import matrix_to_pose
from pbvs_ros.nodes._first_readers import HOLD_SECONDS, SETTLE_SECONDS
from pbvs_ros.perception.leds import detect

pytestmark = pytest.mark.dds

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
K = 7  # the input's frame: stamp(K), which the held clock shows
K2 = K + 30  # the frame the clock moves on to (1.2 s later), past every held message's age limit
LATE = 1.0  # [s, wall] the reader subscribes this long after the input
ACCELERATION = 0.5  # [m/s^2, rad/s^2] the controller's limits in the moving-clock case: 0.02 per 40 ms step


def points_of(k: int) -> PolygonStamped:
    """The detector's points of the target at the paper's initial pose, stamped for frame k."""
    msg = PolygonStamped()
    msg.header.stamp, msg.header.frame_id = stamp(k), "camera_optical_frame"
    msg.polygon.points = [Point32(x=float(b.u), y=float(b.v), z=float(b.area)) for b in detect(led_pixels(INITIAL))]
    return msg


def pose_of(k: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp(k), "camera_optical_frame"
    msg.pose = matrix_to_pose(INITIAL)
    return msg


# node: its input topics with their messages of frame k, its output topic and type
CASES = {
    "led_detector": ([("/camera/image_raw", Image, lambda k: led_image(INITIAL, k))], "/leds/points", PolygonStamped),
    "pose_estimator": ([("/camera/camera_info", CameraInfo, camera_info), ("/leds/points", PolygonStamped, points_of)],
                       "/target/pose", PoseStamped),
    "controller": ([("/target/pose", PoseStamped, pose_of)], "/cmd_twist", TwistStamped),
}


def at(k: int) -> tuple[int, int]:
    return stamp(k).sec, stamp(k).nanosec


class Late:
    """A node on sim time from a test clock, its inputs' publishers, and a reader of its output
    that subscribes only when `subscribe` is called."""

    def __init__(self, name: str, listener) -> None:
        self.listener = listener
        inputs, self.output, self.output_type = CASES[name]
        self.clock = listener.publisher("/clock", Clock, RELIABLE)
        self.inputs = [(listener.publisher(topic, msg_type, RELIABLE), make) for topic, msg_type, make in inputs]
        self.params = AsyncParameterClient(listener.node, f"/{name}")
        assert listener.wait_spinning([f"/{name}"], 30.0), f"{name} never answered its parameter services"
        assert listener.wait_for(lambda: all(p.get_subscription_count() for p, _ in self.inputs) and self.clock.get_subscription_count(), 10.0)

    def clock_at(self, k: int) -> None:
        for _ in range(5):  # the node clock reads frame k's stamp before anything else comes
            self.clock.publish(Clock(clock=stamp(k)))
            time.sleep(0.05)

    def send(self, k: int) -> None:
        for publisher, make in self.inputs:
            publisher.publish(make(k))
            time.sleep(0.1)

    def subscribe(self) -> None:
        self.listener.subscribe(self.output, self.output_type, RELIABLE)

    def stamps(self) -> list[tuple[int, int]]:
        return [key(msg.header) for msg in self.listener.received(self.output)]


@contextlib.contextmanager
def started(name: str, tmp_path, params: dict | None = None):
    """`name` in its own process on sim time, and a Late around it."""
    with running_node(name, params={"use_sim_time": True, **(params or {})}, log_path=str(tmp_path / f"{name}.log")), \
            listening(name="first_readers_test") as listener:
        yield Late(name, listener)


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_first_output_reaches_a_reader_that_matches_late_on_a_held_clock(name, tmp_path):
    with started(name, tmp_path) as late:
        late.clock_at(K)
        late.send(K)
        time.sleep(LATE)  # nobody reads the output yet: without the hold it went to nobody
        late.subscribe()
        late.listener.wait_for(lambda: bool(late.stamps()), HOLD_SECONDS + 2.0)
        assert late.stamps() == [at(K)], (tmp_path / f"{name}.log").read_text()[-2000:]


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_held_command_is_dropped_not_sent_late_once_the_clock_moved_on(name, tmp_path):
    """Held points and poses are sent all the same: the controller refuses a stale pose itself."""
    # the controller: no watchdog nor clock-check zero in between, whose stop would also ramp from rest
    limits = {"max_linear_acceleration": ACCELERATION, "max_angular_acceleration": ACCELERATION,
              "pose_timeout": 10.0, "clock_timeout": 0.0} if name == "controller" else {}
    log = tmp_path / f"{name}.log"
    with started(name, tmp_path, limits) as late:
        late.clock_at(K)
        late.send(K)
        time.sleep(LATE / 2)
        late.clock_at(K2)  # the clock moves on while the output is held
        late.subscribe()
        time.sleep(SETTLE_SECONDS + 1.0)  # the reader matched and settled: the held output is dropped by now
        late.send(K2)
        assert late.listener.wait_for(lambda: at(K2) in late.stamps(), 10.0), log.read_text()[-2000:]
        if name != "controller":
            assert late.stamps() == [at(K), at(K2)], log.read_text()[-2000:]
            return
        assert at(K) not in late.stamps()
        assert "held first message(s) dropped, unsent: more than" in log.read_text()
        if name == "controller":
            # the robot got nothing before: the first command it gets ramps from rest, as the limits allow
            twist = next(msg.twist for msg in late.listener.received(late.output) if key(msg.header) == at(K2))
            linear = np.linalg.norm([twist.linear.x, twist.linear.y, twist.linear.z])
            angular = np.linalg.norm([twist.angular.x, twist.angular.y, twist.angular.z])
            assert 0.0 < linear <= ACCELERATION * 0.04 + 1e-9 and angular <= ACCELERATION * 0.04 + 1e-9, (linear, angular)


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_parameter_change_makes_the_held_command_a_stop_and_leaves_points_and_poses(name, tmp_path):
    """The controller's held command was computed with the old values (enabled, say): a stop with
    its stamp answers the frame instead. Points and poses answered their frames as any in flight."""
    parameter = {"controller": ("enabled", False), "led_detector": ("threshold", 200), "pose_estimator": ("method", "sqpnp")}[name]
    log = tmp_path / f"{name}.log"
    with started(name, tmp_path) as late:
        late.clock_at(K)
        late.send(K)
        done = late.params.set_parameters([Parameter(parameter[0], value=parameter[1])])
        assert late.listener.wait_for(done.done, 10.0) and done.result().results[0].successful
        time.sleep(LATE / 2)
        late.subscribe()
        assert late.listener.wait_for(lambda: bool(late.stamps()), HOLD_SECONDS + 2.0), log.read_text()[-2000:]
        time.sleep(0.5)
        assert late.stamps() == [at(K)], log.read_text()[-2000:]
        if name == "controller":  # not the disabled controller's full-speed command
            assert not np.any(twist_array(late.listener.received(late.output)[0]))
            assert "1 held first message(s) replaced by a stop, unsent: parameters changed: enabled" in log.read_text()


def test_a_parameter_set_to_its_value_changes_nothing_held(tmp_path):
    with started("controller", tmp_path) as late:
        late.clock_at(K)
        late.send(K)
        done = late.params.set_parameters([Parameter("enabled", value=True)])
        assert late.listener.wait_for(done.done, 10.0) and done.result().results[0].successful
        time.sleep(LATE / 2)
        late.subscribe()
        assert late.listener.wait_for(lambda: bool(late.stamps()), HOLD_SECONDS + 2.0)
        assert late.stamps() == [at(K)] and np.any(twist_array(late.listener.received(late.output)[0]))


def test_a_held_stop_is_sent_whatever_its_age_after_the_command_before_it(tmp_path):
    """A stale pose is answered by a stop stamped like it, out of age by definition: dropping it
    would leave the robot on the command before it."""
    log = tmp_path / "controller.log"
    with started("controller", tmp_path, {"clock_timeout": 0.0}) as late:
        late.clock_at(K)
        late.send(K)  # acted on: a command, held
        late.send(K - 30)  # 1.2 s old: refused, a stop stamped K - 30, held
        time.sleep(LATE / 2)
        late.subscribe()
        assert late.listener.wait_for(lambda: len(late.stamps()) >= 2, HOLD_SECONDS + 2.0), log.read_text()[-2000:]
        time.sleep(0.5)
        got = late.listener.received(late.output)
        assert late.stamps() == [at(K), at(K - 30)], log.read_text()[-2000:]
        assert np.any(twist_array(got[0])) and not np.any(twist_array(got[1]))
        assert "refused, stale" in log.read_text()


def twist_array(msg: TwistStamped) -> np.ndarray:
    t = msg.twist
    return np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z])


OTHER_TYPE_READER = """
import rclpy, sys
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("other_type_reader")
node.create_subscription(String, "/leds/points", lambda msg: None, 10)
print("ready", flush=True)
rclpy.spin(node)
"""


def test_readers_that_cannot_match_do_not_hold_the_first_output(tmp_path):
    import subprocess
    import sys

    log = tmp_path / "led_detector.log"
    # a reader of another type (a process of its own: one participant cannot hold two types on a topic)
    other = subprocess.Popen([sys.executable, "-c", OTHER_TYPE_READER], stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "ready"
        held_by_nothing(log)
    finally:
        other.kill()
        other.wait()
    assert "first messages sent after" not in log.read_text(), log.read_text()


def held_by_nothing(log) -> None:
    """The detector's first points reach a compatible reader next to a transient-local one (which
    cannot match a volatile writer) and one of another type, with no hold waiting for those two."""
    from rclpy.qos import DurabilityPolicy

    with started("led_detector", log.parent) as late:
        late.listener.node.create_subscription(PolygonStamped, "/leds/points", lambda msg: None,
                                               QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        late.subscribe()
        late.clock_at(K)
        late.send(K)
        assert late.listener.wait_for(lambda: bool(late.stamps()), HOLD_SECONDS + 2.0)
        time.sleep(HOLD_SECONDS + 0.5)  # a hold for the two would have ended now, with its warning
        assert late.stamps() == [at(K)]


def test_compatible_readers_counts_the_subscriptions_a_writer_can_match():
    from rclpy.qos import DurabilityPolicy

    from pbvs_ros.nodes._first_readers import compatible_readers

    with listening(name="first_readers_writer") as writer, listening(name="first_readers_readers") as readers:
        publisher = writer.node.create_publisher(PolygonStamped, "/first_readers/points", RELIABLE)
        assert compatible_readers(writer.node, publisher) == 0
        for reliability in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
            for durability in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
                readers.node.create_subscription(PolygonStamped, "/first_readers/points", lambda msg: None,
                                                 QoSProfile(depth=1, reliability=reliability, durability=durability))
        # the two volatile ones match the reliable, volatile writer; the transient-local ones cannot
        assert writer.wait_for(lambda: publisher.get_subscription_count() == 2, 10.0)
        assert compatible_readers(writer.node, publisher) == 2
