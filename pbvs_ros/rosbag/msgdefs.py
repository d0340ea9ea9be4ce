"""Message definitions as rosbag2 stores them in MCAP schemas (`ros2msg`, `ros2idl`), and type hashes.

The text of a type is its installed `.msg` file verbatim, followed, for every dependency found
recursively and once each (in sorted order, depth first), by a separator line of 80 `=`,
`MSG: pkg/Type` and that type's `.msg` text. This is what rosbag2_storage_mcap's
message_definition_cache.cpp writes (docs/bags.md, Schemas); the `.msg` files are found through the ament
index (`share/<pkg>/msg/<Type>.msg` under a prefix of AMENT_PREFIX_PATH). When a type has no
`.msg` file, the same is done with its `.idl` files (`IDL: pkg/msg/Type`), as rosbag2 falls back.

Pure: no rclpy; only the file system and the ament index.

>>> encoding, text = definition("geometry_msgs/msg/PoseStamped")
>>> encoding, [line for line in text.splitlines() if line.startswith("MSG: ")]
('ros2msg', ['MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point', 'MSG: geometry_msgs/Quaternion', 'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time'])
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

SEPARATOR = "=" * 80

# The same expressions as rosbag2_storage_mcap/src/message_definition_cache.cpp.
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)


class DefinitionNotFound(LookupError):
    """No installed definition file for a message type."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """`pkg/msg/Type` or `pkg/Type` -> (pkg, namespace, Type); namespace defaults to `msg`."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")
    return match.group(1), (match.group(2) or "msg/").rstrip("/"), match.group(3)


def prefixes() -> list[Path]:
    """The install prefixes of AMENT_PREFIX_PATH, in order; the running Python's prefix when it is
    unset (the pip venv, where the message packages install their share/ into the venv)."""
    paths = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return paths or [Path(sys.prefix)]


@functools.lru_cache(maxsize=None)
def share_directory(package: str) -> Path:
    """`<prefix>/share/<package>` of the first prefix whose ament index lists the package."""
    for prefix in prefixes():
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return prefix / "share" / package
    raise DefinitionNotFound(
        f"package {package!r} is not in the ament index of AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}"
    )


def _definition_file(type_name: str, extension: str) -> Path:
    package, namespace, name = split_type_name(type_name)
    path = share_directory(package) / namespace / f"{name}{extension}"
    if not path.is_file():
        raise DefinitionNotFound(f"no {extension} file for {type_name} ({path})")
    return path


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a `.msg` text, as the fields spell them (`pkg/Type`), sorted.

    A type without a package (`Pose` in geometry_msgs) is in the message's own package.
    """
    found = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


def idl_dependencies(text: str) -> list[str]:
    """Types included by an `.idl` text (`pkg/msg/Type`), sorted."""
    return sorted({match.group(1) for match in _IDL_INCLUDE.finditer(text)})


def _full_text(root: str, extension: str, kind: str) -> str:
    seen: set[str] = set()

    def expand(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {root} nests deeper than 50 levels")
        text = _definition_file(type_name, extension).read_text()
        package = split_type_name(type_name)[0]
        dependencies = msg_dependencies(text, package) if kind == "MSG" else idl_dependencies(text)
        for dependency in dependencies:
            if dependency not in seen:
                seen.add(dependency)
                text += f"\n{SEPARATOR}\n{kind}: {dependency}\n" + expand(dependency, depth - 1)
        return text

    return expand(root, 50)


@functools.lru_cache(maxsize=None)
def definition(type_name: str) -> tuple[str, str]:
    """(schema encoding, schema text) of a message type, e.g. ("ros2msg", "std_msgs/Header header...").

    Raises DefinitionNotFound when neither `.msg` nor `.idl` files are installed for it.
    """
    try:
        return "ros2msg", _full_text(type_name, ".msg", "MSG")
    except DefinitionNotFound:
        # rosbag2 falls back to IDL, with a separator line before the root definition as well
        return "ros2idl", f"{SEPARATOR}\nIDL: {type_name}\n" + _full_text(type_name, ".idl", "IDL")


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """`RIHS01_<64 hex>` of a type from its installed type description (`share/<pkg>/msg/<Type>.json`),
    or "" when there is none (types built before ROS 2 Iron)."""
    try:
        path = _definition_file(type_name, ".json")
    except (DefinitionNotFound, ValueError):
        return ""
    package, namespace, name = split_type_name(type_name)
    full_name = f"{package}/{namespace}/{name}"
    for entry in json.loads(path.read_text()).get("type_hashes", []):
        if entry.get("type_name") == full_name:
            return str(entry.get("hash_string", ""))
    return ""
