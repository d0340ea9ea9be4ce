"""Bag metadata: topics and files, rosbag2's BagMetadata (version 9) and `metadata.yaml`.

Times are integer nanoseconds.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import yaml

from pbvs_ros.rosbag.errors import BagError
from pbvs_ros.rosbag.qos import normalize_qos

# libyaml's emitter when PyYAML has it: metadata grows with the number of split files
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"


@dataclass
class TopicInfo:
    """A recorded topic: rosbag2's TopicMetadata plus its message count."""

    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0

    def to_metadata(self) -> dict[str, Any]:
        """The `topics_with_message_count` entry of metadata.yaml version 9."""
        return {
            "topic_metadata": {
                "name": self.name,
                "type": self.type,
                "serialization_format": self.serialization_format,
                "offered_qos_profiles": [normalize_qos(p) for p in self.offered_qos_profiles],
                "type_description_hash": self.type_description_hash,
            },
            "message_count": self.message_count,
        }


@dataclass
class FileInfo:
    """One file of a bag: its name relative to the bag directory, times [ns] and count."""

    path: str
    starting_time: int = 0
    duration: int = 0
    message_count: int = 0

    def to_metadata(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "starting_time": {"nanoseconds_since_epoch": self.starting_time},
            "duration": {"nanoseconds": self.duration},
            "message_count": self.message_count,
        }



def span(files: Iterable[FileInfo]) -> tuple[int, int]:
    """(first, last) log_time [ns] over the files holding messages; (0, 0) when none does."""
    counted = [f for f in files if f.message_count > 0]
    start = min((f.starting_time for f in counted), default=0)
    end = max((f.starting_time + f.duration for f in counted), default=0)
    return start, end


def bag_metadata(topics: Iterable[TopicInfo], files: Sequence[FileInfo], custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """rosbag2 BagMetadata (version 9) of a bag made of `files`, each field as rosbag2 writes it."""
    files = list(files)
    start, end = span(files)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [t.to_metadata() for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [f.to_metadata() for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }


def dump_metadata(metadata: dict[str, Any]) -> str:
    """YAML text of BagMetadata (the `serialized_metadata` of the MCAP `rosbag2` record)."""
    return yaml.dump(metadata, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def write_metadata_file(bag_dir: str | os.PathLike, metadata: dict[str, Any]) -> Path:
    """Write `<bag_dir>/metadata.yaml` atomically (top key rosbag2_bagfile_information)."""
    path = Path(bag_dir) / METADATA_FILE
    temporary = path.with_suffix(".yaml.tmp")
    try:
        temporary.write_text(dump_metadata({"rosbag2_bagfile_information": metadata}))
        temporary.replace(path)
    except OSError:
        temporary.unlink(missing_ok=True)
        raise
    return path


def read_metadata_file(bag_dir: str | os.PathLike) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping of `<bag_dir>/metadata.yaml`."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        document = yaml.load(path.read_text(), Loader=_Loader)
        return dict(document["rosbag2_bagfile_information"])
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError) as error:
        reason = " ".join(str(error).split())  # YAML's errors span lines; a command's error is one
        raise BagError(f"{path}: not a rosbag2 metadata file ({type(error).__name__}: {reason})") from error


# --- writing ------------------------------------------------------------------------------------


def valid_custom_data(metadata: dict[str, Any] | None) -> dict[str, str] | None:
    """custom_data of a metadata.yaml when it is a mapping of strings (else none: it is not ours to fix)."""
    custom = (metadata or {}).get("custom_data")
    if isinstance(custom, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in custom.items()):
        return custom
    return None


