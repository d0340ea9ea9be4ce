"""`pbvs bench NAME`: measured speed figures, printed as a table or as one JSON object."""
from __future__ import annotations

import argparse
import importlib
import json
import math
import pkgutil

from pbvs_ros import bench as benchmarks

HELP = "measure speed figures (laws, perception, sim, loop, bag, convergence, soak, following)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="NAME", required=True)
    # every module of pbvs_ros.bench is a benchmark: HELP, add_arguments(parser), run(args) -> dict
    for info in pkgutil.iter_modules(benchmarks.__path__):
        name = info.name
        if name.startswith("_"):
            continue
        module = importlib.import_module(f"pbvs_ros.bench.{name}")
        bench = sub.add_parser(name, help=module.HELP, description=module.HELP)
        bench.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(bench)
        bench.set_defaults(bench_run=module.run)


def _json_safe(value):
    """`value` with every non-finite float (at any depth) replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    return value


def run(args: argparse.Namespace) -> int:
    figures = args.bench_run(args)
    if args.json:  # a figure with nothing to measure is null: NaN is no JSON
        print(json.dumps(_json_safe(figures), indent=2, sort_keys=True, allow_nan=False))
    else:
        width = max(len(key) for key in figures)
        for key, value in figures.items():
            shown = f"{value:.4g}" if isinstance(value, float) else str(value)
            print(f"{key:<{width}}  {shown}")
    return 0
