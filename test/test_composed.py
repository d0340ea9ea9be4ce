"""The composed graph (pbvs_ros.nodes.composed: the four nodes in one process) is the same graph.

In lockstep every node computes from its inputs alone, so the composed run must be the separate
run, frame for frame: the same iterations, errors, speeds and path, to the last bit. The process
behaves as a node does: its nodes answer their parameter services, SIGINT stops it cleanly, and a
refused parameter exits 2 naming the node's class, before any frame.
"""
import json
import signal
import subprocess
import sys

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

from pbvs_ros import exit_status, graph
from rosproc import ROOT, listening, stop, wait_until

pytestmark = pytest.mark.dds


def launch(*extra: str) -> dict:
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "launch", "--law", "screw", "--json", *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == exit_status.OK, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_composed_run_is_the_separate_run_to_the_last_bit():
    separate, composed = launch(), launch("--composed")
    for key in ("iterations", "converged", "final_translation_error_m", "final_rotation_error_rad", "max_linear_speed",
                "max_angular_speed", "path_length_m"):
        assert composed[key] == separate[key], key
    assert separate["converged"] and separate["iterations"] <= 30


def composed_process(tmp_path, overrides: dict | None = None) -> subprocess.Popen:
    spec = graph.RunSpec(law="screw", monitor=False, overrides=overrides or {})
    run_params = graph.write_run_params(graph.node_parameters(spec), tmp_path / "run.yaml")
    argv = graph.node_argv(graph.COMPOSED, run_params)
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def call(listener, service_type, name: str, request):
    client = listener.node.create_client(service_type, name)
    try:
        assert client.wait_for_service(timeout_sec=30), name
        future = client.call_async(request)
        assert wait_until(future.done, 30), name
        return future.result()
    finally:
        listener.node.destroy_client(client)


def test_the_composed_nodes_answer_their_services_and_stop_cleanly_on_sigint(tmp_path):
    process = composed_process(tmp_path)
    try:
        with listening(name="composed_probe") as listener:
            assert listener.wait_spinning(["/sim", "/led_detector", "/pose_estimator", "/controller"])
            # the law switched at run time, as on the separate controller
            law = ParameterMsg(name="law", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="task_function"))
            result = call(listener, SetParameters, "/controller/set_parameters", SetParameters.Request(parameters=[law]))
            assert result.results[0].successful, result.results[0].reason
            values = call(listener, GetParameters, "/controller/get_parameters", GetParameters.Request(names=["law"]))
            assert values.values[0].string_value == "task_function"
            # each node has its own section of the run's file: the sim's lockstep is not the controller's
            values = call(listener, GetParameters, "/sim/get_parameters", GetParameters.Request(names=["lockstep"]))
            assert values.values[0].bool_value is True
        process.send_signal(signal.SIGINT)
        out, _ = process.communicate(timeout=30)
    finally:
        stop(process)
    assert process.returncode == exit_status.SIGINT, out[-3000:]
    assert "Traceback" not in out, out[-3000:]


def test_a_refused_parameter_exits_2_naming_the_node_that_refused_it(tmp_path):
    # in the controller's section of the run's file, out of its range [1e-6, 3600]
    process = composed_process(tmp_path, {"controller": {"pose_max_age": -1.0}})
    try:
        out, _ = process.communicate(timeout=60)
    finally:
        stop(process)
    assert process.returncode == exit_status.USAGE, out[-3000:]
    assert "Controller: " in out and "pose_max_age" in out, out[-3000:]
    assert "Traceback" not in out, out[-3000:]


def test_a_composed_recording_has_each_frames_points_pose_and_command(tmp_path):
    # stopped in lockstep, the process lets the pipeline answer the frame the sim published last,
    # as a launcher stopping the separate sim first does: no image without its points, pose, command
    from mcap.reader import make_reader

    launch("--composed", "--record", str(tmp_path / "bag"))
    counts: dict[str, int] = {}
    for path in (tmp_path / "bag").glob("*.mcap"):
        with open(path, "rb") as stream:
            for _, channel, _ in make_reader(stream).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/camera/image_raw"] > 20, counts
    assert counts["/leds/points"] == counts["/target/pose"] == counts["/cmd_twist"] == counts["/camera/image_raw"], counts


def test_a_composed_process_stops_within_one_acknowledgement_deadline(tmp_path):
    # a reader that has gone quiet (SIGSTOPped) leaves the reliable writers unacknowledged: the four
    # nodes share one ACK_TIMEOUT, well within a launcher's 10 s before SIGKILL (one after another
    # they took 19 s). The quiet reader does not always hold the writers (a stop can come with all
    # acknowledged): an attempt without a hold measures nothing, and the next one is tried.
    import time

    from pbvs_ros.nodes._ros import ACK_TIMEOUT

    held = []
    for attempt in range(4):
        process = composed_process(tmp_path)
        reader = subprocess.Popen([sys.executable, "-c", QUIET_READER], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert reader.stdout.readline().strip() == "matched"
            reader.send_signal(signal.SIGSTOP)
            time.sleep(2.0)  # the graph's frames pile up unacknowledged
            started = time.monotonic()
            process.send_signal(signal.SIGINT)
            out, _ = process.communicate(timeout=40)
            took = time.monotonic() - started
        finally:
            reader.send_signal(signal.SIGCONT)
            stop(reader)
            stop(process)
        assert process.returncode == exit_status.SIGINT, out[-3000:]
        if took >= ACK_TIMEOUT - 1.0:
            held.append(took)
            break
    assert held, "the quiet reader held the writers in none of 4 attempts"
    assert held[0] < ACK_TIMEOUT + 2.0, f"stopped in {held[0]:.1f} s"


# a reliable reader of the graph's commands, poses, points and truth that says "matched" once
# they all have a publisher, then only spins
QUIET_READER = """
import time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import PolygonStamped, PoseStamped, TwistStamped
rclpy.init()
node = rclpy.create_node("quiet_reader")
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
subs = [node.create_subscription(t, n, lambda m: None, qos) for t, n in
        ((TwistStamped, "cmd_twist"), (PoseStamped, "target/pose"), (PolygonStamped, "leds/points"), (PoseStamped, "sim/target_pose_true"))]
while not all(s.get_publisher_count() for s in subs):
    rclpy.spin_once(node, timeout_sec=0.05)
print("matched", flush=True)
while True:
    rclpy.spin_once(node, timeout_sec=0.05)
"""


def test_a_node_name_remap_that_would_give_the_four_one_name_is_refused():
    argv = graph.node_argv(graph.COMPOSED, extra_args=["-r", "__node:=one"])
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == exit_status.USAGE, done.stderr[-3000:]
    assert "composed: its nodes would share a name" in done.stderr and "Traceback" not in done.stderr, done.stderr[-3000:]
