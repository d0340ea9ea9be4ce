"""`pbvs run NODE [--ros-args ...]`: what `ros2 run pbvs_ros NODE` does on a full ROS 2 install."""
from __future__ import annotations

import argparse
import os
import pkgutil
import sys

from pbvs_ros import nodes

HELP = "run one node of the graph in this process (like `ros2 run pbvs_ros NODE`)"


def node_names() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(nodes.__path__) if not m.name.startswith("_"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("node", choices=node_names(), help="the executable")
    parser.add_argument("ros_args", nargs=argparse.REMAINDER, help="--ros-args -p name:=value -r old:=new ...")


def run(args: argparse.Namespace) -> int:
    # exec keeps the PID, so signals sent to `pbvs run` reach the node itself
    argv = [sys.executable, "-m", f"pbvs_ros.nodes.{args.node}", *args.ros_args]
    os.execv(sys.executable, argv)
    return 0
