"""Writing a bag: BagWriter, one MCAP file per split, the disk reserve and a write that fails.

Each file is written as rosbag2_storage_mcap writes it: MCAP profile `ros2`, one `ros2msg`
schema per type (msgdefs.py), one `cdr` channel per topic with its `offered_qos_profiles` and
`topic_type_hash`, chunks with message indexes, summary and statistics, and a `rosbag2` metadata
record holding the bag's metadata.
"""
from __future__ import annotations

import itertools
import os
import shutil
import struct
import threading
import zlib
from pathlib import Path
from typing import Any, Iterator, Sequence

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, Writer
import zstandard

from pbvs_ros.rosbag import integrity, msgdefs
from pbvs_ros.rosbag.crc import Buffer, crc32, crc32_combine
from pbvs_ros.rosbag.errors import BagError, BagExistsError, BagWriteError
from pbvs_ros.rosbag.metadata import METADATA_FILE, FileInfo, TopicInfo, bag_metadata, dump_metadata, write_metadata_file
from pbvs_ros.rosbag.qos import dump_qos_profiles, normalize_qos
from pbvs_ros.rosbag.reader import Bag, mcap_files

PROFILE = "ros2"
LIBRARY = "pbvs_ros bag 0.1.0 (python mcap writer)"
COMPRESSIONS = ("none", "zstd")
MIN_SPLIT_SIZE = 1024  # bytes; rosbag2_storage_mcap's get_minimum_split_file_size()
DEFAULT_CHUNK_SIZE = 1024 * 1024  # the mcap library's default
PACKED_BLOCK_BYTES = 64 * 1024  # the chunk indexes are compressed in blocks of this many bytes
_RECORD_LENGTH = struct.Struct("<Q")
# kept free in the bag directory while recording, and released when a write fails (disk full), so
# that the summary of the file and metadata.yaml still fit: a few kB, ~80 B per chunk
RESERVE_FILE = ".pbvs_reserve"
RESERVE_SIZE = 256 * 1024


class _DiskFile:
    """The bytes of an MCAP file being written, unbuffered: whole records at a time (a chunk and
    its message indexes), and a write that fails (disk full) is cut back, so the file on disk
    always ends after a whole record and can be finished in place. `crc` is the CRC of every byte
    written (the data section's, until the close writes DataEnd)."""

    def __init__(self, path: Path) -> None:
        self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.position = 0
        self.crc = 0

    def write(self, data: bytes) -> int:
        """Records serialized by the mcap Writer (header, metadata, summary)."""
        self._write_all([data])
        self.crc = crc32(data, self.crc)
        return len(data)

    def write_chunk(self, parts: Sequence[Buffer], data_crc: int, data_length: int) -> None:
        """A chunk record and its message indexes in one system call, from their parts as they are
        (an image is not copied into a record first). `data_crc` is the CRC of the chunk's data, the
        `data_length` bytes of parts[1:-1], so they are not read again for the data-section CRC."""
        head, indexes = parts[0], parts[-1]
        self._write_all(parts)
        self.crc = crc32(indexes, crc32_combine(crc32(head, self.crc), data_crc, data_length))

    def _write_all(self, parts: Sequence[Buffer]) -> None:
        views = [memoryview(p) for p in parts]
        total = sum(v.nbytes for v in views)
        try:
            while views:
                written = os.writev(self._fd, views)
                while views and written >= views[0].nbytes:
                    written -= views.pop(0).nbytes
                if written:
                    views[0] = views[0][written:]
        except OSError:
            os.ftruncate(self._fd, self.position)
            raise
        self.position += total

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        """Nothing is buffered here: every write is already the kernel's."""

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class _RawRecord:
    """A record already serialized, written as it is (the `write` of the mcap library's records)."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.data)


def as_bytes(data: Buffer) -> Buffer:
    """`data` as a buffer whose len() is its size in bytes, without a copy where it can: a view of
    wider items (array.array("d"), numpy) is cast to bytes, a non-contiguous one copied."""
    if isinstance(data, (bytes, bytearray)):
        return data
    view = memoryview(data)
    return view.cast("B") if view.c_contiguous else view.tobytes()


class _PackedChunkIndexes:
    """The mcap Writer's list of ChunkIndex records, kept serialized and zlib-compressed in blocks
    of about PACKED_BLOCK_BYTES: the summary needs one per chunk until the file is closed, so a
    long recording keeps thousands (a 20,000-frame run of the graph: ~7000; a day at that rate:
    ~2 million). As the mcap library's objects a record took ~0.5-1 kB, serialized ~70 B + 10 B per
    channel, compressed (its offsets and times change little from one to the next) a few tens."""

    def __init__(self) -> None:
        self._blocks: list[bytes] = []  # zlib-compressed runs of whole records
        self._current = bytearray()  # the records not compressed yet
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._current += builder.end()
        self._count += 1
        if len(self._current) >= PACKED_BLOCK_BYTES:
            self._blocks.append(zlib.compress(self._current, 6))
            self._current = bytearray()

    def __len__(self) -> int:
        return self._count

    def packed_bytes(self) -> int:
        """The bytes the records take here (compressed blocks and the run not compressed yet)."""
        return sum(len(block) for block in self._blocks) + len(self._current)

    def __iter__(self) -> Iterator[_RawRecord]:
        # one block unpacked at a time: all at once would hold what the packing saves, at the close
        for block in itertools.chain((zlib.decompress(b) for b in self._blocks), [bytes(self._current)]):
            start = 0
            while start < len(block):
                (length,) = _RECORD_LENGTH.unpack_from(block, start + 1)  # opcode, then the content's length
                end = start + 9 + length
                yield _RawRecord(block[start:end])
                start = end


# the mcap 1.6 Writer's private state this module reaches (requirements.txt pins mcap): its chunk
# indexes, the data-section CRC it writes into DataEnd, and the chunk builder, chunk size and
# statistics of its messages, so that the chunks are finished here (McapFile._write_chunk)
_WRITER_CHUNK_INDEXES = "_Writer__chunk_indices"
_WRITER_DATA_CRC = "_Writer__data_section_crc"
_WRITER_CHUNK_BUILDER = "_Writer__chunk_builder"
_WRITER_CHUNK_SIZE = "_Writer__chunk_size"
_WRITER_STATISTICS = "_Writer__statistics"
_NEVER = 2**63  # the Writer's own chunk size: it never finishes a chunk itself

# a Message record up to its data: opcode, length, channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
# a Chunk record up to its compression string: opcode, length, start, end, uncompressed size, CRC
_CHUNK_HEAD = struct.Struct("<BQQQQI")


class McapFile:
    """One MCAP file of a bag being written: schemas, channels, messages, statistics.

    With the pinned mcap, the chunks are finished here, as the mcap Writer finishes them (the same
    bytes), with the CRC of pbvs_ros.rosbag.crc; a message whose record alone exceeds the chunk
    size (an image) is written as a chunk of its own straight from the bytes received, without the
    two copies the Writer makes (into its chunk, then into the chunk record), after the chunk of
    the messages before it."""

    def __init__(self, path: Path, compression: str, chunk_size: int, library: str) -> None:
        self.path = path
        self._stream = _DiskFile(path)
        self._compression = compression
        # one compressor for the file's chunks: zstandard.compress makes and frees a context of a
        # few MB per chunk, and the freed memory the node keeps (keep_freed_memory) grew with it
        self._zstd = zstandard.ZstdCompressor() if compression == "zstd" else None
        self._chunk_size = chunk_size
        kind = CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=kind, enable_data_crcs=False)
        state = (_WRITER_CHUNK_INDEXES, _WRITER_DATA_CRC, _WRITER_CHUNK_BUILDER, _WRITER_CHUNK_SIZE, _WRITER_STATISTICS)
        self._own_chunks = (all(hasattr(self._writer, name) for name in state)
                            and isinstance(getattr(self._writer, _WRITER_CHUNK_INDEXES), list))
        if self._own_chunks:
            self._chunk_indexes = _PackedChunkIndexes()
            setattr(self._writer, _WRITER_CHUNK_INDEXES, self._chunk_indexes)
            setattr(self._writer, _WRITER_CHUNK_SIZE, _NEVER)
            self._builder = getattr(self._writer, _WRITER_CHUNK_BUILDER)
            self._statistics = getattr(self._writer, _WRITER_STATISTICS)
        else:  # an mcap other than the pinned one: its own chunks, CRC and indexes (slower, more memory), a valid file
            self._writer = Writer(self._stream, chunk_size=chunk_size, compression=kind, enable_data_crcs=True)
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

    def write(self, topic: str, data: Buffer, log_time: int, publish_time: int, sequence: int) -> None:
        # a finished chunk goes straight to the OS (_DiskFile), so that a SIGKILL loses at most
        # the chunk being built
        channel, sequence = self._channels[topic], sequence & 0xFFFFFFFF
        if not self._own_chunks:
            self._writer.add_message(channel, log_time, data, publish_time, sequence)
        elif _MESSAGE_HEAD.size + len(data) > self._chunk_size and (self._builder.num_messages or not self._builder.count):
            # (a chunk holding only the records of a new channel is finished with its first message)
            self._finish_chunk()
            self._write_alone(channel, data, log_time, publish_time, sequence)
        else:
            self._writer.add_message(channel, log_time, data, publish_time, sequence)
            if self._builder.count > self._chunk_size:  # as the Writer closes a chunk
                self._finish_chunk()
        if self.info.message_count == 0:
            self.info.starting_time = self._end = log_time
        self.info.starting_time = min(self.info.starting_time, log_time)
        self._end = max(self._end, log_time)
        self.info.duration = self._end - self.info.starting_time
        self.info.message_count += 1

    def _write_alone(self, channel: int, data: Buffer, log_time: int, publish_time: int, sequence: int) -> None:
        """One message as a chunk of its own, its data written as it is; the statistics as Writer.add_message keeps them."""
        stats = self._statistics
        stats.message_start_time = log_time if stats.message_count == 0 else min(log_time, stats.message_start_time)
        stats.message_end_time = max(log_time, stats.message_end_time)
        stats.channel_message_counts[channel] += 1
        stats.message_count += 1
        head = _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_HEAD.size - 9 + len(data), channel, sequence, log_time, publish_time)
        self._write_chunk([head, data], {channel: [(log_time, 0)]}, log_time, log_time)

    def _finish_chunk(self) -> None:
        """Write the chunk the Writer's builder holds, if it holds a message."""
        builder = self._builder
        if builder.num_messages:
            records = builder.end()
            indexes = {channel: index.records for channel, index in builder.message_indices.items()}
            self._write_chunk([records], indexes, builder.message_start_time, builder.message_end_time)
            builder.reset()

    def _write_chunk(self, records: list[bytes], indexes: dict[int, list[tuple[int, int]]], start: int, end: int) -> None:
        """A Chunk record of `records` (whole Message records, their bytes in order) and its
        MessageIndex records {channel: [(log time, offset in the chunk)]}, as the Writer writes them."""
        size, crc = 0, 0
        for part in records:
            size, crc = size + len(part), crc32(part, crc)
        if self._compression == "zstd":
            name, data = b"zstd", [self._zstd.compress(b"".join(records))]
            data_crc = crc32(data[0])
        else:
            name, data, data_crc = b"", records, crc
        length = sum(len(part) for part in data)
        head = (_CHUNK_HEAD.pack(Opcode.CHUNK, 40 + len(name) + length, start, end, size, crc)
                + struct.pack("<I", len(name)) + name + struct.pack("<Q", length))
        chunk_start = self._stream.tell()
        index_start = chunk_start + len(head) + length
        builder, offsets = RecordBuilder(), {}
        for channel, entries in indexes.items():
            offsets[channel] = index_start + builder.count
            MessageIndex(channel_id=channel, records=entries).write(builder)
        index_records = builder.end()
        self._stream.write_chunk([head, *data, index_records], data_crc, length)
        self._statistics.chunk_count += 1
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=len(head) + length, message_index_offsets=offsets, message_index_length=len(index_records),
            compression=name.decode(), compressed_size=length, uncompressed_size=size,
        ))

    def flush(self) -> None:
        """Close the chunk being built (if it holds a message) and hand it to the OS."""
        if self._own_chunks:
            self._finish_chunk()
        self._writer.flush()

    def size(self) -> int:
        """Bytes in the file so far (finished chunks only, like rosbag2's bagfile size)."""
        return self._stream.tell()

    def close(self, metadata: dict[str, Any]) -> None:
        try:
            self.flush()  # the last chunk before the rosbag2 record, which counts it
            self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(metadata)})
            if self._own_chunks:
                setattr(self._writer, _WRITER_DATA_CRC, self._stream.crc)  # for DataEnd: every byte before it
            self._writer.finish()
        finally:
            self._stream.close()

    def abandon(self) -> None:
        """After a failed write: the file ends after its last whole record; the writer is not used again."""
        self._stream.close()


def _bag_entry(path: Path) -> bool:
    """Whether `path`, in a directory to overwrite, is a file a bag holds: its metadata, its
    `.mcap` files, what reindex keeps of them, the recorder's reserve. A typo such as `-o .` must
    not remove a directory of other files."""
    return path.is_file() and not path.is_symlink() and (
        path.name in (METADATA_FILE, METADATA_FILE + ".tmp", RESERVE_FILE)
        or path.name.endswith((".mcap", ".mcap.truncated", ".mcap.damaged", ".mcap.recovered"))
    )


def default_schema(type_name: str) -> tuple[str, str]:
    """(encoding, text) from the installed definitions; ("", "") when none is installed."""
    try:
        return msgdefs.definition(type_name)
    except (msgdefs.DefinitionNotFound, ValueError):
        return "", ""


def check_writer_options(compression: str, chunk_size: int, max_bag_size: int, max_bag_duration: int) -> None:
    """ValueError naming the option a BagWriter refuses (also checked before a run starts its recorder)."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
    if max_bag_size and max_bag_size < MIN_SPLIT_SIZE:
        raise ValueError(f"max_bag_size {max_bag_size} B is below the MCAP minimum of {MIN_SPLIT_SIZE} B")
    if chunk_size <= 0 or max_bag_size < 0 or max_bag_duration < 0:
        raise ValueError("chunk_size must be > 0; max_bag_size and max_bag_duration >= 0")


class BagWriter:
    """Writes a bag directory `<path>/<name>_<i>.mcap` + metadata.yaml; thread-safe.

    compression: "none" or "zstd" (MCAP chunk compression, rosbag2's `zstd_fast` storage preset).
    max_bag_size [bytes] / max_bag_duration [ns]: start `<name>_<i+1>.mcap` when exceeded (0: never).
    overwrite: remove an existing bag at `path` first (a directory holding anything but a bag's
    files is refused all the same); otherwise an existing path is refused.

    A write that fails (ENOSPC, EIO) closes the bag at once with what was on disk before it: the
    file is finished in place (its summary fits in the space RESERVE_FILE held), metadata.yaml
    matches it, `failure` says what happened, and every later write raises BagWriteError and is
    counted in `lost` per topic (so are the messages of the chunk that could not be written).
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
        check_writer_options(compression, chunk_size, max_bag_size, max_bag_duration)
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagExistsError(f"{self.path}: exists; choose another output or allow overwriting")
            if self.path.is_dir() and not self.path.is_symlink():
                foreign = sorted(p.name for p in self.path.iterdir() if not _bag_entry(p))
                if foreign:
                    raise BagExistsError(f"{self.path}: not a bag directory (it holds {', '.join(foreign[:3])}"
                                         f"{', ...' if len(foreign) > 3 else ''}); overwriting removes only a bag")
                shutil.rmtree(self.path)
            elif self.path.is_symlink():
                self.path.unlink()  # the link, not what it names
            else:
                raise BagExistsError(f"{self.path}: a file, not a bag directory; overwriting removes only a bag")
        self.path.mkdir(parents=True)
        (self.path / RESERVE_FILE).write_bytes(bytes(RESERVE_SIZE))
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
        self._file: McapFile | None = None
        self._closed_size = 0  # bytes of the files already closed
        self.closed = False
        self.failure = ""  # what made writing fail; "" while it has not
        self.lost: dict[str, int] = {}  # messages per topic not in the bag because of the failure
        self._metadata: dict[str, Any] | None = None  # as written to metadata.yaml at the close
        self._open_next_file()

    def _open_next_file(self) -> None:
        path = self.path / f"{self.name}_{len(self.files)}.mcap"
        self._file = McapFile(path, self.compression, self.chunk_size, self.library)
        self.files.append(self._file.info)
        for topic in self.topics.values():
            self._file.add_topic(topic, self._schemas[topic.type])
        self._write_progress()

    def _write_progress(self) -> None:
        """metadata.yaml as of now (files and topics; counts so far), rewritten at the close: after
        a SIGKILL it still names every topic, and reindex finds the channels of a file whose first
        chunk is damaged in it (their ids follow its order)."""
        write_metadata_file(self.path, bag_metadata(self.topics.values(), self.files, self.custom_data))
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
            try:
                self._write_progress()
            except OSError as error:
                self._fail(error)
            return topic

    def write(self, topic: str, data: Buffer, log_time: int, publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message of a registered topic (times in ns). `data` is done with on
        return (written, or copied into the chunk being built): a view of a buffer reused next is fine."""
        data = as_bytes(data)
        with self._lock:
            if self.failure:
                self.lost[topic] = self.lost.get(topic, 0) + 1
            self._check_open()
            if topic not in self.topics:
                raise BagError(f"{self._file.path}: topic {topic} was not added")
            try:
                info = self._file.info
                if self.max_bag_duration and info.message_count and log_time - info.starting_time > self.max_bag_duration:
                    self._split()
                self._file.write(topic, data, int(log_time), int(log_time if publish_time is None else publish_time), sequence)
                self.topics[topic].message_count += 1
                if self.max_bag_size and self._file.size() >= self.max_bag_size:
                    self._split()
            except OSError as error:
                self._fail(error, topic)

    def flush(self) -> None:
        """Close the chunk being built and hand it to the OS: what a SIGKILL cannot take away."""
        with self._lock:
            self._check_open()
            try:
                self._file.flush()
            except OSError as error:
                self._fail(error)

    def _split(self) -> None:
        self._close_file()
        self._open_next_file()

    def split(self) -> None:
        """Close the current file and continue in the next one."""
        with self._lock:
            self._check_open()
            try:
                self._split()
            except OSError as error:
                self._fail(error)

    def _close_file(self) -> dict[str, Any]:
        """Finish the current file; returns the metadata written to its rosbag2 record."""
        assert self._file is not None
        metadata = bag_metadata(self.topics.values(), self.files, self.custom_data)
        self._file.close(metadata)
        self._closed_size += self._file.path.stat().st_size
        self._file = None
        return metadata

    def _fail(self, error: OSError, topic: str | None = None) -> None:
        """A write failed: finish the file in place with its whole chunks, write metadata.yaml to
        match the files, count what is not in them as lost, and raise BagWriteError."""
        path = self._file.path if self._file is not None else None  # None: failed opening the next file
        accepted = {name: t.message_count for name, t in self.topics.items()}
        if topic is not None:
            accepted[topic] = accepted.get(topic, 0) + 1  # the message being written
        if self._file is not None:
            self._file.abandon()
            self._file = None
        (self.path / RESERVE_FILE).unlink(missing_ok=True)
        self.closed = True
        reason = error.strerror or str(error)
        listed = {f.path for f in self.files}
        try:
            for stray in mcap_files(self.path):  # a next file whose header did not fit
                if stray.name not in listed:
                    stray.unlink()
            if path is not None:
                integrity.finish_in_place(path)
            with Bag(self.path, use_metadata_file=False) as written:
                self._metadata = bag_metadata(written.topics, written.file_infos(), self.custom_data)
            write_metadata_file(self.path, self._metadata)
            kept = {t["topic_metadata"]["name"]: t["message_count"] for t in self._metadata["topics_with_message_count"]}
            self.failure = f"{path or self.path}: write failed ({reason}); the bag was closed with the {self._metadata['message_count']} messages written before"
        except (OSError, BagError) as second:
            kept = {}
            self.failure = f"{path or self.path}: write failed ({reason}) and the bag could not be closed ({second}); `pbvs bag reindex {self.path}` recovers its whole chunks"
        for name, count in accepted.items():
            if count > kept.get(name, 0):
                self.lost[name] = self.lost.get(name, 0) + count - kept.get(name, 0)
        for name, t in self.topics.items():
            t.message_count = kept.get(name, 0)
        raise BagWriteError(self.failure) from error

    def _check_open(self) -> None:
        if self.failure:
            raise BagWriteError(self.failure)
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
        """Finish the last file (summary, statistics, rosbag2 record) and write metadata.yaml.

        After a failed write: the metadata written then (BagWriteError if even that failed)."""
        with self._lock:
            if self.failure:
                if self._metadata is None:
                    raise BagWriteError(self.failure)
                return self._metadata
            if self.closed:
                return bag_metadata(self.topics.values(), self.files, self.custom_data)
            try:
                metadata = self._close_file()
                self.closed = True
                (self.path / RESERVE_FILE).unlink(missing_ok=True)
                write_metadata_file(self.path, metadata)
            except OSError as error:
                self._fail(error)
            return metadata

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --- reading ------------------------------------------------------------------------------------
