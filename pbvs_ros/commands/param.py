"""`pbvs param list|get|set|describe NODE [NAME [VALUE]]`: the parameter services, like `ros2 param`."""
from __future__ import annotations

import argparse
import sys

HELP = "list, get, set or describe a running node's parameters (like `ros2 param`)"

TYPE_NAMES = {1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array", 6: "boolean array",
              7: "integer array", 8: "double array", 9: "string array"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("verb", choices=("list", "get", "set", "describe"))
    parser.add_argument("node", help="node name, e.g. /controller")
    parser.add_argument("name", nargs="?", help="parameter name")
    parser.add_argument("value", nargs="?", help="new value, in YAML (as `ros2 param set`): screw, 0.5, [0, 0, 0.75], true")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node's services")


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.parameter import Parameter, get_parameter_value, parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    if args.verb in ("get", "set", "describe") and not args.name:
        raise SystemExit(f"pbvs param {args.verb}: a parameter name is required")
    if args.verb == "set" and args.value is None:
        raise SystemExit("pbvs param set: a value is required")
    node_name = args.node if args.node.startswith("/") else "/" + args.node
    rclpy.init()
    node = rclpy.create_node("pbvs_param_client")
    try:
        client = AsyncParameterClient(node, node_name)
        if not client.wait_for_services(timeout_sec=args.timeout):
            print(f"node {node_name} not found (no parameter services within {args.timeout} s)", file=sys.stderr)
            return 1

        def call(future):
            rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
            if not future.done():
                raise SystemExit(f"{node_name} did not answer within {args.timeout} s")
            return future.result()

        if args.verb == "list":
            for name in sorted(call(client.list_parameters()).result.names):
                print(f"  {name}")
        elif args.verb == "get":
            values = call(client.get_parameters([args.name])).values
            if not values or values[0].type == 0:
                print(f"parameter {args.name!r} is not set on {node_name}", file=sys.stderr)
                return 1
            print(parameter_value_to_python(values[0]))
        elif args.verb == "describe":
            descriptors = call(client.describe_parameters([args.name])).descriptors
            if not descriptors or descriptors[0].type == 0:
                print(f"parameter {args.name!r} is not declared on {node_name}", file=sys.stderr)
                return 1
            d = descriptors[0]
            print(f"Parameter name: {d.name}\n  Type: {TYPE_NAMES.get(d.type, d.type)}\n  Description: {d.description}")
            for r in d.floating_point_range:
                print(f"  Range: {r.from_value} .. {r.to_value}")
            for r in d.integer_range:
                print(f"  Range: {r.from_value} .. {r.to_value}")
            if d.read_only:
                print("  Read only: true")
        else:
            value = get_parameter_value(args.value)
            parameter = Parameter(args.name, value=parameter_value_to_python(value))
            result = call(client.set_parameters([parameter])).results[0]
            if not result.successful:
                print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
                return 1
            print("Set parameter successful")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
