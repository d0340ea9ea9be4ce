"""The HD stream of `pbvs bench bag` in a process of its own, so that its participant takes the
Fast DDS profile of the part being measured (FASTRTPS_DEFAULT_PROFILES_FILE is read when a
participant is created: the bench's own, made by rclpy.init, cannot change it).

Usage: python -m pbvs_ros.bench._hd_publisher TOPIC FRAMES. Publishes reliable KEEP_LAST 10, as a
camera driver; prints `ready` once a subscription is matched, publishes the FRAMES images paced
at 30 Hz on wall time when it reads `go` on stdin, prints `done SECONDS LATE_FRAMES`, and exits
when stdin closes (the reliable writer keeps its history for late acknowledgements until then).
"""
import sys
import time

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from pbvs_ros.bench.bag import HD_PUBLISHER_DEPTH, hd_template, publish_hd
from pbvs_ros.stopping import watch_parent


def main(topic: str, frames: int) -> int:
    rclpy.init()
    watch_parent()  # SIGTERM (the default action: exit) when the bench is gone
    node = rclpy.create_node("pbvs_bench_hd_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=HD_PUBLISHER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    publisher = node.create_publisher(Image, topic, qos)
    template = hd_template()
    try:
        while publisher.get_subscription_count() < 1:
            time.sleep(0.01)
        print("ready", flush=True)
        if sys.stdin.readline().strip() == "go":
            seconds, late = publish_hd(publisher, template, frames)
            print(f"done {seconds} {late}", flush=True)
            sys.stdin.read()  # until the bench closes stdin
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
