"""`pbvs demo` (make demo): the paper's experiment with both laws, one table row per run."""
from __future__ import annotations

import argparse

import numpy as np

from pbvs_ros import laws
from pbvs_ros.commands.kinematic import add_law_arguments, law_config, load_scenario
from pbvs_ros.kinematic import run_loop

HELP = "the paper's experiment (theta_x = 15 deg) with both laws, printed as a table"

COLUMNS = ("law", "iterations", "converged", "final_translation_error_m", "final_rotation_error_rad", "max_linear_speed", "max_angular_speed")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_law_arguments(parser)
    parser.set_defaults(theta_x=15.0)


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


def run(args: argparse.Namespace) -> int:
    case = load_scenario(args)
    print(f"scenario {case.name}: theta_x = {args.theta_x:g} deg, dt = {case.dt} s, kinematic (perfect) robot")
    rows = [COLUMNS]
    for law in laws.LAWS:
        result = run_loop(case.c_M_o, case.cd_M_o, law_config(args, law), case.dt, case.max_iterations, scenario=case.name)
        rows.append(format_row(result.summary()))
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)))
    return 0
