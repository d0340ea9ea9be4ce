"""`composed`: the whole graph, sim, led_detector, pose_estimator and controller, in one process.

The four nodes are the executables' own, with their names, parameters, topics and services, on one
executor (rclpy has no component containers; this is the Python counterpart of composing C++ nodes
into one). Their messages still go through DDS, but within one participant, so Fast DDS hands each
sample over in the process (no shared-memory port, no wake-up of another process). In lockstep,
where each node waits for the one before it anyway, a frame then costs the graph less CPU and the
loop runs faster (`pbvs bench loop --composed`; docs/benchmarks.md, "One process"). Free-running,
the four share one core where they had two: the whole graph's work must fit in one period (at
25 Hz it does; at 100 Hz on a slow machine it does not, and poses come stale).

The sim's frame loop drives the executor: each frame's image is detected, its pose estimated and
its command computed within the sim's wait for that command. The process runs until the sim's loop
ends (`max_frames`, then exit 0) or a SIGINT / SIGTERM (130 / 143; in lockstep the frame published
last is answered first). A refused parameter of any node exits 2 naming that node's class; rcl's
argument errors and nodes that would share a name (`-r __node:=NAME` renames all four) exit 2
naming `composed`. Parameters come per node from a params file's `/**/NODE` sections (`pbvs launch
--composed` writes them): a `-p name:=value` on the command line applies to every node of the
process that declares `name` (rcl gives it to each, below their own sections).
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.node import Node

from pbvs_ros.graph import COMPOSED

from pbvs_ros.nodes._ros import main_for_nodes, make_executor
from pbvs_ros.nodes.controller import Controller
from pbvs_ros.nodes.led_detector import LedDetector
from pbvs_ros.nodes.pose_estimator import PoseEstimatorNode
from pbvs_ros.nodes.sim import SimNode

# the sim last: the pipeline is listening when it renders frame 0, as `pbvs launch` starts them
NODE_CLASSES = (Controller, PoseEstimatorNode, LedDetector, SimNode)
LAST_FRAME_SECONDS = 1.0  # [s, wall] for the pipeline to answer the last frame once stopped


def run_graph(nodes: list[Node]) -> None:
    """The sim's frame loop on one executor holding every node; stopped in lockstep, the frame
    published last is still answered (at most LAST_FRAME_SECONDS), as when a launcher stops the
    separate sim first and the pipeline answers its last image: a recording then holds each
    frame's points, pose and command."""
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    sim = nodes[-1]
    # frame 0 also waits for the pipeline's publishers to match their startup readers (a recorder's):
    # here they come up with the sim, where a launcher starts them before it
    sim.process_publishers = [publisher for node in nodes[:-1] for publisher in node.publishers]
    sim.run(executor)
    signals = sim.stop_signals
    # stopped while a frame was out (the sim's loop leaves it awaited) and before its answer
    if sim.lockstep and signals.received is not None and sim.schedule.awaiting is not None:
        deadline = time.monotonic() + LAST_FRAME_SECONDS
        while not sim.schedule.answered and signals.count < 2 and rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)


main = main_for_nodes(NODE_CLASSES, run_graph, name=COMPOSED)

if __name__ == "__main__":
    sys.exit(main())
