"""The graph split over three hosts: network namespaces on a bridge (pbvs_ros.netns), DDS between them.

Host a runs sim and led_detector, host b pose_estimator and controller, host c the launcher (its
ground-truth monitor) and the recorder, every process with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET.
What each publisher sent is recorded on its own host by a reference recorder (loopback, no
network between them): the bag on c must hold the same messages, and the references' DDS
sequence numbers (the publisher's own count, read by the mcap library) say none is missing.
Needs root and iproute2: skipped with the reason otherwise.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader

from rosproc import ROOT, node_command
from pbvs_ros import exit_status, names, netns
from pbvs_ros.graph import stop_process
from pbvs_ros.stopping import child_environment

REASON = netns.unavailable()
needs_hosts = pytest.mark.skipif(REASON is not None, reason=f"test hosts: {REASON}")
pytestmark = pytest.mark.dds

SPLIT = {"sim": "a", "led_detector": "a", "pose_estimator": "b", "controller": "b"}
# each host's publications, full names
PUBLISHED = {
    "a": [names.CLOCK, *(names.resolve(t) for t in (names.IMAGE, names.CAMERA_INFO, names.JOINT_STATES, names.TRUE_POSE,
                                                    names.LED_POINTS))],
    "b": [names.resolve(t) for t in (names.TARGET_POSE, names.CMD_TWIST, names.CONTROLLER_STATUS, names.TASK_ERROR)],
}
RESULT_KEYS = ("iterations", "final_translation_error_m", "final_rotation_error_rad")
SCHEDULING = 0.02  # [s] allowed for a loaded machine's scheduling on top of a timeout


@pytest.fixture
def hosts() -> Iterator[netns.HostNetwork]:
    with netns.HostNetwork(("a", "b", "c")) as network:
        yield network


def subnet_env(**extra: str) -> dict[str, str]:
    """The test's environment (its ROS_DOMAIN_ID) with discovery over the hosts' subnet, the socket
    buffers of config/fastdds_across_hosts.xml (README, Across machines), and this process as the
    parent each process stops with (pbvs_ros.stopping) if the test run is killed."""
    profile = str(Path(ROOT) / "config" / "fastdds_across_hosts.xml")
    return {**child_environment(), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTRTPS_DEFAULT_PROFILES_FILE": profile, **extra}


def launch_argv(network: netns.HostNetwork, *args: str) -> list[str]:
    """`pbvs launch --json` on host c with the graph split over a and b."""
    placement = [f"--netns={node}={network.netns(host)}" for node, host in SPLIT.items()]
    return network.argv("c", [sys.executable, "-m", "pbvs_ros.cli", "launch", "--json", *placement, *args])


def summary_of(done: subprocess.CompletedProcess) -> dict:
    assert done.stdout.strip(), f"no summary; stderr:\n{done.stderr[-3000:]}"
    return json.loads(done.stdout)


@contextlib.contextmanager
def reference_recorders(network: netns.HostNetwork, tmp: Path, env: dict[str, str]) -> Iterator[list[str]]:
    """A recorder on hosts a and b of what each publishes there; yields the --wait-for of their subscriptions."""
    processes = []
    try:
        for host, topics in PUBLISHED.items():
            argv = node_command("recorder", params={"topics": topics, "output": str(tmp / f"bag_{host}")},
                                remaps={"__node": f"recorder_{host}"})
            with open(tmp / f"recorder_{host}.log", "w") as log:
                processes.append(subprocess.Popen(network.argv(host, argv), cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT))
        yield [f"--wait-for={topic}@recorder_{host}" for host, topics in PUBLISHED.items() for topic in topics]
    finally:
        codes = [stop_process(process) for process in processes]
    assert all(code in (exit_status.OK, exit_status.SIGINT) for code in codes), f"a reference recorder failed: {codes}"


def bag_sequences(bag: Path) -> dict[str, list[int]]:
    """{topic: DDS publication sequence numbers}, from the MCAP messages' sequence field (mcap's reader)."""
    out: dict[str, list[int]] = {}
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages():
                out.setdefault(channel.topic, []).append(message.sequence)
    return out


def bag_counts(bag: Path) -> dict[str, int]:
    """{topic: messages}, read by rosbags (metadata.yaml and the MCAP files)."""
    with RosbagsReader(bag) as reader:
        counts = {connection.topic: 0 for connection in reader.connections}
        for connection, _, _ in reader.messages():
            counts[connection.topic] += 1
    return counts


@needs_hosts
@pytest.mark.parametrize("law", ["screw", "task_function"])
def test_a_graph_split_over_three_hosts_converges_as_on_one_and_the_bag_holds_every_message(hosts, tmp_path, law):
    env = subnet_env()
    bag = tmp_path / "bag_c"
    with reference_recorders(hosts, tmp_path, env) as wait_for:
        split = subprocess.run(launch_argv(hosts, "--law", law, "--record", str(bag), "--log-dir", str(tmp_path / "logs"),
                                           *wait_for), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    one_host = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "launch", "--json", "--law", law], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)
    split_summary, one_summary = summary_of(split), summary_of(one_host)
    assert split.returncode == one_host.returncode == 0, split.stderr[-3000:]
    assert split_summary["converged"] and one_summary["converged"]
    assert abs(split_summary["iterations"] - one_summary["iterations"]) <= 1
    for key in RESULT_KEYS[1:]:
        assert split_summary[key] == pytest.approx(one_summary[key], abs=1e-6)
    assert split_summary["recording"]["ok"] and split_summary["recording"]["lost"] == 0

    received = bag_sequences(bag)
    counts = bag_counts(bag)
    for host, topics in PUBLISHED.items():
        sent = bag_sequences(tmp_path / f"bag_{host}")
        for topic in topics:
            # the reference recorder, on the publisher's host, has the publisher's messages 1..N
            assert sent[topic] == list(range(1, len(sent[topic]) + 1)), f"{topic} on host {host}"
            assert len(sent[topic]) >= split_summary["iterations"], topic
            assert received[topic] == sent[topic], f"{topic}: host c's bag differs from what host {host} sent"
            assert counts[topic] == len(sent[topic]), topic


class Probe:
    """topic_probe.py on a host: its lines collected in a thread as they come."""

    def __init__(self, network: netns.HostNetwork, host: str, topics: list[str], env: dict[str, str], log: Path) -> None:
        self.name, self.topics = f"probe_{host}", topics
        argv = network.argv(host, [sys.executable, str(Path(ROOT) / "test" / "topic_probe.py"), self.name, *topics])
        with open(log, "w") as stderr:
            self.process = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=stderr, text=True)
        self.lines: list[dict] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(json.loads(line))

    def readers(self) -> list[str]:
        """--wait-for of its subscriptions: frame 0 waits for them."""
        return [f"--wait-for={topic}@{self.name}" for topic in self.topics]

    def of(self, topic: str) -> list[dict]:
        return [line for line in list(self.lines) if line["topic"] == topic]

    def stop(self) -> None:
        stop_process(self.process)
        self.thread.join(5)


def wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return False


@needs_hosts
def test_a_cut_link_stops_the_camera_the_loop_resumes_and_the_recorder_reports_its_losses(hosts, tmp_path):
    env = subnet_env()
    twist, pose, truth = (names.resolve(t) for t in (names.CMD_TWIST, names.TARGET_POSE, names.TRUE_POSE))
    period, pose_timeout = 0.04, 0.2
    controller_side = Probe(hosts, "b", [twist, pose], env, tmp_path / "probe_b.log")
    robot_side = Probe(hosts, "a", [truth], env, tmp_path / "probe_a.log")
    # free-running; the robot's own watchdog (the sim's command_timeout) at one period
    argv = launch_argv(hosts, "--realtime", "--record", str(tmp_path / "bag_c"), "--log-dir", str(tmp_path / "logs"),
                       "--max-iterations", "2000", "--timeout", "200", f"-p=sim.command_timeout:={period}",
                       f"-p=controller.pose_timeout:={pose_timeout}", *controller_side.readers(), *robot_side.readers())
    launch = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # servoing: the camera moves under nonzero commands
        assert wait_for(lambda: sum(np.any(line["values"]) for line in controller_side.of(twist)) >= 10, 120), "no servoing seen"
        cut = time.time_ns()
        hosts.link("b", up=False)
        time.sleep(1.0)  # the cut's length: the 1 s
        hosts.link("b", up=True)
        restored = time.time_ns()
        out, err = launch.communicate(timeout=240)
    finally:
        if launch.poll() is None:
            stop_process(launch)
        controller_side.stop()
        robot_side.stop()
    assert launch.returncode == 0, err[-3000:]
    summary = json.loads(out)
    assert summary["converged"]

    # the controller, cut off from the clock and the poses, commands zero within pose_timeout of
    # the last pose (publication times: the publishers' DDS source timestamps, one machine clock)
    zero = [line for line in controller_side.of(twist) if cut < line["published_ns"] < restored and not np.any(line["values"])]
    assert zero, "no zero command during the cut"
    last_pose = max(line["published_ns"] for line in controller_side.of(pose) if line["published_ns"] < zero[0]["published_ns"])
    assert (zero[0]["published_ns"] - last_pose) * 1e-9 <= pose_timeout + SCHEDULING, "the zero came late"
    during = [line for line in controller_side.of(twist) if zero[0]["published_ns"] <= line["published_ns"] < restored]
    assert len(during) > 10 and not any(np.any(line["values"]) for line in during)  # zeros at watchdog_rate, nothing else

    # the camera moves at most one period's motion after the cut: the sim, its commands gone,
    # executes the last one for one period (command_timeout) and then holds still
    frames = [(line["published_ns"], np.array(line["values"])) for line in robot_side.of(truth)]
    steps = [(t, float(np.linalg.norm(p - q))) for (_, q), (t, p) in zip(frames[:-1], frames[1:])]
    before = [d for t, d in steps if t < cut]
    after = [d for t, d in steps if cut <= t < restored]
    assert max(before[-3:]) > 1e-4, "the camera was not moving before the cut"
    assert len(after) > 10, "the sim stopped publishing during the cut"
    moving = [d for d in after if d > 1e-9]
    assert len(moving) <= 1, after  # one period's motion at most, then still
    assert sum(moving) <= 1.5 * max(before[-3:]), (moving, before[-3:])

    # the recorder on host c, cut off from host b, says what it lost
    recording = summary["recording"]
    assert recording["ok"]
    # the controller streamed zeros during the cut, more than its writer's history holds: the
    # recorder counts exactly those host b sent (its probe, on loopback) that are not in the bag
    sent = len(controller_side.of(twist))
    in_bag = bag_counts(tmp_path / "bag_c")[twist]
    assert sent > in_bag
    assert recording["dropped"] == {twist: sent - in_bag}, recording
    assert f"{twist}: {sent - in_bag}" in err, err[-3000:]


@needs_hosts
def test_without_multicast_nodes_started_by_hand_on_each_host_converge_through_a_discovery_server(hosts, tmp_path):
    hosts.block_multicast()  # no host can join a multicast group: DDS's default discovery finds nothing
    short = ["--max-iterations", "200", "-p=sim.startup_timeout:=3"]
    alone = subprocess.run(launch_argv(hosts, *short, "--timeout", "12", "--log-dir", str(tmp_path / "alone")), cwd=ROOT,
                           env=subnet_env(), capture_output=True, text=True, timeout=120)
    assert alone.returncode == exit_status.NOT_CONVERGED, alone.stderr[-2000:]
    assert summary_of(alone)["iterations"] == 0, "the graph discovered itself without multicast"

    # the README's way across machines: the run's parameters file, then each machine's nodes by hand
    bag, run_file, frames = tmp_path / "bag_c", tmp_path / "run.yaml", 150
    pbvs = [sys.executable, "-m", "pbvs_ros.cli"]
    written = subprocess.run([*pbvs, "launch", "--record", str(bag), "--write-params", str(run_file), f"-p=sim.max_frames:={frames}"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert written.returncode == 0, written.stderr
    server = subprocess.Popen(hosts.argv("b", [*pbvs, "discovery", "--address", hosts.address("b")]), cwd=ROOT,
                              env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    said: list[str] = []
    threading.Thread(target=lambda: said.extend(server.stdout), daemon=True).start()
    # super clients: the sim waits for subscriptions to topics it does not publish, the recorder
    # records every topic; a plain client learns only of the endpoints matching its own
    env = subnet_env(ROS_DISCOVERY_SERVER=f"{hosts.address('b')}:11811", ROS_SUPER_CLIENT="TRUE")
    nodes: dict[str, subprocess.Popen] = {}
    try:
        assert wait_for(lambda: any("Server is running" in line for line in said), 30), f"no discovery server: {said}"
        for node, host in (("recorder", "c"), ("controller", "b"), ("pose_estimator", "b"), ("led_detector", "a"), ("sim", "a")):
            argv = [*pbvs, "run", node, "--ros-args", "--params-file", str(Path(ROOT) / "config" / "pbvs.yaml"), "--params-file", str(run_file)]
            with open(tmp_path / f"{node}.log", "w") as log:
                nodes[node] = subprocess.Popen(hosts.argv(host, argv), cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        assert nodes["sim"].wait(timeout=240) == 0, (tmp_path / "sim.log").read_text()[-2000:]  # ends by itself at max_frames
    finally:
        codes = {node: stop_process(nodes[node]) for node in ("led_detector", "pose_estimator", "controller", "recorder")
                 if node in nodes}
        stop_process(server)
    assert all(code in (exit_status.OK, exit_status.SIGINT) for code in codes.values()), codes
    assert "startup: starting without" not in (tmp_path / "sim.log").read_text(), "frame 0 did not wait for every reader"
    report = subprocess.run([*pbvs, "report", str(bag), "--json", "-o", str(tmp_path / "report")], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stderr[-2000:]
    summary = json.loads(Path(json.loads(report.stdout)["summary"]).read_text())
    assert summary["converged"], summary
    assert bag_counts(bag)[names.resolve(names.TRUE_POSE)] == frames


@needs_hosts
def test_the_hosts_reach_each_other_and_leave_nothing_behind_even_after_a_failure():
    stale = "pbvs4194305-x"  # above the largest PID Linux gives: the namespace of a run long gone
    subprocess.run(["ip", "netns", "add", stale], check=True)
    with pytest.raises(RuntimeError, match="inside"):
        with netns.HostNetwork(("x", "y")) as network:
            made = [network.netns("x"), network.netns("y"), network.switch]
            assert set(made) <= set(netns.listed()) and stale not in netns.listed()
            left_running = subprocess.Popen(network.argv("x", ["sleep", "600"]))
            listen = "import socket; s = socket.create_server(('', 5555)); print(s.accept()[0].recv(5).decode(), flush=True)"
            server = subprocess.Popen(network.argv("y", [sys.executable, "-c", listen]), stdout=subprocess.PIPE, text=True)
            send = (f"import socket, time\nfor _ in range(100):\n    try: socket.create_connection(('{network.address('y')}', 5555)).send(b'hello'); break\n"
                    "    except OSError: time.sleep(0.05)")
            subprocess.run(network.argv("x", [sys.executable, "-c", send]), check=True, timeout=30)
            assert server.communicate(timeout=30)[0].strip() == "hello"  # from x to y's address, over the bridge
            lonely = subprocess.run(network.argv("x", [sys.executable, "-c", f"import socket; socket.create_connection(('{network.address('y')}', 5555), 2)"]),
                                    capture_output=True, text=True)
            assert lonely.returncode != 0  # nobody listens any more: the bytes above did cross
            with pytest.raises(netns.HostNetworkError, match="exists already"):
                netns.HostNetwork(("x",), prefix=network.prefix).__enter__()
            raise RuntimeError("a failure inside the block")
    assert not set(made) & set(netns.listed())
    assert left_running.wait(timeout=10) == -signal.SIGKILL  # killed, not left behind in a deleted namespace


@needs_hosts
def test_bench_hosts_compares_the_split_graph_with_one_host_in_the_same_run():
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bench", "hosts", "--json", "--frames", "40"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(done.stdout)
    assert figures["converged"] and figures["iterations"] == figures["iterations_one_host"]
    assert figures["messages_lost"] == 0
    assert figures["latency_samples"] == figures["frames_measured"] == 30, done.stderr[-3000:]
    assert figures["latency_over_one_host"] == pytest.approx(figures["latency_ms_p50"] / figures["latency_ms_p50_one_host"])
    assert figures["lockstep_hz"] > 0 and figures["lockstep_hz_one_host"] > 0


def test_bench_hosts_without_the_means_to_make_hosts_says_why_and_exits_1(tmp_path):
    python_only = tmp_path / "bin"
    python_only.mkdir()
    (python_only / "python3").symlink_to(sys.executable)
    env = {**os.environ, "PATH": str(python_only)}  # no `ip`
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bench", "hosts", "--json"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "cannot make the test hosts" in done.stderr and ("ip" in done.stderr or "root" in done.stderr), done.stderr
    assert "Traceback" not in done.stderr and not done.stdout


@pytest.mark.parametrize("args,says", [
    (["--netns", "sim"], "expected NODE=NETNS"),
    (["--netns", "camera=pbvs-none"], "no node 'camera' in the run"),
    (["--netns", "sim=pbvs-no-such-namespace"], "no network namespace pbvs-no-such-namespace" if os.geteuid() == 0 else "needs root"),
    (["--netns", "sim=x", "--write-params", "run.yaml"], "starts none"),
])
def test_a_bad_placement_is_a_usage_error_before_anything_starts(args, says, tmp_path):
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "launch", *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == exit_status.USAGE and says in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and not list(tmp_path.iterdir())


def test_write_params_gives_the_launch_files_sections_and_free_running_the_clock_timeout(tmp_path):
    import yaml

    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "launch", "--realtime", "--law", "screw", "--write-params",
                           str(tmp_path / "run.yaml")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    sections = yaml.safe_load((tmp_path / "run.yaml").read_text())
    controller = sections["/**/controller"]["ros__parameters"]
    assert controller["law"] == "screw" and controller["clock_timeout"] == controller.get("pose_timeout", 0.2)
    readers = sections["/**/sim"]["ros__parameters"]["startup_readers"]
    assert "camera/image_raw@led_detector" in readers and not any("pbvs_launch_monitor" in r for r in readers)
