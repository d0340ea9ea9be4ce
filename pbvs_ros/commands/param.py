"""`pbvs param list|get|set|describe NODE [NAME [VALUE]]`: the parameter services, like `ros2 param`.

`pbvs param defaults [NODE] [-o FILE]`: the params file of every node's declared defaults
(config/pbvs.yaml is its output, `make params-file`), or one node's section; no node need run.
"""
from __future__ import annotations

import argparse
import difflib
import sys
from typing import Any

import yaml

from pbvs_ros import exit_status, names
from pbvs_ros.commands import UsageError
from pbvs_ros.stopping import held_signals

HELP = "list, get, set or describe a running node's parameters (like `ros2 param`); print the defaults file"

TYPE_NAMES = {1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array", 6: "boolean array",
              7: "integer array", 8: "double array", 9: "string array"}
SCALARS = (bool, int, float, str)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("verb", choices=("list", "get", "set", "describe", "defaults"),
                        help="defaults: the params file of the nodes' declared defaults (config/pbvs.yaml), no node running")
    parser.add_argument("node", nargs="?", help="node name, e.g. /controller (defaults: that node's section only)")
    parser.add_argument("name", nargs="?", help="parameter name")
    parser.add_argument("value", nargs="?", help="new value, in YAML (as `ros2 param set`): screw, 0.5, [0, 0, 0.75], true")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node's services")
    parser.add_argument("-o", "--output", metavar="FILE", help="defaults: write the file there instead of printing it")


def parse_value(text: str, name: str) -> Any:
    """A value of `pbvs param set`, in YAML as `ros2 param set`, as a ROS parameter value.

    A bool, integer, number or string, or a list of one of them (integers among numbers are
    numbers); UsageError naming the parameter for anything else (a mapping, a nested or mixed list).
    """
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise UsageError(f"value of {name}: not YAML ({error.problem or error})") from None
    if value is None:  # "" or "~": the text itself, as a string
        return text
    if isinstance(value, SCALARS):
        return value
    if isinstance(value, list):
        if all(isinstance(v, bool) for v in value) or all(isinstance(v, str) for v in value):
            return value
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return [float(v) for v in value] if any(isinstance(v, float) for v in value) else value
    raise UsageError(f"value of {name} must be a bool, an integer, a number, a string or a list of one of them, got {text!r}")


def typed_parameter(name: str, value: Any, declared_type: int) -> Any:
    """rclpy's Parameter of `value`, as the declared type where it says more (1 -> 1.0, [] -> an empty array)."""
    from rclpy.parameter import Parameter

    kind = Parameter.Type(declared_type)
    if kind is Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif kind is Parameter.Type.DOUBLE_ARRAY and isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        value = [float(v) for v in value]
    elif not (isinstance(value, list) and not value and kind.name.endswith("_ARRAY")):
        return Parameter(name, value=value)
    return Parameter(name, kind, value)


def write_defaults(args: argparse.Namespace) -> int:
    """`pbvs param defaults [NODE] [-o FILE]`."""
    if args.name is not None:
        raise UsageError("defaults takes at most a node name")
    from pbvs_ros.nodes import _params_file

    nodes = _params_file.NODES
    if args.node is not None:
        node = args.node.rsplit("/", 1)[-1]
        if node not in nodes:
            raise UsageError(f"defaults: unknown node {args.node!r}: one of {', '.join(nodes)}")
        nodes = (node,)
    text = _params_file.render(nodes)
    if args.output is None:
        sys.stdout.write(text)
    else:
        with open(args.output, "w") as stream:
            stream.write(text)
    return exit_status.OK


def run(args: argparse.Namespace) -> int:
    if args.verb == "defaults":
        return write_defaults(args)
    if args.node is None:
        raise UsageError(f"{args.verb}: a node name is required")
    if args.output is not None:
        raise UsageError("-o/--output is for defaults only")
    with held_signals():  # a Ctrl-C during rclpy's C extension's import would be its ImportError
        import rclpy
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.signals import SignalHandlerOptions

    if args.verb in ("get", "set", "describe") and not args.name:
        raise UsageError(f"{args.verb}: a parameter name is required")
    if args.verb == "set" and args.value is None:
        raise UsageError("set: a value is required")
    value = parse_value(args.value, args.name) if args.verb == "set" else None
    node_name = args.node if args.node.startswith("/") else "/" + args.node
    try:
        names.checked_full_name(node_name, f"node {args.node!r}")
    except ValueError as error:
        raise UsageError(str(error)) from None
    node = None
    try:
        # without rclpy's signal handlers, which would invalidate the context under a waiting call:
        # Ctrl-C is then a KeyboardInterrupt, SIGTERM pbvs's own (exit 130 / 143); held until the
        # node and its clients are made, raised here, inside the try that destroys them
        with held_signals():
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            node = rclpy.create_node("pbvs_param_client")
            client = AsyncParameterClient(node, node_name)
        if not client.wait_for_services(timeout_sec=args.timeout):
            print(f"node {node_name} not found (no parameter services within {args.timeout} s)", file=sys.stderr)
            return exit_status.FAILURE

        def call(future):
            rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
            if not future.done():
                raise SystemExit(f"{node_name} did not answer within {args.timeout} s")
            return future.result()

        def declared(name: str):
            """The parameter's descriptor; UsageError naming it when the node does not declare it."""
            descriptors = call(client.describe_parameters([name])).descriptors
            if descriptors and descriptors[0].type != 0:
                return descriptors[0]
            known = call(client.list_parameters()).result.names
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise UsageError(f"unknown parameter {name!r}{hint}: not declared by {node_name} (`pbvs param list {node_name}`)")

        if args.verb == "list":
            for name in sorted(call(client.list_parameters()).result.names):
                print(f"  {name}")
        elif args.verb == "get":
            declared(args.name)
            values = call(client.get_parameters([args.name])).values
            if not values or values[0].type == 0:
                print(f"parameter {args.name!r} is declared by {node_name} but not set", file=sys.stderr)
                return exit_status.FAILURE
            print(parameter_value_to_python(values[0]))
        elif args.verb == "describe":
            d = declared(args.name)
            print(f"Parameter name: {d.name}\n  Type: {TYPE_NAMES.get(d.type, d.type)}\n  Description: {d.description}")
            for r in d.floating_point_range:
                print(f"  Range: {r.from_value} .. {r.to_value}")
            for r in d.integer_range:
                print(f"  Range: {r.from_value} .. {r.to_value}")
            if d.read_only:
                print("  Read only: true")
        else:
            parameter = typed_parameter(args.name, value, declared(args.name).type)
            result = call(client.set_parameters([parameter])).results[0]
            if not result.successful:
                # a refused value is a bad value: the usage status, the node's reason
                print(f"Setting parameter {args.name} failed: {result.reason}", file=sys.stderr)
                return exit_status.USAGE
            print("Set parameter successful")
        return exit_status.OK
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
