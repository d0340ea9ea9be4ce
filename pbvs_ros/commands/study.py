"""`pbvs study`: a grid of runs (law x theta_x x node parameters) in parallel, resumable, compared in one page.

Exit status: 0 every run ended (converged or not), 1 a run failed (recorded with its exit status
and logs; the study went on) or no ROS_DOMAIN_ID was free for a graph run (other studies hold them), 2 a bad spec, preset, flag or output directory (checked before any
run starts), 130 / 143 interrupted by SIGINT / SIGTERM (the runs going on are stopped and left
without a result, so that running the study again into the same directory does them).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from pbvs_ros import exit_status

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import positive_int

if TYPE_CHECKING:  # the study's modules import numpy and yaml: loaded by `run`, not with the CLI
    from pbvs_ros.study.results import ResultsDir
    from pbvs_ros.study.spec import Study

HELP = "run a study: a grid of runs through the graph (or --kinematic), in parallel, resumable, with a CSV and an HTML page"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", nargs="?", metavar="SPEC.yaml", help="the study's spec (docs/design.md, Studies)")
    parser.add_argument("--preset", help="a study of config/studies: paper (both laws x the paper's theta_x, and its "
                                         "30 %% noise simulation) or robustness (delay, focal error, dynamics, moving target)")
    parser.add_argument("-j", "--jobs", type=positive_int, help="graph runs at once (default: the CPUs this process may use)")
    parser.add_argument("-o", "--output", metavar="DIR",
                        help="results directory (default: studies/NAME_YYYY-MM-DD, UTC date); a directory that holds "
                             "this study already is resumed: its runs with a result.json are not run again")
    parser.add_argument("--kinematic", action="store_true", help="every run on the perfect model (control.closed_loop), no DDS")
    parser.add_argument("--retry-failed", action="store_true", help="also run again the runs recorded as failed")
    parser.add_argument("--replace-spec", action="store_true",
                        help="run into a DIR that records another spec: its study.yaml is replaced, results of runs of the same id and settings kept")
    parser.add_argument("--no-reports", dest="reports", action="store_false",
                        help="no bag and no `pbvs report` page per graph run (by default RUN/report/, linked from the page)")
    parser.add_argument("--json", action="store_true", help="print one JSON object at the end, nothing else")


def run(args: argparse.Namespace) -> int:
    from pbvs_ros.study import spec
    from pbvs_ros.study.results import ResultsDir

    if (args.spec is None) == (args.preset is None):
        raise UsageError("give a SPEC.yaml or --preset NAME (one of them)")
    try:
        study = spec.load(args.preset or args.spec, is_preset=args.preset is not None, kinematic=args.kinematic)
    except ValueError as error:
        raise UsageError(str(error)) from None
    results = ResultsDir(Path(args.output or Path("studies") / f"{study.name}_{time.strftime('%Y-%m-%d', time.gmtime())}"))
    try:
        results.claim(study, replace_spec=args.replace_spec)
    except ValueError as error:
        raise UsageError(str(error)) from None
    try:
        return run_claimed(args, study, results)
    finally:
        results.release()  # DIR is free for the next study (of this process too)


def run_claimed(args: argparse.Namespace, study: Study, results: ResultsDir) -> int:
    """The study's runs that have no result yet, then its page; DIR is the study's (ResultsDir.claim)."""
    from pbvs_ros.stopping import StopSignals
    from pbvs_ros.study import page, spec
    from pbvs_ros.study.runner import FAILED, NoFreeDomain, Runner

    todo = []
    for run in study.runs:
        result = results.result(run.run_id, run.parameters())
        if result is None or (args.retry_failed and result["outcome"]["status"] in FAILED):
            todo.append(run)
    jobs = args.jobs or len(os.sched_getaffinity(0))
    started = time.monotonic()
    bar = progress_bar(len(study.runs), len(study.runs) - len(todo), disabled=args.json)
    going: list[str] = []

    def on_start(run: spec.Run) -> None:
        going.append(run.run_id)
        bar.set_postfix_str(", ".join(going), refresh=True)

    def on_end(run: spec.Run, result: dict) -> None:
        going.remove(run.run_id)
        bar.set_postfix_str(", ".join(going) or result["outcome"]["status"], refresh=False)
        bar.update(1)

    with StopSignals() as stop_signals:
        runner = Runner(results, jobs, on_start, on_end, stopped=lambda: stop_signals.received is not None,
                        reports=args.reports)
        try:
            runner.run_all(todo)
        except NoFreeDomain as error:  # a runtime failure: the runs still to do keep no result
            bar.close()
            print(f"pbvs study: {error}", file=sys.stderr)
            return exit_status.FAILURE
        finally:
            bar.close()
            csv_path, html_path = page.write_page(study, results)
    table = page.rows(study, results)
    failed = sum(row["status"] in FAILED for row in table)
    summary = {"runs": len(table), "converged": sum(bool(row["converged"]) for row in table), "failed": failed,
               "wall_time_s": time.monotonic() - started,
               "sum_run_wall_time_s": sum((row["wall_time_s"] or 0.0 for row in table), 0.0),
               "csv": str(csv_path), "html": str(html_path)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['runs']} of {len(study.runs)} runs: {summary['converged']} converged, {failed} failed, "
              f"{summary['wall_time_s']:.1f} s (the runs' own: {summary['sum_run_wall_time_s']:.1f} s)\n"
              f"{csv_path}\n{html_path}")
    return stop_signals.status(otherwise=exit_status.FAILURE if failed else exit_status.OK)


def progress_bar(total: int, done: int, disabled: bool):
    """tqdm on stderr: the count, the runs going on and the ETA. No monitor thread: runs are
    started with a preexec_fn, which must not fork beside other threads."""
    import tqdm

    tqdm.tqdm.monitor_interval = 0
    return tqdm.tqdm(total=total, initial=done, desc="pbvs study", unit="run", file=sys.stderr, disable=disabled,
                     dynamic_ncols=True)
