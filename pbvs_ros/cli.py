"""The `pbvs` command: what a ROS 2 user does with `ros2 run/launch/param/bag`, plus experiments.

Every module `pbvs_ros/commands/<name>.py` is the subcommand `pbvs <name>`: a one-line `HELP`,
`add_arguments(parser)` and `run(args) -> int`. Modules keep heavy imports (rclpy, pybullet) inside
`run`, so `pbvs --help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from typing import Sequence

from pbvs_ros import commands


def command_names() -> list[str]:
    """The subcommands: one per module of pbvs_ros.commands."""
    return sorted(m.name for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_"))


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="pbvs", description="Position-based visual servoing (Martinet et al.) on ROS 2."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in command_names():
        module = importlib.import_module(f"pbvs_ros.commands.{name}")
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(handler=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
