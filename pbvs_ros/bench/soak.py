"""`pbvs bench soak`: memory of every node over a long lockstep run, and frames lost on the way.

The whole graph runs in lockstep as in `pbvs bench loop` (sim, led_detector, pose_estimator,
controller) and, as `pbvs launch --record` runs it, a recorder of every topic (to a temporary bag,
zstd by default: 20,000 frames of 640x480 images are 6 GB uncompressed). Every node process's
resident set (VmRSS of /proc/PID/status) is read after the first `baseline_frames` frames and
again after `frames`; its growth is the node's `rss_growth_mb_<node>`, the largest of them
`rss_growth_mb_max` [MB = 1e6 bytes]. From the baseline to the end, both included, every node's RSS
is read RSS_SAMPLES times at even frame intervals (`rss.csv` in the kept log directory, `rss_samples`
readings): `rss_slope_mb_per_1000_frames_<node>` is the least-squares slope of RSS over frames
(`..._max` the largest). The curve in rss.csv tells what the two readings cannot: a leak rises
steadily, a pool grown once to a bound (a backlog's high-water mark) is a step and then flat; the
slope alone does not tell them apart.

A frame k < `frames` is lost unless a command stamped as its image was published before the image
of frame k+1 (DDS source timestamps, one host clock, read by a passive subscriber): a lockstep
sim steps only after frame k's answer or its `lockstep_timeout`, so a lost frame is a timeout, an
answer that came too late, or an image or command the monitor never saw.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pbvs_ros import graph, names
from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import int_at_least
from pbvs_ros.control import laws

HELP = "RSS growth of every node over a long lockstep run (20,000 frames), and frames lost"
BASELINE_FRAMES = 1000
RSS_SAMPLES = 41  # RSS readings from the baseline to the end, both included


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int_at_least(2), default=20_000, help="lockstep frames to run")
    parser.add_argument("--baseline-frames", type=int_at_least(1), default=BASELINE_FRAMES,
                        help="frames run before the first RSS reading (below --frames)")
    parser.add_argument("--law", choices=laws.LAWS, default="task_function")
    parser.add_argument("--record-compression", choices=("none", "zstd"), default="zstd", help="chunk compression of the recorder's bag")
    parser.add_argument("--no-record", action="store_true", help="run the graph without a recorder")


def vm_rss_bytes(pid: int) -> int:
    """The resident set of a process [bytes]: VmRSS of /proc/PID/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            value, unit = line.split()[1:3]
            assert unit == "kB", f"VmRSS in {unit!r}"
            return int(value) * 1024
    raise ValueError(f"/proc/{pid}/status has no VmRSS (a kernel thread, or a zombie)")


def rss_growth_mb(baseline: Mapping[str, int], end: Mapping[str, int]) -> dict[str, float]:
    """Per node, RSS at the end minus RSS at the baseline [MB]; nodes read both times only."""
    return {name: (end[name] - baseline[name]) / 1e6 for name in baseline if name in end}


def rss_slope_mb_per_1000_frames(frames: Sequence[int], rss: Sequence[int]) -> float:
    """The least-squares slope of RSS [bytes] over frame numbers, in MB per 1,000 frames."""
    if len(frames) < 2 or len(set(frames)) < 2:
        raise ValueError("a slope needs readings at two frames at least")
    slope, _ = np.polyfit(np.asarray(frames, float), np.asarray(rss, float), 1)
    return float(slope) * 1000 / 1e6


def write_rss_csv(path: Path, samples: Sequence[tuple[int, Mapping[str, int]]]) -> None:
    """The RSS readings as CSV: a column `frame`, then one per node [bytes]."""
    nodes = sorted(samples[0][1]) if samples else []
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["frame", *nodes])
        writer.writerows([frame, *(rss.get(node, "") for node in nodes)] for frame, rss in samples)


def frames_lost(images: Mapping[int, int], commands: Mapping[int, int], frames: int) -> int:
    """Frames 0..frames-1 whose command (same stamp) was not published before the next frame's
    image; `images` and `commands` map stamp [ns] -> publication time. Frame k is the image
    stamped first + k * period, the period the smallest step between the stamps seen (the sim's
    fixed step), so an image the monitor missed loses its frame and the one before."""
    stamps = sorted(images)
    if len(stamps) < 2:
        return frames
    first, period = stamps[0], min(b - a for a, b in zip(stamps, stamps[1:]))
    by_frame = {round((stamp - first) / period): stamp for stamp in stamps}
    answered = sum(1 for k in range(frames)
                   if k in by_frame and k + 1 in by_frame and by_frame[k] in commands
                   and commands[by_frame[k]] < images[by_frame[k + 1]])
    return frames - answered


def _rss_of(pids: Mapping[str, int]) -> dict[str, int]:
    """VmRSS of every node process still there (one that died is left out: the run then stops as stalled)."""
    rss = {}
    for name, pid in pids.items():
        try:
            rss[name] = vm_rss_bytes(pid)
        except (OSError, ValueError):
            continue
    return rss


def run(args: argparse.Namespace) -> dict:
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from pbvs_ros.msgconv import header_stamp_ns
    from pbvs_ros.nodes._attributed import AttributedSubscription
    from pbvs_ros.run import GraphRun

    if args.baseline_frames >= args.frames:
        raise UsageError(f"--baseline-frames {args.baseline_frames} must be below --frames {args.frames}")
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    images: dict[int, int] = {}  # stamp [ns] -> DDS source timestamp [ns]
    commands: dict[int, int] = {}
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

    def subscribe(node) -> None:
        # raw: only the stamps are read, no message deserialized (the monitor's share of the two cores);
        # GraphRun starts the sim once the command reader has matched its publisher
        for msg_type, topic, stamps in ((Image, names.IMAGE, images), (TwistStamped, names.CMD_TWIST, commands)):
            AttributedSubscription(node, msg_type, topic, lambda data, info, stamps=stamps: stamps.setdefault(
                header_stamp_ns(data), info["source_timestamp"]), qos, raw=True)

    monitor = tuple(f"{topic}@{graph.MONITOR_NODE}" for topic in (names.IMAGE, names.CMD_TWIST))
    with tempfile.TemporaryDirectory(prefix="pbvs-bench-soak-") as directory:
        record = None if args.no_record else str(Path(directory) / "bag")
        spec = graph.RunSpec(law=args.law, extra_readers=monitor, record=record, record_compression=args.record_compression)
        timeout = 120.0 + args.frames / 10.0  # a stalled graph ends the soak; 10 Hz is well below any lockstep rate seen
        logs = Path(tempfile.mkdtemp(prefix="pbvs-bench-soak-logs-"))  # kept: the nodes' logs say why a frame was lost
        with GraphRun(spec, logs, on_node=subscribe) as graph_run:
            started = time.monotonic()
            pids = {name: p.pid for name, p in graph_run.processes.running.items()}
            if not graph_run.wait_until(lambda: graph_run.progress.frames >= args.baseline_frames, timeout=timeout):
                raise SystemExit(f"pbvs bench soak: the graph stalled at frame {graph_run.progress.frames}; logs: {logs}")
            baseline, baseline_at = _rss_of(pids), time.monotonic()
            samples = [(graph_run.progress.frames, baseline)]
            step = (args.frames - args.baseline_frames) / (RSS_SAMPLES - 1)
            due = [round(args.baseline_frames + k * step) for k in range(1, RSS_SAMPLES - 1)]

            def sampled_until_the_end() -> bool:
                while due and graph_run.progress.frames >= due[0]:
                    due.pop(0)
                    samples.append((graph_run.progress.frames, _rss_of(pids)))
                # one frame beyond: frame `frames - 1` is answered when frame `frames` is published
                return len(images) > args.frames

            if not graph_run.wait_until(sampled_until_the_end, timeout=timeout):
                raise SystemExit(f"pbvs bench soak: the graph stalled at frame {graph_run.progress.frames}; logs: {logs}")
            end, end_at = _rss_of(pids), time.monotonic()
            samples.append((graph_run.progress.frames, end))
            measured_frames = graph_run.progress.frames
            lost = frames_lost(images, commands, args.frames)
            seen = len(images)
        rclpy.try_shutdown()
    growth = rss_growth_mb(baseline, end)
    write_rss_csv(logs / "rss.csv", samples)
    slopes = {name: rss_slope_mb_per_1000_frames([frame for frame, rss in samples if name in rss],
                                                 [rss[name] for _, rss in samples if name in rss])
              for name in sorted(pids)}
    figures = {
        "frames": args.frames,
        "frames_lost": lost,
        "wall_time_s": end_at - started,
        "lockstep_hz_after_baseline": (measured_frames - args.baseline_frames) / (end_at - baseline_at),
        "baseline_frames": args.baseline_frames,
        "nodes": sorted(pids),
        "recorder_compression": None if args.no_record else args.record_compression,
        "monitor_images_seen": seen,
        # a lockstep timeout is logged by the sim (at most once per 5 s): a lower bound of the timeouts
        "lockstep_timeouts_logged": (logs / "sim.log").read_text(errors="replace").count("lockstep: no command answered"),
        "log_dir": str(logs),
        "rss_growth_mb_max": max(growth.values()),
        "rss_samples": len(samples),
        "rss_slope_mb_per_1000_frames_max": max(slopes.values()),
    }
    figures.update({f"rss_slope_mb_per_1000_frames_{name}": value for name, value in slopes.items()})
    figures.update({f"rss_growth_mb_{name}": value for name, value in sorted(growth.items())})
    figures.update({f"rss_mb_end_{name}": end[name] / 1e6 for name in sorted(end)})
    return figures
