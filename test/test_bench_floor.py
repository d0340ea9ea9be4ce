"""The floor of `pbvs bench loop` is the graph without its work, not some other graph.

Each stand-in of pbvs_ros.bench._floor must have the endpoints of the real node it stands in for,
with the whole QoS (depth and history included) and the same timers, and put on each topic, per
frame, as many messages of the same sizes as the real graph does, so that the floor's messages
cost what the real graph's cost. The real nodes are those the bench runs (config/pbvs.yaml and
the bench's run parameters: lockstep, the detector's reliable image).
"""
import contextlib
import json
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from pbvs_ros import graph, names
from pbvs_ros.msgconv import header_stamp_ns
from rosproc import ROOT, listening, stop

# published only while a reader is matched (the controller's publish_status), none in the bench;
# ROS's own topics of every node
NOT_IN_THE_LOOP = {"controller/status", "controller/task_error", "/rosout", "/parameter_events"}
PERIOD_NS = 40_000_000  # the bench's scenario at 25 Hz


def test_each_stand_in_has_the_endpoints_qos_and_timers_of_its_real_node(tmp_path):
    run_params = graph.write_run_params(graph.node_parameters(graph.RunSpec()), tmp_path / "run.yaml")
    done = subprocess.run([sys.executable, str(Path(ROOT) / "test" / "endpoint_dump.py"), str(run_params)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    nodes = json.loads(done.stdout.strip().splitlines()[-1])
    for name in graph.NODES:
        real, floor = nodes[name], nodes[f"pbvs_bench_floor_{name}"]
        kept = [e for e in real["endpoints"] if e[1].lstrip("/") not in NOT_IN_THE_LOOP and e[1] not in NOT_IN_THE_LOOP]
        assert [e for e in floor["endpoints"] if e[1] not in NOT_IN_THE_LOOP] == kept, name
        assert floor["timers"] == real["timers"], name


def sizes_per_frame(listener_messages: dict, topic: str) -> dict[int, list[int]]:
    """Stamp -> the sizes of the serialized messages of that stamp on `topic` (each starts with a
    header or, /clock, a time: its stamp)."""
    found = defaultdict(list)
    for data in listener_messages[topic]:
        found[header_stamp_ns(data)].append(len(data))
    return found


@pytest.mark.dds
def test_the_floor_puts_the_real_graphs_messages_on_each_topic_every_frame(tmp_path):
    real_ns, floor_ns = "/real", "/floor"
    topics = [names.IMAGE, names.CAMERA_INFO, names.JOINT_STATES, names.TRUE_POSE, names.LED_POINTS, names.TARGET_POSE,
              names.CMD_TWIST]
    # the real sim's frame 0 waits for this test's readers too (the floor's for its image reader, then a second)
    readers = tuple(f"{topic}@/floor_sizes" for topic in topics)
    spec = graph.RunSpec(namespace=real_ns, monitor=False, extra_readers=readers)
    run_params = graph.write_run_params(graph.node_parameters(spec), tmp_path / "run.yaml")
    with contextlib.ExitStack() as stack:
        listener = stack.enter_context(listening(name="floor_sizes"))
        received: dict[str, list] = defaultdict(list)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for ns in (real_ns, floor_ns):
            for topic in [*topics, "clock"]:
                full = f"{ns}/{topic}"
                msg_type = graph_types()[topic]
                listener.node.create_subscription(msg_type, full, lambda data, full=full: received[full].append(bytes(data)), qos,
                                                  raw=True)
        processes = []
        for name in graph.NODES:
            argv = graph.node_argv(name, run_params, namespace=real_ns)
            processes.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for name in reversed(graph.NODES):  # the sim last, as the bench starts it
            argv = [sys.executable, "-m", "pbvs_ros.bench._floor", name, "--period-ns", str(PERIOD_NS), "--image-readers", "2",
                    *(["--reliable-image"] if name == "led_detector" else []), "--ros-args", *names.node_ros_args(floor_ns)]
            processes.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            if name != "sim":
                time.sleep(0.5)
        for process in processes:
            stack.callback(stop, process)
        first, last = 30 * PERIOD_NS, 40 * PERIOD_NS
        assert listener.wait_for(lambda: all(any(header_stamp_ns(d) >= last for d in received[f"{ns}/{names.CMD_TWIST}"])
                                                 for ns in (real_ns, floor_ns)), 120), {k: len(v) for k, v in received.items()}
    for topic in [*topics, "clock"]:
        real, floor = sizes_per_frame(received, f"{real_ns}/{topic}"), sizes_per_frame(received, f"{floor_ns}/{topic}")
        for stamp in range(first, last, PERIOD_NS):  # frames 30 to 39: both graphs up and in lockstep
            assert len(real[stamp]) == 1, (topic, stamp, real[stamp])
            assert floor[stamp] == real[stamp], (topic, stamp // PERIOD_NS)


def graph_types() -> dict:
    from geometry_msgs.msg import PolygonStamped, PoseStamped, TwistStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image, JointState

    return {names.IMAGE: Image, names.CAMERA_INFO: CameraInfo, names.JOINT_STATES: JointState, names.TRUE_POSE: PoseStamped,
            names.LED_POINTS: PolygonStamped, names.TARGET_POSE: PoseStamped, names.CMD_TWIST: TwistStamped, "clock": Clock}
