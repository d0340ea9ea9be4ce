"""`pbvs launch`: the whole graph, one OS process per node (--composed: the four in one), watched until it converges.

Convergence, iterations and speeds are measured on the simulator's ground truth
(`/sim/target_pose_true`), never on the estimate the controller sees. Exit status
(pbvs_ros.exit_status): 0 converged, 1 a node died, 2 a bad argument or parameter (checked before
any process starts), 3 not converged within the iteration or wall-time limit, 130 / 143 stopped by
SIGINT / SIGTERM (the nodes are stopped in order first; the summary is printed either way).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from pbvs_ros import exit_status, graph, names

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import TIMEOUT_S, add_outcome_arguments, finite_float, positive_float
from pbvs_ros.commands._report import print_summary
from pbvs_ros.control import laws
from pbvs_ros.run import GraphRun, Progress
from pbvs_ros.sim import schedule
from pbvs_ros.stopping import StopSignals, held_signals

HELP = "run the node graph (sim, led_detector, pose_estimator, controller) until it converges"



def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper-exp", help="scenario name in config/scenarios (paper-exp, paper-sim, panda-approach) or a YAML path")
    parser.add_argument("--theta-x", type=finite_float, help="desired rotation about the camera x axis [deg]")
    parser.add_argument("--law", choices=laws.LAWS, default="task_function")
    parser.add_argument("--output", choices=("twist", "joint_velocity"), default="twist")
    parser.add_argument("--robot", default="cartesian6", help="cartesian6 (the paper's) or panda")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--lockstep", dest="lockstep", action="store_true", default=True, help="sim waits for each command (default)")
    timing.add_argument("--realtime", dest="lockstep", action="store_false", help="sim free-runs at rate_hz wall time")
    parser.add_argument("--composed", action="store_true",
                        help="run sim, led_detector, pose_estimator and controller in one process (the executable "
                             "`composed`): the same nodes, topics and parameters, less CPU")
    parser.add_argument("--namespace", default="/", metavar="NS",
                        help="run every node in namespace NS, its sim time on NS/clock (two robots can share a domain)")
    parser.add_argument("--wait-for", dest="wait_for", action="append", default=[], metavar="TOPIC@NODE",
                        help="frame 0 also waits for this subscription (a viewer's, a test's); TOPIC or TOPIC=N for any "
                             "subscribers; relative names in the namespace")
    parser.add_argument("--netns", action="append", default=[], metavar="NODE=NETNS",
                        help="run NODE's process in Linux network namespace NETNS (`ip netns exec`, root): "
                             "a graph split over hosts on one machine; the others run here")
    parser.add_argument("--write-params", metavar="FILE",
                        help="write the run's parameters file (every node's section, as the launch file gives them) "
                             "and exit: for starting the nodes by hand, on several machines (README, Across machines)")
    parser.add_argument("--record", metavar="BAG_DIR", help="also record every topic to this bag directory")
    parser.add_argument("--record-compression", choices=("none", "zstd"), default="none", help="MCAP chunk compression of the --record bag")
    parser.add_argument("--report", metavar="DIR",
                        help="record the run (into DIR/bag, zstd, unless --record) and write its pbvs report into DIR at the end")
    add_outcome_arguments(parser, "stop after this many frames")
    parser.add_argument("--timeout", type=positive_float, default=TIMEOUT_S, help="wall-time limit [s]")
    parser.add_argument("--log-dir", help="write each node's output to LOG_DIR/NODE.log (default: a temporary folder)")
    parser.add_argument("--json", action="store_true", help="print one JSON object at the end")
    parser.add_argument("-p", dest="overrides", action="append", default=[], metavar="NODE.PARAM:=VALUE", help="set a node parameter")


def print_progress(progress: Progress) -> None:
    """The run's current iteration and true errors, on one line of stderr rewritten in place."""
    translation, rotation = progress.errors
    print(
        f"\riteration {max(progress.frames - 1, 0):4d}  translation error {translation * 1e3:9.3f} mm  "
        f"rotation error {np.degrees(rotation):7.3f} deg",
        end="",
        file=sys.stderr,
        flush=True,
    )


def spec_from_args(args: argparse.Namespace) -> graph.RunSpec:
    """The run the arguments describe, every node's values checked as the node checks them at start.

    UsageError (exit 2), naming the argument or NODE.PARAM, before any process starts.
    """
    from pbvs_ros.nodes._start_checks import check_run_parameters

    overrides: dict[str, dict] = {}
    try:
        namespace = names.namespace(args.namespace)
    except ValueError as error:
        raise UsageError(f"--namespace: {error}") from error
    try:
        schedule.parse_readers(args.wait_for, namespace)
    except ValueError as error:
        raise UsageError(f"--wait-for: {error}") from error
    try:
        placement = graph.parse_netns(args.netns)
    except ValueError as error:
        raise UsageError(str(error)) from error
    write = getattr(args, "write_params", None)
    if write is not None and not write.strip():
        raise UsageError("--write-params: expected a file name, got an empty one")
    if placement and write is not None:
        raise UsageError("--write-params: --netns places the processes this command starts, and it starts none")
    try:
        for text in args.overrides:
            node, name, value = graph.parse_override(text)
            overrides.setdefault(node, {})[name] = value
        record, compression = args.record, args.record_compression
        if args.report and not record:  # the report's own bag
            record, compression = str(Path(args.report) / "bag"), "zstd"
        spec = graph.RunSpec(args.scenario, args.theta_x, args.law, args.output, args.robot, args.lockstep,
                             record=record, record_compression=compression, overrides=overrides,
                             namespace=namespace, extra_readers=tuple(args.wait_for), netns=placement,
                             composed=getattr(args, "composed", False))
        graph.check_netns(placement, graph.run_nodes(spec))
        checked = check_run_parameters(graph.node_parameters(spec), str(graph.params_file()), spec.namespace)
    except ValueError as error:
        raise UsageError(str(error)) from error
    if "output" in overrides.get(graph.RECORDER_NODE, {}):
        # the run reports, checks and drains the bag of --record; another output would go unnamed
        raise UsageError("-p recorder.output: the bag of a run is --record BAG_DIR")
    if spec.record and Path(spec.record).exists() and not checked.get(graph.RECORDER_NODE, {}).get("overwrite", False):
        # the recorder would refuse it once the graph is up
        flag = "--record" if args.record else "--report"
        raise UsageError(f"{flag} {spec.record} exists: choose another or give -p recorder.overwrite:=true")
    # the checked values: an integer given for a double parameter is then written as a double
    return replace(spec, overrides={node: {name: checked[node][name] for name in values} for node, values in overrides.items()})


def report_run(args: argparse.Namespace, bag: str, summary: dict) -> bool:
    """Write the report of the run's bag into --report DIR, with the run's tolerances and limit, so
    that its summary is the run's; `summary` gets "report": DIR/index.html. False (warned) if it fails."""
    from pbvs_ros.commands import report
    from pbvs_ros.rosbag.errors import BagError

    try:
        written = report.write(bag, args.report, names.namespace(args.namespace), args.translation_tolerance,
                               args.rotation_tolerance_deg, args.max_iterations)
    except (UsageError, BagError) as error:
        print(f"pbvs launch: warning: no report: {error}", file=sys.stderr)
        return False
    summary["report"] = str(written.html)
    return True


def write_params(spec: graph.RunSpec, path: Path) -> int:
    """The run's parameters file without the launcher's monitor (nothing of this command runs), as the launch file writes it."""
    try:
        graph.write_run_params(graph.node_parameters(replace(spec, monitor=False)), path)
    except OSError as error:
        raise UsageError(f"--write-params {path}: {error.strerror}") from None
    print(path)
    return exit_status.OK


def run(args: argparse.Namespace) -> int:
    with held_signals():  # a Ctrl-C during rclpy's C extension's import would be its ImportError
        import rclpy
        from rclpy.signals import SignalHandlerOptions

    spec = spec_from_args(args)
    if args.write_params is not None:
        return write_params(spec, Path(args.write_params))
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="pbvs-launch-"))
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UsageError(f"--log-dir {log_dir}: {error.strerror}") from error
    if args.report:
        try:
            Path(args.report).mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UsageError(f"--report {args.report}: {error.strerror}") from error
    # SIGINT and SIGTERM are recorded, not raised: the run stops its nodes in order and reports;
    # rclpy's own handlers would shut down the monitor that the recorder's drain still needs
    with StopSignals() as stop_signals:
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        status = exit_status.NOT_CONVERGED
        run = GraphRun(spec, log_dir, translation_tolerance=args.translation_tolerance,
                       rotation_tolerance=np.deg2rad(args.rotation_tolerance_deg), stop_signals=stop_signals)
        try:
            with run:
                status = run.wait(args.max_iterations, args.timeout,
                                  on_progress=print_progress if not args.json or sys.stderr.isatty() else None)
        finally:
            rclpy.try_shutdown()
    print(file=sys.stderr)
    summary = run.summary()
    if run.recording is not None:
        summary["recording"] = run.recording
        if not run.recording["ok"]:
            status = exit_status.FAILURE  # a recording failed: a runtime failure whatever the loop did
    if args.report and not report_run(args, spec.record, summary):
        status = exit_status.FAILURE
    print_summary(summary, args.json)
    # a signal during the stop itself still says the run was interrupted
    return stop_signals.status(otherwise=status)
