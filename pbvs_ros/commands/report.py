"""`pbvs report BAG`: the paper's figures, their series as CSV and the run's summary, from a bag.

Exit status: 0 written; 1 a damaged or truncated bag, or a message that cannot be decoded; 2 a
path that is not a bag, a bag without any of the graph's topics, an ambiguous namespace, an output
folder that cannot be written.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pbvs_ros import exit_status
from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import add_outcome_arguments

HELP = "write a bag's figures (PNG, SVG, CSV) and summary into an HTML report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="bag directory or .mcap file (a pbvs launch --record run, a replay, a robot's bag)")
    parser.add_argument("-o", "--output", metavar="DIR", help="report folder (default: BAG_report beside the bag)")
    parser.add_argument("--open", action="store_true", help="open index.html in the web browser afterwards")
    parser.add_argument("--json", action="store_true", help='print {"html", "figures", "omitted", "summary"} as one JSON object')
    parser.add_argument("--namespace", metavar="NS", help="the graph's namespace in the bag (default: the one that holds its topics)")
    add_outcome_arguments(parser, "the run's iteration limit, its pbvs launch --max-iterations")

def write(bag_path: str, output: str | None, namespace: str | None, translation_tolerance: float,
          rotation_tolerance_deg: float, max_iterations: int):
    """The report of a bag (pbvs_ros.report.build.Report); UsageError (exit 2) or BagError (exit 1)."""
    from pbvs_ros.report.build import default_directory, write_series_report
    from pbvs_ros.report.series import read_series
    from pbvs_ros.rosbag.errors import BagError, DamagedBagError, TruncatedBagError
    from pbvs_ros.rosbag.reader import Bag

    path = Path(bag_path)
    if not path.exists():
        raise UsageError(f"{bag_path}: no such bag (neither a bag directory nor an .mcap file)")
    try:
        bag = Bag(path)
    except (DamagedBagError, TruncatedBagError):
        raise
    except BagError as error:
        raise UsageError(f"{error}") from error
    with bag:
        try:
            series = read_series(bag, namespace)
        except ValueError as error:
            raise UsageError(f"{bag_path}: {error}") from error
    directory = Path(output) if output else default_directory(path)
    try:
        return write_series_report(series, directory, translation_tolerance, float(np.deg2rad(rotation_tolerance_deg)), max_iterations)
    except OSError as error:
        raise UsageError(f"-o {directory}: cannot write the report ({error.strerror or error})") from error


def open_in_browser(html: Path) -> None:
    """Open the page; a message, never a traceback, when there is no browser."""
    import webbrowser

    try:
        opened = webbrowser.open(html.resolve().as_uri())
    except webbrowser.Error:
        opened = False
    if not opened:
        print(f"pbvs report: no web browser to open {html}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from pbvs_ros.rosbag.errors import BagError

    try:
        report = write(args.bag, args.output, args.namespace, args.translation_tolerance, args.rotation_tolerance_deg,
                       args.max_iterations)
    except BagError as error:
        print(f"pbvs report: {error}", file=sys.stderr)
        return exit_status.FAILURE
    if args.json:
        print(json.dumps({"html": str(report.html), "figures": report.figures, "omitted": report.omitted,
                          "summary": str(report.summary_path)}))
    else:
        print(f"{report.html}  ({len(report.figures)} figures" + (f", {len(report.omitted)} left out" if report.omitted else "") + ")")
        for name, needs in report.omitted.items():
            print(f"  {name}: needs {needs}")
    if args.open:
        open_in_browser(report.html)
    return exit_status.OK
