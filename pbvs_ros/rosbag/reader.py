"""Reading a bag: Bag (a bag directory or a bare `.mcap` file), its messages in time order.

Every file is checked record by record first (integrity.py); only intact chunks are read.
"""
from __future__ import annotations

import heapq
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import yaml

from pbvs_ros.rosbag import integrity
from pbvs_ros.rosbag.errors import BagError, DamagedBagError, TruncatedBagError
from pbvs_ros.rosbag.metadata import (
    METADATA_FILE, ROS_DISTRO, FileInfo, TopicInfo, bag_metadata, read_metadata_file, span, valid_custom_data,
)
from pbvs_ros.rosbag.qos import load_qos_profiles


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: the serialized bytes as received, and its times [ns]."""

    topic: str
    data: bytes
    log_time: int
    publish_time: int
    sequence: int = 0


def _split_index(path: Path) -> tuple[int, str]:
    match = re.search(r"_(\d+)\.mcap$", path.name)
    return (int(match.group(1)) if match else -1, path.name)


def mcap_files(bag_dir: Path) -> list[Path]:
    """The `.mcap` files of a bag directory in split order (`<bag>_0.mcap`, `<bag>_1.mcap`, ...)."""
    return sorted(bag_dir.glob("*.mcap"), key=_split_index)


def check_file(path: Path) -> integrity.FileCheck:
    """Every record of one file checked (integrity.check_file); BagError if it is not MCAP."""
    try:
        return integrity.check_file(path)
    except OSError as error:
        raise BagError(f"{path}: cannot read ({error.strerror})") from error
    except ValueError as error:
        raise BagError(str(error)) from error


def truncated_message(path: Path) -> str:
    return (
        f"{path}: truncated MCAP file (no footer: the recording was killed or the file was cut); "
        f"`pbvs bag reindex {path.parent}` recovers every complete chunk"
    )


@dataclass
class Skipped:
    """What a bag opened with skip_damaged leaves out: damaged chunks, and their messages when known."""

    chunks: int = 0
    messages: int | None = 0  # None: unknown (a file without an intact summary)
    problems: list[str] = field(default_factory=list)


class _McapFileReader:
    """One MCAP file of a bag, every record checked; only intact chunks are read."""

    def __init__(self, path: Path, skip_damaged: bool = False) -> None:
        self.path = path
        self.check = check_file(path)
        if not self.check.complete and not skip_damaged:
            raise TruncatedBagError(truncated_message(path))
        if self.check.damaged and not skip_damaged:
            raise DamagedBagError(
                "; ".join(self.check.problems()) + f". `--skip-damaged` plays the intact chunks; "
                f"`pbvs bag reindex {path.parent if path.parent.name else path}` rewrites the file from them"
            )
        if self.check.unchunked_messages:
            raise BagError(f"{path}: {self.check.unchunked_messages} messages outside chunks (not read by pbvs)")
        self.header = self.check.header

    def topics(self) -> list[TopicInfo]:
        counts: dict[int, int] = {}
        for chunk in self.check.intact_chunks:
            for channel_id, n in chunk.message_counts.items():
                counts[channel_id] = counts.get(channel_id, 0) + n
        topics = []
        for channel_id, channel in sorted(self.check.channels.items()):
            schema = self.check.schemas.get(channel.schema_id)
            try:
                qos = load_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except (ValueError, yaml.YAMLError, KeyError, TypeError, AttributeError) as error:
                raise BagError(f"{self.path}: topic {channel.topic}: bad offered_qos_profiles ({error})") from error
            topics.append(
                TopicInfo(
                    channel.topic,
                    schema.name if schema else "",
                    channel.message_encoding,
                    qos,
                    channel.metadata.get("topic_type_hash", ""),
                    counts.get(channel_id, 0),
                )
            )
        return topics

    def file_info(self) -> FileInfo:
        counted = [c for c in self.check.intact_chunks if c.message_count]
        if not counted:
            return FileInfo(self.path.name)
        start = min(c.start_time for c in counted)
        end = max(c.end_time for c in counted)
        return FileInfo(self.path.name, start, end - start, sum(c.message_count for c in counted))

    def skipped(self) -> Skipped:
        damaged = self.check.damaged_chunks
        lost = self.check.lost_message_count
        problems = self.check.problems()
        if not self.check.complete:
            problems.append(f"{self.path}: truncated (no footer): the chunk being written when it was cut is lost")
        return Skipped(len(damaged), lost if damaged or lost else 0, problems)

    def messages(self, topics: Sequence[str] | None, start_time: int | None) -> Iterator[BagMessage]:
        ids = None if topics is None else {i for i, c in self.check.channels.items() if c.topic in topics}
        try:
            for message in integrity.iter_messages(self.path, self.check.intact_chunks, ids, start_time):
                yield BagMessage(self.check.channels[message.channel_id].topic, message.data, message.log_time,
                                 message.publish_time, message.sequence)
        except (ValueError, KeyError, OSError) as error:
            raise BagError(f"{self.path}: unreadable chunk ({error})") from error

    def close(self) -> None:
        """Nothing stays open: each read opens the file."""


def _listed_files(bag_dir: Path, metadata: dict[str, Any]) -> list[Path]:
    """The files metadata.yaml lists; BagError naming the field when it is not a list of names."""
    names = metadata.get("relative_file_paths")
    if names is None:
        names = []
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise BagError(f"{bag_dir / METADATA_FILE}: relative_file_paths must be a list of file names, got {names!r}")
    paths = [bag_dir / Path(name).name for name in names]
    twice = sorted({p.name for p in paths if paths.count(p) > 1})
    if twice:  # read twice, every message of it would be played twice
        raise BagError(f"{bag_dir / METADATA_FILE}: relative_file_paths lists {', '.join(twice)} more than once; "
                       f"run `pbvs bag reindex {bag_dir}`")
    return paths


class Bag:
    """A bag opened for reading: a bag directory, or a bare `.mcap` file.

    Every file is checked first (integrity.py): a truncated one (killed recording, cut file)
    raises TruncatedBagError naming it, a damaged one (chunk CRC, data section or summary)
    DamagedBagError naming the file and the chunk; with skip_damaged both are read from their
    intact chunks and `skipped()` counts what was left out. The files are those metadata.yaml
    lists (if use_metadata_file and it exists), else every `*.mcap` of the directory in split order.
    """

    def __init__(self, path: str | os.PathLike, use_metadata_file: bool = True, skip_damaged: bool = False) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            self.directory = self.path
            self.metadata_file: dict[str, Any] | None = None
            if use_metadata_file and (self.path / METADATA_FILE).is_file():
                self.metadata_file = read_metadata_file(self.path)
                paths = _listed_files(self.path, self.metadata_file)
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
        self._files = [_McapFileReader(p, skip_damaged) for p in paths]
        self.topics = self._merge_topics()
        self._file_infos = [f.file_info() for f in self._files]
        self.start_time, self.end_time = span(self._file_infos)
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
        """Each file's name, times and count (of its intact chunks, found when it was opened)."""
        return list(self._file_infos)

    def checks(self) -> list[integrity.FileCheck]:
        """What the check of each file found."""
        return [f.check for f in self._files]

    def skipped(self) -> Skipped:
        """Damaged chunks left out (skip_damaged), and their messages when every file's summary says."""
        total = Skipped()
        for reader in self._files:
            part = reader.skipped()
            total.chunks += part.chunks
            total.messages = None if total.messages is None or part.messages is None else total.messages + part.messages
            total.problems += part.problems
        return total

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
        return bag_metadata(self.topics, self.file_infos(), valid_custom_data(self.metadata_file))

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

