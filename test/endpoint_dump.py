"""Print, as JSON, the endpoints and timers of the real nodes and of the floor's stand-ins, built in
this process and never spun: per node name, every publisher and subscription with its topic, type
and whole QoS (depth and history too, which DDS discovery does not carry), and its timers' periods.

Usage: python endpoint_dump.py RUN_PARAMS.yaml (as test_bench_floor runs it).
"""
import json
import sys

import rclpy

from pbvs_ros import graph
from pbvs_ros.bench import _floor
from pbvs_ros.nodes._attributed import AttributedSubscription
from pbvs_ros.nodes.composed import NODE_CLASSES


def qos(profile) -> list:
    return [profile.history.name, profile.depth, profile.reliability.name, profile.durability.name]


def endpoints(node) -> dict:
    found = [("pub", p.topic_name, p.msg_type.__name__, qos(p.qos_profile)) for p in node.publishers]
    found += [("sub", s.topic_name, s.msg_type.__name__, qos(s.qos_profile)) for s in node.subscriptions]
    # taken with the publisher's identity (the sim's commands, the controller's poses): another take path
    found += [("sub-attributed", w.topic, w.msg_type.__name__, qos(w.qos_profile)) for w in node.waitables
              if isinstance(w, AttributedSubscription)]
    return {"endpoints": sorted(found), "timers": sorted(t.timer_period_ns for t in node.timers)}


def main() -> None:
    rclpy.init(args=["endpoint_dump", "--ros-args", "--params-file", str(graph.params_file()), "--params-file", sys.argv[1]])
    nodes = [cls() for cls in NODE_CLASSES]
    nodes += [_floor.StandIn(_floor.parse([role, "--reliable-image"])) for role in graph.NODES]
    print(json.dumps({node.get_name(): endpoints(node) for node in nodes}))
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
