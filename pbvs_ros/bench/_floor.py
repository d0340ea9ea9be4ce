"""The graph with no work: the baseline of `pbvs bench loop` (`floor_*`).

`python -m pbvs_ros.bench._floor ROLE [options] [--ros-args ...]`, ROLE one of the four nodes of the
loop, or `composed`: the four in one process on one executor, as pbvs_ros.nodes.composed runs the
real ones. Each stand-in has the real node's subscriptions and per-frame publications, with their message
types and QoS, and sim time (use_sim_time, as config/pbvs.yaml gives every node, the sim included,
so that /clock reaches each of them as it reaches the real ones), but does nothing with a message beyond building the next: the sim publishes each frame's
clock, joint states, camera info, true pose and an image of the camera's size (all zero) and waits
for the command stamped with it; the detector answers an image with LED_COUNT points, the pose
estimator points with a pose, the controller a pose with a twist (and runs the real one's 25 Hz
watchdog timer, on sim time, with nothing in it). The messages have the real ones' sizes (the
same frame id, point count, joint count, array lengths); the subscriptions the real nodes take
with their publisher's identity (the sim's commands, the controller's poses) are
AttributedSubscriptions here too. What the loop then costs is rclpy's and DDS's share alone.
The sim stand-in runs frames until it is stopped, as the real one in a bench.
"""
from __future__ import annotations

import argparse
import array
import sys
import time

from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros import names
from pbvs_ros.nodes._attributed import AttributedSubscription
from pbvs_ros.nodes._first_readers import FirstReaders
from pbvs_ros.nodes._ros import CAMERA_FRAME, main_for_nodes, make_executor, running

COMPOSED = "composed"  # all four in one process
ROLES = ("sim", "led_detector", "pose_estimator", "controller", COMPOSED)
LED_COUNT = 4  # the paper's target
WATCHDOG_RATE_HZ = 25.0  # the controller's watchdog_rate default
ANSWER_TIMEOUT = 1.0  # [s, wall] the sim waits for a frame's command before the next frame
# the real nodes' QoS (pbvs_ros.nodes.*): reliable or best effort, keep last, volatile
SIM_SMALL_DEPTH = 100  # sim.SMALL_TOPIC_DEPTH: clock, joint states, camera info, truth


def qos(reliable: bool, depth: int = 10) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, durability=DurabilityPolicy.VOLATILE,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pbvs_ros.bench._floor")
    parser.add_argument("role", choices=ROLES)
    parser.add_argument("--period-ns", type=int, default=20_000_000, help="sim: stamp of frame k = k PERIOD_NS")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--joints", type=int, default=6)
    parser.add_argument("--image-readers", type=int, default=1, help="sim: image subscriptions to wait for before frame 0")
    parser.add_argument("--command-readers", type=int, default=0,
                        help="composed: matched readers of the command publisher in the process to wait for before frame 0")
    parser.add_argument("--reliable-image", action="store_true", help="led_detector: image_qos reliable")
    return parser.parse_args(argv)


class StandIn(Node):
    """One of the loop's nodes, its topics without its work."""

    def __init__(self, options: argparse.Namespace) -> None:
        super().__init__(f"pbvs_bench_floor_{options.role}", parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.options = options
        getattr(self, f"_{options.role}")()

    def _sim(self) -> None:
        small, image = qos(True, SIM_SMALL_DEPTH), qos(True)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK, small)
        self.joint_pub = self.create_publisher(JointState, names.JOINT_STATES, small)
        self.info_pub = self.create_publisher(CameraInfo, names.CAMERA_INFO, small)
        self.image_pub = self.create_publisher(Image, names.IMAGE, image)
        self.truth_pub = self.create_publisher(PoseStamped, names.TRUE_POSE, small)
        self.answered = -1  # the stamp [ns] of the latest command
        self.twist_sub = AttributedSubscription(self, TwistStamped, names.CMD_TWIST, self._on_twist, image)
        AttributedSubscription(self, Float64MultiArray, names.JOINT_COMMANDS, lambda msg, publisher, arrival: None, image)
        self.pixels = bytes(self.options.width * self.options.height)
        self.info = CameraInfo(width=self.options.width, height=self.options.height, distortion_model="plumb_bob",
                               d=[0.0] * 5, k=[0.0] * 9, r=[0.0] * 9, p=[0.0] * 12)

    def _on_twist(self, msg: TwistStamped, publisher: bytes, arrival_ns: int) -> None:
        self.answered = max(self.answered, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def publish_frame(self, stamp_ns: int) -> None:
        """What the real sim publishes for a frame, in its order, the image last."""
        stamp = Clock().clock
        stamp.sec, stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.clock_pub.publish(Clock(clock=stamp))
        joints = JointState()
        joints.header.stamp = stamp
        joints.name = [f"joint_{i + 1}" for i in range(self.options.joints)]
        joints.position = [0.0] * self.options.joints
        joints.velocity = [0.0] * self.options.joints
        self.joint_pub.publish(joints)
        self.info.header.stamp, self.info.header.frame_id = stamp, CAMERA_FRAME
        self.info_pub.publish(self.info)
        truth = PoseStamped()
        truth.header.stamp, truth.header.frame_id = stamp, CAMERA_FRAME
        truth.pose.orientation.w = 1.0
        self.truth_pub.publish(truth)
        image = Image()
        image.header.stamp, image.header.frame_id = stamp, CAMERA_FRAME
        image.height, image.width, image.encoding, image.step = self.options.height, self.options.width, "mono8", self.options.width
        data = array.array("B")
        data.frombytes(self.pixels)
        image.data = data
        self.image_pub.publish(image)

    def _led_detector(self) -> None:
        points_out = FirstReaders(self, PolygonStamped, names.LED_POINTS, qos(True))

        def on_image(msg: Image) -> None:
            points = PolygonStamped()
            points.header = msg.header
            points.polygon.points = [Point32(x=float(i), y=float(i), z=1.0) for i in range(LED_COUNT)]
            points_out.publish(points)

        self.create_subscription(Image, names.IMAGE, on_image, qos(self.options.reliable_image))

    def _pose_estimator(self) -> None:
        pose_out = FirstReaders(self, PoseStamped, names.TARGET_POSE, qos(True))

        def on_points(msg: PolygonStamped) -> None:
            pose = PoseStamped(header=msg.header)
            pose.pose.position.z, pose.pose.orientation.w = 1.0, 1.0
            pose_out.publish(pose)

        self.create_subscription(CameraInfo, names.CAMERA_INFO, lambda msg: None, qos(False))
        self.create_subscription(PolygonStamped, names.LED_POINTS, on_points, qos(False))

    def _controller(self) -> None:
        twist_out = FirstReaders(self, TwistStamped, names.CMD_TWIST, qos(True))
        FirstReaders(self, Float64MultiArray, names.JOINT_COMMANDS, qos(True))
        AttributedSubscription(self, PoseStamped, names.TARGET_POSE,
                               lambda msg, publisher, arrival: twist_out.publish(TwistStamped(header=msg.header)), qos(False))
        self.create_subscription(JointState, names.JOINT_STATES, lambda msg: None, qos(False))
        self.create_timer(1.0 / WATCHDOG_RATE_HZ, lambda: None)


def run_frames(sim: StandIn, executor, commands: list) -> None:
    """The sim stand-in's frames in lockstep, as the real sim runs them, until stopped; frame 0 also
    waits for the command publishers of its process (`commands`, composed) to match their readers."""
    while running(sim) and not (sim.image_pub.get_subscription_count() >= sim.options.image_readers
                                and sim.twist_sub.get_publisher_count() >= 1
                                and all(p.get_subscription_count() >= sim.options.command_readers for p in commands)):
        executor.spin_once(timeout_sec=0.05)
    settle = time.monotonic() + 1.0  # the other matches (clock, camera info, joint states) a little later
    while running(sim) and time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.05)
    k = 0
    while running(sim):
        stamp_ns = k * sim.options.period_ns
        k += 1
        sim.publish_frame(stamp_ns)
        deadline = time.monotonic() + ANSWER_TIMEOUT
        while running(sim) and sim.answered < stamp_ns and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))


def run(nodes: list[StandIn]) -> None:
    """Spin the stand-ins on one executor; the sim's frames drive it where the sim is among them."""
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    sim = next((node for node in nodes if node.options.role == "sim"), None)
    if sim is not None:
        commands = [p for node in nodes if node is not sim for p in node.publishers if p.topic_name.endswith(names.CMD_TWIST)]
        run_frames(sim, executor, commands)
    while running(nodes[0]):
        executor.spin_once(timeout_sec=0.1)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ros_args = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    options = parse(argv[:ros_args])
    # composed: the four in one process, the sim last, as pbvs_ros.nodes.composed holds the real ones
    roles = ("controller", "pose_estimator", "led_detector", "sim") if options.role == COMPOSED else (options.role,)
    stand_ins = [lambda role=role: StandIn(argparse.Namespace(**{**vars(options), "role": role})) for role in roles]
    return main_for_nodes(stand_ins, run, name=f"pbvs_bench_floor_{options.role}")([sys.argv[0], *argv[ros_args:]])


if __name__ == "__main__":
    sys.exit(main())
