"""A node's first output waits for its readers (pbvs_ros.nodes._first_readers), on real DDS.

Each pipeline node gets one input while nobody reads its output; a reader subscribes a second
later. On a held sim clock, as in lockstep before frame 0 is answered, the reader still gets the
answer to that input: without the hold it was sent to nobody and lost, which is how a separate
lockstep run now and then lost frame 0. On a clock that moves on, the held answer is dropped,
not sent late: a command computed from an old pose must not steer the robot.
"""
import time

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rosproc import listening, running_node
from sensor_msgs.msg import CameraInfo, Image
from test_perception_nodes import INITIAL, camera_info, key, led_image, led_pixels, stamp

from pbvs_ros.msgconv import matrix_to_pose
from pbvs_ros.nodes._first_readers import HOLD_SECONDS
from pbvs_ros.perception.leds import detect

pytestmark = pytest.mark.dds

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
K = 7  # the input's frame: stamp(K), which the held clock shows
LATE = 1.0  # [s, wall] the reader subscribes this long after the input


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


# node, its input topics and messages of frame K, its output topic and type
CASES = {
    "led_detector": ([("/camera/image_raw", Image, lambda: led_image(INITIAL, K))], "/leds/points", PolygonStamped),
    "pose_estimator": ([("/camera/camera_info", CameraInfo, lambda: camera_info(K)), ("/leds/points", PolygonStamped, lambda: points_of(K))],
                       "/target/pose", PoseStamped),
    "controller": ([("/target/pose", PoseStamped, lambda: pose_of(K))], "/cmd_twist", TwistStamped),
}


def answer_to_a_late_reader(name: str, clock_moves: bool, tmp_path) -> list:
    """The outputs a reader subscribed LATE after `name`'s one input gets (on a clock held at frame K
    or moving with wall time)."""
    inputs, output, output_type = CASES[name]
    with running_node(name, params={"use_sim_time": True}, log_path=str(tmp_path / f"{name}.log")), listening(name="first_readers_test") as listener:
        clock = listener.publisher("/clock", Clock, RELIABLE)
        publishers = [(listener.publisher(topic, msg_type, RELIABLE), make) for topic, msg_type, make in inputs]
        assert listener.wait_spinning([f"/{name}"], 30.0), f"{name} never answered its parameter services"
        assert listener.wait_for(lambda: all(p.get_subscription_count() for p, _ in publishers) and clock.get_subscription_count(), 10.0)
        now = stamp(K)
        for _ in range(5):  # the node clock reads frame K's stamp before the input comes
            clock.publish(Clock(clock=now))
            time.sleep(0.05)
        for publisher, make in publishers:
            publisher.publish(make())
            time.sleep(0.1)
        start = time.monotonic()
        while time.monotonic() - start < LATE:
            if clock_moves:
                ns = now.sec * 1_000_000_000 + now.nanosec + round((time.monotonic() - start) * 1e9)
                clock.publish(Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
            time.sleep(0.02)
        listener.subscribe(output, output_type, RELIABLE)
        listener.wait_for(lambda: bool(listener.received(output)), HOLD_SECONDS + 2.0)
        return listener.received(output)


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_first_output_reaches_a_reader_that_matches_late_on_a_held_clock(name, tmp_path):
    got = answer_to_a_late_reader(name, clock_moves=False, tmp_path=tmp_path)
    assert [key(msg.header) for msg in got] == [(stamp(K).sec, stamp(K).nanosec)], (tmp_path / f"{name}.log").read_text()[-2000:]


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_held_output_is_dropped_not_sent_late_once_the_clock_moved_on(name, tmp_path):
    got = answer_to_a_late_reader(name, clock_moves=True, tmp_path=tmp_path)
    # the controller's watchdog then commands zero, stamped with the clock: not the held answer
    assert (stamp(K).sec, stamp(K).nanosec) not in [key(msg.header) for msg in got]
