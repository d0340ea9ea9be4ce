"""A passive reader for tests across hosts: one JSON line on stdout per message received.

Usage: python test/topic_probe.py NODE TOPIC...  (of the graph's /cmd_twist, /target/pose, /sim/target_pose_true)
Each line: {"topic", "wall_ns" (time.time_ns() at reception: one clock for every network
namespace of the machine), "stamp_ns", "values" (the twist's 6, or the pose's position)}.
Best effort, depth 100: it matches reliable and best-effort publishers alike.
"""
import json
import sys
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy

from rclpy.node import Node

from pbvs_ros import names
from pbvs_ros.nodes._ros import main_for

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
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic in topics:
            self.create_subscription(TYPES[topic], topic, lambda msg, topic=topic: self.print(topic, msg), qos)

    def print(self, topic: str, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        print(json.dumps({"topic": topic, "wall_ns": time.time_ns(), "stamp_ns": stamp, "values": values(msg)}), flush=True)


if __name__ == "__main__":
    name, topics = sys.argv[1], sys.argv[2:]
    sys.argv[1:] = []
    sys.exit(main_for(lambda: Probe(name, topics))())
