"""Integrity of one MCAP file: every record checked, damaged chunks located, intact ones salvaged.

An MCAP file is the magic, a data section of records (opcode u8, length u64, content), a DataEnd
record, an optional summary section, a Footer and the magic again. `check_file` walks the data
section record by record. Each chunk is decompressed by the mcap library (`get_chunk_data_stream`)
and its uncompressed CRC checked (pbvs_ros.rosbag.crc), then its records are framed and its header's size and
message times checked against its content; so are the data-section CRC of DataEnd when the
writer wrote one and the summary CRC of the Footer. A record whose framing is damaged (a flipped length or opcode) is
not the end of what can be trusted: the walk searches the following bytes for the next chunk
record whose CRC checks and goes on from there, so every intact chunk after a damaged one is
found. A file without its footer (a killed recording, a cut copy) is checked as far as it goes.

The chunk walk and the resynchronisation are hand-written: the mcap library's readers stop at
the first bad record. The records themselves are read and written with the library's classes.

Pure: mcap, zstandard and the standard library only.
"""
from __future__ import annotations

import heapq
import io
import mmap
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Schema, Statistics
from mcap.stream_reader import get_chunk_data_stream
import zstandard

from pbvs_ros.rosbag.crc import crc32

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEAD = 9  # opcode u8 + length u64
FOOTER_RECORD = RECORD_HEAD + 8 + 8 + 4
# a chunk's fixed fields before its compression string: start, end, uncompressed size, crc
_CHUNK_FIXED = 8 + 8 + 8 + 4
_COMPRESSIONS = ("", "zstd", "lz4")
_OPCODES = {int(op) for op in Opcode}
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time


@dataclass
class ChunkCheck:
    """One chunk of a file: where it is, and `problem` ("" when intact: CRC and header agree)."""

    number: int  # position among the file's chunks, from 0
    offset: int  # byte offset of its record
    length: int  # bytes of the whole record
    problem: str = ""
    compression: str = ""
    uncompressed_size: int = 0
    start_time: int = 0  # [ns] of its first message (by log_time)
    end_time: int = 0
    message_counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    message_index_offsets: dict[int, int] = field(default_factory=dict)
    message_index_length: int = 0
    has_crc: bool = True  # False: its writer wrote no CRC (0), it is only decoded and its times checked

    @property
    def intact(self) -> bool:
        return not self.problem

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    def describe(self) -> str:
        return f"chunk {self.number} (bytes {self.offset}..{self.offset + self.length})"


@dataclass
class FileCheck:
    """What check_file found in one MCAP file."""

    path: Path
    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkCheck] = field(default_factory=list)
    unchunked_messages: int = 0
    complete: bool = False  # ends with a footer and the magic
    data_end: int = 0  # offset of the DataEnd record; 0 when none was reached
    data_crc: str = "absent"  # "ok", "mismatch" or "absent" (the writer wrote none)
    summary_problem: str = ""  # "" when the summary is intact or absent
    summary_message_count: int | None = None  # the summary statistics' count when intact
    damaged_spans: list[tuple[int, int, str]] = field(default_factory=list)  # (start, end, why) outside chunks
    committed: int = 0  # end of the whole records before the first damage or cut
    cut_at: int | None = None  # offset of the record a cut (no footer) left unfinished
    metadata_at: int | None = None  # offset of the first Metadata record (written at close)

    @property
    def intact_chunks(self) -> list[ChunkCheck]:
        return [c for c in self.chunks if c.intact]

    @property
    def damaged_chunks(self) -> list[ChunkCheck]:
        return [c for c in self.chunks if not c.intact]

    @property
    def damaged(self) -> bool:
        """Whether anything but a missing footer is wrong (a chunk, the data CRC, the summary)."""
        return bool(self.damaged_chunks or self.damaged_spans or self.data_crc == "mismatch" or self.summary_problem)

    @property
    def intact_message_count(self) -> int:
        return sum(c.message_count for c in self.intact_chunks)

    @property
    def lost_message_count(self) -> int | None:
        """Messages in the damaged chunks, when the intact summary says how many the file holds."""
        if self.summary_message_count is None:
            return None
        return max(0, self.summary_message_count - self.intact_message_count)

    def problems(self) -> list[str]:
        """One line per damage found, each naming the file and where."""
        lines = [f"{self.path}: {c.describe()}: {c.problem}" for c in self.damaged_chunks]
        lines += [f"{self.path}: bytes {a}..{b}: {why}" for a, b, why in self.damaged_spans]
        if self.data_crc == "mismatch" and not lines:  # damage in a chunk also breaks the data CRC
            lines.append(f"{self.path}: data section CRC mismatch: bytes outside the chunks are damaged")
        if self.summary_problem:
            lines.append(f"{self.path}: summary section damaged ({self.summary_problem})")
        return lines


def _chunk_of(content: bytes | memoryview) -> Chunk:
    """The Chunk record of `content`; ValueError unless its fields fill the record exactly."""
    if len(content) < _CHUNK_FIXED + 4:
        raise ValueError("chunk record too short")
    (name_length,) = struct.unpack_from("<I", content, _CHUNK_FIXED)
    at = _CHUNK_FIXED + 4 + name_length
    if at + 8 > len(content):
        raise ValueError("chunk record too short for its compression name")
    (data_length,) = struct.unpack_from("<Q", content, at)
    if at + 8 + data_length != len(content):
        raise ValueError(f"chunk data of {data_length} bytes does not fill its record of {len(content)}")
    return Chunk.read(ReadDataStream(io.BytesIO(content)))


def _verify_chunk(chunk: Chunk, keep_messages: bool = True) -> tuple[list, dict[int, int], str]:
    """(records, messages per channel id, problem) of a chunk: its sizes, the library's
    decompression and CRC check, then every record framed within the chunk and the header's times
    against its messages. `records` are its Schema and Channel records, and its Messages when
    keep_messages: building a Message per record costs more than the whole check of a bag of
    small messages, and the check only counts them."""
    if chunk.compression not in _COMPRESSIONS:
        return [], {}, f"unknown compression {chunk.compression!r}"
    if chunk.compression == "" and len(chunk.data) != chunk.uncompressed_size:
        return [], {}, f"uncompressed size {chunk.uncompressed_size} in its header, {len(chunk.data)} bytes of records"
    if chunk.compression == "zstd":
        try:
            size = zstandard.frame_content_size(chunk.data)
        except zstandard.ZstdError as error:
            return [], {}, f"ZstdError: {error}"
        if size >= 0 and size != chunk.uncompressed_size:
            return [], {}, f"uncompressed size {chunk.uncompressed_size} in its header, {size} in its zstd frame"
    try:
        stream, length = get_chunk_data_stream(chunk, validate_crc=False)  # the CRC with this package's crc32
        data = stream.read(length)
        if chunk.uncompressed_crc != 0 and crc32(data) != chunk.uncompressed_crc:
            return [], {}, f"CRC {crc32(data):#010x} of its records, {chunk.uncompressed_crc:#010x} in its header"
        records, counts, times = _chunk_records(data, keep_messages)
    except Exception as error:  # any failure to decompress or decode untrusted bytes is damage
        return [], {}, f"{type(error).__name__}: {error}"
    if times and times != (chunk.message_start_time, chunk.message_end_time):
        return [], {}, "chunk header times disagree with its messages"
    return records, counts, ""


def _chunk_records(data: bytes, keep_messages: bool) -> tuple[list, dict[int, int], tuple[int, int] | None]:
    """(records, messages per channel id, (first, last) log_time or None) of a chunk's records;
    ValueError when a record does not fit in the chunk or a message is shorter than its fields."""
    records: list = []
    counts: dict[int, int] = {}
    first = last = None
    at, end = 0, len(data)
    unpack_head, unpack_message = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while at < end:
        if at + RECORD_HEAD > end:
            raise ValueError(f"record at byte {at} of the chunk cut short")
        opcode, length = unpack_head(data, at)
        body, at = at + RECORD_HEAD, at + RECORD_HEAD + length
        if at > end:
            raise ValueError(f"record at byte {body - RECORD_HEAD} of the chunk runs past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise ValueError(f"message at byte {body - RECORD_HEAD} of the chunk shorter than its fields")
            channel_id, sequence, log_time, publish_time = unpack_message(data, body)
            counts[channel_id] = counts.get(channel_id, 0) + 1
            if first is None:
                first = last = log_time
            elif log_time < first:
                first = log_time
            elif log_time > last:
                last = log_time
            if keep_messages:
                records.append(Message(channel_id=channel_id, log_time=log_time, data=data[body + _MESSAGE_HEAD.size : at],
                                       publish_time=publish_time, sequence=sequence))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            stream = ReadDataStream(io.BytesIO(data[body:at]))
            records.append(Schema.read(stream) if opcode == Opcode.SCHEMA else Channel.read(stream))
    return records, counts, None if first is None else (first, last)


def _plausible_chunk_at(view: memoryview, at: int, limit: int) -> bool:
    """Whether the bytes at `at` frame a chunk record that ends before `limit` (cheap tests only)."""
    if at + RECORD_HEAD + _CHUNK_FIXED + 4 > limit or view[at] != Opcode.CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", view, at + 1)
    if at + RECORD_HEAD + length > limit:
        return False
    body = at + RECORD_HEAD
    (name_length,) = struct.unpack_from("<I", view, body + _CHUNK_FIXED)
    if name_length > 4 or body + _CHUNK_FIXED + 4 + name_length + 8 > limit:
        return False
    name = bytes(view[body + _CHUNK_FIXED + 4 : body + _CHUNK_FIXED + 4 + name_length])
    if name.decode("latin-1") not in _COMPRESSIONS:
        return False
    (data_length,) = struct.unpack_from("<Q", view, body + _CHUNK_FIXED + 4 + name_length)
    return length == _CHUNK_FIXED + 4 + name_length + 8 + data_length


def _next_chunk(view: memoryview, buffer: mmap.mmap, start: int, limit: int) -> tuple[int, Chunk, list, dict[int, int]] | None:
    """The first chunk at or after `start` whose framing is plausible and whose CRC checks."""
    at = start
    while True:
        at = buffer.find(bytes([Opcode.CHUNK]), at, limit)
        if at < 0:
            return None
        if _plausible_chunk_at(view, at, limit):
            (length,) = struct.unpack_from("<Q", view, at + 1)
            try:
                chunk = _chunk_of(view[at + RECORD_HEAD : at + RECORD_HEAD + length])
            except (McapError, ValueError, struct.error, UnicodeDecodeError):
                chunk = None
            if chunk is not None:
                records, counts, problem = _verify_chunk(chunk, keep_messages=False)
                if not problem and chunk.uncompressed_crc != 0:  # only a CRC tells a chunk from chance bytes
                    return at, chunk, records, counts
        at += 1


def _footer(view: memoryview, size: int) -> Footer | None:
    """The Footer when the file ends with one and the magic."""
    if size < len(MAGIC) + FOOTER_RECORD + len(MAGIC) or bytes(view[size - len(MAGIC) :]) != MAGIC:
        return None
    at = size - len(MAGIC) - FOOTER_RECORD
    opcode, length = struct.unpack_from("<BQ", view, at)
    if opcode != Opcode.FOOTER or length != FOOTER_RECORD - RECORD_HEAD:
        return None
    return Footer.read(ReadDataStream(io.BytesIO(bytes(view[at + RECORD_HEAD : at + FOOTER_RECORD]))))


def _check_summary(check: FileCheck, view: memoryview, footer: Footer) -> None:
    """Summary CRC of the Footer; the statistics' count kept when the summary is intact."""
    footer_at = check.size - len(MAGIC) - FOOTER_RECORD
    if footer.summary_start == 0:
        return
    if not check.data_end < footer.summary_start <= footer_at:
        check.summary_problem = f"summary start {footer.summary_start} outside the file's summary section"
        return
    if footer.summary_crc != 0:
        crc = crc32(view[footer.summary_start : footer_at + RECORD_HEAD + 16])
        if crc != footer.summary_crc:
            check.summary_problem = "summary CRC mismatch"
            return
    at = footer.summary_start
    try:
        while at < footer_at:
            opcode, length = struct.unpack_from("<BQ", view, at)
            content = view[at + RECORD_HEAD : at + RECORD_HEAD + length]
            if opcode == Opcode.STATISTICS:
                check.summary_message_count = Statistics.read(ReadDataStream(io.BytesIO(content))).message_count
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(content)))
                check.channels.setdefault(channel.id, channel)
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(ReadDataStream(io.BytesIO(content)))
                check.schemas.setdefault(schema.id, schema)
            at += RECORD_HEAD + length
    except (McapError, ValueError, struct.error, UnicodeDecodeError) as error:
        check.summary_problem = f"unreadable summary ({type(error).__name__}: {error})"
        check.summary_message_count = None


def _keep_chunk(check: FileCheck, at: int, length: int, chunk: Chunk, records: list, counts: dict[int, int]) -> ChunkCheck:
    entry = ChunkCheck(len(check.chunks), at, RECORD_HEAD + length, "", chunk.compression, chunk.uncompressed_size,
                       chunk.message_start_time, chunk.message_end_time, counts, has_crc=chunk.uncompressed_crc != 0)
    for record in records:
        if isinstance(record, Schema):
            check.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            check.channels.setdefault(record.id, record)
    check.chunks.append(entry)
    return entry


def _frame(view: memoryview, at: int, limit: int) -> tuple[int, int, str]:
    """(opcode, content length, problem) of the record at `at`; problem "" when it is framed."""
    if at + RECORD_HEAD > limit:
        return 0, 0, "record cut short"
    opcode, length = struct.unpack_from("<BQ", view, at)
    if opcode not in _OPCODES:
        return opcode, length, f"unknown record opcode 0x{opcode:02x}"
    if at + RECORD_HEAD + length > limit:
        return opcode, length, f"{Opcode(opcode).name} record of {length} bytes runs past the end"
    return opcode, length, ""


def _walk(check: FileCheck, view: memoryview, buffer: mmap.mmap, limit: int) -> None:
    """Check the data section record by record from after the magic to `limit` (or its DataEnd)."""
    at = check.committed = len(MAGIC)
    last: ChunkCheck | None = None  # the intact chunk the message indexes that follow belong to
    whole = True  # no damage yet: `committed` follows the records
    while at < limit:
        opcode, length, problem = _frame(view, at, limit)
        chunk_damaged = False
        if not problem:
            content = view[at + RECORD_HEAD : at + RECORD_HEAD + length]
            if opcode == Opcode.CHUNK:
                try:
                    chunk = _chunk_of(content)
                    records, counts, problem = _verify_chunk(chunk, keep_messages=False)
                except (McapError, ValueError, struct.error, UnicodeDecodeError) as error:
                    problem = f"unreadable chunk record ({type(error).__name__}: {error})"
                if problem:
                    check.chunks.append(ChunkCheck(len(check.chunks), at, RECORD_HEAD + length, problem))
                    chunk_damaged = True
                else:
                    last = _keep_chunk(check, at, length, chunk, records, counts)
            else:
                try:
                    _read_plain(check, view, opcode, content, at, last)
                except (McapError, ValueError, struct.error, UnicodeDecodeError) as error:
                    problem = f"unreadable {Opcode(opcode).name} record ({type(error).__name__}: {error})"
            if not problem:
                if opcode == Opcode.METADATA and check.metadata_at is None:
                    check.metadata_at = at
                at += RECORD_HEAD + length
                if whole and opcode != Opcode.DATA_END:
                    check.committed = at
                if opcode == Opcode.DATA_END:
                    check.data_end = at - RECORD_HEAD - length
                    return
                continue
        # damage: go on at the next chunk whose CRC checks
        whole = False
        last = None
        found = _next_chunk(view, buffer, at + 1, limit)
        if not chunk_damaged:
            end = found[0] if found else limit
            if found is None and not check.complete and problem.endswith(("runs past the end", "cut short")):
                check.cut_at = at  # the tail of a killed recording, not damage
            else:
                check.damaged_spans.append((at, end, problem))
        if found is None:
            return
        at, chunk, records, counts = found
        (length,) = struct.unpack_from("<Q", view, at + 1)
        last = _keep_chunk(check, at, length, chunk, records, counts)
        at += RECORD_HEAD + length


def _read_plain(check: FileCheck, view: memoryview, opcode: int, content: memoryview, at: int, last: ChunkCheck | None) -> None:
    """A record of the data section that is not a chunk."""
    stream = ReadDataStream(io.BytesIO(content))
    if opcode == Opcode.HEADER:
        check.header = Header.read(stream)
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(stream)
        check.schemas.setdefault(schema.id, schema)
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(stream)
        check.channels.setdefault(channel.id, channel)
    elif opcode == Opcode.MESSAGE:
        check.unchunked_messages += 1
    elif opcode == Opcode.MESSAGE_INDEX and last is not None:
        # only its channel is needed: its entries (16 bytes each, unchecked) are framed, not read
        channel_id, entries = struct.unpack_from("<HI", content)
        if entries != len(content) - 6 or entries % 16:
            raise ValueError(f"message index entries of {entries} bytes in a record of {len(content)}")
        last.message_index_offsets[channel_id] = at
        last.message_index_length += RECORD_HEAD + len(content)
    elif opcode == Opcode.DATA_END:
        if len(content) != 4:
            raise ValueError(f"DataEnd record of {len(content)} bytes, not 4")
        crc = DataEnd.read(stream).data_section_crc
        if crc:
            check.data_crc = "ok" if crc == crc32(view[:at]) else "mismatch"


def check_file(path: str | os.PathLike) -> FileCheck:
    """Check every record of one MCAP file (see the module docstring); ValueError if not MCAP."""
    path = Path(path)
    size = path.stat().st_size
    check = FileCheck(path, size)
    with open(path, "rb") as stream:
        head = stream.read(len(MAGIC))
        if head != MAGIC:
            if MAGIC.startswith(head):  # cut before its magic was whole (a recorder killed as it created the file)
                check.cut_at = 0
                return check
            raise ValueError(f"{path}: not an MCAP file (no MCAP magic at its start)")
        if size <= len(MAGIC):
            return check
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buffer:
            view = memoryview(buffer)
            try:
                footer = _footer(view, size)
                check.complete = footer is not None
                _walk(check, view, buffer, size - len(MAGIC) - FOOTER_RECORD if footer is not None else size)
                if footer is not None:
                    if not check.data_end and not (check.damaged_chunks or check.damaged_spans):
                        at = footer.summary_start or size - len(MAGIC) - FOOTER_RECORD
                        check.damaged_spans.append((at, at, "no DataEnd record ends the data section"))
                    _check_summary(check, view, footer)
            finally:
                view.release()
    return check


# --- reading the intact chunks ------------------------------------------------------------------


def iter_messages(
    path: str | os.PathLike,
    chunks: Sequence[ChunkCheck],
    channel_ids: set[int] | None = None,
    start_time: int | None = None,
) -> Iterator[Message]:
    """Messages of `chunks` (checked again as they are read) in log_time order, ties in file order.

    A chunk is decompressed only when its first message is due, as the mcap SeekingReader does.
    ValueError names the chunk when it no longer checks (the file changed since check_file).
    """
    pending = sorted(chunks, key=lambda c: (c.start_time, c.offset))
    queue: list[tuple[int, int, int, Message]] = []
    with open(path, "rb") as stream:
        k = 0
        while k < len(pending) or queue:
            if k < len(pending) and (not queue or pending[k].start_time <= queue[0][0]):
                entry = pending[k]
                k += 1
                if start_time is not None and entry.end_time < start_time:
                    continue
                stream.seek(entry.offset + RECORD_HEAD)
                chunk = _chunk_of(stream.read(entry.length - RECORD_HEAD))
                records, _, problem = _verify_chunk(chunk)
                if problem:
                    raise ValueError(f"{path}: {entry.describe()}: {problem}")
                for n, record in enumerate(records):
                    if not isinstance(record, Message):
                        continue
                    if channel_ids is not None and record.channel_id not in channel_ids:
                        continue
                    if start_time is not None and record.log_time < start_time:
                        continue
                    heapq.heappush(queue, (record.log_time, entry.offset, n, record))
            else:
                yield heapq.heappop(queue)[3]


# --- finishing a cut file in place ---------------------------------------------------------------


def finish_in_place(path: str | os.PathLike) -> FileCheck:
    """Make a file cut after whole records (a write failed: disk full) a complete MCAP file again,
    in place, with the few bytes of a summary: everything from the first damaged or cut record on
    is dropped, then DataEnd, the summary (schemas, channels, statistics, chunk indexes) and the
    footer are appended. Returns the check of the finished file.
    """
    path = Path(path)
    check = check_file(path)
    # a Metadata record is written when a file is closed: one there describes what the failed
    # close meant to write, so the file is cut before it
    end = check.committed if check.metadata_at is None else min(check.committed, check.metadata_at)
    chunks = [c for c in check.intact_chunks if c.offset + c.length <= end]
    with open(path, "r+b") as stream:
        stream.truncate(end)
        stream.seek(end)
        builder = RecordBuilder()
        DataEnd(0).write(builder)
        summary_start = end + builder.count
        for schema in check.schemas.values():
            schema.write(builder)
        for channel in check.channels.values():
            channel.write(builder)
        counts: dict[int, int] = {}
        for entry in chunks:
            for channel_id, n in entry.message_counts.items():
                counts[channel_id] = counts.get(channel_id, 0) + n
        counted = [c for c in chunks if c.message_count]
        Statistics(
            message_count=sum(counts.values()),
            schema_count=len(check.schemas),
            channel_count=len(check.channels),
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(chunks),
            message_start_time=min((c.start_time for c in counted), default=0),
            message_end_time=max((c.end_time for c in counted), default=0),
            channel_message_counts=counts,
        ).write(builder)
        for entry in chunks:
            ChunkIndex(
                message_start_time=entry.start_time,
                message_end_time=entry.end_time,
                chunk_start_offset=entry.offset,
                chunk_length=entry.length,
                message_index_offsets=dict(entry.message_index_offsets),
                message_index_length=entry.message_index_length,
                compression=entry.compression,
                compressed_size=entry.length - RECORD_HEAD - _CHUNK_FIXED - 4 - len(entry.compression) - 8,
                uncompressed_size=entry.uncompressed_size,
            ).write(builder)
        summary = builder.end()
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, 0)
        crc = crc32(footer_head, crc32(summary[summary_start - end :]))
        Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=crc).write(builder)
        stream.write(summary + builder.end() + MAGIC)
    return check_file(path)
