"""Recovery: salvage a truncated or damaged MCAP file from its intact chunks, and reindex a bag."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from pbvs_ros.rosbag import integrity
from pbvs_ros.rosbag.errors import BagError, DamagedBagError, TruncatedBagError
from pbvs_ros.rosbag.metadata import (
    METADATA_FILE, TopicInfo, bag_metadata, read_metadata_file, valid_custom_data, write_metadata_file,
)
from pbvs_ros.rosbag.qos import load_qos_profiles
from pbvs_ros.rosbag.reader import Bag, check_file, mcap_files, truncated_message
from pbvs_ros.rosbag.writer import DEFAULT_CHUNK_SIZE, LIBRARY, RESERVE_FILE, McapFile, default_schema


@dataclass
class Recovery:
    """What salvage_file kept of a truncated or damaged MCAP file."""

    path: Path
    chunks_kept: int
    messages_kept: int
    bytes_dropped: int
    backup: Path | None
    chunks_damaged: int = 0
    problems: list[str] = field(default_factory=list)


def _channels_from_metadata(check: integrity.FileCheck, listed: Sequence[TopicInfo]) -> dict[int, TopicInfo]:
    """Topics of the channels a damaged file lost (its first chunk and summary gone), from the
    bag's metadata.yaml: a file written by pbvs numbers its channels 1, 2, ... in the order
    metadata.yaml lists the topics (BagWriter registers every topic in that order in each file)."""
    if check.header is None or not check.header.library.startswith(LIBRARY.split(" 0.")[0]):
        return {}
    seen = {i for chunk in check.intact_chunks for i in chunk.message_counts}
    return {i: listed[i - 1] for i in sorted(seen - set(check.channels)) if 0 < i <= len(listed)}


def listed_topics(bag_dir: Path) -> list[TopicInfo]:
    """The topics of `<bag_dir>/metadata.yaml` in its order; [] when it is missing or unreadable."""
    try:
        entries = read_metadata_file(bag_dir).get("topics_with_message_count") or []
        return [
            TopicInfo(e["topic_metadata"]["name"], e["topic_metadata"]["type"],
                      e["topic_metadata"].get("serialization_format", "cdr"),
                      load_qos_profiles(e["topic_metadata"].get("offered_qos_profiles")),
                      e["topic_metadata"].get("type_description_hash", ""))
            for e in entries
        ]
    except (BagError, KeyError, TypeError, ValueError, AttributeError, yaml.YAMLError):
        return []


def salvage_file(path: str | os.PathLike, keep_backup: bool = True, listed: Sequence[TopicInfo] = (),
                 check: integrity.FileCheck | None = None) -> Recovery:
    """Rewrite a truncated or damaged MCAP file from every intact chunk, also those after a damaged
    one (integrity.py finds them by their CRC), with a summary built anew; the result is complete.

    `listed`: the bag's topics in metadata.yaml order, for the channels of a pbvs file whose
    records were all in a damaged first chunk. The original is kept as `<file>.truncated` (no
    footer) or `<file>.damaged` when keep_backup (neither matches `*.mcap`). `check`: the file's
    check_file when the caller has it (reindex), so that it is not read twice.
    """
    path = Path(path)
    check = check if check is not None else check_file(path)
    recovered = path.with_name(path.name + ".recovered")
    recovered.unlink(missing_ok=True)
    compressions = {c.compression for c in check.intact_chunks}
    compression = "zstd" if "zstd" in compressions else "none"
    library = check.header.library if check.header is not None and check.header.library else LIBRARY
    file = McapFile(recovered, compression, DEFAULT_CHUNK_SIZE, library)
    topics: dict[int, TopicInfo] = {}
    listed_types = {t.name: t.type for t in listed}
    try:
        for channel_id, channel in sorted(check.channels.items()):
            schema = check.schemas.get(channel.schema_id)
            try:
                qos = load_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except (ValueError, yaml.YAMLError, KeyError, TypeError, AttributeError):
                qos = []
            # a channel of an intact chunk whose schema record was in a damaged one (two topics of
            # one type share it): the type metadata.yaml gives the topic, its definition rebuilt
            type_name = schema.name if schema else listed_types.get(channel.topic, "")
            topic = TopicInfo(channel.topic, type_name, channel.message_encoding, qos,
                              channel.metadata.get("topic_type_hash", ""))
            topics[channel_id] = topic
            if schema:
                file.add_topic(topic, (schema.encoding, schema.data.decode(errors="replace")))
            else:
                file.add_topic(topic, default_schema(type_name))
        for channel_id, hint in _channels_from_metadata(check, listed).items():
            topics[channel_id] = TopicInfo(hint.name, hint.type, hint.serialization_format, hint.offered_qos_profiles,
                                           hint.type_description_hash)
            file.add_topic(topics[channel_id], default_schema(hint.type))
        for message in integrity.iter_messages(path, check.intact_chunks):
            topic = topics.get(message.channel_id)
            if topic is None:
                continue
            file.write(topic.name, message.data, message.log_time, message.publish_time, message.sequence)
            topic.message_count += 1
        file.close(bag_metadata(topics.values(), [file.info]))
    except BaseException:
        file.abandon()
        recovered.unlink(missing_ok=True)
        raise
    backup = None
    if keep_backup:
        backup = path.with_name(path.name + (".damaged" if check.damaged else ".truncated"))
        path.replace(backup)
    recovered.replace(path)
    kept_bytes = sum(c.length for c in check.intact_chunks)
    dropped = sum(c.length for c in check.damaged_chunks) + sum(b - a for a, b, _ in check.damaged_spans)
    if check.cut_at is not None:
        dropped += check.size - check.cut_at
    return Recovery(path, len(check.intact_chunks), sum(t.message_count for t in topics.values()), dropped if kept_bytes or dropped else 0,
                    backup, len(check.damaged_chunks), check.problems())


def reindex(bag_dir: str | os.PathLike, recover: bool = True) -> tuple[dict[str, Any], list[Recovery]]:
    """Rebuild `<bag_dir>/metadata.yaml` from its `.mcap` files, like `ros2 bag reindex`.

    With recover, a truncated file (killed recording) or a damaged one (a chunk, the data section
    or only the summary) is first rewritten from its intact chunks (salvage_file); without, it
    raises TruncatedBagError / DamagedBagError. Returns (metadata, recoveries).
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: not a bag directory")
    files = mcap_files(bag_dir)
    if not files:
        raise BagError(f"{bag_dir}: no .mcap file to reindex")
    recoveries = []
    listed = listed_topics(bag_dir)
    for path in files:
        check = check_file(path)
        if check.complete and not check.damaged:
            continue
        if not recover:
            raise TruncatedBagError(truncated_message(path)) if not check.complete else DamagedBagError("; ".join(check.problems()))
        recoveries.append(salvage_file(path, listed=listed, check=check))
    custom = None
    if (bag_dir / METADATA_FILE).is_file():
        try:
            custom = valid_custom_data(read_metadata_file(bag_dir))
        except BagError:
            custom = None
    (bag_dir / RESERVE_FILE).unlink(missing_ok=True)  # left by a killed recorder
    with Bag(bag_dir, use_metadata_file=False) as bag:
        metadata = bag_metadata(bag.topics, bag.file_infos(), custom)
    write_metadata_file(bag_dir, metadata)
    return metadata, recoveries
