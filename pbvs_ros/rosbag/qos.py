"""QoS profiles as rosbag2 Jazzy stores them: version-9 dicts, normalized from any metadata version.

A profile is a plain dict with rosbag2's version-9 keys and string values, e.g.
`{"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
"deadline": {"sec": 9223372036, "nsec": 854775807}, ...}`; an MCAP channel holds a YAML sequence
of them in its `offered_qos_profiles` metadata.
"""
from __future__ import annotations

from typing import Any, Sequence

import yaml

# libyaml's emitter when PyYAML has it: metadata grows with the number of split files
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE

# rmw enum values (as rclpy and version <= 8 metadata give them) -> rosbag2 version-9 strings
QOS_POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"),
}
QOS_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def duration(ns: int) -> dict[str, int]:
    """rmw_time_t of a duration in ns: {"sec", "nsec"} (infinite = 9223372036 s 854775807 ns)."""
    ns = min(int(ns), INFINITE_NS)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def duration_ns(value: dict[str, int]) -> int:
    """Nanoseconds of an rmw_time_t dict."""
    return min(int(value["sec"]) * 1_000_000_000 + int(value["nsec"]), INFINITE_NS)


def qos_profile(
    history: str | int = "keep_last",
    depth: int = 10,
    reliability: str | int = "reliable",
    durability: str | int = "volatile",
    deadline_ns: int = INFINITE_NS,
    lifespan_ns: int = INFINITE_NS,
    liveliness: str | int = "automatic",
    liveliness_lease_duration_ns: int = INFINITE_NS,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One QoS profile as rosbag2 version 9 writes it (policies as strings, durations as sec/nsec)."""
    return {
        "history": _policy_name("history", history),
        "depth": int(depth),
        "reliability": _policy_name("reliability", reliability),
        "durability": _policy_name("durability", durability),
        "deadline": duration(deadline_ns),
        "lifespan": duration(lifespan_ns),
        "liveliness": _policy_name("liveliness", liveliness),
        "liveliness_lease_duration": duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def _policy_name(policy: str, value: str | int) -> str:
    names = QOS_POLICY_NAMES[policy]
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError(f"QoS {policy}: {value!r} is neither a name nor an rmw enum value")
    if isinstance(value, int):
        return names[value] if 0 <= value < len(names) else "unknown"
    name = value.lower()
    return name if name in names else "unknown"


def normalize_qos(profile: dict[str, Any]) -> dict[str, Any]:
    """A profile read from any metadata version (enum ints or names) in version-9 form."""
    return qos_profile(
        history=profile.get("history", "unknown"),
        depth=profile.get("depth", 0),
        reliability=profile.get("reliability", "unknown"),
        durability=profile.get("durability", "unknown"),
        deadline_ns=duration_ns(profile.get("deadline", duration(INFINITE_NS))),
        lifespan_ns=duration_ns(profile.get("lifespan", duration(INFINITE_NS))),
        liveliness=profile.get("liveliness", "unknown"),
        liveliness_lease_duration_ns=duration_ns(profile.get("liveliness_lease_duration", duration(INFINITE_NS))),
        avoid_ros_namespace_conventions=profile.get("avoid_ros_namespace_conventions", False),
    )


def dump_qos_profiles(profiles: Sequence[dict[str, Any]]) -> str:
    """The channel metadata string `offered_qos_profiles`: a YAML sequence ("" when empty)."""
    if not profiles:
        return ""
    return yaml.dump([normalize_qos(p) for p in profiles], Dumper=_Dumper, sort_keys=False, default_flow_style=False).rstrip("\n")


def load_qos_profiles(value: str | Sequence[dict[str, Any]] | None) -> list[dict[str, Any]]:
    """Profiles from a YAML string (channel metadata, metadata.yaml <= v8) or a list (v9)."""
    if not value:
        return []
    items = yaml.load(value, Loader=_Loader) if isinstance(value, str) else value
    if not isinstance(items, list):
        raise ValueError(f"offered_qos_profiles is not a sequence: {value!r}")
    return [normalize_qos(item) for item in items]
