"""`composed`: the whole graph, sim, led_detector, pose_estimator and controller, in one process.

The four nodes are the executables' own, with their names, parameters, topics and services, on one
executor (rclpy has no component containers; this is the Python counterpart of composing C++ nodes
into one). Their messages still go through DDS, but within one participant, so Fast DDS hands each
sample over in the process (no shared-memory port, no wake-up of another process): in lockstep,
where each node waits for the one before it anyway, a frame costs the graph about half the CPU and
the loop runs faster (`pbvs bench loop --composed`, docs/benchmarks.md).

The sim's frame loop drives the executor: each frame's image is detected, its pose estimated and
its command computed within the sim's wait for that command. The process runs until the sim's loop
ends (`max_frames`, then exit 0) or a SIGINT / SIGTERM (130 / 143); a refused parameter of any node
exits 2 naming that node's class. Parameters come per node from a params file's `/**/NODE`
sections (`pbvs launch --composed` writes them): a `-p name:=value` on the command line applies to
every node of the process that declares `name` (rcl gives it to each, below their own sections).
A `-r __node:=NAME` would rename all four: not supported.
"""
from __future__ import annotations

import sys

from rclpy.node import Node

from pbvs_ros.nodes._ros import main_for_nodes, make_executor
from pbvs_ros.nodes.controller import Controller
from pbvs_ros.nodes.led_detector import LedDetector
from pbvs_ros.nodes.pose_estimator import PoseEstimatorNode
from pbvs_ros.nodes.sim import SimNode

# the sim last: the pipeline is listening when it renders frame 0, as `pbvs launch` starts them
NODE_CLASSES = (Controller, PoseEstimatorNode, LedDetector, SimNode)


def run_graph(nodes: list[Node]) -> None:
    """The sim's frame loop on one executor holding every node."""
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    sim = nodes[-1]
    sim.run(executor)


main = main_for_nodes(NODE_CLASSES, run_graph)

if __name__ == "__main__":
    sys.exit(main())
