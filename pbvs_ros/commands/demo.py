"""`pbvs demo` (make demo): the paper's experiment with both laws, on the DDS graph and on a perfect robot.

The first table is the node graph (PyBullet images, LED detection, POSIT, controller, each its
own process, lockstep); the second the kinematic closed loop of the same laws, the paper's
theory with a perfect robot and perfect poses.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pbvs_ros import exit_status, graph

from pbvs_ros.commands import UsageError
from pbvs_ros.commands.kinematic import add_law_arguments, law_config, load_scenario
from pbvs_ros.control import laws
from pbvs_ros.control.closed_loop import run_loop
from pbvs_ros.stopping import StopSignals, held_signals

HELP = "the paper's experiment (theta_x = 15 deg) with both laws: node graph and perfect robot, as tables"

COLUMNS = ("law", "iterations", "converged", "final_translation_error_m", "final_rotation_error_rad", "max_linear_speed", "max_angular_speed", "wall_time_s")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_law_arguments(parser)
    parser.set_defaults(theta_x=15.0)
    parser.add_argument("--kinematic-only", action="store_true", help="skip the node graph (no DDS)")
    parser.add_argument("--log-dir", help="node logs go to LOG_DIR/LAW/ (default: a temporary folder)")


def format_row(summary: dict) -> list[str]:
    shown = []
    for key in COLUMNS:
        value = summary[key]
        if key == "max_angular_speed":
            shown.append(f"{value:.3f} ({np.degrees(value):.1f} deg/s)")
        elif isinstance(value, float):
            shown.append(f"{value:.3g}")
        else:
            shown.append(str(value))
    return shown


def print_table(title: str, summaries: list[dict]) -> None:
    rows = [COLUMNS] + [format_row(s) for s in summaries]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    print(title)
    for row in rows:
        print("  " + "  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())


def run(args: argparse.Namespace) -> int:
    """Exit status: the first graph run's that did not converge (3), a node death's (1), 130 / 143
    when a SIGINT / SIGTERM stopped it, else 0."""
    try:
        case = load_scenario(args)
        for law in laws.LAWS:  # the perfect robot's options, refused before the graph runs
            law_config(args, law).validate()
    except ValueError as error:
        raise UsageError(str(error)) from error
    print(f"scenario {case.name}: theta_x = {args.theta_x:g} deg, dt = {case.dt} s, "
          f"convergence: graph 1 mm / 0.2 deg (ground truth), perfect robot 0.1 mm / 1e-4 rad\n")
    status = 0
    if not args.kinematic_only:
        with held_signals():  # a Ctrl-C during rclpy's C extension's import would be its ImportError
            import rclpy
            from rclpy.signals import SignalHandlerOptions

        from pbvs_ros.run import EXIT_CONVERGED, GraphRun

        log_root = Path(args.log_dir or tempfile.mkdtemp(prefix="pbvs-demo-"))
        summaries = []
        # as pbvs launch: a SIGINT / SIGTERM is recorded and ends the run in order (a
        # KeyboardInterrupt left the monitor's spin thread inside rclpy: an abort at exit)
        with StopSignals() as stop_signals:
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            try:
                for law in laws.LAWS:
                    with GraphRun(graph.RunSpec(scenario=args.scenario, theta_x_deg=args.theta_x, law=law), log_root / law,
                                  stop_signals=stop_signals) as graph_run:
                        code = graph_run.wait(max_iterations=case.max_iterations, timeout=300)
                    summaries.append(graph_run.summary())
                    status = status or (exit_status.OK if code == EXIT_CONVERGED else code)
                    if stop_signals.received is not None:
                        break
            finally:
                rclpy.try_shutdown()
        print_table("node graph over DDS (sim, led_detector, pose_estimator, controller; lockstep):", summaries)
        print(f"  node logs: {log_root}\n")
        if stop_signals.received is not None:
            return stop_signals.status()
    summaries = []
    for law in laws.LAWS:
        start = time.perf_counter()
        summary = run_loop(case.c_M_o, case.cd_M_o, law_config(args, law), case.dt, case.max_iterations, scenario=case.name).summary()
        summaries.append({**summary, "wall_time_s": time.perf_counter() - start})
    print_table("perfect robot, perfect poses (pbvs kinematic):", summaries)
    if not all(s["converged"] for s in summaries):
        status = status or exit_status.NOT_CONVERGED
    return status
