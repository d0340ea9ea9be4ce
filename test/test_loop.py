"""The whole graph over DDS, one OS process per node, lockstep, on the test run's own domain.

Every figure is measured on the simulator's ground truth (/sim/target_pose_true), not on the
estimate the controller sees; the paper: convergence within about 200 iterations, camera speeds
under 1 m/s and 114 deg/s.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from geometry_msgs.msg import Polygon, PolygonStamped, PoseStamped, TwistStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from pbvs_ros import exit_status, graph, names, scenario

from pbvs_ros.control import laws
from pbvs_ros.graph import stop_process
from pbvs_ros.msgconv import twist_to_array
from pbvs_ros.run import EXIT_CONVERGED, GraphRun

from rosproc import ROOT, child_processes, listening, stop

pytestmark = pytest.mark.dds
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
TOLERANCE_M, TOLERANCE_RAD = 1e-3, np.deg2rad(0.2)
MAX_LINEAR, MAX_ANGULAR = laws.DEFAULT_MAX_LINEAR_SPEED, laws.DEFAULT_MAX_ANGULAR_SPEED  # the controller's limits
LISTENER = "test_listener"  # the node name of rosproc's Listener


def heard_by_listener(listener, log_dir, **fields) -> GraphRun:
    """The run of `fields` whose frame 0 also waits for the test listener's /cmd_twist subscription,
    so that the listener hears every command, the first (fastest) ones included. The sim sees
    that subscription in the graph before the controller may have matched it, so the sim starts
    only once the listener has discovered the controller's /cmd_twist publisher."""
    spec = graph.RunSpec(**fields, extra_readers=(f"{names.CMD_TWIST}@{LISTENER}",))
    return GraphRun(spec, log_dir, before_sim=lambda: listener.node.count_publishers(names.CMD_TWIST) > 0)


def assert_converged_within_limits(run: GraphRun, status: int, iterations: int = 200) -> dict:
    summary = run.summary()
    assert status == EXIT_CONVERGED, summary
    assert run.progress.history[0][0] == 0.0, "the monitor missed frame 0: the iteration count would be short"
    assert summary["iterations"] <= iterations
    assert summary["final_translation_error_m"] <= TOLERANCE_M
    assert summary["final_rotation_error_rad"] <= TOLERANCE_RAD
    assert summary["max_linear_speed"] <= MAX_LINEAR + 1e-6
    assert summary["max_angular_speed"] <= MAX_ANGULAR + 1e-6
    return summary


def commands_within_limits(commands: list[TwistStamped]) -> None:
    for msg in commands:
        c_T = twist_to_array(msg.twist)
        assert np.all(np.isfinite(c_T))
        assert np.linalg.norm(c_T[:3]) <= MAX_LINEAR + 1e-9 and np.linalg.norm(c_T[3:]) <= MAX_ANGULAR + 1e-9


# The paper's case, 15 deg, runs in `make test` for both laws: task_function here, screw in
# test_lockstep_runs_are_identical (the same run, twice, with every assertion of this test). The
# other angles of the paper's table are `slow`: every angle and law also converges in the
# closed-loop tests of the same laws without DDS (test_closed_loop.py), and pbvs launch's screw
# run at -15 deg (test_pbvs_launch_prints_one_json_object_of_the_ground_truth) is in `make test`.
PAPER_CASE = 15.0


def paper_case(law: str, theta_x: float):
    marks = () if (law, theta_x) == ("task_function", PAPER_CASE) else (pytest.mark.slow,)
    return pytest.param(law, theta_x, marks=marks)


@pytest.mark.parametrize("law,theta_x", [
    paper_case(law, theta_x) for law in ("task_function", "screw") for theta_x in scenario.load("paper-exp").theta_x_deg
])
def test_paper_experiment_converges(law, theta_x, tmp_path):
    with listening() as listener:
        listener.subscribe(names.CMD_TWIST, TwistStamped, RELIABLE)
        with heard_by_listener(listener, tmp_path, theta_x_deg=theta_x, law=law) as run:
            status = run.wait(max_iterations=200, timeout=120)
        assert_converged_within_limits(run, status)
        commands_within_limits(listener.received(names.CMD_TWIST))


@pytest.mark.parametrize("robot,case", [("cartesian6", "paper-exp"), ("panda", "panda-approach")])
def test_joint_velocity_output_converges(robot, case, tmp_path):
    with GraphRun(graph.RunSpec(scenario=case, output="joint_velocity", robot=robot), tmp_path) as run:
        status = run.wait(max_iterations=200, timeout=120)
    assert_converged_within_limits(run, status)


def test_a_finished_run_leaves_no_monitor_in_the_graph(tmp_path):
    """The run's monitor node and its subscriptions leave the graph when the run ends (pbvs launch and
    demo keep the run for its summary, and run the next one in the same process)."""
    def monitored() -> tuple[bool, int]:
        return graph.MONITOR_NODE in probe.node.get_node_names(), probe.node.count_subscribers(names.TRUE_POSE)

    with listening(name="after_run_probe") as probe:
        with GraphRun(graph.RunSpec(law="screw", overrides={"sim": {"max_frames": 3}}), tmp_path) as run:
            assert run.wait_until(lambda: run.progress.frames >= 1, timeout=60)
            assert probe.wait_for(lambda: monitored() == (True, 1), 10.0), monitored()
        assert probe.wait_for(lambda: monitored() == (False, 0), 10.0), monitored()
    assert run.summary()["law"] == "screw"


class SimStartSpy(GraphRun):
    """A GraphRun that notes, as it starts the sim, which of its monitor's pipeline readers are unmatched."""

    def start_node(self, name: str, run_params=None) -> None:
        if name == "sim":
            self.unmatched_at_sim_start = self.monitor_unmatched()
            self.publishers_at_sim_start = [count() for count in self.counts]
        super().start_node(name, run_params)


def test_the_sim_starts_once_the_monitors_readers_of_the_pipeline_have_matched_and_they_hear_frame_0(tmp_path):
    """A caller's readers of the pipeline's topics (on_node: a typed one and a raw one) hear frame 0's
    status and points: the pipeline's publishers exist before the sim, which waits for readers of
    its own topics only, so GraphRun starts the sim once these have matched."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from pbvs_ros.msgconv import header_stamp_ns
    from pbvs_ros.nodes._attributed import AttributedSubscription

    statuses, points = [], []

    def subscribe(node) -> None:
        status = node.create_subscription(DiagnosticStatus, names.CONTROLLER_STATUS,
                                          lambda msg: statuses.append({kv.key: kv.value for kv in msg.values}), RELIABLE)
        raw = AttributedSubscription(node, PolygonStamped, names.LED_POINTS, lambda data, info: points.append(header_stamp_ns(data)),
                                     RELIABLE, raw=True)
        run.counts = (status.get_publisher_count, raw.get_publisher_count)

    run = SimStartSpy(graph.RunSpec(law="screw", overrides={"sim": {"max_frames": 5}}), tmp_path, on_node=subscribe)
    with run:
        assert run.wait_until(lambda: len(points) >= 5 and len(statuses) >= 5, timeout=60), (points, statuses)
    assert run.unmatched_at_sim_start == [] and run.publishers_at_sim_start == [1, 1]
    assert points[0] == 0 and statuses[0]["stamp"] == "0.000000000"


def test_a_monitor_reader_that_cannot_match_is_named_with_its_qos_and_the_run_goes_on(tmp_path, monkeypatch):
    """A transient-local reader of the controller's volatile status never matches: once the wait
    is over the run warns and starts the sim all the same; with the controller's publisher in the
    graph, the topic is named with its QoS."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import DurabilityPolicy

    from pbvs_ros import run as run_module

    monkeypatch.setattr(run_module, "RECORDER_TIMEOUT", 0.5)  # the wait gives up before the pipeline is up
    warnings = []
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def subscribe(node) -> None:
        node.create_subscription(DiagnosticStatus, names.CONTROLLER_STATUS, lambda msg: None, latched)

    spec = graph.RunSpec(law="screw", overrides={"sim": {"max_frames": 3}})
    with GraphRun(spec, tmp_path, on_node=subscribe, warn=warnings.append) as run:
        assert run.wait_until(lambda: run.progress.frames >= 3, timeout=60)
        assert run.node.get_publishers_info_by_topic("/controller/status")  # the frames were answered
        assert not run.monitor_matched()
        described = run.describe_unmatched()
    assert len(warnings) == 1 and warnings[0].startswith("the monitor's readers of /controller/status (") \
        and warnings[0].endswith("have not matched a publisher in 0.5 s; they may miss the first frames' messages"), warnings
    assert described == "/controller/status (a publisher is in the graph: its QoS may not match the reader's)"


def test_law_swap_mid_run_takes_effect_and_converges(tmp_path):
    # free-running at 25 Hz, as a user swaps the law while the robot moves. In lockstep at ~150 Hz
    # the run outpaced the test: the client's discovery of the controller's six parameter services
    # (rclpy polls each every 0.25 s) took 2.5-3.8 s, by when the run was past frame 50 or had
    # converged; the set itself took 4 ms
    with GraphRun(graph.RunSpec(law="task_function", lockstep=False), tmp_path) as run:
        pids = {name: p.pid for name, p in run.processes.running.items()}
        client = AsyncParameterClient(run.node, "/controller")
        assert client.wait_for_services(timeout_sec=20.0)
        assert run.wait_until(lambda: run.progress.frames >= 50, timeout=60)
        future = client.set_parameters([Parameter("law", value="screw")])
        deadline = time.monotonic() + 10
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.result().results[0].successful
        swapped_at = run.progress.frames
        status = run.wait(max_iterations=300, timeout=120)
        assert {name: p.pid for name, p in run.processes.running.items()} == pids  # same processes
    summary = assert_converged_within_limits(run, status, iterations=300)
    # the task-function law alone needs ~110 iterations from here; the screw law far fewer after 50
    assert summary["iterations"] < 100, (swapped_at, summary)


def test_killed_pose_estimator_stops_camera_and_loop_resumes(tmp_path):
    pose_timeout, period = 0.2, 0.04
    with listening() as listener:
        listener.subscribe(names.CMD_TWIST, TwistStamped, RELIABLE)
        listener.subscribe(names.TASK_ERROR, Float64MultiArray, RELIABLE)  # one per pose the controller takes
        with heard_by_listener(listener, tmp_path, law="task_function") as run:
            assert run.wait_until(lambda: run.progress.frames >= 20, timeout=60)
            estimator = run.processes.running.pop("pose_estimator")
            estimator.send_signal(signal.SIGKILL)
            estimator.wait()
            killed_at = run.progress.history[-1][0]
            assert run.wait_until(lambda: run.progress.frames >= round(killed_at / period) + 15, timeout=120)
            # the controller commands zero within pose_timeout (sim time) of the last pose
            stamp = lambda m: m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec  # noqa: E731
            zeros = [stamp(m) for m in listener.received(names.CMD_TWIST) if stamp(m) > killed_at and not np.any(twist_to_array(m.twist))]
            assert zeros and zeros[0] <= killed_at + pose_timeout + 2 * period
            # and the camera stands still
            still = run.progress.history[-5:]
            for (_, a), (_, b) in zip(still, still[1:]):
                np.testing.assert_allclose(a, b, atol=1e-9)
            # meanwhile the controller's zero commands answer every frame, so lockstep runs on at
            # full speed: count the iterations to convergence from the first pose the controller
            # takes after the restart (not the first one published: it may discover the new
            # estimator a few frames later)
            taken = len(listener.received(names.TASK_ERROR))
            run.start_node("pose_estimator")
            assert run.wait_until(lambda: len(listener.received(names.TASK_ERROR)) > taken, timeout=60)
            resumed_at = run.progress.frames
            status = run.wait(max_iterations=resumed_at + 200, timeout=180)
    assert_converged_within_limits(run, status, iterations=resumed_at + 200)


def test_bad_input_never_makes_a_bad_command(tmp_path):
    with listening() as listener:
        listener.subscribe(names.CMD_TWIST, TwistStamped, RELIABLE)
        poses = listener.publisher(names.TARGET_POSE, PoseStamped, RELIABLE)
        points = listener.publisher(names.LED_POINTS, PolygonStamped, RELIABLE)
        with heard_by_listener(listener, tmp_path, law="screw") as run:
            assert run.wait_until(lambda: run.progress.frames >= 5, timeout=60)
            nan_pose, behind = PoseStamped(), PoseStamped()
            nan_pose.pose.position.x = float("nan")
            nan_pose.pose.orientation.w = 1.0
            behind.pose.position.z = -50.0
            behind.pose.orientation.w = 1.0
            for msg in (nan_pose, behind):
                msg.header.frame_id = "camera_optical_frame"
                poses.publish(msg)
            points.publish(PolygonStamped(polygon=Polygon(points=[])))
            status = run.wait(max_iterations=200, timeout=120)
        assert_converged_within_limits(run, status)
        commands = listener.received(names.CMD_TWIST)
        assert len(commands) >= 10
        commands_within_limits(commands)
    # the listener is a second publisher of /target/pose: its poses never reached the law
    # (the controller's own refusals of such poses: test_controller_safety.py)
    assert "ignored: following /pose_estimator" in (tmp_path / "controller.log").read_text()


def test_lockstep_runs_are_identical(tmp_path):
    # the paper's case with the screw law: each run also asserts what test_paper_experiment_converges does
    trajectories = []
    for i in range(2):
        with listening() as listener:
            listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
            with heard_by_listener(listener, tmp_path / str(i), theta_x_deg=PAPER_CASE, law="screw") as run:
                status = run.wait(max_iterations=200, timeout=120)
            assert_converged_within_limits(run, status)
            commands_within_limits(listener.received("/cmd_twist"))
        assert status == EXIT_CONVERGED
        trajectories.append(np.array([pose for _, pose in run.progress.history]))
        assert run.progress.history[0][0] == 0.0  # the monitor saw frame 0
    # the runs stop at convergence; the monitor may see one frame more in one of them
    frames = min(len(t) for t in trajectories)
    assert frames >= 20
    np.testing.assert_array_equal(trajectories[0][:frames], trajectories[1][:frames])


def run_pbvs(*argv: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pbvs_ros.cli", *argv], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_pbvs_launch_prints_one_json_object_of_the_ground_truth(tmp_path):
    result = run_pbvs("launch", "--law", "screw", "--theta-x", "-15", "--json", "--log-dir", str(tmp_path))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    for key in ("law", "output", "iterations", "converged", "final_translation_error_m", "final_rotation_error_rad",
                "max_linear_speed", "max_angular_speed", "wall_time_s"):
        assert key in summary
    assert summary["law"] == "screw" and summary["output"] == "twist" and summary["converged"]
    assert summary["final_translation_error_m"] <= TOLERANCE_M and summary["iterations"] <= 200


def test_pbvs_launch_exits_1_naming_a_node_that_died(tmp_path):
    # (a node refusing its parameters at start no longer dies: the launcher refuses them first, exit 2)
    launch = subprocess.Popen([sys.executable, "-m", "pbvs_ros.cli", "launch", "--json", "--log-dir", str(tmp_path)],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        controller = []
        while not controller and time.monotonic() < deadline and launch.poll() is None:
            controller = [pid for pid, argv in child_processes(launch.pid).items() if "pbvs_ros.nodes.controller" in argv]
            time.sleep(0.05)
        assert controller, "the launcher did not start the controller"
        os.kill(controller[0], signal.SIGKILL)
        out, err = launch.communicate(timeout=120)
    finally:
        stop(launch)
    assert launch.returncode == exit_status.FAILURE, err
    assert "node controller exited with -9" in err and "Traceback" not in err
    assert json.loads(out)["converged"] is False


def test_pbvs_launch_sets_the_recorders_parameters_and_exits_3_when_not_converged(tmp_path):
    # -p recorder.*: in the run's params file, which outranks config/pbvs.yaml's recorder section
    bag_dir = tmp_path / "bag"
    result = run_pbvs("launch", "--law", "screw", "--max-iterations", "5", "--record", str(bag_dir),
                      "-p", "recorder.chunk_size:=4096", "--json", "--log-dir", str(tmp_path / "logs"))
    assert result.returncode == exit_status.NOT_CONVERGED, result.stderr
    assert json.loads(result.stdout)["converged"] is False
    with open(bag_dir / "bag_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    images = next(c.id for c in summary.channels.values() if c.topic == names.resolve(names.IMAGE))
    # a 640x480 image (300 kB) fills a 4096-byte chunk by itself: one chunk per image at least
    assert summary.statistics.channel_message_counts[images] >= 5
    assert len(summary.chunk_indexes) >= summary.statistics.channel_message_counts[images]


@pytest.mark.parametrize("player_first", [False, True])
def test_replayed_bag_on_target_pose_next_to_a_realtime_graph_does_not_drive_the_camera(tmp_path, player_first):
    """The issue's case: `pbvs bag play bags/sample_demo --topics /target/pose --loop` next to a
    free-running graph (it used to end 1.3-2.2 m off). Started after the graph, the player is a
    second source and is ignored; started before it, it is followed first, its stale poses get zero
    commands, and the estimator's first pose takes over."""
    play = [sys.executable, "-m", "pbvs_ros.cli", "bag", "play", "bags/sample_demo", "--topics", names.resolve(names.TARGET_POSE), "--loop"]
    player = None
    try:
        if player_first:
            player = subprocess.Popen(play, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            with listening([("/target/pose", PoseStamped)], name="player_probe") as probe:  # playing before the graph
                assert probe.wait_for_count("/target/pose", 1, 60.0)
        with GraphRun(graph.RunSpec(lockstep=False), tmp_path) as run:
            if not player_first:
                assert run.wait_until(lambda: run.progress.frames >= 10, timeout=60)
                player = subprocess.Popen(play, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            status = run.wait(max_iterations=300, timeout=120)
        assert player.poll() is None  # it played all along
    finally:
        if player is not None:
            stop_process(player)
    assert_converged_within_limits(run, status, iterations=300)
    log = (tmp_path / "controller.log").read_text()
    assert "/target/pose from /player ignored: following /pose_estimator" in log
