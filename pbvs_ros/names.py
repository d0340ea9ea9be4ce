"""Every topic and service name of the graph, defined once, relative (no rclpy).

A relative name resolves under its node's namespace, as rcl resolves it: outside a namespace
`cmd_twist` is `/cmd_twist`, the names of docs/design.md; in `/robot1` it is `/robot1/cmd_twist`,
so a whole graph moves with `-r __ns:=/robot1`. `~/x` is private: `/NS/NODE/x`.

`/clock` stays absolute, as ROS defines it (every use_sim_time node subscribes to it). A graph
in a namespace remaps it to `NS/clock` for all of its nodes (`clock_topic`), so that two
simulated robots, each with its own sim time, share one domain.
"""
from __future__ import annotations

import re

CLOCK = "/clock"

# the sim's
IMAGE = "camera/image_raw"
CAMERA_INFO = "camera/camera_info"
JOINT_STATES = "joint_states"
TRUE_POSE = "sim/target_pose_true"
# the pipeline's
LED_POINTS = "leds/points"
TARGET_POSE = "target/pose"
CMD_TWIST = "cmd_twist"
JOINT_COMMANDS = "joint_velocity_controller/commands"
CONTROLLER_STATUS = "controller/status"
TASK_ERROR = "controller/task_error"

# services, private to their node (`~/...`), and as a client in the node's namespace names them
LEARN_REFERENCE = "~/learn_reference"  # controller
RECORDER_COUNTS = "~/counts"
RECORDER_SPLIT = "~/split"
RECORDER_STATUS = "~/status"
PLAYER_PAUSE = "~/pause"
PLAYER_RESUME = "~/resume"
PLAYER_TOGGLE_PAUSED = "~/toggle_paused"
PLAYER_IS_PAUSED = "~/is_paused"

ROOT = "/"
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
MAX_NAMESPACE_LENGTH = 245  # rmw's RMW_NAMESPACE_MAX_NAME_LENGTH
MAX_TOPIC_LENGTH = 247  # rmw's RMW_TOPIC_MAX_NAME_LENGTH


def namespace(text: str) -> str:
    """A namespace as rcl takes it (`robot1` or `/robot1` -> `/robot1`; `` or `/` -> `/`).

    ValueError saying what is wrong: tokens of letters, digits and underscores, none starting
    with a digit, separated by single slashes, no trailing slash (rmw_validate_namespace's rules).
    """
    full = text if text.startswith("/") else "/" + text
    return ROOT if full == ROOT else checked_full_name(full, f"namespace {text!r}", MAX_NAMESPACE_LENGTH)


def checked_full_name(full: str, what: str, max_length: int = MAX_TOPIC_LENGTH) -> str:
    """`full`, an absolute topic, node or namespace name, if rmw would take it; ValueError
    starting with `what` otherwise (rmw_validate_full_topic_name's rules, as `namespace`'s)."""
    if not full.startswith("/"):
        raise ValueError(f"{what} must be absolute")
    if full.endswith("/"):
        raise ValueError(f"{what} must not end with '/'")
    if len(full) > max_length:
        raise ValueError(f"{what} is longer than {max_length} characters")
    for token in full[1:].split("/"):
        if not token:
            raise ValueError(f"{what} has an empty part ('//')")
        if token[0].isdigit():
            raise ValueError(f"{what}: part {token!r} must not start with a digit")
        if not _TOKEN.match(token):
            raise ValueError(f"{what}: part {token!r} may hold only letters, digits and '_'")
    return full


def resolve(name: str, namespace_: str = ROOT, node: str | None = None) -> str:
    """The absolute name `name` has for a node `node` in `namespace_`: `/x` stays, `x` is
    `NS/x`, `~/x` is `NS/NODE/x` (which needs `node`)."""
    ns = namespace(namespace_).rstrip("/")
    if name.startswith("/"):
        return name
    if name == "~" or name.startswith("~/"):
        if not node:
            raise ValueError(f"the private name {name!r} needs a node name")
        return f"{ns}/{node}{name[1:]}"
    if not name:
        raise ValueError("an empty name")
    return f"{ns}/{name}"


def within(outer: str, inner: str) -> str:
    """The namespace `inner` in `outer` (as launch_ros nests a node's namespace in a pushed one):
    an absolute `inner` stands alone, a relative one is appended; both validated."""
    if inner.startswith("/"):
        return namespace(inner)
    base = namespace(outer)
    return namespace(f"{base.rstrip('/')}/{inner}") if inner else base


def clock_topic(namespace_: str = ROOT) -> str:
    """The sim time topic of a graph in `namespace_`: `/clock` at the root, else `NS/clock`."""
    ns = namespace(namespace_)
    return CLOCK if ns == ROOT else f"{ns}/clock"


def node_ros_args(namespace_: str = ROOT) -> list[str]:
    """--ros-args of every node of a graph in `namespace_`: the namespace and the clock remap
    (none at the root, where everything resolves as without a namespace)."""
    ns = namespace(namespace_)
    return [] if ns == ROOT else ["-r", f"__ns:={ns}", "-r", f"{CLOCK}:={clock_topic(ns)}"]
