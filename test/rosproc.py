"""Real ROS 2 processes for tests: start a node in its own OS process, listen to topics over DDS.

The test run's ROS_DOMAIN_ID and localhost-only discovery come from conftest.py, so every node
started here and every listener share one isolated domain.
"""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict
from typing import Any, Callable, Iterator, Sequence

import rclpy
from rcl_interfaces.srv import ListParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data

from pbvs_ros import cli
from pbvs_ros.graph import stop_process

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format(v) for v in value) + "]"
    return str(value)


def node_command(
    name: str,
    params: dict[str, Any] | None = None,
    remaps: dict[str, str] | None = None,
    params_file: str | None = None,
) -> list[str]:
    """argv that runs node `name` (module pbvs_ros.nodes.<name>) with --ros-args."""
    argv = [sys.executable, "-m", f"pbvs_ros.nodes.{name}", "--ros-args"]
    if params_file:
        argv += ["--params-file", params_file]
    for key, value in (params or {}).items():
        argv += ["-p", f"{key}:={_format(value)}"]
    for old, new in (remaps or {}).items():
        argv += ["-r", f"{old}:={new}"]
    return argv


@contextlib.contextmanager
def running_node(name: str, *, log_path: str | None = None, **kwargs: Any) -> Iterator[subprocess.Popen]:
    """Run a node in its own process for the `with` block; SIGINT at the end, SIGKILL if it hangs."""
    log = open(log_path, "w") if log_path else subprocess.DEVNULL
    process = subprocess.Popen(node_command(name, **kwargs), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        yield process
    finally:
        stop(process)
        if log_path:
            log.close()


stop = stop_process


def wait_until(condition: Callable[[], Any], timeout: float, period: float = 0.02) -> bool:
    """Poll `condition` until it holds or `timeout` [s] passes; whether it holds (checked once more at the end)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(period)
    return bool(condition())


class Listener:
    """An rclpy node in the test process, spun in a thread, that records messages per topic."""

    def __init__(self, name: str = "test_listener") -> None:
        if not rclpy.ok():
            rclpy.init()
        self.node = Node(name)
        self.messages: dict[str, list[Any]] = defaultdict(list)
        self.receive_times: dict[str, list[float]] = defaultdict(list)
        self._lock = threading.Lock()
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self) -> None:
        while self._running and rclpy.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def subscribe(self, topic: str, msg_type: type, qos: QoSProfile | int = qos_profile_sensor_data) -> None:
        def record(msg: Any) -> None:
            with self._lock:
                self.messages[topic].append(msg)
                self.receive_times[topic].append(time.monotonic())

        self.node.create_subscription(msg_type, topic, record, qos)

    def publisher(self, topic: str, msg_type: type, qos: QoSProfile | int = 10):
        return self.node.create_publisher(msg_type, topic, qos)

    def received(self, topic: str) -> list[Any]:
        with self._lock:
            return list(self.messages[topic])

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Poll `predicate` until it holds or `timeout` [s] passes."""
        return wait_until(predicate, timeout)

    def wait_spinning(self, nodes: Sequence[str], timeout: float = 60.0) -> bool:
        """Whether every node of `nodes` (names such as "/controller") answers its parameter
        service within `timeout` [s]: started, its constructor done, its executor spinning."""
        deadline = time.monotonic() + timeout
        for name in nodes:
            client = self.node.create_client(ListParameters, f"{name}/list_parameters")
            try:
                if not client.wait_for_service(timeout_sec=max(deadline - time.monotonic(), 0.0)):
                    return False
                if not self.wait_for(client.call_async(ListParameters.Request()).done, max(deadline - time.monotonic(), 0.0)):
                    return False
            finally:
                self.node.destroy_client(client)
        return True

    def answer_joint_frames(self, publisher, command: Any, frames: int, timeout: float, topic: str = "joint_states") -> int:
        """Publish `command` once per message on `topic` (the sim's /joint_states: one per lockstep
        frame), for `frames` frames or until `timeout` [s]; the number of frames answered."""
        deadline = time.monotonic() + timeout
        answered = 0
        while answered < frames and self.wait_for(lambda: len(self.messages[topic]) > answered, deadline - time.monotonic()):
            publisher.publish(command)
            answered += 1
        return answered

    def wait_for_count(self, topic: str, count: int, timeout: float) -> list[Any]:
        self.wait_for(lambda: len(self.messages[topic]) >= count, timeout)
        return self.received(topic)

    def close(self) -> None:
        self._running = False
        self._thread.join(2.0)
        self._executor.remove_node(self.node)
        self.node.destroy_node()


@contextlib.contextmanager
def listening(topics: Sequence[tuple[str, type]] = (), name: str = "test_listener") -> Iterator[Listener]:
    listener = Listener(name)
    for topic, msg_type in topics:
        listener.subscribe(topic, msg_type)
    try:
        yield listener
    finally:
        listener.close()


@contextlib.contextmanager
def controller_harness(params: dict) -> Iterator[Listener]:
    """A controller node with `params` and a listener driving it: `.poses` publishes /target/pose,
    /cmd_twist and /controller/status are recorded (reliable, depth 50), `.params` is its parameter
    client; yielded once the controller's services answer and it subscribes to the poses."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import ReliabilityPolicy

    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    with running_node("controller", params=params), listening() as listener:
        listener.subscribe("/cmd_twist", TwistStamped, reliable)
        listener.subscribe("/controller/status", DiagnosticStatus, reliable)
        listener.poses = listener.publisher("/target/pose", PoseStamped, reliable)
        listener.params = AsyncParameterClient(listener.node, "/controller")
        assert listener.params.wait_for_services(timeout_sec=20.0)
        assert listener.wait_for(lambda: listener.poses.get_subscription_count() > 0, 10.0)
        settled(listener, "/cmd_twist")
        yield listener


def settled(listener: "Listener", topic: str) -> None:
    """Once `topic`'s publisher (a pipeline node's) has matched the listener's readers, wait out its first messages'
    settling (pbvs_ros.nodes._first_readers): its first output then goes at once, as in a graph
    whose nodes were up before their inputs came, and not SETTLE_SECONDS after a pose that a test
    answers before it sends the next (the controller's pose_timeout would run out meanwhile)."""
    from pbvs_ros.nodes._first_readers import SETTLE_SECONDS

    readers = [sub for sub in listener.node.subscriptions if sub.topic_name == topic]
    assert listener.wait_for(lambda: all(sub.get_publisher_count() > 0 for sub in readers), 20.0), f"no publisher of {topic} matched"
    time.sleep(SETTLE_SECONDS + 0.2)


def parameter_values(listener: "Listener") -> dict:
    """Every parameter of the node behind `listener.params` (an AsyncParameterClient), name -> ParameterValue."""
    listed = listener.params.list_parameters()
    assert listener.wait_for(listed.done, 5.0)
    names = list(listed.result().result.names)
    got = listener.params.get_parameters(names)
    assert listener.wait_for(got.done, 5.0)
    return dict(zip(names, got.result().values))


def child_processes(pid: int) -> dict[int, str]:
    """The live (not zombie) child processes of `pid`, from /proc: PID -> command line."""
    children = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                # the command name in parentheses may hold spaces: the fields after its ')' are fixed
                state, ppid = stat.read().rsplit(")", 1)[1].split()[:2]
            if int(ppid) == pid and state != "Z":
                with open(f"/proc/{entry}/cmdline", "rb") as cmdline:
                    children[int(entry)] = cmdline.read().replace(b"\0", b" ").decode()
        except (FileNotFoundError, ProcessLookupError, ValueError):
            continue  # exited while listed
    return children


def alive(pid: int) -> bool:
    """Whether `pid` is a process that has not exited (a zombie has)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def pbvs_here(*argv: str) -> subprocess.CompletedProcess:
    """`pbvs ARGV` run in this process, as a subprocess.run of it gives it (exit status, stdout,
    stderr), without a Python and ROS start-up per call: for commands that start no process of
    their own (a report, a kinematic study, a refused command line). Tests of what reaches stderr
    from C code or Python's warnings keep a real subprocess."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return subprocess.CompletedProcess(["pbvs", *argv], code, out.getvalue(), err.getvalue())
