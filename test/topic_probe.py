"""A passive reader for tests across hosts: one JSON line on stdout per message received.

Usage: python test/topic_probe.py NODE TOPIC...  (of the graph's /cmd_twist, /target/pose, /sim/target_pose_true)
Each line: {"topic", "published_ns" (the publisher's DDS source timestamp: its wall clock, one
clock for every network namespace of the machine), "stamp_ns", "values" (the twist's 6, or the
pose's position)}. Reliable, depth 100, as the graph's publishers of those topics: on the
publisher's own host it gets every message sent.
"""
import json
import sys

import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from pbvs_ros import names
from pbvs_ros.stopping import StopSignals, watch_parent

TYPES = {names.resolve(names.CMD_TWIST): TwistStamped, names.resolve(names.TARGET_POSE): PoseStamped,
         names.resolve(names.TRUE_POSE): PoseStamped}


def values(msg) -> list[float]:
    if isinstance(msg, TwistStamped):
        t = msg.twist
        return [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]
    p = msg.pose.position
    return [p.x, p.y, p.z]


class Probe(Node):
    def __init__(self, name: str, topics: list[str]) -> None:
        super().__init__(name)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for topic in topics:
            self.create_subscription(TYPES[topic], topic, lambda msg, info, topic=topic: self.print(topic, msg, info), qos)

    def print(self, topic: str, msg, info) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        line = {"topic": topic, "published_ns": info["source_timestamp"], "stamp_ns": stamp, "values": values(msg)}
        print(json.dumps(line), flush=True)


def main(name: str, topics: list[str]) -> int:
    # the SingleThreadedExecutor: rclpy 7.1.6's EventsExecutor refuses callbacks that take MessageInfo
    with StopSignals() as stopped:
        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        node = Probe(name, topics)
        watch_parent()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while stopped.received is None:
            executor.spin_once(timeout_sec=0.05)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))
