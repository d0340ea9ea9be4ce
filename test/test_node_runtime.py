"""How every pbvs node process runs (nodes/_ros.py).

The executor: rclpy's EventsExecutor unless PBVS_EXECUTOR=single_threaded; an idle node sleeps, a
bad choice is refused, and the loop closes on the standard executor as well. The allocator:
image-sized buffers are reused, not page-faulted afresh per frame (the kernel's fault counter).
"""
import os
import subprocess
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
from pbvs_ros.commands.launch import EXIT_CONVERGED, GraphRun
from pbvs_ros.nodes._ros import make_executor

from rosproc import ROOT, listening, node_command, running_node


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


@pytest.mark.dds
def test_an_idle_node_sleeps(tmp_path):
    # rclpy 7.1.6's EventsExecutor.spin() takes a whole core while idle; the nodes' spin must not
    with running_node("led_detector", log_path=str(tmp_path / "detector.log")) as process:
        time.sleep(3.0)  # imports and start-up done
        assert process.poll() is None, (tmp_path / "detector.log").read_text()
        before = cpu_seconds(process.pid)
        time.sleep(3.0)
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
