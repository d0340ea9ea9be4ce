"""`pbvs bag record|play|info|reindex`: rosbag2-compatible MCAP bags, the way `ros2 bag` works.

record and play run the `recorder` / `player` node in this process, with the flags turned into
node parameters (`--ros-args -p`), so `pbvs bag ...` and `ros2 run pbvs_ros recorder|player`
behave the same.
"""
from __future__ import annotations

import argparse
import os
import sys
from datetime import datetime
from typing import Any

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import non_negative_float, non_negative_int, positive_float, positive_int

HELP = "record, play, inspect and reindex rosbag2-compatible MCAP bags (like ros2 bag)"


def existing_bag(text: str) -> str:
    """An argparse type: a path that exists (a bag directory or an .mcap file)."""
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"no such bag directory or .mcap file: {text!r}")
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pbvs_ros.rosbag import COMPRESSIONS, DEFAULT_CHUNK_SIZE  # the writer's own choices and default

    sub = parser.add_subparsers(dest="bag_command", metavar="VERB", required=True)

    record = sub.add_parser("record", help="record topics to a bag", description="record topics to a bag (Ctrl-C stops and finalizes it)")
    record.add_argument("topics", nargs="*", help="topics to record")
    record.add_argument("-a", "--all", action="store_true", help="record every topic")
    record.add_argument("-e", "--regex", default="", help="also record topics matching this regular expression")
    record.add_argument("-x", "--exclude-regex", default="", help="do not record topics matching this regular expression")
    record.add_argument("--include-hidden-topics", action="store_true", help="with --all/--regex, include hidden topics")
    record.add_argument("-o", "--output", default="", help="bag directory (default bags/rosbag2_<date>)")
    record.add_argument("--overwrite", action="store_true", help="replace an existing bag at --output")
    record.add_argument("-b", "--max-bag-size", type=non_negative_int, default=0, help="split files beyond this size [bytes] (0: never)")
    record.add_argument("-d", "--max-bag-duration", type=non_negative_float, default=0.0, help="split files beyond this duration [s] (0: never)")
    record.add_argument("--compression", choices=COMPRESSIONS, default="none", help="MCAP chunk compression")
    record.add_argument("--chunk-size", type=positive_int, default=DEFAULT_CHUNK_SIZE, help="MCAP chunk size [bytes]")
    record.add_argument("--max-chunk-interval", type=positive_float, default=1.0,
                        help="close the chunk being built at least this often [s, wall]: what a SIGKILL can lose")
    record.add_argument("--use-sim-time", action="store_true", help="log_time from /clock")
    record.set_defaults(bag_run=_record)

    play = sub.add_parser("play", help="replay a bag", description="replay a bag directory or .mcap file with its timing")
    play.add_argument("bag", type=existing_bag, help="bag directory or .mcap file")
    play.add_argument("-r", "--rate", type=positive_float, default=1.0, help="speed factor")
    play.add_argument("-l", "--loop", action="store_true", help="play again and again")
    play.add_argument("--topics", nargs="+", default=[], help="play only these topics")
    play.add_argument("--start-offset", type=non_negative_float, default=0.0, help="skip this much of the beginning [s]")
    play.add_argument("--clock", type=non_negative_float, nargs="?", const=40.0, default=0.0, metavar="HZ", help="publish /clock (default 40 Hz)")
    play.add_argument("-d", "--delay", type=non_negative_float, default=0.0, help="wait before playing [s]")
    play.add_argument("-m", "--remap", nargs="+", default=[], metavar="OLD:=NEW", help="remap topics")
    play.add_argument("-p", "--start-paused", action="store_true", help="start paused (~/resume service)")
    play.add_argument("--qos-reliability", choices=("reliable", "best_effort"), default="", help="override every topic's reliability")
    play.add_argument("--qos-durability", choices=("volatile", "transient_local"), default="", help="override every topic's durability")
    play.add_argument("--qos-depth", type=positive_int, default=10, help="publisher history depth")
    play.add_argument("--wait-for-subscribers", type=non_negative_int, default=0, metavar="N", help="wait for N subscribers per topic before playing")
    play.add_argument("--skip-damaged", action="store_true",
                      help="play the intact chunks of a damaged or truncated bag (default: refuse it, exit 1)")
    play.set_defaults(bag_run=_play)

    info = sub.add_parser("info", help="print a bag's files, times and topics; check every chunk",
                          description="like ros2 bag info; every chunk's CRC is checked and damage reported (exit 1)")
    info.add_argument("bag", type=existing_bag, help="bag directory or .mcap file")
    info.set_defaults(bag_run=_info)

    reindex = sub.add_parser(
        "reindex", help="rebuild metadata.yaml; recover killed recordings",
        description="rebuild metadata.yaml from the .mcap files; a truncated or damaged file is rewritten from its intact chunks",
    )
    reindex.add_argument("bag", type=existing_bag, help="bag directory")
    reindex.add_argument("--no-recover", action="store_true", help="fail on a truncated or damaged file instead of rewriting it")
    reindex.set_defaults(bag_run=_reindex)


def run(args: argparse.Namespace) -> int:
    from pbvs_ros import exit_status, rosbag

    try:
        return args.bag_run(args)
    except rosbag.BagError as error:
        print(f"error: {error}", file=sys.stderr)
        return exit_status.FAILURE


def ros_args(params: dict[str, Any], remaps: list[str] = ()) -> list[str]:
    """--ros-args for a node: its parameters (graph.parameter_args), then the remapping rules."""
    from pbvs_ros.graph import parameter_args

    argv = ["--ros-args", *parameter_args(params)]
    for rule in remaps:
        if ":=" not in rule:
            raise UsageError(f"--remap {rule!r} is not OLD:=NEW")
        argv += ["-r", rule]
    return argv


def _record(args: argparse.Namespace) -> int:
    from pbvs_ros.stopping import held_signals

    with held_signals():  # a Ctrl-C during rclpy's C extension's import would be its ImportError
        from pbvs_ros.nodes import recorder

    params: dict[str, Any] = {
        "all_topics": args.all,
        "regex": args.regex,
        "exclude_regex": args.exclude_regex,
        "include_hidden_topics": args.include_hidden_topics,
        "output": args.output,
        "overwrite": args.overwrite,
        "max_bag_size": args.max_bag_size,
        "max_bag_duration": float(args.max_bag_duration),
        "compression": args.compression,
        "chunk_size": args.chunk_size,
        "max_chunk_interval": float(args.max_chunk_interval),
        "use_sim_time": args.use_sim_time,
    }
    if args.topics:
        params["topics"] = list(args.topics)
    return recorder.main(ros_args(params))


def _play(args: argparse.Namespace) -> int:
    from pbvs_ros.stopping import held_signals

    with held_signals():  # a Ctrl-C during rclpy's C extension's import would be its ImportError
        from pbvs_ros.nodes import player

    params: dict[str, Any] = {
        "bag": args.bag,
        "rate": float(args.rate),
        "loop": args.loop,
        "start_offset": float(args.start_offset),
        "clock": float(args.clock),
        "delay": float(args.delay),
        "start_paused": args.start_paused,
        "qos_reliability": args.qos_reliability,
        "qos_durability": args.qos_durability,
        "qos_depth": args.qos_depth,
        "wait_for_subscribers": args.wait_for_subscribers,
        "skip_damaged": args.skip_damaged,
    }
    if args.topics:
        params["topics"] = list(args.topics)
    return player.main(ros_args(params, args.remap))


def _size(n: float) -> str:
    if n < 1024:
        return f"{int(n)} B"
    for unit in ("KiB", "MiB"):
        n /= 1024
        if n < 1024:
            return f"{n:.1f} {unit}"
    return f"{n / 1024:.1f} GiB"


def _stamp(ns: int) -> str:
    seconds, rest = divmod(ns, 1_000_000_000)
    return f"{datetime.fromtimestamp(seconds).strftime('%b %d %Y %H:%M:%S')}.{rest:09d} ({seconds}.{rest:09d})"


def format_info(bag_: Any) -> str:
    """The text of `ros2 bag info` for an open rosbag.Bag."""
    label = 19
    lines = [""]
    names = [str(p.relative_to(bag_.directory)) for p in bag_.files]
    lines.append(f"{'Files:':<{label}}{names[0]}")
    lines += [" " * label + name for name in names[1:]]
    duration = bag_.duration
    lines += [
        f"{'Bag size:':<{label}}{_size(bag_.size)}",
        f"{'Storage id:':<{label}}mcap",
        f"{'ROS Distro:':<{label}}{bag_.ros_distro}",
        f"{'Duration:':<{label}}{duration // 1_000_000_000}.{duration % 1_000_000_000:09d}s",
        f"{'Start:':<{label}}{_stamp(bag_.start_time)}",
        f"{'End:':<{label}}{_stamp(bag_.end_time)}",
        f"{'Messages:':<{label}}{bag_.message_count}",
    ]
    topics = [
        f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | Serialization Format: {t.serialization_format}"
        for t in bag_.topics
    ]
    lines.append(f"{'Topic information:':<{label}}{topics[0] if topics else ''}")
    lines += [" " * label + t for t in topics[1:]]
    lines.append(f"{'Service:':<{label}}0")
    lines.append(f"{'Service information:':<{label}}")
    return "\n".join(lines)


def format_damage(bag_: Any) -> list[str]:
    """One line per damaged or cut file region of an open rosbag.Bag (empty when every chunk checks)."""
    lines = []
    for check in bag_.checks():
        if not check.complete:
            lines.append(f"{check.path}: truncated (no footer): the recording was killed or the file was cut")
        lines += check.problems()
    return lines


def _info(args: argparse.Namespace) -> int:
    from pbvs_ros import exit_status, rosbag

    with rosbag.Bag(args.bag, skip_damaged=True) as opened:
        print(format_info(opened))
        damage = format_damage(opened)
        opened_checks = opened.checks()
        checked = sum(len(c.chunks) for c in opened_checks)
        skipped = opened.skipped()
    if not damage:
        unverified = sum(not c.has_crc for check in opened_checks for c in check.chunks)
        note = f" ({unverified} without a CRC: decoded only)" if unverified else ""
        print(f"{'Chunks:':<19}{checked}, every one intact{note}")
        return exit_status.OK
    lost = "an unknown number of" if skipped.messages is None else str(skipped.messages)
    print(f"{'Chunks:':<19}{checked}, {skipped.chunks} damaged ({lost} messages in them; the counts above are of the intact chunks)")
    for line in damage:
        print(f"error: {line}", file=sys.stderr)
    print(f"error: {args.bag}: damaged; `pbvs bag play --skip-damaged` plays the intact chunks, `pbvs bag reindex` salvages them",
          file=sys.stderr)
    return exit_status.FAILURE


def _reindex(args: argparse.Namespace) -> int:
    from pbvs_ros import rosbag

    metadata, recoveries = rosbag.reindex(args.bag, recover=not args.no_recover)
    for r in recoveries:
        print(
            f"recovered {r.path}: {r.messages_kept} messages in {r.chunks_kept} intact chunks, "
            f"{r.chunks_damaged} damaged chunks and {r.bytes_dropped} bytes dropped (original kept as {r.backup})"
        )
        for problem in r.problems:
            print(f"  {problem}")
    print(f"wrote {args.bag}/{rosbag.METADATA_FILE}: {metadata['message_count']} messages in {len(metadata['files'])} files")
    return 0
