"""`pbvs bench bag`: recorder throughput for 640x480 mono8 images against the raw mcap writer, and
the player's timing error.

Recording: this process publishes `frames` images (reliable, as fast as DDS takes them) to a
`recorder` node in its own process; throughput is the recorded bytes over the recorded log-time
span (when `publisher_msgs_per_s` is lower, the publisher was the bottleneck), CPU share is the
recorder process's user+system time over the wall window from the first publish to the last
message recorded (1.0 = one core); CPU per message includes DDS reception. The baseline writes the
same serialized bytes with the mcap library in this process (`recorder_to_raw_mcap_ratio`: MB/s
over MB/s). Wall-time figures on a shared machine vary from run to run; CPU per message less.

High rate: 1920x1080 mono8 images at 30 Hz (62 MB/s), paced on wall time, for `hd_seconds`, from a
reliable KEEP_LAST 10 publisher to a recorder with its default parameters. `lost_1920x1080` is
the images published minus those in the bag, read back with the mcap library's reader;
`recorder_cpu_over_writer` the recorder process's CPU seconds (from /proc, DDS reception
included) per MB recorded over the mcap library writer's CPU seconds per MB writing as many
images of the same size (process time of its calls only, its chunk size and compression; the
median of three such writes, each file deleted after it).
`hd_sink_cpu_ms_per_MB`: the same stream taken by a node that only counts (pbvs_ros.bench._sink,
the recorder's executor and loop): the DDS reception in the recorder's figure. The images come
from a process of their own (pbvs_ros.bench._hd_publisher). Every process of this part has Fast
DDS's default transports (no profile file); the part is then run again with
config/fastdds_large_data.xml for the publisher, the recorder and the sink: the same keys with
the suffix `_large_data` (`recorder_cpu_over_writer_large_data`, `hd_sink_cpu_ms_per_MB_large_data`,
`lost_1920x1080_large_data`, ...), the writer measured again beside it. `crc_implementation`:
"zlib-ng" or "zlib", the bag writer's CRC-32 (pbvs_ros.rosbag.crc). Each recording is deleted as
soon as it is read back, so the page cache and the disk's writeback do not drift between parts.

Playback: a bag of `play_frames` images at 25 Hz is played by a `player` process; the error is
|received interval - recorded interval| per consecutive pair, received in this process.

Opening: every reader first checks each file record by record (pbvs_ros.rosbag.integrity); on a bag
of `open_messages` 64-byte messages its CPU time is set against the baseline of decoding every
message of the same chunks with the mcap library (`open_check_to_decode_ratio`).
"""
from __future__ import annotations

import argparse
import os
import select
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from pbvs_ros import graph, names, scenario
from pbvs_ros.bench.loop import cpu_seconds
from pbvs_ros.commands._arguments import int_at_least, positive_float, positive_int
from pbvs_ros.graph import stop_process
from pbvs_ros.stopping import child_environment

HELP = "recorder throughput (640x480, and 1920x1080 at 30 Hz) vs the raw mcap writer, and playback timing error"
HD_WIDTH, HD_HEIGHT, HD_RATE_HZ = 1920, 1080, 30.0
HD_TOPIC = "/bench/image_hd"
HD_PUBLISHER_DEPTH = 10  # a camera driver's reliable KEEP_LAST history
WRITER_RUNS = 3  # the writer's CPU per MB varies from one write to the next by up to 1.7x here: the median of 3
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")  # Fast DDS 2.x's, 3.x's


def large_data_profile() -> Path:
    return scenario.config_dir() / "fastdds_large_data.xml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pbvs_ros.rosbag import COMPRESSIONS  # ~35 ms of the CLI's start-up (mcap), for one list of choices

    parser.add_argument("--frames", type=positive_int, default=300, help="images published to the recorder")
    parser.add_argument("--play-frames", type=int_at_least(2), default=75, help="images at 25 Hz in the playback bag")
    parser.add_argument("--open-messages", type=positive_int, default=200_000, help="64-byte messages in the bag whose opening is timed")
    parser.add_argument("--compression", choices=COMPRESSIONS, default="none", help="chunk compression of both writers")
    parser.add_argument("--hd-seconds", type=positive_float, default=8.0,
                        help=f"seconds of {HD_WIDTH}x{HD_HEIGHT} mono8 images at {HD_RATE_HZ:g} Hz published to the recorder")


def _node_process(name: str, params: dict, env: dict[str, str] | None = None) -> subprocess.Popen:
    # only these parameters: graph.node_argv would add config/pbvs.yaml, whose recorder section
    # outranks -p values
    argv = [sys.executable, "-m", f"pbvs_ros.nodes.{name}", "--ros-args", *graph.parameter_args(params)]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env or child_environment())


def transport_environment(profile: Path | None) -> dict[str, str]:
    """The environment of the HD part's processes: Fast DDS's default transports (no profile file,
    whatever this process was given), or `profile` as every participant's default profile."""
    env = {k: v for k, v in child_environment().items() if k not in PROFILE_VARIABLES}
    if profile is not None:
        env[PROFILE_VARIABLES[0]] = str(profile)
    return env


class _HdStream:
    """The HD images from a process of their own (pbvs_ros.bench._hd_publisher), whose participant
    takes the part's profile."""

    def __init__(self, frames: int, env: dict[str, str]) -> None:
        self.frames = frames
        self.process = subprocess.Popen([sys.executable, "-m", "pbvs_ros.bench._hd_publisher", HD_TOPIC, str(frames)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                        text=True, env=env)

    def _line(self, timeout: float, what: str) -> list[str]:
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        line = self.process.stdout.readline().split() if ready else []
        if not line:
            raise RuntimeError(f"the HD publisher process did not {what} within {timeout:g} s")
        return line

    def matched(self, timeout: float = 20.0) -> None:
        """Once its publisher has a subscription (RuntimeError after `timeout`)."""
        self._line(timeout, "match a subscription")

    def publish(self) -> tuple[float, int]:
        """Publish the images paced at HD_RATE_HZ; (seconds taken, frames sent late)."""
        self.process.stdin.write("go\n")
        self.process.stdin.flush()
        _, seconds, late = self._line(30.0 + 2 * self.frames / HD_RATE_HZ, "publish its images")
        return float(seconds), int(late)

    def close(self) -> None:
        if self.process.stdin:
            self.process.stdin.close()
        stop_process(self.process, timeout=20.0)


def _image(k: int):
    from sensor_msgs.msg import Image

    msg = Image(height=480, width=640, encoding="mono8", step=640)
    msg.header.frame_id = "camera_optical_frame"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 40_000_000, 1_000_000_000)
    msg.data = np.full(640 * 480, k % 256, np.uint8).tobytes()
    return msg


def hd_template() -> bytearray:
    """A serialized 1920x1080 mono8 Image; its stamp (bytes 4..12, after the CDR encapsulation) is set per frame."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    msg = Image(height=HD_HEIGHT, width=HD_WIDTH, encoding="mono8", step=HD_WIDTH)
    msg.header.frame_id = "camera_optical_frame"
    msg.data = (np.arange(HD_WIDTH * HD_HEIGHT, dtype=np.uint32) % 251).astype(np.uint8).tobytes()
    return bytearray(serialize_message(msg))


def _stamped(template: bytearray, k: int) -> bytes:
    """The template stamped frame k of the HD stream (k / HD_RATE_HZ s)."""
    struct.pack_into("<iI", template, 4, *divmod(int(k * 1e9 / HD_RATE_HZ), 1_000_000_000))
    return bytes(template)


def _raw_mcap_cpu(template: bytearray, frames: int, compression: str, directory: str) -> float:
    """CPU seconds of the mcap library writing `frames` HD images to a file (the payloads are made outside the timed calls)."""
    from mcap.writer import CompressionType, Writer

    from pbvs_ros import rosbag
    from pbvs_ros.rosbag import msgdefs

    cpu = 0.0
    with open(os.path.join(directory, "raw_hd.mcap"), "wb") as stream:
        started = time.process_time()
        writer = Writer(stream, chunk_size=rosbag.DEFAULT_CHUNK_SIZE,
                        compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE)
        writer.start(profile="ros2", library="bench")
        encoding, text = msgdefs.definition("sensor_msgs/msg/Image")
        channel = writer.register_channel(HD_TOPIC, "cdr", writer.register_schema("sensor_msgs/msg/Image", encoding, text.encode()))
        cpu += time.process_time() - started
        for k in range(frames):
            data = _stamped(template, k)
            started = time.process_time()
            writer.add_message(channel, k * 33_333_333, data, k * 33_333_333)
            cpu += time.process_time() - started
        started = time.process_time()
        writer.finish()
        cpu += time.process_time() - started
    os.unlink(os.path.join(directory, "raw_hd.mcap"))
    return cpu


def publish_hd(publisher, template: bytearray, frames: int) -> tuple[float, int]:
    """Publish `frames` HD images paced at HD_RATE_HZ on wall time; (seconds taken, frames sent late)."""
    start, late = time.monotonic(), 0
    for k in range(frames):
        data = _stamped(template, k)
        due = start + k / HD_RATE_HZ
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
        elif now - due > 1.0 / HD_RATE_HZ:
            late += 1
        publisher.publish(data)
    return time.monotonic() - start, late


def _sink_hd(frames: int, image_bytes: int, env: dict[str, str]) -> float:
    """CPU seconds per MB of a node that only takes the HD stream raw (pbvs_ros.bench._sink): what
    DDS reception and the executor cost a recorder before it writes anything."""
    sink = subprocess.Popen([sys.executable, "-m", "pbvs_ros.bench._sink", HD_TOPIC, "sensor_msgs/msg/Image"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    stream = _HdStream(frames, env)
    try:
        stream.matched()
        time.sleep(0.5)  # its discovery settles outside the measured window
        cpu_start = cpu_seconds(sink.pid)
        stream.publish()
        time.sleep(0.5)
        cpu = cpu_seconds(sink.pid) - cpu_start
    finally:
        stream.close()
        stop_process(sink, timeout=20.0)
    taken = int((sink.stdout.read().split() or ["0"])[-1])
    return cpu / (max(taken, 1) * image_bytes / 1e6)


def _record_hd(probe: "_Probe", seconds: float, compression: str, directory: str, profile: Path | None) -> dict:
    """HD_WIDTH x HD_HEIGHT mono8 at HD_RATE_HZ for `seconds` to a recorder with its default
    parameters, every process with Fast DDS's default transports or with `profile`; the loss is
    read back from the bag's .mcap files with the mcap library's reader, and the bag deleted then
    (the page cache and the disk's writeback are the same for every part)."""
    from mcap.reader import make_reader

    from pbvs_ros.rosbag import mcap_files

    frames = max(1, round(seconds * HD_RATE_HZ))
    template = hd_template()
    env = transport_environment(profile)
    out = os.path.join(directory, "recorded_hd")
    recorder = _node_process("recorder", {"output": out, "topics": [HD_TOPIC], "compression": compression}, env)
    stream = _HdStream(frames, env)
    try:
        stream.matched()
        if not probe.connect_recorder(20.0):
            raise RuntimeError("the recorder's ~/counts service did not appear within 20 s")
        cpu_start = cpu_seconds(recorder.pid)
        published, late = stream.publish()
        # polled slowly: each poll is a service call the recorder answers within the measured window
        deadline = time.monotonic() + 30.0
        while probe.recorded(HD_TOPIC) < frames and time.monotonic() < deadline:
            time.sleep(0.2)
        cpu = cpu_seconds(recorder.pid) - cpu_start
    finally:
        stream.close()
        stop_process(recorder, timeout=20.0)
    recorded, size = 0, 0
    for path in mcap_files(Path(out)):
        with open(path, "rb") as file:
            for _, channel, message in make_reader(file).iter_messages(topics=[HD_TOPIC]):
                recorded += 1
                size += len(message.data)
    shutil.rmtree(out)
    raw_cpu = statistics.median(_raw_mcap_cpu(template, max(recorded, 1), compression, directory) for _ in range(WRITER_RUNS))
    sink_per_mb = _sink_hd(frames, len(template), env)
    megabytes = size / 1e6
    raw_megabytes = max(recorded, 1) * len(template) / 1e6
    recorder_per_mb = cpu / megabytes if megabytes else float("nan")
    return {
        "hd_image_bytes": len(template),
        "hd_frames_published": frames,
        "hd_frames_recorded": recorded,
        "lost_1920x1080": frames - recorded,
        "hd_publisher_fps": frames / published,
        "hd_publisher_late_frames": late,
        "hd_recorder_cpu_share_of_one_core": cpu / published,
        "recorder_cpu_ms_per_MB": 1e3 * recorder_per_mb,
        "raw_mcap_writer_cpu_ms_per_MB": 1e3 * raw_cpu / raw_megabytes,
        "recorder_cpu_over_writer": recorder_per_mb / (raw_cpu / raw_megabytes),
        "hd_sink_cpu_ms_per_MB": 1e3 * sink_per_mb,
    }


def _raw_mcap(payloads: list[bytes], compression: str, directory: str) -> tuple[float, float]:
    """(MB/s, CPU seconds per message) of the mcap library writing the payloads to a file."""
    from mcap.writer import CompressionType, Writer

    from pbvs_ros.rosbag import msgdefs

    path = os.path.join(directory, "raw.mcap")
    start, cpu_start = time.perf_counter(), time.process_time()
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE)
        writer.start(profile="ros2", library="bench")
        encoding, text = msgdefs.definition("sensor_msgs/msg/Image")
        channel = writer.register_channel("/bench/image_raw", "cdr", writer.register_schema("sensor_msgs/msg/Image", encoding, text.encode()))
        for k, data in enumerate(payloads):
            writer.add_message(channel, k * 40_000_000, data, k * 40_000_000)
        writer.finish()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    os.unlink(path)
    return sum(len(p) for p in payloads) / elapsed / 1e6, cpu / len(payloads)


class _Probe:
    """An in-process node spun in a thread: a publisher, a subscription, a service client."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        rclpy.init()
        self.node = Node("bench_bag")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._counts_client = None
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running:
            self.executor.spin_once(timeout_sec=0.05)

    def wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def connect_recorder(self, timeout: float = 10.0) -> bool:
        """Create the /recorder/counts client (once) and wait for the service; False on timeout."""
        from std_srvs.srv import Trigger

        if self._counts_client is None:
            self._counts_client = self.node.create_client(Trigger, names.resolve(names.RECORDER_COUNTS, names.ROOT, "recorder"))
        return self._counts_client.wait_for_service(timeout_sec=timeout)

    def recorded(self, topic: str) -> int:
        """The recorder's count of `topic` (0 when it does not answer within 10 s)."""
        import json

        from std_srvs.srv import Trigger

        if self._counts_client is None and not self.connect_recorder():
            return 0
        future = self._counts_client.call_async(Trigger.Request())
        self.wait(future.done, 10.0)
        return json.loads(future.result().message).get(topic, 0) if future.done() else 0

    def close(self) -> None:
        import rclpy

        self._running = False
        self._thread.join(2.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def _record(probe: _Probe, frames: int, compression: str, directory: str) -> dict:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from pbvs_ros import rosbag

    topic = "/bench/image_raw"
    images = [_image(k) for k in range(frames)]
    payloads = [serialize_message(m) for m in images]
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=frames, reliability=ReliabilityPolicy.RELIABLE)
    publisher = probe.node.create_publisher(Image, topic, qos)
    out = os.path.join(directory, "recorded")
    recorder = _node_process("recorder", {"output": out, "topics": [topic], "compression": compression, "qos_depth": 1000})
    try:
        if not probe.wait(lambda: publisher.get_subscription_count() >= 1, 20.0):
            raise RuntimeError("the recorder did not subscribe within 20 s")
        if not probe.connect_recorder(20.0):  # before the measured window
            raise RuntimeError("the recorder's ~/counts service did not appear within 20 s")
        cpu_start, wall_start = cpu_seconds(recorder.pid), time.monotonic()
        for data in payloads:
            publisher.publish(data)
        published = time.monotonic() - wall_start
        probe.wait(lambda: probe.recorded(topic) >= frames, 30.0)
        cpu, wall = cpu_seconds(recorder.pid) - cpu_start, time.monotonic() - wall_start
    finally:
        stop_process(recorder, timeout=20.0)
    times, size = [], 0
    with rosbag.Bag(out) as recorded:
        for message in recorded.messages():
            times.append(message.log_time)
            size += len(message.data)
    shutil.rmtree(out)
    span = (times[-1] - times[0]) / 1e9 if len(times) > 1 else float("nan")
    raw, raw_cpu = _raw_mcap(payloads, compression, directory)
    rate = size / span / 1e6
    return {
        "image_bytes": len(payloads[0]),
        "frames_published": frames,
        "frames_recorded": len(times),
        "publisher_msgs_per_s": frames / published,
        "recorder_msgs_per_s": (len(times) - 1) / span,
        "recorder_MB_per_s": rate,
        "recorder_cpu_share_of_one_core": cpu / wall,
        "recorder_cpu_ms_per_msg": 1e3 * cpu / max(1, len(times)),
        "raw_mcap_writer_MB_per_s": raw,
        "raw_mcap_writer_cpu_ms_per_msg": 1e3 * raw_cpu,
        "recorder_to_raw_mcap_ratio": rate / raw,
    }


def _playback(probe: _Probe, frames: int, directory: str) -> dict:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from pbvs_ros import rosbag

    topic = "/bench/playback"
    path = os.path.join(directory, "playback")
    start = time.time_ns()
    with rosbag.BagWriter(path) as writer:
        writer.add_topic(topic, "sensor_msgs/msg/Image", [rosbag.qos_profile()])
        for k in range(frames):
            writer.write(topic, serialize_message(_image(k)), start + k * 40_000_000)
    arrivals: list[float] = []
    probe.node.create_subscription(
        Image, topic, lambda _: arrivals.append(time.monotonic()), QoSProfile(depth=frames, reliability=ReliabilityPolicy.RELIABLE), raw=True
    )
    player = _node_process("player", {"bag": path, "wait_for_subscribers": 1})
    try:
        probe.wait(lambda: len(arrivals) >= frames, 30.0 + frames * 0.04)
    finally:
        stop_process(player, timeout=20.0)
    shutil.rmtree(path)
    error = np.abs(np.diff(arrivals) - 0.040) * 1e3 if len(arrivals) > 1 else np.array([np.nan])
    return {
        "playback_frames_sent": frames,
        "playback_frames_received": len(arrivals),
        "playback_interval_error_median_ms": float(np.median(error)),
        "playback_interval_error_p95_ms": float(np.percentile(error, 95)),
        "playback_interval_error_max_ms": float(np.max(error)),
    }


def _opening(messages: int, directory: str) -> dict:
    from mcap.reader import make_reader

    from pbvs_ros import rosbag
    from pbvs_ros.rosbag import integrity

    with rosbag.BagWriter(os.path.join(directory, "small")) as writer:
        writer.add_topic("/p", "geometry_msgs/msg/PoseStamped")
        for k in range(messages):
            writer.write("/p", bytes(64), k * 1_000_000)
    path = os.path.join(directory, "small", "small_0.mcap")
    started = time.process_time()
    with open(path, "rb") as stream:
        decoded = sum(1 for _ in make_reader(stream).iter_messages())
    decoding = time.process_time() - started
    started = time.process_time()
    check = integrity.check_file(path)
    checking = time.process_time() - started
    shutil.rmtree(os.path.join(directory, "small"))
    if not check.intact_message_count == decoded == messages:
        raise RuntimeError(f"opening counted {check.intact_message_count} messages, decoding {decoded}, of {messages} written")
    return {
        "open_messages": messages,
        "open_check_cpu_s": checking,
        "mcap_decode_cpu_s": decoding,
        "open_check_to_decode_ratio": checking / decoding,
    }


def run(args: argparse.Namespace) -> dict:
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from pbvs_ros.rosbag import crc

    probe = _Probe()
    try:
        with tempfile.TemporaryDirectory(prefix="pbvs_bench_bag_") as directory:
            figures = {"compression": args.compression}
            figures.update(_record(probe, args.frames, args.compression, directory))
            figures["crc_implementation"] = crc.IMPLEMENTATION
            figures.update(_record_hd(probe, args.hd_seconds, args.compression, directory, None))
            large_data = _record_hd(probe, args.hd_seconds, args.compression, directory, large_data_profile())
            figures.update({f"{key}_large_data": value for key, value in large_data.items()})
            figures.update(_playback(probe, args.play_frames, directory))
            figures.update(_opening(args.open_messages, directory))
    finally:
        probe.close()
    return figures
