"""What each node refuses at start, checked before any process starts (`pbvs launch -p ...`).

A node declares its parameters (`PARAMS`); rclpy then refuses an override of another type or
outside the declared range, and the node's constructor refuses values that do not make a
configuration (an unknown law, a goal behind the camera). `check_run_parameters` applies the same
rules to a run's values, on top of the defaults and config/pbvs.yaml, so that a bad value is a
usage error naming the parameter, not a graph started with one node dead.
"""
from __future__ import annotations

import difflib
import math
from typing import Any, Callable, Sequence

import yaml

from pbvs_ros.nodes._ros import Param

# declared by rclpy on every node
COMMON_PARAMS = [Param("use_sim_time", False, "node clock from /clock")]
TYPE_NAMES = {bool: "a boolean (true or false)", int: "an integer", float: "a number", str: "a string"}
LIST_NAMES = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


def element_type(param: Param) -> type:
    """The ROS type of a parameter's default, or of its elements for an array."""
    if param.array_of is not None:
        return param.array_of
    return type(param.default[0] if isinstance(param.default, (list, tuple)) else param.default)


def checked_scalar(kind: type, value: Any, name: str) -> Any:
    """`value` as a parameter of python type `kind`; ValueError naming the parameter otherwise."""
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)  # YAML reads 1 as an integer; a double parameter takes it as 1.0
    if type(value) is not kind:
        raise ValueError(f"{name} must be {TYPE_NAMES[kind]}, got {value!r}")
    if kind is float and not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def checked_value(param: Param, value: Any) -> Any:
    """`value` as the node takes `param` at start: its type, range and choices, or ValueError naming it.

    The range is the descriptor's (rclpy's check at declaration): open ends are the node's own
    check's to refuse, with its reason."""
    kind = element_type(param)
    if isinstance(param.default, (list, tuple)):
        if not isinstance(value, list):
            raise ValueError(f"{param.name} must be a list of {LIST_NAMES[kind]}, got {value!r}")
        if not value:
            raise ValueError(f"{param.name} must not be an empty list (a ROS params file cannot type it)")
        return [checked_scalar(kind, v, param.name) for v in value]
    value = checked_scalar(kind, value, param.name)
    if param.ranged:
        low, high = param.descriptor_range()
        if not low <= value <= high:
            raise ValueError(f"{param.name} must be within [{low:g}, {high:g}], got {value!r}")
    if param.choices and value not in param.choices:
        raise ValueError(f"{param.name} must be one of {', '.join(param.choices)}, got {value!r}")
    return value


def checked_values(node: str, params: Sequence[Param], values: dict[str, Any]) -> dict[str, Any]:
    """Every value checked against the node's declared parameters; ValueError naming an unknown one."""
    declared = {p.name: p for p in [*params, *COMMON_PARAMS]}
    checked = {}
    for name, value in values.items():
        if name not in declared:
            close = difflib.get_close_matches(name, declared, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ValueError(f"unknown parameter {node}.{name}{hint}: {node} declares {', '.join(sorted(declared))}")
        try:
            checked[name] = checked_value(declared[name], value)
        except ValueError as error:
            raise ValueError(f"{node}: {error}") from error
    return checked


def config_values(config: dict, node: str, namespace: str = "/") -> dict[str, Any]:
    """A node's values in a ROS params file's contents (nested keys joined by dots), as rcl
    applies them to NODE in `namespace`.

    Its sections keyed /**/NODE (any namespace) and its fully qualified name (NODE and /NODE at
    the root, /NS/NODE in /NS), in file order (a later one wins)."""
    def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
        flat = {}
        for key, value in tree.items():
            if isinstance(value, dict):
                flat.update(flatten(value, f"{prefix}{key}."))
            else:
                flat[f"{prefix}{key}"] = value
        return flat

    full_name = f"{namespace.rstrip('/')}/{node}"
    keys = {full_name, f"/**/{node}"} | ({node} if namespace == "/" else set())
    values: dict[str, Any] = {}
    for key, section in (config or {}).items():
        if key in keys:
            values.update(flatten((section or {}).get("ros__parameters") or {}))
    return values


def node_values(params: Sequence[Param], config: dict, node: str, run: dict[str, Any], namespace: str = "/") -> dict[str, Any]:
    """Every parameter value a node starts with: its defaults, then `config`'s section, then the run's."""
    values = {p.name: p.default for p in params}
    values.update(config_values(config, node, namespace))
    values.update(run)
    return values


def node_checks() -> dict[str, tuple[Sequence[Param], Callable[[dict[str, Any]], Any] | None]]:
    """Per node of a run: its declared parameters and the check its constructor makes of them."""
    from pbvs_ros import rosbag, scenario
    from pbvs_ros.nodes import controller, led_detector, player, pose_estimator, recorder, sim
    from pbvs_ros.sim import schedule

    def sim_check(values: dict[str, Any]) -> None:
        scenario.load(values["scenario"])
        sim.world_config(values)
        schedule.parse_readers(values["startup_readers"])

    def recorder_check(values: dict[str, Any]) -> None:
        recorder.pattern(values["regex"], "regex")
        recorder.pattern(values["exclude_regex"], "exclude_regex")
        rosbag.check_writer_options(values["compression"], values["chunk_size"], values["max_bag_size"],
                                 int(values["max_bag_duration"] * 1e9))

    return {
        "sim": (sim.PARAMS, sim_check),
        "led_detector": (led_detector.PARAMS, led_detector.detector_config),
        "pose_estimator": (pose_estimator.PARAMS, pose_estimator.build_labeller),
        "controller": (controller.PARAMS, controller.Controller._build),  # a staticmethod: no node needed
        "recorder": (recorder.PARAMS, recorder_check),
        "player": (player.PARAMS, None),  # its constructor checks nothing but the bag
    }


def check_run_parameters(run: dict[str, dict[str, Any]], config_file: str, namespace: str = "/") -> dict[str, dict[str, Any]]:
    """A run's per-node values as the nodes will take them (an integer for a double as a double).

    ValueError, naming the node and parameter, for what a node would refuse at start: an unknown
    name, a value of another type or outside the declared range or choices, a set of values its
    constructor refuses (checked on the defaults, then config_file's section, then the run's).
    """
    with open(config_file) as stream:
        config = yaml.safe_load(stream)
    checks = node_checks()
    checked = {}
    for node, values in run.items():
        params, construct = checks[node]
        checked[node] = checked_values(node, params, values)
        if construct is not None:
            full = node_values(params, config, node, checked[node], namespace)
            try:
                construct(full)
            except (ValueError, KeyError, TypeError, FileNotFoundError) as error:
                raise ValueError(f"{node}: {error}") from error
    return checked
