"""What the recorder and player nodes share: a main() that finishes the bag on SIGINT and SIGTERM,
the refusal of read-only parameters, and message classes from type names.

rclpy's own signal handling shuts the context down from inside the handler; here the handlers only
set a flag, the executor spins in short slices, and the node is destroyed (bag finalized) in the
main thread once the flag is seen, so no write is ever interrupted half-way.
"""
from __future__ import annotations

import importlib
import sys
import threading
from typing import Callable, Sequence

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from pbvs_ros import exit_status, rosbag
from pbvs_ros.nodes._ros import START_REFUSALS, executor_choice, keep_freed_memory, make_executor, rcl_reason, refuse_undeclared_parameters
from pbvs_ros.rosbag import msgdefs
from pbvs_ros.stopping import StopSignals, watch_parent

READ_ONLY = "read-only: restart the node"
_RCLPY_READ_ONLY = "Trying to set a read-only parameter: "  # rclpy's reason for a read-only descriptor


def explain_read_only(result: SetParametersResult) -> SetParametersResult:
    """rclpy's refusal of a read-only parameter, in words that say what to do instead."""
    if not result.successful and result.reason.startswith(_RCLPY_READ_ONLY):
        name = result.reason[len(_RCLPY_READ_ONLY):].rstrip(".")
        result.reason = f"{name}: {READ_ONLY} to change it"
    return result


def message_class(type_name: str) -> type:
    """The Python class of `pkg/msg/Type` (ImportError / AttributeError when not installed)."""
    package, namespace, name = msgdefs.split_type_name(type_name)
    return getattr(importlib.import_module(f"{package}.{namespace}"), name)


def run(
    node_factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    finished: Callable[[Node], bool] | None = None,
) -> int:
    """init, create the node, spin until SIGINT/SIGTERM (or `finished(node)`), then, after a
    signal, the node's `drain(executor)` if it has one (the recorder), destroy, shutdown.

    Exit status (pbvs_ros.exit_status), without a traceback: the node's `exit_code` attribute when
    not 0 (a failure of its own, read after the node is destroyed: closing the bag can fail too,
    disk full); else 130 / 143 when stopped by SIGINT / SIGTERM (also when the supervisor that
    started it is gone); else 0. At construction, a refused parameter (ValueError, an rclpy
    ParameterException) or an existing output (BagExistsError) gives 2, a damaged bag or an unwritable
    output (BagError, OSError) 1.
    """
    keep_freed_memory()
    try:
        rclpy.init(args=list(args) if args is not None else None, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:  # a --ros-args rcl cannot parse, a params file it cannot read
        print(f"error: {rcl_reason(error)}", file=sys.stderr)
        return exit_status.USAGE
    stop = threading.Event()
    node = None
    code = exit_status.OK
    with StopSignals(then=stop.set) as stopped:
        try:
            executor_choice()  # a bad PBVS_EXECUTOR is refused before the node makes its bag
            node = node_factory()
            node.stop_signals = stopped  # a second signal cuts a stopping node's waits short
            refuse_undeclared_parameters(node)
            watch_parent()
            # the other nodes' executor: the recorder takes its messages with their MessageInfo
            # through attributed subscriptions (nodes/_attributed.py), which rclpy 7.1.6's
            # EventsExecutor runs (it refuses rclpy's own subscriptions that take a MessageInfo)
            executor = make_executor()
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok() and not (finished is not None and finished(node)):
                executor.spin_once(timeout_sec=0.05)
            if stop.is_set() and rclpy.ok() and hasattr(node, "drain"):
                node.drain(executor)  # the recorder: what DDS had received before the stop
            executor.remove_node(node)
        except (*START_REFUSALS, ParameterException) as error:  # a parameter refused at start
            print(f"error: {error}", file=sys.stderr)
            code = exit_status.USAGE
        except rosbag.BagExistsError as error:  # an output that exists: a bad value, as in `pbvs launch --record`
            print(f"error: {error}", file=sys.stderr)
            code = exit_status.USAGE
        except (rosbag.BagError, OSError) as error:  # a damaged bag, an unwritable output
            print(f"error: {error}", file=sys.stderr)
            code = exit_status.FAILURE
        finally:
            if node is not None:
                node.destroy_node()
                code = max(code, int(getattr(node, "exit_code", exit_status.OK)))
            rclpy.try_shutdown()
    # the node's own failure (exit_code) outranks the signal that stopped it
    return code or stopped.node_status()
