"""What every node shares: declared parameters, guarded callbacks, the executor and allocator
settings, a clean main(). Message <-> array conversions are in `pbvs_ros.msgconv`."""
from __future__ import annotations

import ctypes
import functools
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.exceptions import (
    InvalidParameterException,
    InvalidParameterTypeException,
    InvalidParameterValueException,
    NameValidationException,
    ParameterNotDeclaredException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from pbvs_ros import exit_status

from pbvs_ros.control import se3
from pbvs_ros.nodes._attributed import AttributedSubscription
from pbvs_ros.stopping import StopSignals, watch_parent


@dataclass(frozen=True)
class Param:
    """One declared parameter: `ros2 param describe` shows `description`, its unit and range.

    [low, high] is the descriptor's range. A FloatingPointRange is closed: `open_low` / `open_high`
    say that the node's validation refuses that end all the same (screw.lambda in ]0, 2[), and
    the description says so. `off`: a value outside [low, high] that the node also takes, to turn
    the feature off (max_bag_size 0: never split); the descriptor's range then reaches it.
    `array_of`: the element type of an array whose default is empty (rclpy cannot infer it).
    `per_run`: a value chosen per run (`pbvs launch` sets it, a user gives it with -p), so the
    params file lists it as a comment: a node's section there would outrank a `-p`.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: Sequence[str] = field(default_factory=tuple)
    open_low: bool = False
    open_high: bool = False
    off: float | None = None
    array_of: type | None = None
    per_run: bool = False

    @property
    def ranged(self) -> bool:
        """Whether the descriptor has a range (a number with low and high)."""
        return self.low is not None and self.high is not None and type(self.default) in (int, float)

    def interval(self) -> str:
        """The values the node takes, in words: "[0, 255]", "]0, 2[", "0 or [1024, 100]"."""
        if not self.ranged:
            return ""
        opening, closing = "]" if self.open_low else "[", "[" if self.open_high else "]"
        text = f"{opening}{_number(self.low)}, {_number(self.high)}{closing}"
        return text if self.off is None else f"{_number(self.off)} or {text}"

    def full_description(self) -> str:
        """The descriptor's description: the text, the choices, and the range where the descriptor's cannot say it."""
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(c or repr(c) for c in self.choices)})"
        if self.ranged and (self.open_low or self.open_high or self.off is not None):
            refused = [_number(v) for v, is_open in ((self.low, self.open_low), (self.high, self.open_high)) if is_open]
            text += f" (within {self.interval()}" + (f": {' and '.join(refused)} refused" if refused else "") + ")"
        return text

    def descriptor_range(self) -> tuple[float, float]:
        """The descriptor's closed range: [low, high], reaching `off`."""
        if self.off is None:
            return self.low, self.high
        return min(self.low, self.off), max(self.high, self.off)

    def descriptor(self) -> ParameterDescriptor:
        descriptor = ParameterDescriptor(description=self.full_description(), read_only=self.read_only)
        if self.array_of is not None:
            descriptor.type = ARRAY_TYPES[self.array_of].value
        if self.ranged:
            low, high = self.descriptor_range()
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        return descriptor


def _number(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


# the parameter type of an array of each element type
ARRAY_TYPES = {bool: Parameter.Type.BOOL_ARRAY, int: Parameter.Type.INTEGER_ARRAY, float: Parameter.Type.DOUBLE_ARRAY,
               str: Parameter.Type.STRING_ARRAY}


def interface_name(interface: type) -> str:
    """`pkg/msg/Type` (or `pkg/srv/Type`) of a generated message or service class."""
    package, kind = interface.__module__.split(".")[:2]
    return f"{package}/{kind}/{interface.__name__}"


def _where(error: BaseException) -> str:
    """file:line in function of the innermost frame of the error's traceback."""
    frames = traceback.extract_tb(error.__traceback__)
    if not frames:
        return "?"
    frame = frames[-1]
    return f"{os.path.basename(frame.filename)}:{frame.lineno} in {frame.name}"


# at most one log line per callback and per this period for its failures [s]
CALLBACK_ERROR_PERIOD = 1.0


class GuardedNode(Node):
    """A Node whose subscription, service and timer callbacks cannot kill it: the last line of defence.

    Every callback is wrapped: an exception (a bug a message reached, since bad input is refused
    with a warning before it gets that far) is logged as an error naming the topic or service and
    its type, with the exception and where it was raised, at most once per CALLBACK_ERROR_PERIOD
    per callback (with the count of failures since the last line); the executor then takes the
    next callback. A failed service answers its default response (Trigger: success false, the
    error as message). rclpy's own parameter services are created through create_service too, so
    an on-set-parameters callback that raises is caught as well. Only Exception is caught, and not
    once the context is shutting down (a publish then fails by design and main() handles it).
    """

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        # before Node.__init__: it creates the parameter services through create_service
        self._callback_failures: dict[str, tuple[float, int]] = {}
        self._resolved_topics: dict[str, str] = {}
        super().__init__(node_name, **kwargs)

    def topic(self, name: str) -> str:
        """`name` (pbvs_ros.names) as this node resolves it, namespace and remaps included: what its logs say."""
        resolved = self._resolved_topics.get(name)
        if resolved is None:
            resolved = self._resolved_topics[name] = self.resolve_topic_name(name)
        return resolved

    def _guarded(self, callback: Callable, describe: Callable[[], str], answer: Callable[..., Any] | None = None) -> Callable:
        """`callback` wrapped; functools.wraps keeps its signature, from which rclpy decides
        whether a subscription passes MessageInfo."""

        @functools.wraps(callback)
        def guarded(*args: Any) -> Any:
            try:
                return callback(*args)
            except Exception as error:
                if not self.context.ok():
                    raise
                self._log_callback_failure(describe(), error)
                return answer(error, *args) if answer is not None else None

        return guarded

    def _log_callback_failure(self, what: str, error: Exception) -> None:
        now = time.monotonic()
        last, suppressed = self._callback_failures.get(what, (-math.inf, 0))
        if now - last < CALLBACK_ERROR_PERIOD:
            self._callback_failures[what] = (last, suppressed + 1)
            return
        since = f" ({suppressed} more since the last report)" if suppressed else ""
        self.get_logger().error(
            f"callback of {what} failed: {type(error).__name__}: {error} (at {_where(error)}); the node goes on{since}"
        )
        self._callback_failures[what] = (now, 0)

    def create_subscription(self, msg_type, topic: str, callback: Callable, qos_profile, **kwargs: Any):
        subscription = None

        def describe() -> str:
            return f"subscription {subscription.topic_name} [{interface_name(msg_type)}]"

        subscription = super().create_subscription(msg_type, topic, self._guarded(callback, describe), qos_profile, **kwargs)
        return subscription

    def create_service(self, srv_type, srv_name: str, callback: Callable, **kwargs: Any):
        service = None

        def describe() -> str:
            return f"service {self.resolve_service_name(service.srv_name)} [{interface_name(srv_type)}]"

        def answer(error: Exception, request: Any, response: Any) -> Any:
            if hasattr(response, "success") and hasattr(response, "message"):
                response.success = False
                response.message = f"internal error: {type(error).__name__}: {error}"
            return response

        service = super().create_service(srv_type, srv_name, self._guarded(callback, describe, answer), **kwargs)
        return service

    def create_attributed_subscription(self, msg_type, topic: str, callback: Callable, qos_profile, **kwargs: Any):
        """An AttributedSubscription (nodes/_attributed.py; `kwargs`: raw, retained_bytes), guarded like create_subscription's.

        Its take and callback both run in its take_data, called by the executor: that is what is
        wrapped, so a message that fails to deserialize is caught as well.
        """
        subscription = AttributedSubscription(self, msg_type, topic, callback, qos_profile, **kwargs)
        subscription.take_data = self._guarded(
            subscription.take_data, lambda: f"subscription {subscription.topic} [{interface_name(msg_type)}]"
        )
        return subscription

    def create_timer(self, timer_period_sec: float, callback: Callable, *args: Any, **kwargs: Any):
        name = getattr(callback, "__name__", type(callback).__name__)
        return super().create_timer(
            timer_period_sec, self._guarded(callback, lambda: f"timer {name} [every {timer_period_sec:g} s]"), *args, **kwargs
        )


def hand_eye_params(read_only: bool) -> list[Param]:
    """The hand-eye parameters, named alike in the sim and the controller so that one file sets both."""
    return [
        Param("hand_eye.use_default", True, "use the robot's default camera mount (ignore hand_eye.translation/rotation)", read_only=read_only),
        Param("hand_eye.translation", [0.0, 0.0, 0.0], "camera_optical_frame in the flange link [m]", read_only=read_only),
        Param("hand_eye.rotation", [0.0, 0.0, 0.0], "camera_optical_frame in the flange link, rotation vector [rad]", read_only=read_only),
    ]


def finite_vector(value: Any, size: int, name: str) -> np.ndarray:
    """`value` as a (size,) array; ValueError naming the parameter unless it is `size` finite numbers."""
    vector = np.asarray(value, float)
    if vector.shape != (size,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return vector


def transform_param(values: dict[str, Any], prefix: str) -> np.ndarray:
    """(4, 4) transform of the parameters PREFIX.translation [m] and PREFIX.rotation [rotation vector, rad].

    ValueError naming the parameter for a value that is not 3 finite numbers, or a finite rotation
    vector too large for a rotation (beyond ~1e154 rad its exponential overflows into NaN)."""
    rotation = finite_vector(values[f"{prefix}.rotation"], 3, f"{prefix}.rotation")
    with np.errstate(over="ignore", invalid="ignore"):
        R = se3.so3_exp(rotation)
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{prefix}.rotation: a rotation vector too large to make a rotation (give its angle within [0, pi])")
    return se3.transform(R, finite_vector(values[f"{prefix}.translation"], 3, f"{prefix}.translation"))


def hand_eye(values: dict[str, Any]) -> np.ndarray | None:
    """f_M_c from the hand_eye.* parameters; None: the robot model's default mount."""
    return None if values["hand_eye.use_default"] else transform_param(values, "hand_eye")


def declare(node: Node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare every parameter with its descriptor; return name -> value (overrides applied).

    An array with an empty default (`array_of`) is declared by its type and reads [] unless set."""
    typed = [(p.name, ARRAY_TYPES[p.array_of] if p.array_of is not None else p.default, p.descriptor()) for p in params]
    node.declare_parameters("", typed)
    values = {}
    for p in params:
        try:
            values[p.name] = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            values[p.name] = list(p.default)
    return values


# the frame of the camera's images, poses and twists (docs/design.md)
CAMERA_FRAME = "camera_optical_frame"

EXECUTORS = ("events", "single_threaded")
# the longest a spin_once waits before the loop looks for a stop (SIGINT, SIGTERM) again [s]
SPIN_SLICE = 0.1
ACK_TIMEOUT = 5.0  # [s, wall] longest wait, when a node stops, for its readers to acknowledge what it published
ACK_SLICE = 0.05  # [s, wall] one wait for one publisher's acknowledgements


def executor_choice() -> str:
    """The executor named by the environment variable PBVS_EXECUTOR (default events); ValueError if unknown."""
    choice = os.environ.get("PBVS_EXECUTOR", "events")
    if choice not in EXECUTORS:
        raise ValueError(f"PBVS_EXECUTOR must be one of {', '.join(EXECUTORS)}, got {choice!r}")
    return choice


def make_executor() -> Executor:
    """The executor every pbvs process spins: rclpy's EventsExecutor, else SingleThreadedExecutor.

    The EventsExecutor (rclpy.experimental, since rclpy 7.1.4) queues ready entities in C++
    instead of rebuilding a wait set in Python for every callback, which saves the pipeline nodes
    CPU on every message and the loop latency (`pbvs bench loop`, docs/benchmarks.md). PBVS_EXECUTOR=single_threaded selects rclpy's standard executor; an rclpy
    without the EventsExecutor falls back to it.
    """
    if executor_choice() == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            return SingleThreadedExecutor()
        return EventsExecutor()
    return SingleThreadedExecutor()


def running(node: Node) -> bool:
    """rclpy is up and no SIGINT / SIGTERM came (the `stop_signals` main_for gives the node)."""
    signals = getattr(node, "stop_signals", None)
    return rclpy.ok() and (signals is None or signals.received is None)


def spin(node: Node) -> None:
    """Take the node's callbacks until SIGINT / SIGTERM (or rclpy shuts down).

    spin_once in slices, not executor.spin(): rclpy 7.1.6's EventsExecutor.spin() busy-waits
    (a whole core while idle), spin_once(timeout) blocks; a signal is seen within a slice.
    """
    executor = make_executor()
    executor.add_node(node)
    while running(node):
        executor.spin_once(timeout_sec=SPIN_SLICE)


def wait_for_acknowledgements(node: Node, timeout: float = ACK_TIMEOUT, deadline: float | None = None) -> None:
    """Until every reliable reader of the node's publishers has acknowledged what they published,
    at most `timeout` [s, wall], or a second SIGINT / SIGTERM.

    A writer's unacknowledged samples die with its process: a recorder a few messages behind
    (loaded, or on another host) would lose the last ones. A sample its reader missed is sent
    again only at the writer's next heartbeat (Fast DDS: every 3 s), hence the timeout. A
    publisher whose readers are leaving (the whole graph stopping) is not waited for.
    """
    signals = getattr(node, "stop_signals", None)
    deadline = time.monotonic() + timeout if deadline is None else deadline  # `deadline`: shared by a process's nodes
    waiting = {publisher: publisher.get_subscription_count() for publisher in node.publishers}
    while waiting and time.monotonic() < deadline and rclpy.ok() and (signals is None or signals.count < 2):
        for publisher, readers in list(waiting.items()):
            try:
                acknowledged = publisher.wait_for_all_acked(Duration(nanoseconds=int(ACK_SLICE * 1e9)))
            except RCLError:  # the context went down meanwhile: nothing to wait for
                return
            if acknowledged or publisher.get_subscription_count() < readers:
                del waiting[publisher]


# glibc mallopt parameters (malloc.h) and the values set for every node
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 16 * 2**20
TRIM_THRESHOLD_BYTES = 256 * 2**20


def keep_freed_memory() -> bool:
    """glibc only: serve image-sized blocks from the heap and keep freed memory for reuse.

    Every 640x480 frame allocates a few 300 kB blocks (the DDS sample, the message, the threshold
    image); above glibc's mmap threshold each one is a fresh mapping, page-faulted on first
    touch and unmapped when freed. With these thresholds (the ROS 2 real-time practice of rttest:
    no mmap for working buffers, no trimming) those faults are gone and the loop's latency drops
    (`pbvs bench loop`, docs/benchmarks.md). Returns whether glibc took both settings (False elsewhere: nothing to do).
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


class UndeclaredParameterError(ParameterNotDeclaredException):
    """A set of parameters the node does not declare, with their names (rclpy's own reason names none)."""

    def __init__(self, node_name: str, names: list[str]) -> None:
        Exception.__init__(self, f"unknown parameter(s) {', '.join(names)}: not declared by node {node_name} "
                                 "(`ros2 param list` lists its parameters)")


def refuse_undeclared_parameters(node: Node) -> None:
    """A set of an undeclared parameter is refused with its name, by the parameter services too.

    rclpy 7.1's check lists the undeclared names from a generator that `any()` has already run
    through, so its reason reads "undeclared parameter(s): []". This pre-set callback runs before
    that check and raises the same exception type (the services turn it into the refusal's reason).
    """

    def check(parameters: list[Parameter]) -> list[Parameter]:
        unknown = [p.name for p in parameters if not node.has_parameter(p.name)]
        if unknown:
            raise UndeclaredParameterError(node.get_fully_qualified_name(), unknown)
        return parameters

    node.add_pre_set_parameters_callback(check)


# what a node's construction raises for a value it refuses: its own checks' ValueError, rclpy's for
# an override of another type or out of the declared range, an invalid name in a remapping
START_REFUSALS = (ValueError, InvalidParameterException, InvalidParameterTypeException, InvalidParameterValueException,
                  NameValidationException)


def rcl_reason(error: RCLError) -> str:
    """rcl's message without the C source locations it appends (", at /project/src/...")."""
    return str(error).split(", at /", 1)[0]


def main_for(node_class: Callable[[], Node], run: Callable[[Node], None] = spin) -> Callable[[Sequence[str] | None], int]:
    """A console-script main(): init, `run(node)` (default: spin), clean shutdown on SIGINT or SIGTERM.

    rclpy installs no signal handlers: the node gets `stop_signals` (the StopSignals that record a
    SIGINT / SIGTERM), its `run` ends when they have (`running`), and rclpy stays up while the node
    waits for its readers' acknowledgements (`wait_for_acknowledgements`) and is destroyed.

    Exit status (pbvs_ros.exit_status): 0 when `run` ends by itself; 130 / 143 when stopped by
    SIGINT / SIGTERM (also when the supervisor that started the node is gone: pbvs_ros.stopping);
    2 when its arguments or parameters are refused at start (rcl cannot parse --ros-args, a
    START_REFUSALS error in its constructor) or PBVS_EXECUTOR is unknown, with the reason and no
    traceback.
    """
    return main_for_nodes([node_class], lambda nodes: run(nodes[0]))


def main_for_nodes(node_classes: Sequence[Callable[[], Node]], run: Callable[[list[Node]], None],
                   name: str | None = None) -> Callable[[Sequence[str] | None], int]:
    """main_for of several nodes in one process `name` (pbvs_ros.nodes.composed): each constructed
    in turn, `run(nodes)`, then their acknowledgements waited for within one ACK_TIMEOUT (a
    launcher kills a process that takes twice that), each destroyed. A refusal at construction is
    told by the class that refused; rcl's arguments, PBVS_EXECUTOR and nodes that would share a
    name (`-r __node:=`) by the process's `name` (of one node: its class)."""
    process = name or node_classes[0].__name__

    def main(args: Sequence[str] | None = None) -> int:
        keep_freed_memory()
        nodes: list[Node] = []
        constructing = None
        with StopSignals() as stopped:
            try:
                rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            except RCLError as error:  # a --ros-args rcl cannot parse, a params file it cannot read
                print(f"{process}: {rcl_reason(error)}", file=sys.stderr)
                return exit_status.USAGE
            try:
                try:
                    executor_choice()
                except ValueError as error:
                    print(f"{process}: {error}", file=sys.stderr)
                    return exit_status.USAGE
                for constructing in node_classes:
                    node = constructing()
                    node.stop_signals = stopped
                    refuse_undeclared_parameters(node)
                    nodes.append(node)
                constructing = None
                named = [node.get_fully_qualified_name() for node in nodes]
                if len(set(named)) < len(named):
                    print(f"{process}: its nodes would share a name ({', '.join(named)}): a -r __node:= remap renames "
                          "every node of a process", file=sys.stderr)
                    return exit_status.USAGE
                watch_parent()
                if stopped.received is None:
                    run(nodes)
                    deadline = time.monotonic() + ACK_TIMEOUT
                    for node in nodes:
                        wait_for_acknowledgements(node, deadline=deadline)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            except RCLError:
                # a signal shut the context down while the node was publishing
                if rclpy.ok():
                    raise
            except START_REFUSALS as error:
                if stopped.received is None:  # a construction cut short by a signal is not refused
                    if constructing is None:
                        raise
                    print(f"{constructing.__name__}: {error}", file=sys.stderr)
                    return exit_status.USAGE
            finally:
                for node in reversed(nodes):
                    node.destroy_node()
                rclpy.try_shutdown()
        return stopped.node_status()

    return main
