"""argparse types shared by the commands: a bad value is argparse's usage error (exit 2) naming the option."""
from __future__ import annotations

import argparse
import math


def finite_float(text: str) -> float:
    """A finite number: nan and inf are refused (a goal or a limit of nan would run a graph for nothing)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (a tolerance, a noise fraction)."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (a time limit)."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def int_at_least(minimum: int):
    """The argparse type of an integer >= `minimum` (a count, a seed, frames of a benchmark that skips the first ones)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


positive_int = int_at_least(1)  # a count of frames, calls, a depth
non_negative_int = int_at_least(0)  # a seed, a number of subscribers


# what decides a run's outcome (pbvs_ros.run.Progress): `pbvs launch` stops on them, `pbvs report`
# takes the same, so that a run's report repeats its summary
MAX_ITERATIONS, TRANSLATION_TOLERANCE_M, ROTATION_TOLERANCE_DEG = 200, 1e-3, 0.2
TIMEOUT_S = 300.0  # [s, wall] of a `pbvs launch` run


def add_outcome_arguments(parser: argparse.ArgumentParser, limit_help: str) -> None:
    """--max-iterations, --translation-tolerance and --rotation-tolerance-deg, with the defaults of `pbvs launch`."""
    parser.add_argument("--max-iterations", type=positive_int, default=MAX_ITERATIONS, help=f"{limit_help} (default %(default)s)")
    parser.add_argument("--translation-tolerance", type=non_negative_float, default=TRANSLATION_TOLERANCE_M,
                        help="converged within [m] of the goal, 5 frames in a row (default %(default)s)")
    parser.add_argument("--rotation-tolerance-deg", type=non_negative_float, default=ROTATION_TOLERANCE_DEG,
                        help="converged within [deg] of the goal, 5 frames in a row (default %(default)s)")
