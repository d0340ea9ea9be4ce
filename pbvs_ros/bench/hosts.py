"""`pbvs bench hosts`: the graph split over hosts against the same graph on one host, in the same run.

The hosts are network namespaces on a bridge (pbvs_ros.netns; root and iproute2 needed, or it
says why and exits 1): host a runs sim and led_detector, host b pose_estimator and controller,
host c the recorder. Every process discovers over the hosts' subnet and uses the socket buffers of
config/fastdds_across_hosts.xml, the one-host runs too, so that the two differ by the network only.

- `latency_ms_p50`, `lockstep_hz`: `pbvs bench loop` on host a with pose_estimator and controller
  on host b (two network hops in each period: points out, the command back); the `_one_host` keys
  are the same bench with every node on host a; `latency_over_one_host` is their ratio.
- `converged`: the paper's experiment through `pbvs launch` converges split (recorded on host c)
  and on one host; `messages_lost`: what the recorder on host c reports it lost (dropped in
  transport, published before it subscribed, or not written).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from pbvs_ros import netns, scenario
from pbvs_ros.stopping import child_environment
from pbvs_ros.commands._arguments import int_at_least
from pbvs_ros.control import laws

HELP = "the graph split over network namespaces (hosts) against one host: latency, lockstep rate, convergence, messages lost"
SPLIT = {"sim": "a", "led_detector": "a", "pose_estimator": "b", "controller": "b"}
RUN_TIMEOUT = 600.0  # [s, wall] of one bench or launch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int_at_least(20), default=300, help="frames of each pbvs bench loop run")
    parser.add_argument("--law", choices=laws.LAWS, default="task_function")


def profile() -> Path:
    return scenario.config_dir() / "fastdds_across_hosts.xml"


def environment() -> dict[str, str]:
    """This process's environment, its PID as the parent to stop with (pbvs_ros.stopping), discovery
    over the hosts' subnet and the profile's socket buffers."""
    return {**child_environment(), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile())}


def pbvs_json(network: netns.HostNetwork, host: str, args: list[str]) -> dict:
    """`pbvs ARGS` on `host`: its JSON output, its own warnings passed on to stderr; SystemExit saying
    what failed if there is no output."""
    argv = network.argv(host, [sys.executable, "-m", "pbvs_ros.cli", *args])
    try:
        done = subprocess.run(argv, env=environment(), capture_output=True, text=True, timeout=RUN_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise SystemExit(f"pbvs bench hosts: `pbvs {' '.join(args[:2])}` on host {host} took over {RUN_TIMEOUT:g} s") from None
    try:
        figures = json.loads(done.stdout)
    except json.JSONDecodeError:
        tail = "\n".join(done.stderr.strip().splitlines()[-5:])
        raise SystemExit(f"pbvs bench hosts: `pbvs {' '.join(args[:2])}` on host {host} exited {done.returncode}:\n{tail}") from None
    for line in done.stderr.splitlines():  # its own warnings (frames it missed, ...), not its nodes' logs
        if line.startswith("pbvs "):
            print(f"pbvs bench hosts: on host {host}: {line}", file=sys.stderr)
    return figures


def run(args: argparse.Namespace) -> dict:
    reason = netns.unavailable()
    if reason is not None:
        raise SystemExit(f"pbvs bench hosts: cannot make the test hosts: {reason}")
    try:
        with tempfile.TemporaryDirectory(prefix="pbvs-bench-hosts-") as work:
            return measure(args, Path(work))
    except netns.HostNetworkError as error:
        raise SystemExit(f"pbvs bench hosts: cannot make the test hosts: {error}") from None


def measure(args: argparse.Namespace, work: Path) -> dict:
    """The four runs on hosts a, b and c, and their figures."""
    with netns.HostNetwork(("a", "b", "c")) as network:
        on_b = [f"--netns={node}={network.netns(host)}" for node, host in SPLIT.items() if host == "b"]
        everywhere = [f"--netns={node}={network.netns(host)}" for node, host in SPLIT.items()]
        loop = ["bench", "loop", "--json", "--frames", str(args.frames), "--law", args.law, "--no-floor"]  # one host is the baseline
        split_loop = pbvs_json(network, "a", [*loop, *on_b])
        one_loop = pbvs_json(network, "a", loop)
        launch = ["launch", "--json", "--law", args.law]
        split_run = pbvs_json(network, "c", [*launch, *everywhere, "--record", str(work / "bag"), "--log-dir", str(work / "split")])
        one_run = pbvs_json(network, "a", [*launch, "--log-dir", str(work / "one_host")])
    recording = split_run.get("recording") or {}
    # None: the recorder gave no account (it did not answer its status)
    messages_lost = None if not recording or recording.get("lost") is None else (
        recording["lost"] + sum(sum((recording.get(key) or {}).values()) for key in ("dropped", "missed")))
    return {
        "converged": bool(split_run["converged"] and one_run["converged"]),
        "converged_split": bool(split_run["converged"]),
        "converged_one_host": bool(one_run["converged"]),
        "iterations": split_run["iterations"],
        "iterations_one_host": one_run["iterations"],
        "latency_ms_p50": split_loop["latency_ms_p50"],
        "latency_ms_p99": split_loop["latency_ms_p99"],
        "latency_ms_p50_one_host": one_loop["latency_ms_p50"],
        "latency_ms_p99_one_host": one_loop["latency_ms_p99"],
        "latency_over_one_host": split_loop["latency_ms_p50"] / one_loop["latency_ms_p50"],
        "lockstep_hz": split_loop["lockstep_hz"],
        "lockstep_hz_one_host": one_loop["lockstep_hz"],
        "latency_samples": split_loop["latency_samples"],
        "frames_measured": split_loop["frames_measured"],
        "messages_lost": messages_lost,
        "recording_ok": bool(recording.get("ok")),
    }
