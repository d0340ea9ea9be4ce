"""One run of the whole graph: its node processes, a ground-truth monitor, the recorder's drain.

`GraphRun` starts the nodes of a `graph.RunSpec` in order (recorder, pipeline, sim last), watches
the simulator's ground truth (`sim/target_pose_true`) in a `Progress`, and stops everything in
order. `pbvs launch`, `pbvs demo`, the benchmarks and the tests run graphs through it; printing
stays with the commands (warnings go to the `warn` callable, progress to `on_progress`).
In a namespace (`RunSpec.namespace`) the monitor is a node of that namespace too, so that its
names (the truth, the recorder's services, a caller's `on_node` subscriptions) resolve there.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from pbvs_ros import exit_status, graph, names
from pbvs_ros.control import se3
from pbvs_ros.stopping import StopSignals

EXIT_CONVERGED, EXIT_NODE_DIED, EXIT_NOT_CONVERGED = exit_status.OK, exit_status.FAILURE, exit_status.NOT_CONVERGED
HOLD_FRAMES = 5  # frames in a row within tolerance that make a run converged
RECORDER_TIMEOUT = 30.0  # [s, wall] longest wait for the recorder's subscriptions before the sim starts


def warn_on_stderr(text: str) -> None:
    """The default `warn` of a run: one line on stderr, named for `pbvs launch`."""
    print(f"\npbvs launch: {text}", file=sys.stderr)


def per_topic(counts: dict[str, int]) -> str:
    """{topic: n} as "topic: n, topic: n", sorted by topic."""
    return ", ".join(f"{topic}: {n}" for topic, n in sorted(counts.items()))


class Progress:
    """Ground-truth bookkeeping of one run: the true poses, errors, camera speeds between frames.

    Converged: `hold` frames in a row within tolerance, counted from the first of them, so that a
    loop oscillating through the goal (a delayed plant, lambda beyond its monotone bound) is not
    called converged on the frame it passes by.

    The run's outcome stops where the run does: the frames after the one that makes it converged,
    or after `max_iterations` + 1 frames, still go into `history` and the live `errors`, but not
    into `outcome` (iterations, final errors, peak speeds). So a run's summary is the same whether
    its frames come live (`pbvs launch`) or from its bag (`pbvs report`), where the recorder caught
    a few more frames before the graph stopped.
    """

    def __init__(self, cd_M_o: np.ndarray, translation_tolerance: float, rotation_tolerance: float, hold: int = HOLD_FRAMES,
                 max_iterations: int | None = None) -> None:
        self.cd_M_o = cd_M_o
        self.tolerances = (translation_tolerance, rotation_tolerance)
        self.hold = hold
        self.max_iterations = max_iterations
        self.within_since: int | None = None  # the first frame of the current run of frames within tolerance
        self.converged_at: int | None = None  # that frame, once `hold` frames in a row were within tolerance
        self.errors = (float("nan"), float("nan"))  # of the last frame received
        self.final_errors = self.errors  # of the last frame of the outcome
        self.counted = 0  # frames of the outcome
        self.max_linear = 0.0
        self.max_angular = 0.0
        self.path_length = 0.0  # [m] of the optical centre, in the target frame
        self.history: list[tuple[float, np.ndarray]] = []  # (stamp [s], c_M_o) per frame received

    @property
    def frames(self) -> int:
        return len(self.history)

    @property
    def done(self) -> bool:
        """Converged, or past the iteration limit: later frames are not the run's outcome."""
        return self.converged_at is not None or (self.max_iterations is not None and self.counted > self.max_iterations)

    def add(self, stamp: float, c_M_o: np.ndarray) -> None:
        counted = not self.done
        if counted and self.history and stamp > self.history[-1][0]:
            last_stamp, last_c_M_o = self.history[-1]
            # the camera motion between frames: c_M_o' = exp(-T dt) c_M_o
            c_T = -se3.se3_log(c_M_o @ se3.inverse(last_c_M_o)) / (stamp - last_stamp)
            self.max_linear = max(self.max_linear, float(np.linalg.norm(c_T[:3])))
            self.max_angular = max(self.max_angular, float(np.linalg.norm(c_T[3:])))
            self.path_length += float(np.linalg.norm(se3.inverse(c_M_o)[:3, 3] - se3.inverse(last_c_M_o)[:3, 3]))
        self.errors = se3.pose_error(c_M_o, self.cd_M_o)
        self.history.append((stamp, c_M_o))
        if not counted:
            return
        self.counted, self.final_errors = self.frames, self.errors
        if self.errors[0] <= self.tolerances[0] and self.errors[1] <= self.tolerances[1]:
            self.within_since = self.frames - 1 if self.within_since is None else self.within_since
        else:
            self.within_since = None
        if self.converged_at is None and self.within_since is not None and self.frames - self.within_since >= self.hold:
            self.converged_at = self.within_since

    def outcome(self) -> dict:
        """The run's numbers, as `pbvs launch --json` and `pbvs report` give them."""
        return {
            "iterations": self.converged_at if self.converged_at is not None else max(self.counted - 1, 0),
            "converged": self.converged_at is not None,
            "final_translation_error_m": self.final_errors[0],
            "final_rotation_error_rad": self.final_errors[1],
            "max_linear_speed": self.max_linear,
            "max_angular_speed": self.max_angular,
            "path_length_m": self.path_length,
        }


class GraphRun:
    """One run of the graph: the node processes and a monitor of the ground truth.

    The monitor node spins in a thread of its own; `progress` is updated as frames arrive.
    Use as a context manager: the processes stop (SIGINT, then SIGKILL) when the block ends.
    With `stop_signals` (the launcher's), a SIGINT or SIGTERM ends the start-up and `wait`.
    """

    def __init__(self, spec: graph.RunSpec, log_dir: Path, *,
                 translation_tolerance: float = 1e-3, rotation_tolerance: float = np.deg2rad(0.2),
                 on_node=None, stop_signals: StopSignals | None = None,
                 before_sim: Callable[[], bool] | None = None, warn: Callable[[str], None] = warn_on_stderr) -> None:
        from pbvs_ros.nodes._ros import transform_param  # rclpy: imported when a run starts, not with the CLI

        self.params = graph.node_parameters(spec)
        cd_M_o = transform_param(self.params["controller"], "desired")
        self.progress = Progress(cd_M_o, translation_tolerance, rotation_tolerance)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.record = spec.record
        self.namespace = spec.namespace
        self.netns = dict(spec.netns)
        self.lockstep = bool(self.params["sim"]["lockstep"])
        self.composed = spec.composed
        self.processes = graph.Processes()
        self.started = time.monotonic()
        self.on_node = on_node  # called with the monitor node before any process starts
        # waited for (at most RECORDER_TIMEOUT) before the sim starts: a caller's own reader matched, say
        if before_sim is not None and spec.composed:
            raise ValueError("before_sim: a composed run starts the sim with the pipeline, in one process")
        self.before_sim = before_sim
        self.stop_signals = stop_signals
        self.recording: dict | None = None  # {"ok", "lost", "dropped", "missed", "bag"} once the recorder has stopped
        self.warn = warn

    def interrupted(self) -> bool:
        return self.stop_signals is not None and self.stop_signals.received is not None

    def __enter__(self) -> "GraphRun":
        import threading

        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        from pbvs_ros.commands import UsageError
        from pbvs_ros.msgconv import pose_to_matrix
        from pbvs_ros.nodes._ros import executor_choice, keep_freed_memory, make_executor

        try:  # the executor of this process and of every node it starts (they inherit the variable)
            executor_choice()
        except ValueError as error:
            raise UsageError(str(error)) from None
        keep_freed_memory()  # the monitor may take images (bench loop)
        if not rclpy.ok():
            # without rclpy's signal handlers: a Ctrl-C is a KeyboardInterrupt (or the launcher's
            # StopSignals), and rclpy stays up for the stop, the recorder's drain included
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        # in the run's namespace, its clock remapped, with the nodes' own arguments
        self.node = rclpy.create_node(graph.MONITOR_NODE, cli_args=["--ros-args", *names.node_ros_args(self.namespace)])
        self.node.create_subscription(
            PoseStamped,
            names.TRUE_POSE,
            lambda msg: self.progress.add(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, pose_to_matrix(msg.pose)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
        )
        if self.on_node is not None:
            self.on_node(self.node)
        # the nodes' executor (the EventsExecutor): a subscription of `on_node` whose callback needs
        # the message info is an AttributedSubscription, which rclpy 7.1.6's EventsExecutor runs
        # (it refuses rclpy's own subscriptions that take a MessageInfo, with a SystemError)
        self._executor = make_executor()
        self._executor.add_node(self.node)
        self._spinning = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        try:
            self._start_processes()
        except BaseException:
            self.__exit__()  # no process started so far outlives a failed start
            raise
        self.started = time.monotonic()
        return self

    def _start_processes(self) -> None:
        if self.composed:
            # the pipeline cannot be up before the sim: frame 0 waits, in the sim's own wait for its
            # readers, for the monitor's readers of the pipeline's topics too
            self.params["sim"]["startup_readers"] = [*self.params["sim"]["startup_readers"], *self.monitor_readers()]
        run_params = graph.write_run_params(self.params, self.log_dir / "run_params.yaml")
        if self.record:
            self.start_node(graph.RECORDER_NODE, run_params)
        if self.composed:
            # the recorder's subscriptions to the pipeline's topics are among the sim's startup readers
            if not self.interrupted():
                self.start_node(graph.COMPOSED, run_params)
            return
        # the sim last, so that the pipeline is listening when frame 0 is rendered
        for name in graph.PIPELINE_NODES:
            self.start_node(name, run_params)
        if self.record and not self.wait_until(self.recorder_subscribed, timeout=RECORDER_TIMEOUT) and not self.interrupted():
            self.warn(f"the recorder has not subscribed to {', '.join(self.unrecorded())} yet; "
                      "their first messages may be missing from the bag")
        if not self.wait_until(self.monitor_matched, timeout=RECORDER_TIMEOUT) and not self.interrupted() and not self.processes.dead():
            self.warn(f"the monitor's readers of {self.describe_unmatched()} have not matched a publisher in "
                      f"{RECORDER_TIMEOUT:g} s; they may miss the first frames' messages")
        if self.before_sim is not None and not self.wait_until(self.before_sim, timeout=RECORDER_TIMEOUT) and not self.interrupted():
            self.warn("starting the sim before the caller's condition held")
        if not self.interrupted():
            self.start_node("sim", run_params)

    def unrecorded(self) -> list[str]:
        """Topics of the pipeline nodes' publishers without a recorder subscription, in the graph.

        The sim waits before frame 0 for the recorder on its own topics; the pipeline's
        publishers exist before, so the run waits here, before starting the sim, until the graph
        shows the recorder subscribed to each of them (those of docs/design.md and any further ones).
        """
        from rclpy.node import NodeNameNonExistentError
        from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

        topics = {names.resolve(t, self.namespace) for t in graph.PIPELINE_TOPICS}
        for name in graph.PIPELINE_NODES:
            try:
                topics.update(t for t, _ in self.node.get_publisher_names_and_types_by_node(name, self.namespace))
            except NodeNameNonExistentError:  # not in the graph yet: its topics (docs/design.md) are waited for
                pass
        # in a namespace the recorder records that namespace only (graph.node_parameters)
        inside = "/" if self.namespace == names.ROOT else self.namespace + "/"
        return sorted(
            t for t in topics
            if t.startswith(inside) and not topic_or_service_is_hidden(t)
            and not any((info.node_name, info.node_namespace) == (graph.RECORDER_NODE, self.namespace)
                        for info in self.node.get_subscriptions_info_by_topic(t))
        )

    def recorder_subscribed(self) -> bool:
        return not self.unrecorded()

    def monitor_unmatched(self) -> list[str]:
        """Topics of the pipeline (graph.PIPELINE_TOPICS) that a subscription of the monitor (`on_node`'s)
        reads without a matched publisher yet.

        Their publishers, the pipeline nodes, exist before the sim, which waits for the readers of
        its own topics only: a reader discovered late missed the first frames' statuses of a
        lockstep run (72 of 300 in one run; all 20 of a short run on a loaded machine).
        """
        return sorted({topic for topic, _, reader in self.pipeline_readers() if reader.get_publisher_count() == 0})

    def pipeline_readers(self) -> list[tuple[str, str, object]]:
        """(absolute topic, relative topic, subscription) of the monitor's subscriptions (its own and
        `on_node`'s, AttributedSubscriptions included) to the pipeline's topics (graph.PIPELINE_TOPICS)."""
        from pbvs_ros.nodes._attributed import AttributedSubscription

        relative = {names.resolve(t, self.namespace): t for t in graph.PIPELINE_TOPICS}
        readers = [(sub.topic_name, sub) for sub in self.node.subscriptions]
        readers += [(sub.topic, sub) for sub in self.node.waitables if isinstance(sub, AttributedSubscription)]
        return [(topic, relative[topic], reader) for topic, reader in readers if topic in relative]

    def monitor_readers(self) -> list[str]:
        """TOPIC@MONITOR_NODE (relative) of the monitor's subscriptions to the pipeline's topics."""
        return sorted({f"{topic}@{graph.MONITOR_NODE}" for _, topic, _ in self.pipeline_readers()})

    def monitor_matched(self) -> bool:
        return not self.monitor_unmatched()

    def describe_unmatched(self) -> str:
        """monitor_unmatched's topics, each said to be without a publisher in the graph or with one
        whose QoS may not match the reader's (a transient-local reader of a volatile writer, say)."""
        return ", ".join(
            f"{topic} (a publisher is in the graph: its QoS may not match the reader's)"
            if self.node.get_publishers_info_by_topic(topic) else f"{topic} (no publisher in the graph)"
            for topic in self.monitor_unmatched()
        )

    def start_node(self, name: str, run_params: Path | None = None) -> None:
        """(Re)start one node of the graph with the run's parameters."""
        run_params = run_params or self.log_dir / "run_params.yaml"
        argv = graph.node_argv(name, run_params, namespace=self.namespace, netns=self.netns.get(name))
        self.processes.start(name, argv, self.log_dir / f"{name}.log")

    def _spin(self) -> None:
        import rclpy

        from rclpy.executors import ExternalShutdownException

        try:
            while self._spinning and rclpy.ok():
                self._executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:  # rclpy was shut down under the monitor: it stops
            pass

    def death(self) -> str | None:
        """"node NAME exited with CODE; see LOG" of a node of the run that exited, None while all run."""
        dead = self.processes.dead()
        if not dead:
            return None
        name, code = next(iter(dead.items()))
        return f"node {name} exited with {code}; see {self.log_dir / (name + '.log')}"

    def wait(self, max_iterations: int, timeout: float, on_progress: Callable[[Progress], None] | None = None) -> int:
        """Block until converged (0), a node died (1), the iteration or wall-time limit (3), or a
        SIGINT / SIGTERM of the launcher (130 / 143); `on_progress` is called every 50 ms meanwhile."""
        self.progress.max_iterations = max_iterations
        while True:
            if self.interrupted():
                return self.stop_signals.status()
            death = self.death()
            if death is not None:
                self.warn(death)
                return EXIT_NODE_DIED
            if self.progress.converged_at is not None:
                return EXIT_CONVERGED
            if self.progress.done or time.monotonic() - self.started > timeout:
                return EXIT_NOT_CONVERGED
            if on_progress is not None:
                on_progress(self.progress)
            time.sleep(0.05)

    def wait_until(self, condition, timeout: float) -> bool:
        """Poll `condition()` until it holds, a node dies, or `timeout` [s, wall] passes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.processes.dead() and not self.interrupted():
            if condition():
                return True
            time.sleep(0.01)
        return bool(condition())

    def summary(self) -> dict:
        progress = self.progress
        return {
            "law": self.params["controller"]["law"],
            "output": self.params["controller"]["output"],
            "robot": self.params["sim"]["robot"],
            "scenario": self.params["sim"]["scenario"],
            "namespace": self.namespace,
            **progress.outcome(),
            "wall_time_s": time.monotonic() - self.started,
            "log_dir": str(self.log_dir),
        }

    def drain_recorder(self, settle: float = 0.3, timeout: float = 5.0) -> dict[str, int] | None:
        """Wait until the recorder's recorder/counts stay unchanged `settle` [s]: the messages
        still in DDS when the nodes stopped are then in the bag before it is closed."""
        import rclpy
        from std_srvs.srv import Trigger

        if not rclpy.ok():
            return None
        client = self.node.create_client(Trigger, names.resolve(names.RECORDER_COUNTS, self.namespace, graph.RECORDER_NODE))
        deadline = time.monotonic() + timeout
        counts, since = None, time.monotonic()
        try:
            while time.monotonic() < deadline and self.processes.running["recorder"].poll() is None:
                if not client.service_is_ready():
                    time.sleep(0.05)
                    continue
                future = client.call_async(Trigger.Request())
                while not future.done() and time.monotonic() < deadline:
                    time.sleep(0.01)
                if not future.done():
                    break
                now = json.loads(future.result().message)
                if now != counts:
                    counts, since = now, time.monotonic()
                elif time.monotonic() - since >= settle:
                    break
                time.sleep(0.05)
        finally:
            self.node.destroy_client(client)
        return counts

    def recorder_status(self, timeout: float = 5.0) -> dict | None:
        """The recorder's recorder/status: {"ok", "lost": {topic: n}, "error", "missed": {topic: n},
        "dropped": {topic: n}, "untracked": [topic]}; None without an answer."""
        import rclpy
        from std_srvs.srv import Trigger

        if not rclpy.ok():
            return None
        client = self.node.create_client(Trigger, names.resolve(names.RECORDER_STATUS, self.namespace, graph.RECORDER_NODE))
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            return json.loads(future.result().message) if future.done() else None
        finally:
            self.node.destroy_client(client)

    def stop_recorder(self) -> None:
        """Drain and stop the recorder; `recording` says whether the bag holds every message written
        ("ok", "lost": the writer's failures) and which messages never reached it ("dropped" in
        transport, "missed" before its subscription, {topic: n}: the bag is sound, and that is warned)."""
        self.drain_recorder()
        status = self.recorder_status() if self.processes.running["recorder"].poll() is None else None
        code = self.processes.stop("recorder")
        lost = sum(status["lost"].values()) if status else None
        # stopped by our SIGINT, the recorder exits 130 (pbvs_ros.exit_status); its own failure gives 1
        stopped_cleanly = code in (exit_status.OK, exit_status.SIGINT)
        self.recording = {"ok": bool(status and status["ok"]) and stopped_cleanly, "lost": lost,
                          "dropped": dict(sorted(status["dropped"].items())) if status else None,
                          "missed": dict(sorted(status["missed"].items())) if status else None, "bag": self.record}
        if not self.recording["ok"]:
            reason = status["error"] if status and status["error"] else f"the recorder exited with {code}"
            self.warn(f"recording failed: {reason}; see {self.log_dir / 'recorder.log'}")
        unrecorded = []
        if self.recording["dropped"]:
            unrecorded.append(f"dropped in transport {per_topic(self.recording['dropped'])}")
        if self.recording["missed"]:
            unrecorded.append(f"published before the recorder subscribed {per_topic(self.recording['missed'])}")
        if unrecorded:
            self.warn(f"the bag lacks messages that never reached the recorder: {'; '.join(unrecorded)}; "
                      f"see {self.log_dir / 'recorder.log'}")

    def __exit__(self, *exc: object) -> None:
        try:
            # lockstep, the sim first: no frame is left unanswered; free-running, the controller
            # first: the robot then stops by its own command_timeout, as when its controller exits,
            # and the controller does not see the sim's clock stand still (clock_timeout's zeros)
            order = graph.NODES if self.lockstep else ("controller", *(name for name in graph.NODES if name != "controller"))
            order = (graph.COMPOSED, *order)  # a composed run's one process, before the recorder
            for name in order:
                self.processes.stop(name)
            if "recorder" in self.processes.running:
                self.stop_recorder()
        finally:
            # whatever failed above, no process of the run outlives it
            self.processes.stop_all()
        self._spinning = False
        self._thread.join(2.0)
        # shutdown, not remove_node: the EventsExecutor only queues a removal for its next spin,
        # which never comes, and the monitor's subscriptions would stay in the graph
        self._executor.shutdown()
        self.node.destroy_node()
