"""The time series of a bag of the graph, as plain numpy arrays (no rclpy but the deserializer).

A bag recorded in a namespace holds `/NS/target/pose`, ...: the graph's topics are found by their
relative names (pbvs_ros.names), in the one namespace that holds them or the one asked for.
Stamps are the messages' header stamps [ns]; `seconds` turns them into seconds exactly as the
launcher's monitor does (sec + 1e-9 nanosec), so that a replay into `Progress` gives its numbers.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from pbvs_ros import names
from pbvs_ros.control import se3
from pbvs_ros.rosbag.errors import BagError
from pbvs_ros.rosbag.reader import Bag

# the topics a report reads, relative, with the type it expects of each
TOPIC_TYPES = {
    names.TARGET_POSE: "geometry_msgs/msg/PoseStamped",
    names.TRUE_POSE: "geometry_msgs/msg/PoseStamped",
    names.CMD_TWIST: "geometry_msgs/msg/TwistStamped",
    names.LED_POINTS: "geometry_msgs/msg/PolygonStamped",
    names.CONTROLLER_STATUS: "diagnostic_msgs/msg/DiagnosticStatus",
}
# counted, not decoded (an image is 300 kB)
COUNTED = (names.IMAGE, names.CAMERA_INFO, names.JOINT_STATES, names.JOINT_COMMANDS, names.TASK_ERROR)
GRAPH_TOPICS = (*TOPIC_TYPES, *COUNTED)
LED_COUNT = 4


def seconds(stamp_ns: np.ndarray) -> np.ndarray:
    """Stamps [ns] (int) in seconds, as sec + 1e-9 * nanosec is computed from a header stamp."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    return (stamp_ns // 1_000_000_000).astype(float) + 1e-9 * (stamp_ns % 1_000_000_000)


def first_by_stamp(stamps: np.ndarray) -> dict[int, int]:
    """{stamp [ns]: index of its first row}: a stamp sent twice counts once, its first message."""
    first: dict[int, int] = {}
    for i, stamp in enumerate(stamps):
        first.setdefault(int(stamp), i)
    return first


@dataclass
class Poses:
    """Poses c_M_o (N, 4, 4) of the target in the camera frame, at `stamp_ns` (N,)."""

    stamp_ns: np.ndarray
    c_M_o: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return seconds(self.stamp_ns)

    def __len__(self) -> int:
        return len(self.stamp_ns)


@dataclass
class Twists:
    """Camera twists c_T (N, 6) (V [m/s], Omega [rad/s]) at `stamp_ns` (N,): /cmd_twist."""

    stamp_ns: np.ndarray
    c_T: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return seconds(self.stamp_ns)


@dataclass
class Points:
    """LED points of /leds/points: per point its message's stamp, its index in the message, (u, v) [px]
    and area [px]; `counts` (K,) is the number of points of each of the K messages."""

    stamp_ns: np.ndarray
    index: np.ndarray
    uv: np.ndarray
    area: np.ndarray
    counts: np.ndarray


@dataclass
class Status:
    """/controller/status per iteration: the pose stamp it answers, iteration, law, e (N, 6), and
    the law's parameters as the controller published them."""

    stamp_ns: np.ndarray
    iteration: np.ndarray
    law: list[str]
    e: np.ndarray
    gain: np.ndarray
    sample_period: np.ndarray
    max_linear_speed: np.ndarray
    max_angular_speed: np.ndarray
    desired_signal: np.ndarray
    fields: list[dict[str, str]]

    @property
    def t(self) -> np.ndarray:
        return seconds(self.stamp_ns)

    def __len__(self) -> int:
        return len(self.stamp_ns)


@dataclass
class Series:
    """Everything a report draws, read from one bag; None where the bag lacks the topic."""

    path: str
    namespace: str
    estimate: Poses | None = None
    truth: Poses | None = None
    commands: Twists | None = None
    points: Points | None = None
    status: Status | None = None
    counts: dict[str, int] = field(default_factory=dict)  # messages per relative topic name
    duration_s: float = 0.0
    dropped: dict[str, int] = field(default_factory=dict)  # messages that could not be used, per topic
    types: dict[str, str] = field(default_factory=dict)  # the recorded type, per relative topic name

    def topic(self, relative: str) -> str:
        """The absolute name of a graph topic in this bag's namespace."""
        return names.resolve(relative, self.namespace)


def graph_namespaces(topic_names: Iterable[str]) -> list[str]:
    """The namespaces under which some graph topic is found, sorted ('/' for none)."""
    found = set()
    for name in topic_names:
        for relative in GRAPH_TOPICS:
            if name == "/" + relative:
                found.add(names.ROOT)
            elif name.endswith("/" + relative):
                found.add(name[: -len(relative) - 1])
    return sorted(found)


def choose_namespace(topic_names: Iterable[str], asked: str | None) -> str:
    """The namespace of the graph's topics: `asked`, else the one that holds them.

    ValueError when none holds them, or several do and none was asked for (listing them)."""
    present = list(topic_names)
    candidates = graph_namespaces(present)
    if asked is not None:
        namespace = names.namespace(asked)
        if namespace not in candidates:
            raise ValueError(f"no topic of the graph in namespace {namespace}"
                             + (f" (found in: {', '.join(candidates)})" if candidates else ""))
        return namespace
    if not candidates:
        wanted = ", ".join("/" + t for t in TOPIC_TYPES)
        raise ValueError(f"no topic of the graph in this bag (a report needs one of {wanted})")
    if len(candidates) > 1:
        raise ValueError(f"the graph's topics are in several namespaces ({', '.join(candidates)}): choose one with --namespace")
    return candidates[0]


def message_class(type_name: str) -> type:
    """The Python class of a ROS type name: geometry_msgs/msg/PoseStamped -> geometry_msgs.msg.PoseStamped."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _pose_matrix(pose: Any) -> np.ndarray:
    p, q = pose.position, pose.orientation
    quaternion = se3.checked_quaternion([q.x, q.y, q.z, q.w])
    M = se3.transform(se3.quaternion_to_matrix(quaternion), [p.x, p.y, p.z])
    if not np.all(np.isfinite(M)):
        raise ValueError("not finite")
    return M


def _poses(messages: list) -> tuple[Poses, int]:
    stamps, matrices, dropped = [], [], 0
    for msg in messages:
        try:
            matrices.append(_pose_matrix(msg.pose))
        except ValueError:
            dropped += 1
            continue
        stamps.append(stamp_ns(msg.header.stamp))
    return Poses(np.array(stamps, dtype=np.int64), np.array(matrices).reshape(-1, 4, 4)), dropped


def _twists(messages: list) -> Twists:
    c_T = [[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.twist.angular.x, m.twist.angular.y, m.twist.angular.z]
           for m in messages]
    return Twists(np.array([stamp_ns(m.header.stamp) for m in messages], dtype=np.int64), np.array(c_T, float).reshape(-1, 6))


def _points(messages: list) -> Points:
    stamps, index, uv, area = [], [], [], []
    for msg in messages:
        for i, point in enumerate(msg.polygon.points):
            stamps.append(stamp_ns(msg.header.stamp))
            index.append(i)
            uv.append((point.x, point.y))
            area.append(point.z)
    return Points(np.array(stamps, dtype=np.int64), np.array(index, dtype=np.int64), np.array(uv, float).reshape(-1, 2),
                  np.array(area, float), np.array([len(m.polygon.points) for m in messages], dtype=np.int64))


def _int64(value: int) -> int:
    """`value`, or ValueError when an int64 column cannot hold it (a status's garbage)."""
    if not -2**63 <= value < 2**63:
        raise ValueError(f"{value} is out of the int64 range")
    return value


def _status_stamp(text: str) -> int:
    sec, _, nanosec = text.partition(".")
    return _int64(int(sec) * 1_000_000_000 + int(nanosec.ljust(9, "0")[:9]))


def _floats(text: str, n: int) -> list[float]:
    values = [float(v) for v in text.split()]
    if len(values) != n:
        raise ValueError(f"{n} numbers expected, got {text!r}")
    return values


def _positive(text: str) -> float:
    """A gain, period or limit: finite and > 0, as the controller's parameters are, or ValueError."""
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{text!r} is not a positive number")
    return value


def _status(messages: list) -> tuple[Status, int]:
    rows, dropped = [], 0
    for msg in messages:
        fields = {kv.key: kv.value for kv in msg.values}
        try:
            desired = _floats(fields["desired_signal"], 6)
            if not all(map(math.isfinite, desired)):
                raise ValueError("a goal that is not finite")
            rows.append((  # e may be NaN: a controller's own NaN is drawn as such
                _status_stamp(fields["stamp"]), _int64(int(fields["iteration"])), fields["law"],
                [float(fields[f"e{i}"]) for i in range(6)], _positive(fields["gain"]), _positive(fields["sample_period"]),
                _positive(fields["max_linear_speed"]), _positive(fields["max_angular_speed"]), desired, fields,
            ))
        except (KeyError, ValueError):  # a status of another version of the controller, or garbage
            dropped += 1
    columns = list(zip(*rows)) if rows else [[]] * 10
    return Status(
        np.array(columns[0], dtype=np.int64), np.array(columns[1], dtype=np.int64), list(columns[2]),
        np.array(columns[3], float).reshape(-1, 6), np.array(columns[4], float), np.array(columns[5], float),
        np.array(columns[6], float), np.array(columns[7], float), np.array(columns[8], float).reshape(-1, 6),
        list(columns[9]),
    ), dropped


def read_series(bag: Bag, namespace: str | None = None) -> Series:
    """The series of the graph's topics in `bag`. ValueError for the namespace (choose_namespace);
    BagError for a message that cannot be decoded (naming its topic)."""
    from rclpy.serialization import deserialize_message  # the one use of rclpy: CDR into message classes

    present = {t.name: t for t in bag.topics}
    ns = choose_namespace(present, namespace)
    series = Series(str(bag.path), ns)
    wanted: dict[str, tuple[str, type]] = {}
    for relative, type_name in TOPIC_TYPES.items():
        info = present.get(names.resolve(relative, ns))
        if info is not None and info.type == type_name:
            wanted[info.name] = (relative, message_class(type_name))
    for relative in GRAPH_TOPICS:
        info = present.get(names.resolve(relative, ns))
        if info is not None:
            series.counts[relative] = info.message_count
            series.types[relative] = info.type
    decoded: dict[str, list] = {relative: [] for relative, _ in wanted.values()}
    for message in bag.messages(list(wanted)):
        relative, cls = wanted[message.topic]
        try:
            decoded[relative].append(deserialize_message(message.data, cls))
        except Exception as error:  # rclpy raises its own C-level errors for bad CDR
            raise BagError(f"{bag.path}: a message on {message.topic} cannot be decoded as {cls.__name__} ({error})") from error
    readers: dict[str, Callable[[list], None]] = {
        names.TARGET_POSE: lambda m: _set_poses(series, "estimate", names.TARGET_POSE, m),
        names.TRUE_POSE: lambda m: _set_poses(series, "truth", names.TRUE_POSE, m),
        names.CMD_TWIST: lambda m: setattr(series, "commands", _twists(m)),
        names.LED_POINTS: lambda m: setattr(series, "points", _points(m)),
        names.CONTROLLER_STATUS: lambda m: _set_status(series, m),
    }
    for relative, messages in decoded.items():
        if messages:
            readers[relative](messages)
    series.duration_s = max(bag.duration, 0) * 1e-9
    return series


def _set_poses(series: Series, attribute: str, relative: str, messages: list) -> None:
    poses, dropped = _poses(messages)
    if dropped:
        series.dropped[relative] = dropped
    if len(poses):
        setattr(series, attribute, poses)


def _set_status(series: Series, messages: list) -> None:
    status, dropped = _status(messages)
    if dropped:
        series.dropped[names.CONTROLLER_STATUS] = dropped
    if len(status):
        series.status = status
