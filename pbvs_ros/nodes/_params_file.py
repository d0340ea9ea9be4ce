"""config/pbvs.yaml, written from every node's declared parameters (`PARAMS`): one source of truth.

`pbvs param defaults` prints it and `make params-file` writes it; test_params.py regenerates it
and compares it byte for byte with the committed file. Every declared parameter is listed with its
default and, as a comment, the description of its descriptor (unit, choices, range). A parameter
chosen per run (`Param.per_run`) is listed as a comment only: a node's section in a params file
outranks `-p name:=value`. Sections are keyed `/**/NODE` (rcl's wildcard: any namespace), so
that they apply to /robot1/controller as to /controller.
"""
from __future__ import annotations

import importlib
import math
from typing import Any, Sequence

import yaml

from pbvs_ros.nodes._ros import Param

# every node with parameters, in the order of the data flow, then the bag tools
NODES = ("sim", "led_detector", "pose_estimator", "controller", "recorder", "player")
# what the file sets for every node (`/**`), beyond the nodes' own defaults, with why
EVERY_NODE = {"use_sim_time": (True, "node clock from /clock, which the sim publishes (rclpy's default: false)")}

HEADER = """\
# ROS 2 parameter file for every pbvs_ros node (ros2 run pbvs_ros NODE --ros-args --params-file ...).
# Written by `make params-file` (pbvs param defaults) from each node's declared parameters: edit
# those (PARAMS in pbvs_ros/nodes/NODE.py), not this file; test_params.py fails when the two differ.
# Units: SI and radians (REP 103); rotations are rotation vectors [rad]. Each value is the node's
# default; the comment is its descriptor's description (`ros2 param describe`), with its range.
# Sections are keyed /**/NODE: they apply to the node under any namespace (-r __ns:=/robot1).
"""
PER_RUN_NOTE = (
    "# Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),\n"
    "# so listed as comments, defaults shown:"
)
# the column of the comments (a longer `name: value` pushes its comment right)
COMMENT_COLUMN = 34


def node_params(node: str) -> Sequence[Param]:
    """The declared parameters of node `node` (pbvs_ros.nodes.<node>.PARAMS)."""
    return importlib.import_module(f"pbvs_ros.nodes.{node}").PARAMS


def yaml_value(value: Any) -> str:
    """`value` in YAML flow style, as yaml.safe_load and rcl read it back (1.0e-08, [0.0, 1.0], '')."""
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf)
    return text.removesuffix("\n").removesuffix("\n...")


def comment(param: Param) -> str:
    """The descriptor's description, with the range where the description does not already give it."""
    text = param.full_description()
    if param.ranged and param.interval() not in text:
        text += f"; range {param.interval()}"
    return text


def entry(name: str, value: Any, description: str, commented: bool, indent: str = "    ") -> str:
    """`name: value  # description` (`# name: ...` when commented), the comments in one column."""
    line = f"{indent}{'# ' if commented else ''}{name}: {yaml_value(value)}"
    return f"{line.ljust(COMMENT_COLUMN - 1)} # {description}"


def section(node: str, params: Sequence[Param]) -> list[str]:
    """The `/**/NODE` section of one node: its set parameters, then the per-run ones as comments."""
    lines = [f"/**/{node}:", "  ros__parameters:"]
    read_only = [p.name for p in params if p.read_only]
    settable = [p.name for p in params if not p.read_only]
    if not settable:
        lines.append("    # Every parameter is read-only: it is applied when the node starts.")
    elif read_only and len(settable) < len(read_only):
        lines.append(f"    # Read-only, applied when the node starts: every parameter but {', '.join(settable)}.")
    elif read_only:
        lines.append(f"    # Read-only, applied when the node starts: {', '.join(read_only)}.")
    for p in params:
        if not p.per_run:
            lines.append(entry(p.name, p.default, comment(p), commented=False))
    per_run = [p for p in params if p.per_run]
    if per_run:
        lines += ["    " + line for line in PER_RUN_NOTE.split("\n")]
        for p in per_run:
            lines.append(entry(p.name, p.default, comment(p), commented=True))
    return lines


def render(nodes: Sequence[str] = NODES) -> str:
    """The params file of `nodes` (all: config/pbvs.yaml, header and `/**` section included)."""
    blocks = []
    if tuple(nodes) == NODES:
        every = ["/**:", "  ros__parameters:"]
        for name, (value, why) in EVERY_NODE.items():
            every.append(entry(name, value, why, commented=False))
        blocks.append(HEADER + "\n".join(every))
    blocks += ["\n".join(section(node, node_params(node))) for node in nodes]
    return "\n\n".join(blocks) + "\n"
