"""Rosbag2-compatible MCAP bags (ROS 2 Jazzy): write, read, metadata.yaml, reindex and recover.

A bag is a directory `<bag>/` holding `<bag>_0.mcap`, `<bag>_1.mcap`, ... (one per split) and
`metadata.yaml`, written item by item as `/work/shared/BAGS.md` lists what rosbag2 Jazzy writes:
MCAP profile `ros2`; one `ros2msg` schema per type (msgdefs.py); one `cdr` channel per topic with
the metadata `offered_qos_profiles` (YAML, version 9 encoding) and `topic_type_hash`; chunks with
message indexes, summary and statistics; a `rosbag2` metadata record with the bag's metadata; and
metadata.yaml version 9. A bare `.mcap` file is read as a bag of one file.

Times are integer nanoseconds: `log_time` is the receive time, `publish_time` the source time.
QoS profiles are plain dicts with rosbag2's version-9 keys and string values, e.g.
`{"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
"deadline": {"sec": 9223372036, "nsec": 854775807}, ...}`.

Pure: mcap and yaml only, no rclpy.
"""
from __future__ import annotations

import heapq
import io
import os
import re
import shutil
import struct
import threading
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from pbvs_ros import msgdefs

# libyaml's emitter when PyYAML has it: metadata grows with the number of split files
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
PROFILE = "ros2"
LIBRARY = "pbvs_ros bag 0.1.0 (python mcap writer)"
MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("none", "zstd")
MIN_SPLIT_SIZE = 1024  # bytes; rosbag2_storage_mcap's get_minimum_split_file_size()
INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE
DEFAULT_CHUNK_SIZE = 1024 * 1024  # the mcap library's default

# rmw enum values (as rclpy and version <= 8 metadata give them) -> rosbag2 version-9 strings
QOS_POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"),
}
QOS_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


class BagError(Exception):
    """A bag that cannot be read or written; the message names the file."""


class TruncatedBagError(BagError):
    """An MCAP file without its summary and footer: a recording that was killed or cut."""


class BagExistsError(BagError):
    """The output bag exists and overwriting was not asked for."""


# --- QoS profiles -------------------------------------------------------------------------------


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


# --- metadata -----------------------------------------------------------------------------------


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


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: the serialized bytes as received, and its times [ns]."""

    topic: str
    data: bytes
    log_time: int
    publish_time: int
    sequence: int = 0


def _span(files: Iterable[FileInfo]) -> tuple[int, int]:
    """(first, last) log_time [ns] over the files holding messages; (0, 0) when none does."""
    counted = [f for f in files if f.message_count > 0]
    start = min((f.starting_time for f in counted), default=0)
    end = max((f.starting_time + f.duration for f in counted), default=0)
    return start, end


def bag_metadata(topics: Iterable[TopicInfo], files: Sequence[FileInfo], custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """rosbag2 BagMetadata (version 9) of a bag made of `files`, each field as rosbag2 writes it."""
    files = list(files)
    start, end = _span(files)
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
    temporary.write_text(dump_metadata({"rosbag2_bagfile_information": metadata}))
    temporary.replace(path)
    return path


def read_metadata_file(bag_dir: str | os.PathLike) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping of `<bag_dir>/metadata.yaml`."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        document = yaml.load(path.read_text(), Loader=_Loader)
        return dict(document["rosbag2_bagfile_information"])
    except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
        raise BagError(f"{path}: not a rosbag2 metadata file ({error})") from error


# --- writing ------------------------------------------------------------------------------------


class _McapFile:
    """One MCAP file of a bag being written: schemas, channels, messages, statistics."""

    def __init__(self, path: Path, compression: str, chunk_size: int, library: str) -> None:
        self.path = path
        self._stream = open(path, "xb")
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE,
        )
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.info = FileInfo(path.name)
        self._end = 0

    def add_topic(self, topic: TopicInfo, schema: tuple[str, str]) -> None:
        encoding, text = schema
        if topic.type not in self._schemas:
            self._schemas[topic.type] = self._writer.register_schema(topic.type, encoding, text.encode())
        self._channels[topic.name] = self._writer.register_channel(
            topic.name,
            topic.serialization_format,
            self._schemas[topic.type],
            {
                "offered_qos_profiles": dump_qos_profiles(topic.offered_qos_profiles),
                "topic_type_hash": topic.type_description_hash,
            },
        )

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int, sequence: int) -> None:
        self._writer.add_message(self._channels[topic], log_time, data, publish_time, sequence & 0xFFFFFFFF)
        # a finished chunk sits in the file object's buffer: hand it to the OS, so that a SIGKILL
        # loses at most the chunk being built (flush is free when nothing was written)
        self._stream.flush()
        if self.info.message_count == 0:
            self.info.starting_time = self._end = log_time
        self.info.starting_time = min(self.info.starting_time, log_time)
        self._end = max(self._end, log_time)
        self.info.duration = self._end - self.info.starting_time
        self.info.message_count += 1

    def size(self) -> int:
        """Bytes in the file so far (finished chunks only, like rosbag2's bagfile size)."""
        return self._stream.tell()

    def close(self, metadata: dict[str, Any]) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(metadata)})
        self._writer.finish()
        self._stream.close()


def default_schema(type_name: str) -> tuple[str, str]:
    """(encoding, text) from the installed definitions; ("", "") when none is installed."""
    try:
        return msgdefs.definition(type_name)
    except (msgdefs.DefinitionNotFound, ValueError):
        return "", ""


class BagWriter:
    """Writes a bag directory `<path>/<name>_<i>.mcap` + metadata.yaml; thread-safe.

    compression: "none" or "zstd" (MCAP chunk compression, rosbag2's `zstd_fast` storage preset).
    max_bag_size [bytes] / max_bag_duration [ns]: start `<name>_<i+1>.mcap` when exceeded (0: never).
    overwrite: remove an existing bag at `path` first; otherwise an existing path is refused.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        compression: str = "none",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_bag_size: int = 0,
        max_bag_duration: int = 0,
        overwrite: bool = False,
        custom_data: dict[str, str] | None = None,
        library: str = LIBRARY,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
        if max_bag_size and max_bag_size < MIN_SPLIT_SIZE:
            raise ValueError(f"max_bag_size {max_bag_size} B is below the MCAP minimum of {MIN_SPLIT_SIZE} B")
        if chunk_size <= 0 or max_bag_size < 0 or max_bag_duration < 0:
            raise ValueError("chunk_size must be > 0; max_bag_size and max_bag_duration >= 0")
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagExistsError(f"{self.path}: exists; choose another output or allow overwriting")
            if self.path.is_dir() and not self.path.is_symlink():
                shutil.rmtree(self.path)
            else:
                self.path.unlink()
        self.path.mkdir(parents=True)
        self.name = self.path.name
        self.compression = compression
        self.chunk_size = chunk_size
        self.max_bag_size = max_bag_size
        self.max_bag_duration = max_bag_duration
        self.custom_data = dict(custom_data or {})
        self.library = library
        self.topics: dict[str, TopicInfo] = {}
        self._schemas: dict[str, tuple[str, str]] = {}
        self.files: list[FileInfo] = []
        self._lock = threading.Lock()
        self._file: _McapFile | None = None
        self._closed_size = 0  # bytes of the files already closed
        self.closed = False
        self._open_next_file()

    def _open_next_file(self) -> None:
        path = self.path / f"{self.name}_{len(self.files)}.mcap"
        self._file = _McapFile(path, self.compression, self.chunk_size, self.library)
        self.files.append(self._file.info)
        for topic in self.topics.values():
            self._file.add_topic(topic, self._schemas[topic.type])

    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: Sequence[dict[str, Any]] = (),
        type_description_hash: str = "",
        serialization_format: str = "cdr",
        schema: tuple[str, str] | None = None,
    ) -> TopicInfo:
        """Register a topic (once); schema (encoding, text) defaults to the installed definition."""
        with self._lock:
            self._check_open()
            if name in self.topics:
                if self.topics[name].type != type_name:
                    raise BagError(f"{self._file.path}: topic {name} already recorded as {self.topics[name].type}, not {type_name}")
                return self.topics[name]
            if type_name not in self._schemas:
                self._schemas[type_name] = schema if schema is not None else default_schema(type_name)
            topic = TopicInfo(
                name, type_name, serialization_format, [normalize_qos(p) for p in offered_qos_profiles], type_description_hash
            )
            self.topics[name] = topic
            self._file.add_topic(topic, self._schemas[type_name])
            return topic

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message of a registered topic (times in ns)."""
        with self._lock:
            self._check_open()
            if topic not in self.topics:
                raise BagError(f"{self._file.path}: topic {topic} was not added")
            info = self._file.info
            if self.max_bag_duration and info.message_count and log_time - info.starting_time > self.max_bag_duration:
                self._split()
            self._file.write(topic, bytes(data), int(log_time), int(log_time if publish_time is None else publish_time), sequence)
            self.topics[topic].message_count += 1
            if self.max_bag_size and self._file.size() >= self.max_bag_size:
                self._split()

    def _split(self) -> None:
        self._close_file()
        self._open_next_file()

    def split(self) -> None:
        """Close the current file and continue in the next one."""
        with self._lock:
            self._check_open()
            self._split()

    def _close_file(self) -> dict[str, Any]:
        """Finish the current file; returns the metadata written to its rosbag2 record."""
        assert self._file is not None
        metadata = bag_metadata(self.topics.values(), self.files, self.custom_data)
        self._file.close(metadata)
        self._closed_size += self._file.path.stat().st_size
        self._file = None
        return metadata

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"{self.path}: bag already closed")

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        with self._lock:
            return {name: t.message_count for name, t in self.topics.items()}

    def size(self) -> int:
        """Bytes written to disk so far (all files)."""
        with self._lock:
            return self._closed_size + (self._file.size() if self._file else 0)

    def close(self) -> dict[str, Any]:
        """Finish the last file (summary, statistics, rosbag2 record) and write metadata.yaml."""
        with self._lock:
            if self.closed:
                return bag_metadata(self.topics.values(), self.files, self.custom_data)
            metadata = self._close_file()
            self.closed = True
            write_metadata_file(self.path, metadata)
            return metadata

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --- reading ------------------------------------------------------------------------------------


def _split_index(path: Path) -> tuple[int, str]:
    match = re.search(r"_(\d+)\.mcap$", path.name)
    return (int(match.group(1)) if match else -1, path.name)


def mcap_files(bag_dir: Path) -> list[Path]:
    """The `.mcap` files of a bag directory in split order (`<bag>_0.mcap`, `<bag>_1.mcap`, ...)."""
    return sorted(bag_dir.glob("*.mcap"), key=_split_index)


def check_complete(path: Path) -> None:
    """Raise TruncatedBagError unless the file starts and ends with the MCAP magic."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as stream:
            head = stream.read(len(MAGIC))
            stream.seek(max(0, size - len(MAGIC)))
            tail = stream.read(len(MAGIC))
    except OSError as error:
        raise BagError(f"{path}: cannot read ({error.strerror})") from error
    if head != MAGIC:
        raise BagError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise TruncatedBagError(
            f"{path}: truncated MCAP file (no footer: the recording was killed or the file was cut); "
            f"`pbvs bag reindex {path.parent}` recovers every complete chunk"
        )


class _McapFileReader:
    """One complete MCAP file of a bag, its summary read."""

    def __init__(self, path: Path) -> None:
        check_complete(path)
        self.path = path
        self._stream = open(path, "rb")
        try:
            self._reader = SeekingReader(self._stream)
            self.header = self._reader.get_header()
            self.summary = self._reader.get_summary()
        except (McapError, struct.error, ValueError, KeyError, UnicodeDecodeError) as error:
            self._stream.close()
            raise BagError(f"{path}: unreadable MCAP summary ({type(error).__name__}: {error})") from error
        if self.summary is None or self.summary.statistics is None:
            self._stream.close()
            raise BagError(f"{path}: MCAP file without summary statistics; run `pbvs bag reindex` on its bag")

    def topics(self) -> list[TopicInfo]:
        stats = self.summary.statistics
        topics = []
        for channel_id, channel in sorted(self.summary.channels.items()):
            schema = self.summary.schemas.get(channel.schema_id)
            try:
                qos = load_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except (ValueError, yaml.YAMLError, KeyError, TypeError) as error:
                raise BagError(f"{self.path}: topic {channel.topic}: bad offered_qos_profiles ({error})") from error
            topics.append(
                TopicInfo(
                    channel.topic,
                    schema.name if schema else "",
                    channel.message_encoding,
                    qos,
                    channel.metadata.get("topic_type_hash", ""),
                    stats.channel_message_counts.get(channel_id, 0),
                )
            )
        return topics

    def file_info(self) -> FileInfo:
        stats = self.summary.statistics
        if stats.message_count == 0:
            return FileInfo(self.path.name)
        return FileInfo(self.path.name, stats.message_start_time, stats.message_end_time - stats.message_start_time, stats.message_count)

    def messages(self, topics: Sequence[str] | None, start_time: int | None) -> Iterator[BagMessage]:
        try:
            for _, channel, message in self._reader.iter_messages(topics=topics, starting_at=start_time, log_time_order=True):
                yield BagMessage(channel.topic, message.data, message.log_time, message.publish_time, message.sequence)
        except (McapError, struct.error, ValueError, KeyError, zlib.error) as error:
            raise BagError(f"{self.path}: corrupt chunk ({type(error).__name__}: {error})") from error

    def close(self) -> None:
        self._stream.close()


class Bag:
    """A bag opened for reading: a bag directory, or a bare `.mcap` file.

    Every file is checked first: a truncated one (killed recording, cut file) raises
    TruncatedBagError naming it. The files are those metadata.yaml lists (if use_metadata_file and
    it exists), else every `*.mcap` of the directory in split order.
    """

    def __init__(self, path: str | os.PathLike, use_metadata_file: bool = True) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            self.directory = self.path
            self.metadata_file: dict[str, Any] | None = None
            if use_metadata_file and (self.path / METADATA_FILE).is_file():
                self.metadata_file = read_metadata_file(self.path)
                names = self.metadata_file.get("relative_file_paths") or []
                paths = [self.path / Path(name).name for name in names]
                missing = [p for p in paths if not p.is_file()]
                if missing:
                    raise BagError(f"{missing[0]}: listed in {self.path / METADATA_FILE} but missing; run `pbvs bag reindex {self.path}`")
            else:
                paths = mcap_files(self.path)
            if not paths:
                raise BagError(f"{self.path}: no .mcap file in this bag directory")
        elif self.path.is_file():
            self.directory = self.path.parent
            self.metadata_file = None
            paths = [self.path]
        else:
            raise BagError(f"{self.path}: no such bag (neither a bag directory nor an .mcap file)")
        self._files: list[_McapFileReader] = []
        try:
            for p in paths:
                self._files.append(_McapFileReader(p))
        except BagError:
            self.close()
            raise
        self.topics = self._merge_topics()
        self._file_infos = [f.file_info() for f in self._files]
        self.start_time, self.end_time = _span(self._file_infos)
        self.message_count = sum(f.message_count for f in self._file_infos)

    def _merge_topics(self) -> list[TopicInfo]:
        merged: dict[str, TopicInfo] = {}
        for reader in self._files:
            for topic in reader.topics():
                if topic.name in merged:
                    merged[topic.name].message_count += topic.message_count
                else:
                    merged[topic.name] = topic
        return list(merged.values())

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def file_infos(self) -> list[FileInfo]:
        """Each file's name, times and count (from its summary statistics, read once at opening)."""
        return list(self._file_infos)

    @property
    def duration(self) -> int:
        return self.end_time - self.start_time

    @property
    def size(self) -> int:
        return sum(p.stat().st_size for p in self.files)

    @property
    def ros_distro(self) -> str:
        if self.metadata_file:
            return str(self.metadata_file.get("ros_distro", ""))
        return ROS_DISTRO

    def metadata(self) -> dict[str, Any]:
        """BagMetadata (version 9) computed from the MCAP files themselves."""
        custom = (self.metadata_file or {}).get("custom_data")
        return bag_metadata(self.topics, self.file_infos(), custom)

    def messages(self, topics: Sequence[str] | None = None, start_time: int | None = None) -> Iterator[BagMessage]:
        """Messages in log_time order (ties in file order), optionally of some topics, from start_time [ns]."""
        wanted = list(topics) if topics is not None else None
        streams = [reader.messages(wanted, start_time) for reader in self._files]
        if len(streams) == 1:
            return streams[0]
        return (m for _, m in heapq.merge(*(self._keyed(i, s) for i, s in enumerate(streams)), key=lambda item: item[0]))

    @staticmethod
    def _keyed(index: int, stream: Iterator[BagMessage]) -> Iterator[tuple[tuple[int, int, int], BagMessage]]:
        for n, message in enumerate(stream):
            yield (message.log_time, index, n), message

    def close(self) -> None:
        for reader in self._files:
            reader.close()
        self._files = []

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --- reindex and recovery -----------------------------------------------------------------------


@dataclass
class Recovery:
    """What recover_file kept of a truncated MCAP file."""

    path: Path
    chunks_kept: int
    messages_kept: int
    bytes_dropped: int
    backup: Path | None


def _scan_records(stream: io.BufferedReader) -> Iterator[tuple[int, bytes]]:
    """(opcode, content) of every complete record after the magic; stops at the first cut one."""
    while True:
        head = stream.read(9)
        if len(head) < 9:
            return
        opcode, length = struct.unpack("<BQ", head)
        content = stream.read(length)
        if len(content) < length:
            return
        yield opcode, content


def recover_file(path: str | os.PathLike, keep_backup: bool = True) -> Recovery:
    """Rewrite a truncated MCAP file from its complete records: every chunk whose bytes are all
    there (and whose CRC checks) is kept, the cut one is dropped; the rewritten file is complete.

    The original is kept as `<file>.truncated` when keep_backup (it is not matched by `*.mcap`).
    """
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    chunks = 0
    library = LIBRARY
    compression = "none"
    with open(path, "rb") as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise BagError(f"{path}: not an MCAP file (no MCAP magic at its start)")
        size = path.stat().st_size
        consumed = len(MAGIC)
        for opcode, content in _scan_records(stream):
            record_stream = ReadDataStream(io.BytesIO(content))
            if opcode == Opcode.HEADER:
                library = Header.read(record_stream).library or library
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(record_stream)
                schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(record_stream)
                channels[channel.id] = channel
            elif opcode == Opcode.MESSAGE:
                messages.append(Message.read(record_stream, len(content)))
            elif opcode == Opcode.CHUNK:
                chunk = Chunk.read(record_stream)
                try:
                    records = breakup_chunk(chunk, validate_crc=True)
                except Exception:  # a damaged chunk ends what can be trusted
                    break
                compression = "zstd" if chunk.compression == "zstd" else compression
                chunks += 1
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        messages.append(record)
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                consumed += 9 + len(content)
                break
            consumed += 9 + len(content)
    recovered = path.with_name(path.name + ".recovered")
    recovered.unlink(missing_ok=True)
    file = _McapFile(recovered, compression, DEFAULT_CHUNK_SIZE, library)
    topics: dict[int, TopicInfo] = {}
    for channel_id, channel in sorted(channels.items()):
        schema = schemas.get(channel.schema_id)
        topic = TopicInfo(
            channel.topic,
            schema.name if schema else "",
            channel.message_encoding,
            load_qos_profiles(channel.metadata.get("offered_qos_profiles", "")),
            channel.metadata.get("topic_type_hash", ""),
        )
        topics[channel_id] = topic
        file.add_topic(topic, (schema.encoding, schema.data.decode()) if schema else ("", ""))
    for message in messages:
        topic = topics.get(message.channel_id)
        if topic is None:
            continue
        file.write(topic.name, message.data, message.log_time, message.publish_time, message.sequence)
        topic.message_count += 1
    file.close(bag_metadata(topics.values(), [file.info]))
    backup = None
    if keep_backup:
        backup = path.with_name(path.name + ".truncated")
        path.replace(backup)
    recovered.replace(path)
    return Recovery(path, chunks, sum(t.message_count for t in topics.values()), size - consumed, backup)


def reindex(bag_dir: str | os.PathLike, recover: bool = True) -> tuple[dict[str, Any], list[Recovery]]:
    """Rebuild `<bag_dir>/metadata.yaml` from its `.mcap` files, like `ros2 bag reindex`.

    With recover, a truncated file (killed recording) is first rewritten from its complete
    chunks (recover_file); without, it raises TruncatedBagError. Returns (metadata, recoveries).
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: not a bag directory")
    files = mcap_files(bag_dir)
    if not files:
        raise BagError(f"{bag_dir}: no .mcap file to reindex")
    recoveries = []
    for path in files:
        try:
            check_complete(path)
        except TruncatedBagError:
            if not recover:
                raise
            recoveries.append(recover_file(path))
    custom = None
    if (bag_dir / METADATA_FILE).is_file():
        try:
            custom = read_metadata_file(bag_dir).get("custom_data")
        except BagError:
            custom = None
    with Bag(bag_dir, use_metadata_file=False) as bag:
        metadata = bag_metadata(bag.topics, bag.file_infos(), custom)
    write_metadata_file(bag_dir, metadata)
    return metadata, recoveries
