"""`pbvs bench loop`: end-to-end latency, lockstep rate and CPU per node of the whole graph.

Latency is from the publication of frame k's image to the publication of the command stamped k:
the publishers' own write times, DDS source timestamps (one host clock), read by a passive
subscriber, so the monitor's own scheduling does not enter. It spans the image's transport,
detection, pose estimation, the law and the two hops between them. In lockstep the stamps are sim
time, so the image's publication stands for its stamp. Baselines in the same run: a DDS hop
between two Python nodes; the sim's render time per frame at the true poses of the frames
measured, most of them at the goal, where the LEDs' images are largest (the lockstep period cannot
go below it); and the floor (`floor_*`, not with --no-floor), the same figures of the same graph
without its work (pbvs_ros.bench._floor: each node's topics, types, QoS and message sizes, nothing
computed; each stand-in in its node's --netns), measured as the graph is, after it: what rclpy and
DDS alone cost on this host. `lockstep_over_floor` and `latency_over_floor` compare the two. A
floor that fails (a stand-in dies, a stall) leaves the graph's figures as they are, its own null,
and says why on stderr. The floor runs some seconds after the graph: on a shared machine the two
can see different loads, so a single ratio is worth less than the spread of a few.

The frames measured are frames 10 to FRAMES - 1 by their stamps (sim time k / rate_hz),
FRAMES - 10 of them whatever the timing, and the latency covers exactly those (`latency_samples` =
`frames_measured` unless this process missed a frame's image or command, which it then says):
the sim starts only once this process's readers have matched the pipeline's publishers, and stops
once frame FRAMES's image is out, the last measured frame is answered and the true poses are in.
`lockstep_hz` is from the images' write times: FRAMES - 10 periods between the images of frame 10
and frame FRAMES (or of the first frames after them whose images came in). A node that dies, or
30 s without a new image, ends the bench with a message.
`--stages` splits each frame's latency at the publications of /leds/points and /target/pose, and
adds the sim's part, frame k's command to frame k + 1's image. CPU is per node process from /proc,
read once frame 10's image has come in and again once frame FRAMES's has, per frame written
between the two readings, counted by the stamps of the images written then (`monitor`: this
process).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pbvs_ros import graph, names, netns as netns_module

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import int_at_least
from pbvs_ros.control import laws, se3
from pbvs_ros.stopping import child_environment

WARMUP_FRAMES = 10  # not measured: discovery and first allocations
STALL_TIMEOUT = 30.0  # [s, wall] without a new image before the bench gives up (frame 0 may wait 10 s)

HELP = "end-to-end latency image -> command (--stages: per stage), lockstep iterations per second, CPU per node per frame"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int_at_least(WARMUP_FRAMES + 1), default=300,
                        help=f"frames to run (the first {WARMUP_FRAMES} are not measured)")
    parser.add_argument("--law", choices=laws.LAWS, default="task_function")
    parser.add_argument("--stages", action="store_true",
                        help="also time each stage: image -> /leds/points -> /target/pose -> command -> next image "
                        "(the extra subscriptions to /leds/points and /target/pose add load)")
    parser.add_argument("--composed", action="store_true",
                        help="the graph's four nodes in one process (pbvs launch --composed), the floor's stand-ins too")
    parser.add_argument("--no-floor", dest="floor", action="store_false",
                        help="skip the floor, the same graph without its work (floor_* and the *_over_floor ratios)")
    parser.add_argument("--netns", action="append", default=[], metavar="NODE=NETNS",
                        help="run NODE in Linux network namespace NETNS (as pbvs launch --netns; pbvs bench hosts uses it)")


def proc_stat(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (field 3, the state, first)."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def cpu_seconds(pid: int) -> float:
    """CPU time of a process [s], every thread's, the exited ones' too: its CPU-time clock, to the
    nanosecond (the clock id glibc's clock_getcpuclockid gives: (~pid << 3) | 2, CPUCLOCK_SCHED).
    Where that clock cannot be read, /proc's user + system time, in clock ticks (10 ms): a frame
    of a few ms would then read 0 or 10 ms."""
    try:
        return time.clock_gettime_ns(((~pid) << 3) | 2) / 1e9
    except OSError:
        fields = proc_stat(pid)
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def dds_hop_ms(node, samples: int = 200) -> np.ndarray:
    """Baseline: one DDS hop between two Python nodes [ms], half the ping-pong round trip of a PoseStamped."""
    import subprocess

    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pbvs_ros.graph import stop_process

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    # this process as the parent it stops with: an inherited PBVS_PARENT_PID (a bench started by
    # `pbvs bench hosts`) names another, and the node would stop at once
    echo = subprocess.Popen([sys.executable, "-m", "pbvs_ros.bench._echo"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=child_environment())
    answered: dict[int, float] = {}
    node.create_subscription(PoseStamped, "pbvs_bench/pong", lambda m: answered.setdefault(m.header.stamp.sec, time.perf_counter()), qos)
    ping = node.create_publisher(PoseStamped, "pbvs_bench/ping", qos)
    try:
        deadline = time.monotonic() + 30
        while (ping.get_subscription_count() == 0 or node.count_publishers("pbvs_bench/pong") == 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        sent = {}
        for i in range(samples + 10):
            msg = PoseStamped()
            msg.header.stamp.sec = i
            sent[i] = time.perf_counter()
            ping.publish(msg)
            end = time.monotonic() + 1.0
            while i not in answered and time.monotonic() < end:
                time.sleep(0.0002)
        return np.array([(answered[i] - sent[i]) * 1e3 / 2 for i in range(10, samples + 10) if i in answered])
    finally:
        stop_process(echo)


def lockstep_rate(written: dict[int, int], start_ns: int, end_ns: int, period_ns: int) -> float | None:
    """Frames per second [Hz] from the images' write times `written` (stamp -> write time, [ns]): the
    periods between the first image received of frame start_ns or later and the first of end_ns or
    later, so that a lost image moves an end of the span instead of miscounting it; None if the two
    are one image or either is missing."""
    first = min((s for s in written if s >= start_ns), default=None)
    last = min((s for s in written if s >= end_ns), default=None)
    if first is None or last is None or last <= first:
        return None
    return (last - first) / period_ns / ((written[last] - written[first]) * 1e-9)


def frames_written(written: dict[int, int], from_ns: int, to_ns: int, period_ns: int) -> int:
    """The frames the sim wrote between from_ns and to_ns (write times, [ns]), counted by the stamps of
    the images received that were written then, so that an image lost inside the window still counts."""
    within = [s for s, t in written.items() if from_ns <= t < to_ns]
    return (max(within) - min(within)) // period_ns + 1 if within else 0


def render_ms_median(sim_values: dict, c_M_os: list[np.ndarray], renders: int = 100) -> float:
    """Baseline: the sim's render time per frame [ms] in this process, the median over up to `renders`
    of the true poses c_M_o (4, 4) the camera had, spread evenly over them. The world is the sim's
    (its parameter values `sim_values`, its target placement), so the LEDs' windows, which grow as
    the camera nears the target, are drawn and exposed as the sim drew them."""
    from pbvs_ros import scenario
    from pbvs_ros.nodes.sim import world_config
    from pbvs_ros.sim.render import expose_windows
    from pbvs_ros.sim.world import World

    world = World(world_config(sim_values), scenario.load(sim_values["scenario"]))
    K = world.config.intrinsics
    try:
        chosen = [c_M_os[round(i)] for i in np.linspace(0, len(c_M_os) - 1, min(renders, len(c_M_os)))]
        w_M_cs = [world.w_M_o0 @ se3.inverse(c_M_o) for c_M_o in chosen]
        expose_windows(world.scene.windows(w_M_cs[0]), K.height, K.width)  # the first render's set-up, not timed
        times = []
        for w_M_c in w_M_cs:
            start = time.perf_counter()
            expose_windows(world.scene.windows(w_M_c), K.height, K.width)
            times.append(time.perf_counter() - start)
        return float(np.median(times) * 1e3)
    finally:
        world.close()


def sim_values(spec) -> dict:
    """The sim's parameter values in the run `spec`: its defaults, config/pbvs.yaml's, the run's."""
    import yaml

    from pbvs_ros.nodes import sim
    from pbvs_ros.nodes._start_checks import node_values

    with open(graph.params_file()) as stream:
        return node_values(sim.PARAMS, yaml.safe_load(stream), "sim", graph.node_parameters(spec)["sim"])


STAGES = (("image", "points"), ("points", "pose"), ("pose", "command"))  # the pipeline's three stages, in order


def frame_delays_ms(first: dict[int, int], then: dict[int, int], stamps: list[int]) -> np.ndarray:
    """Per frame stamp, then[stamp] - first[stamp] [ms], for the stamps both saw."""
    return np.array([(then[s] - first[s]) * 1e-6 for s in stamps if s in first and s in then])


def percentiles(prefix: str, values_ms: np.ndarray) -> dict[str, float]:
    """PREFIX_ms_p50 and PREFIX_ms_p99 of `values_ms` (None, JSON's null, without values)."""
    if not len(values_ms):
        return {f"{prefix}_ms_p50": None, f"{prefix}_ms_p99": None}
    return {f"{prefix}_ms_p50": float(np.percentile(values_ms, 50)), f"{prefix}_ms_p99": float(np.percentile(values_ms, 99))}


class WriteTimes:
    """The publishers' DDS write times [ns] (source timestamps, this host's clock) of the loop's
    messages, by kind and header stamp, as this process receives them: raw, on the monitor's
    EventsExecutor, only the stamps read and no message deserialized (the image is 300 kB), so that
    the monitor takes as little as it can of the two cores."""

    def __init__(self) -> None:
        self.published: dict[str, dict[int, int]] = {"image": {}, "points": {}, "pose": {}, "command": {}}
        self.latest_stamp, self.latest_written = -1, 0  # of the images received

    def _recorder(self, kind: str):
        from pbvs_ros.msgconv import header_stamp_ns

        times = self.published[kind]
        if kind != "image":
            return lambda data, info: times.setdefault(header_stamp_ns(data), info["source_timestamp"])

        def image(data, info) -> None:
            stamp = header_stamp_ns(data)
            times.setdefault(stamp, info["source_timestamp"])
            self.latest_stamp, self.latest_written = max(self.latest_stamp, stamp), max(self.latest_written, info["source_timestamp"])

        return image

    def subscribe(self, node, stages: bool, prefix: str = "") -> list:
        """Subscribe `node` to the image and command (with `stages` the points and pose too), each
        topic under `prefix` (a namespace, "/NS/") or relative to the node's namespace; the
        subscriptions."""
        from geometry_msgs.msg import PolygonStamped, PoseStamped, TwistStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        from pbvs_ros.nodes._attributed import AttributedSubscription

        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        topics = [(Image, names.IMAGE, "image"), (TwistStamped, names.CMD_TWIST, "command")]
        if stages:
            topics += [(PolygonStamped, names.LED_POINTS, "points"), (PoseStamped, names.TARGET_POSE, "pose")]
        return [AttributedSubscription(node, msg_type, prefix + topic, self._recorder(kind), qos, raw=True)
                for msg_type, topic, kind in topics]

    def wait_for_image(self, stamp_ns: int, written_after_ns: int, death, period_ns: int, logs: Path, what: str = "the ") -> None:
        """Until an image of frame stamp_ns or later, written after written_after_ns, has come in;
        SystemExit if `death()` names a dead node or STALL_TIMEOUT passes without a new image."""
        images = self.published["image"]
        count, since = len(images), time.monotonic()
        while not (self.latest_stamp >= stamp_ns and self.latest_written > written_after_ns):
            dead = death()
            if dead is not None:
                raise SystemExit(f"pbvs bench loop: {dead}")
            if len(images) != count:
                count, since = len(images), time.monotonic()
            elif time.monotonic() - since > STALL_TIMEOUT:
                raise SystemExit(f"pbvs bench loop: no new image of {what}graph for {STALL_TIMEOUT:g} s, {len(images)} received, "
                                 f"before frame {stamp_ns // period_ns}'s; the nodes' logs are in {logs}")
            time.sleep(0.01)

    def measure_cpu(self, pids: dict[str, int], first_ns: int, end_ns: int, death, period_ns: int, logs: Path,
                    what: str = "the ") -> tuple[dict, int, int]:
        """CPU time [s] of each process in `pids` and of this one ("monitor") from the image of frame
        first_ns to that of frame end_ns, with the two readings' times [ns, the DDS clock]."""
        self.wait_for_image(first_ns, 0, death, period_ns, logs, what)
        start = {name: cpu_seconds(pid) for name, pid in {**pids, "monitor": os.getpid()}.items()}
        from_ns = time.time_ns()  # the clock of the DDS source timestamps
        # and an image written since the first reading, so that at least one frame lies between the two
        self.wait_for_image(end_ns, from_ns, death, period_ns, logs, what)
        cpu = {name: cpu_seconds(pid) - start[name] for name, pid in {**pids, "monitor": os.getpid()}.items()}
        return cpu, from_ns, time.time_ns()

    def figures(self, stamps: list[int], end_ns: int, period_ns: int, cpu: tuple[dict, int, int], stages: bool,
                what: str = "the ") -> dict:
        """Latency, lockstep rate, stage delays and CPU per frame of the frames `stamps`; SystemExit
        when too little came in to tell. `what` names the graph in messages ("the ", "the floor's ")."""
        images, commands = self.published["image"], self.published["command"]
        frames = len(stamps)
        lockstep_hz = lockstep_rate(images, stamps[0], end_ns, period_ns)
        if lockstep_hz is None:
            raise SystemExit(f"pbvs bench loop: no image of {what}frames {stamps[0] // period_ns} to {stamps[-1] // period_ns} came here")
        seconds, from_ns, to_ns = cpu
        cpu_frames = frames_written(images, from_ns, to_ns, period_ns)
        if not cpu_frames:  # the wait for frame FRAMES's image saw one written between the readings
            raise SystemExit(f"pbvs bench loop: no image of {what}graph written between the two readings of CPU time came here "
                             "(did the clock step?)")
        answered = [s for s in stamps if s in images and s in commands]
        if not answered:
            raise SystemExit(f"pbvs bench loop: no image of {what}graph answered by a command "
                             f"({len(images)} images, {len(commands)} commands seen)")
        missed = frames - len(answered)
        if missed:
            lacking = {kind: [s // period_ns for s in stamps if s not in seen] for kind, seen in (("image", images), ("command", commands))}
            named = "; ".join(f"{kind} of frame{'s' * (len(ks) > 1)} {', '.join(map(str, ks[:8]))}{', ...' if len(ks) > 8 else ''}"
                              for kind, ks in lacking.items() if ks)
            print(f"pbvs bench loop: {missed} of the {frames} frames measured of {what}graph lack their image "
                  f"({len(lacking['image'])}) or command ({len(lacking['command'])}) here: {named}. A reliable writer keeps "
                  "its last 10 samples, so this process was that far behind (a loaded machine), or it matched the writer late",
                  file=sys.stderr)
        latency_ms = frame_delays_ms(images, commands, answered)
        figures = {
            "latency_ms_p50": float(np.percentile(latency_ms, 50)),
            "latency_ms_p99": float(np.percentile(latency_ms, 99)),
            "lockstep_hz": lockstep_hz,
            "frames_measured": frames,
            "latency_samples": int(len(latency_ms)),
        }
        if stages:
            for first, then in STAGES:
                figures.update(percentiles(f"stage_{first}_to_{then}", frame_delays_ms(self.published[first], self.published[then], answered)))
            # the sim's part: frame k's command to frame k + 1's image (a hop, the step, the render, the other topics)
            next_images = {s: images[s + period_ns] for s in answered if s + period_ns in images}
            figures.update(percentiles("stage_command_to_image", frame_delays_ms(commands, next_images, answered)))
        figures.update({f"cpu_ms_per_frame_{name}": 1e3 * value / cpu_frames for name, value in seconds.items()})
        if any(name in seconds for name in graph.PIPELINE_NODES):  # not of a composed graph: one process
            figures["cpu_ms_per_frame_pipeline"] = sum(1e3 * seconds[name] / cpu_frames for name in graph.PIPELINE_NODES if name in seconds)
        return figures


FLOOR_NAMESPACE = "/pbvs_bench_floor"  # the floor's graph, apart from the measured one's
# with the floor's figures (floor_ and the graph's keys); all null when the floor fails (the reason on
# stderr), the graph's own figures given all the same
FLOOR_RATIOS = ("lockstep_over_floor", "latency_over_floor")


def floor_figures(node, values: dict, frames: int, stages: bool, reliable_image: bool, logs: Path,
                  composed: bool = False, placement: dict[str, str] | None = None) -> dict:
    """Baseline: the loop's figures (the same frames, `stages` and CPU per node) of the graph with no
    work (pbvs_ros.bench._floor; `composed`: its four stand-ins in one process), each prefixed
    `floor_`: what rclpy and DDS alone cost this host. Each stand-in runs in the network namespace
    `placement` gives its node (--netns). `node` is this process's, spun elsewhere; the stand-ins'
    logs go to `logs`. SystemExit with the reason if the floor fails."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pbvs_ros.graph import Processes

    period_ns = round(1e9 / values["rate_hz"])
    times = WriteTimes()
    readers = times.subscribe(node, stages, FLOOR_NAMESPACE + "/")
    # the true pose as the run's monitor takes it (typed); the monitor has no sim time, no /clock
    node.create_subscription(PoseStamped, f"{FLOOR_NAMESPACE}/{names.TRUE_POSE}", lambda msg: None,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    width, height = int(values["camera.width"]), int(values["camera.height"])
    processes = Processes()

    def start(role: str, *options: str) -> None:
        argv = [sys.executable, "-m", "pbvs_ros.bench._floor", role, "--width", str(width), "--height", str(height), *options,
                "--ros-args", *names.node_ros_args(FLOOR_NAMESPACE)]
        netns = (placement or {}).get(role)
        processes.start(role, netns_module.in_netns(netns, argv) if netns else argv, logs / f"floor_{role}.log")

    def death() -> str | None:
        dead = processes.dead()
        if not dead:
            return None
        name, code = next(iter(dead.items()))
        return f"the floor's stand-in {name} exited with {code}; see {logs / f'floor_{name}.log'}"

    image = ["--reliable-image"] if reliable_image else []
    sim = ["--period-ns", str(period_ns), "--image-readers", "2"]  # the detector's and this process's
    try:
        if composed:
            # frame 0 waits in the process until its command publisher has matched the sim's reader and this one
            start(graph.COMPOSED, *image, *sim, "--command-readers", "2")
        else:
            for role in reversed(graph.PIPELINE_NODES):
                start(role, *(image if role == "led_detector" else []))
            # the sim last, once the pipeline's publishers are up: as the real graph's, it then waits for its readers
            deadline = time.monotonic() + 60
            # and this process's readers of them have matched them, as a run's monitor waits (GraphRun)
            while any(node.count_publishers(f"{FLOOR_NAMESPACE}/{topic}") == 0
                      for topic in (names.LED_POINTS, names.TARGET_POSE, names.CMD_TWIST)) \
                    or any(reader.get_publisher_count() == 0 for reader in readers if not reader.topic.endswith(names.IMAGE)):
                dead = death()
                if dead is not None or time.monotonic() > deadline:
                    raise SystemExit(f"pbvs bench loop: {dead or 'the floor stand-ins did not come up within 60 s'}")
                time.sleep(0.05)
            start("sim", *sim)
        stamps = [k * period_ns for k in range(WARMUP_FRAMES, frames)]
        pids = {name: process.pid for name, process in processes.running.items()}
        cpu = times.measure_cpu(pids, stamps[0], frames * period_ns, death, period_ns, logs, "the floor's ")
        end = time.monotonic() + 10
        while stamps[-1] not in times.published["command"] and time.monotonic() < end and death() is None:
            time.sleep(0.01)
    finally:
        processes.stop_all()
    return {f"floor_{name}": value for name, value in times.figures(stamps, frames * period_ns, period_ns, cpu, stages, "the floor's ").items()}


def run(args: argparse.Namespace) -> dict:
    import rclpy

    from pbvs_ros.run import GraphRun

    times = WriteTimes()
    # frame 0 also waits for this process's own image and command subscriptions
    monitor = tuple(f"{topic}@{graph.MONITOR_NODE}" for topic in (names.IMAGE, names.CMD_TWIST))
    try:
        placement = graph.parse_netns(args.netns)
        spec = graph.RunSpec(law=args.law, extra_readers=monitor, netns=placement, composed=args.composed)
        graph.check_netns(placement, graph.run_nodes(spec))
    except ValueError as error:
        raise UsageError(str(error)) from None
    values = sim_values(spec)
    period_ns = round(1e9 / values["rate_hz"])  # the sim's stamps are k period_ns
    stamps = [k * period_ns for k in range(WARMUP_FRAMES, args.frames)]  # the frames measured: 10 to FRAMES - 1
    end = args.frames * period_ns  # frame FRAMES, whose image ends the last measured period
    commands = times.published["command"]
    log_dir = Path(tempfile.mkdtemp(prefix="pbvs-bench-loop-"))
    # GraphRun starts the sim once those of the pipeline's topics have matched their publishers
    with GraphRun(spec, log_dir, on_node=lambda node: times.subscribe(node, args.stages)) as run:
        pids = {name: p.pid for name, p in run.processes.running.items()}
        cpu = times.measure_cpu(pids, stamps[0], end, run.death, period_ns, log_dir)
        # stopped once the last measured frame is answered and the true poses of frames 0 to FRAMES - 1
        # have come in (the monitor takes them typed, behind the raw images on a loaded machine)
        run.wait_until(lambda: stamps[-1] in commands and run.progress.frames >= args.frames, timeout=10)
        truth = {round(stamp * 1e9): c_M_o for stamp, c_M_o in run.progress.history}
        run.processes.stop("sim")  # first, as a lockstep run stops: no frame is left unanswered
        run.processes.stop_all()  # the graph is gone while the baselines are measured
        # the graph's figures first: what it measured is told before the baselines are run
        figures = times.figures(stamps, end, period_ns, cpu, args.stages)
        poses = [truth[s] for s in stamps if s in truth]
        if not poses:
            raise SystemExit(f"pbvs bench loop: no true pose of the {len(stamps)} frames measured came ({len(truth)} of other frames)")
        hops = dds_hop_ms(run.node)
        reliable_image = graph.node_parameters(spec)["led_detector"].get("image_qos", "sensor_data") == "reliable"
        floor = {}
        if args.floor:
            try:
                floor = floor_figures(run.node, values, args.frames, args.stages, reliable_image, log_dir, args.composed, placement)
            except SystemExit as failure:  # the graph's figures stand: the floor's (the same keys) are null, and why is told
                print(f"{failure} (the floor: its figures are null)", file=sys.stderr)
                floor = {f"floor_{key}": None for key in figures} | {key: None for key in FLOOR_RATIOS}
    rclpy.try_shutdown()
    figures["baseline_render_ms_median"] = render_ms_median(values, poses)
    figures["baseline_dds_hop_ms_p50"] = float(np.median(hops))
    figures.update(floor)
    # image -> points -> pose -> command is three hops plus the three nodes' work
    figures["latency_over_dds_hop"] = figures["latency_ms_p50"] / figures["baseline_dds_hop_ms_p50"]
    figures["lockstep_period_over_render"] = (1e3 / figures["lockstep_hz"]) / figures["baseline_render_ms_median"]
    if floor.get("floor_lockstep_hz"):  # the graph against itself without its work: how far its nodes' own costs keep it from the floor
        figures["lockstep_over_floor"] = figures["lockstep_hz"] / figures["floor_lockstep_hz"]
        figures["latency_over_floor"] = figures["latency_ms_p50"] / figures["floor_latency_ms_p50"]
    figures.update({f"cpu_s_per_100_iterations_{name}": figures[f"cpu_ms_per_frame_{name}"] / 10.0
                    for name in pids})
    return figures
