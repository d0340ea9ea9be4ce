"""How every pbvs node process runs (nodes/_ros.py).

The executor: rclpy's EventsExecutor unless PBVS_EXECUTOR=single_threaded; an idle node sleeps, a
bad choice is refused, and the loop closes on the standard executor as well. The allocator:
image-sized buffers are reused, not page-faulted afresh per frame (the kernel's fault counter).
The last line of defence: an exception in any callback is logged and the node goes on.
"""
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PolygonStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

from pbvs_ros import graph
from pbvs_ros.bench.loop import cpu_seconds, proc_stat
from pbvs_ros.nodes._ros import make_executor
from pbvs_ros.run import EXIT_CONVERGED, GraphRun

from rosproc import ROOT, listening, node_command, running_node, stop


@pytest.fixture
def context():
    if not rclpy.ok():
        rclpy.init()
    yield


def test_default_is_the_events_executor_and_the_variable_selects_the_standard_one(context, monkeypatch):
    monkeypatch.delenv("PBVS_EXECUTOR", raising=False)
    # pybind11 class of rclpy's C++ EventsExecutor (rclpy.experimental's factory returns one)
    assert type(make_executor()) is type(EventsExecutor())
    monkeypatch.setenv("PBVS_EXECUTOR", "single_threaded")
    assert type(make_executor()) is SingleThreadedExecutor


def test_unknown_executor_is_refused_with_the_reason(monkeypatch):
    env = dict(os.environ, PBVS_EXECUTOR="multi")
    result = subprocess.run(node_command("led_detector"), cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "PBVS_EXECUTOR must be one of events, single_threaded, got 'multi'" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("command", [["launch"], ["demo"], ["bench", "loop"], ["bench", "convergence"]],
                         ids=["launch", "demo", "bench-loop", "bench-convergence"])
def test_unknown_executor_is_refused_by_pbvs_commands_before_any_node_starts(tmp_path, command):
    # a command's monitor spins the same executor as its nodes: its own check comes first
    env = dict(os.environ, PBVS_EXECUTOR="multi", TMPDIR=str(tmp_path))  # the runs' log directories go there
    result = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", *command], cwd=ROOT, env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert f"pbvs {command[0]}: PBVS_EXECUTOR must be one of events, single_threaded, got 'multi'" in result.stderr
    assert "Traceback" not in result.stderr and not list(tmp_path.rglob("*.log"))


@pytest.mark.dds
def test_an_idle_node_sleeps(tmp_path):
    # rclpy 7.1.6's EventsExecutor.spin() takes a whole core while idle; the nodes' spin must not
    with running_node("led_detector", log_path=str(tmp_path / "detector.log")) as process:
        with listening(name="idle_probe") as listener:  # gone before the idle spell: no DDS traffic in it
            assert listener.wait_spinning(["/led_detector"]), (tmp_path / "detector.log").read_text()
        assert process.poll() is None, (tmp_path / "detector.log").read_text()
        before = cpu_seconds(process.pid)
        time.sleep(3.0)  # the idle spell measured: a duration, not a wait
        idle = cpu_seconds(process.pid) - before
    assert idle < 0.3, f"an idle detector used {idle:.2f} s of CPU in 3 s"


@pytest.mark.dds
def test_loop_converges_on_the_single_threaded_executor(tmp_path, monkeypatch):
    monkeypatch.setenv("PBVS_EXECUTOR", "single_threaded")  # inherited by every node process
    with GraphRun(graph.RunSpec(law="screw"), tmp_path) as run:
        status = run.wait(max_iterations=200, timeout=120)
        node_logs = "".join(p.read_text() for p in tmp_path.glob("*.log"))
    summary = run.summary()
    assert status == EXIT_CONVERGED, summary
    assert summary["final_translation_error_m"] <= 1e-3
    assert "Traceback" not in node_logs


def minor_faults(pid: int) -> int:
    """Minor page faults of a process so far, from /proc (field 10 of stat)."""
    return int(proc_stat(pid)[7])


@pytest.mark.dds
def test_the_detector_reuses_its_image_buffers(tmp_path):
    # glibc's defaults map and unmap each 300 kB block: ~270 faults per 640x480 image measured here
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pixels = np.zeros((480, 640), np.uint8)
    pixels[200:210, 300:310] = 255

    def send(publisher, count: int, first: int) -> None:
        for k in range(count):
            image = Image(height=480, width=640, step=640, encoding="mono8", data=pixels.tobytes())
            image.header.stamp.sec = first + k
            publisher.publish(image)
            time.sleep(0.012)

    with listening(name="buffer_probe") as listener:
        listener.subscribe("/leds/points", PolygonStamped, reliable)
        publisher = listener.publisher("/camera/image_raw", Image, reliable)
        with running_node("led_detector", params={"image_qos": "reliable"}, log_path=str(tmp_path / "detector.log")) as process:
            assert listener.wait_for(lambda: publisher.get_subscription_count() == 1, 30.0)
            send(publisher, 30, 0)  # the heap grows to its working size
            assert len(listener.wait_for_count("/leds/points", 30, 10.0)) == 30
            before = minor_faults(process.pid)
            send(publisher, 200, 100)
            # a loaded machine may drop a few images from the detector's depth-10 queue: per image answered
            answered = len(listener.wait_for_count("/leds/points", 230, 10.0)) - 30
            faults = minor_faults(process.pid) - before
    assert answered >= 150, f"{answered} of 200 images answered"
    assert faults / answered < 10, f"{faults / answered:.1f} minor page faults per image answered"


def _small_image(frame_id: str, sec: int) -> Image:
    pixels = np.zeros((48, 64), np.uint8)
    pixels[20:26, 30:36] = 255
    image = Image(height=48, width=64, step=64, encoding="mono8", data=pixels.tobytes())
    image.header.frame_id, image.header.stamp.sec = frame_id, sec
    return image


def _set_threshold(listener, value: int):
    """The raw SetParameters response of /led_detector for threshold := value."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = listener.node.create_client(SetParameters, "/led_detector/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0)
    value_msg = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    future = client.call_async(SetParameters.Request(parameters=[ParameterMsg(name="threshold", value=value_msg)]))
    listener.wait_for(future.done, 10.0)
    listener.node.destroy_client(client)
    return future.result()


def _call_trigger(listener, service: str):
    from std_srvs.srv import Trigger

    client = listener.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    listener.wait_for(future.done, 10.0)
    listener.node.destroy_client(client)
    return future.result()


@pytest.mark.dds
@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_an_exception_in_any_callback_is_logged_with_its_topic_and_type_and_the_node_goes_on(tmp_path, monkeypatch, executor):
    # a real led_detector process with bugs planted in its callbacks by a test-only subclass
    from std_msgs.msg import String

    monkeypatch.setenv("PBVS_EXECUTOR", executor)
    log_path = tmp_path / "faulty.log"
    argv = [sys.executable, os.path.join(ROOT, "test", "faulty_nodes.py"), "--ros-args", "-p", "image_qos:=reliable"]
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    with open(log_path, "w") as log, listening(name="fault_probe") as listener:
        listener.subscribe("/leds/points", PolygonStamped, reliable)
        images = listener.publisher("/camera/image_raw", Image, reliable)
        strings = listener.publisher("/faulty/with_info", String, reliable)
        attributed = listener.publisher("/faulty/attributed", String, reliable)
        process = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        try:
            assert listener.wait_for(lambda: images.get_subscription_count() == 1, 30.0), log_path.read_text()
            images.publish(_small_image("raise", 1))
            images.publish(_small_image("camera_optical_frame", 2))
            answered = listener.wait_for_count("/leds/points", 1, 10.0)
            assert [m.header.stamp.sec for m in answered] == [2], "the good image after the failed one is answered"
            assert len(answered[0].polygon.points) == 1

            failed = _set_threshold(listener, 254)
            assert list(failed.results) == []  # the default response: nothing was set
            assert _set_threshold(listener, 100).results[0].successful, "the parameter service still answers"
            planted = _call_trigger(listener, "/led_detector/planted")
            assert not planted.success and planted.message == "internal error: OSError: planted in a service"
            assert listener.wait_for(lambda: attributed.get_subscription_count() == 1, 10.0)
            attributed.publish(String(data="x"))
            if executor == "single_threaded":
                assert listener.wait_for(lambda: strings.get_subscription_count() == 1, 10.0)
                strings.publish(String(data="x"))
            images.publish(_small_image("camera_optical_frame", 3))
            assert listener.wait_for(lambda: len(listener.received("/leds/points")) == 2, 10.0)
            listener.wait_for(lambda: "more since the last report" in log_path.read_text(), 3.0)  # the timer's second report
            assert process.poll() is None
        finally:
            stop(process)
    text = log_path.read_text()
    assert "callback of subscription /camera/image_raw [sensor_msgs/msg/Image] failed: RuntimeError: planted in on_image " \
           "(at faulty_nodes.py:" in text and "in on_image); the node goes on" in text
    assert "callback of service /led_detector/set_parameters [rcl_interfaces/srv/SetParameters] failed: KeyError" in text
    assert "callback of service /led_detector/planted [std_srvs/srv/Trigger] failed: OSError: planted in a service" in text
    assert "callback of timer tick [every 0.1 s] failed: ZeroDivisionError: planted in a timer" in text
    assert re.search(r"callback of timer tick .* \((\d+) more since the last report\)", text), text
    assert text.count("callback of timer tick") <= 5, "one report per second at most"
    assert "callback of subscription /faulty/attributed [std_msgs/msg/String] failed: ValueError: planted in an " \
           "attributed callback, from a publisher of 16 gid bytes" in text
    if executor == "single_threaded":
        assert "callback of subscription /faulty/with_info [std_msgs/msg/String] failed: ValueError: planted with MessageInfo of publication 1" in text
    assert "Traceback" not in text


@pytest.mark.dds
def test_an_attributed_subscription_frees_the_buffer_a_large_message_grew(tmp_path):
    """rmw grows the take buffer to the largest message and keeps it: a 48 MB command to the sim
    held 48 MB for good. Both messages reach the callback; after the large one the buffer is back
    within RETAINED_BUFFER_BYTES. The subscription lives on a listener whose executor spins in a
    thread, and is destroyed from this one."""
    import array

    from std_msgs.msg import Float64MultiArray

    from pbvs_ros.nodes._attributed import RETAINED_BUFFER_BYTES, AttributedSubscription

    reliable = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
    sizes = []
    with listening(name="attributed_host") as host, listening(name="attributed_sender") as sender:
        subscription = AttributedSubscription(host.node, Float64MultiArray, "/attributed_probe", lambda m, g, a: sizes.append(len(m.data)), reliable)
        publisher = sender.publisher("/attributed_probe", Float64MultiArray, reliable)
        assert sender.wait_for(lambda: publisher.get_subscription_count() == 1, 10.0)
        large = 6_000_000  # doubles: 48 MB
        for count in (large, 10):
            publisher.publish(Float64MultiArray(data=array.array("d", bytes(8 * count))))
            assert host.wait_for(lambda: sizes and sizes[-1] == count, 20.0), sizes
            assert subscription._buffer.buffer_capacity <= RETAINED_BUFFER_BYTES
        subscription.destroy()
        subscription.destroy()  # a second destroy is a no-op
        assert subscription.take() is None
