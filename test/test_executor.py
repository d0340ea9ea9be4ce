"""The executor every pbvs process spins (nodes/_ros.py): rclpy's EventsExecutor unless
PBVS_EXECUTOR=single_threaded; an idle node sleeps, a bad choice is refused, and the loop closes
on the standard executor as well."""
import os
import subprocess
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

from pbvs_ros import graph
from pbvs_ros.bench.loop import cpu_seconds
from pbvs_ros.commands.launch import EXIT_CONVERGED, GraphRun
from pbvs_ros.nodes._ros import make_executor

from rosproc import ROOT, node_command, running_node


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
