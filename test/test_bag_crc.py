"""pbvs_ros.rosbag.crc, and the chunks BagWriter finishes itself: zlib's CRC-32 whichever
implementation runs, byte for byte the mcap library's files, read back by mcap and rosbags."""
from __future__ import annotations

import importlib.util
import os
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2 import Reader as RosbagsReader

from pbvs_ros import rosbag
from pbvs_ros.rosbag import crc

T0 = 1_700_000_000_000_000_000  # ns
CHUNK = 4096  # bytes: a "large" message below is one whose record alone exceeds it
TOPICS = {"/camera/image_raw": "sensor_msgs/msg/Image", "/target/pose": "geometry_msgs/msg/PoseStamped"}


def test_crc32_is_zlibs_whichever_implementation_runs():
    rng = np.random.default_rng(1)
    for length in (0, 1, 7, 64, 4095, 65_537, 2_073_668):
        data = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
        for start in (0, 1, 0xFFFFFFFF, int(rng.integers(0, 2**32))):
            assert crc.crc32(data, start) == zlib.crc32(data, start)
            assert crc.crc32(memoryview(data)[length // 3:], start) == zlib.crc32(data[length // 3:], start)
    assert crc.crc32_zlib is zlib.crc32


def test_zlib_ng_runs_when_it_is_installed():
    """requirements.txt pins zlib-ng: `make setup` installs it, and the recorder then uses it."""
    installed = importlib.util.find_spec("zlib_ng") is not None
    assert crc.IMPLEMENTATION == ("zlib-ng" if installed else "zlib")


def test_crc32_combine_is_the_crc_of_the_concatenation():
    for length in (0, 1, 2, 3, 255, 4096, 2_073_668):
        a, b = os.urandom(49), os.urandom(length)
        assert crc.crc32_combine(zlib.crc32(a), zlib.crc32(b), length) == zlib.crc32(a + b)


def messages(sizes: list[int]) -> list[tuple[str, bytes, int]]:
    """(topic, data, log_time): `sizes` bytes of random data each, large ones on the image topic."""
    rng = np.random.default_rng(len(sizes))
    return [("/camera/image_raw" if size > 1000 else "/target/pose", rng.integers(0, 256, size, dtype=np.uint8).tobytes(), T0 + 33_000_000 * k)
            for k, size in enumerate(sizes)]


def write_bag(path: Path, stream: list[tuple[str, bytes, int]], compression: str, flush_every: int = 0) -> Path:
    with rosbag.BagWriter(path, compression=compression, chunk_size=CHUNK) as writer:
        for topic, type_name in TOPICS.items():
            writer.add_topic(topic, type_name, [rosbag.qos_profile()])
        for k, (topic, data, log_time) in enumerate(stream):
            writer.write(topic, data, log_time, log_time + 1, k + 1)
            if flush_every and k % flush_every == flush_every - 1:
                writer.flush()
    return path / f"{path.name}_0.mcap"


def mcap_writers_file(written: Path, out: Path, stream: list[tuple[str, bytes, int]], compression: str,
                      flush_every: int = 0, alone_above: int | None = None) -> bytes:
    """The same file written by the mcap library's Writer alone (its chunks, its CRCs, zlib's):
    the schemas, channels and rosbag2 record of `written`; `alone_above`: flush before each message
    larger than it, so that it starts a chunk of its own."""
    with open(written, "rb") as stream_in:
        reader = make_reader(stream_in)
        header, summary = reader.get_header(), reader.get_summary()
        (record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    with open(out, "wb") as stream_out:
        writer = Writer(stream_out, chunk_size=CHUNK, enable_data_crcs=True,
                        compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE)
        writer.start(profile=header.profile, library=header.library)
        for channel in summary.channels.values():  # each topic's schema, then its channel, as BagWriter.add_topic
            schema = summary.schemas[channel.schema_id]
            assert writer.register_schema(schema.name, schema.encoding, schema.data) == schema.id
            assert writer.register_channel(channel.topic, channel.message_encoding, channel.schema_id, channel.metadata) == channel.id
        ids = {channel.topic: channel.id for channel in summary.channels.values()}
        for k, (topic, data, log_time) in enumerate(stream):
            if alone_above is not None and len(data) > alone_above and k:
                writer.flush()
            writer.add_message(ids[topic], log_time, data, log_time + 1, k + 1)
            if flush_every and k % flush_every == flush_every - 1:
                writer.flush()
        writer.flush()
        writer.add_metadata(record.name, record.metadata)
        writer.finish()
    return out.read_bytes()


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_chunks_of_small_messages_are_the_mcap_writers(tmp_path, compression):
    stream = messages([100 + k for k in range(120)])
    written = write_bag(tmp_path / "small", stream, compression, flush_every=17)
    assert written.read_bytes() == mcap_writers_file(written, tmp_path / "expected.mcap", stream, compression, flush_every=17)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_message_larger_than_a_chunk_is_a_chunk_of_its_own_as_the_mcap_writer_writes_it(tmp_path, compression):
    """Written from the received bytes as they are (no copy into a chunk): the same file."""
    stream = messages([CHUNK + 100 * k for k in range(8)])
    written = write_bag(tmp_path / "large", stream, compression)
    assert written.read_bytes() == mcap_writers_file(written, tmp_path / "expected.mcap", stream, compression)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_small_messages_before_a_large_one_are_closed_in_their_chunk_first(tmp_path, compression):
    """A pose between two images: its chunk is finished before the next image, which has one of its
    own (the first image shares its chunk with the channel records written before it)."""
    sizes = [CHUNK * 2, 100, 120, CHUNK + 7, 90, CHUNK * 3, CHUNK * 3, 80, 70]
    stream = messages(sizes)
    written = write_bag(tmp_path / "mixed", stream, compression)
    expected = mcap_writers_file(written, tmp_path / "expected.mcap", stream, compression, alone_above=CHUNK)
    assert written.read_bytes() == expected
    with open(written, "rb") as stream_in:
        reader = make_reader(stream_in, validate_crcs=True)
        assert [m.data for _, _, m in reader.iter_messages(log_time_order=False)] == [data for _, data, _ in stream]
        assert len(reader.get_summary().chunk_indexes) == 7  # [2C], [100, 120], [C+7], [90], [3C], [3C], [80, 70]
    check = rosbag.check_file(written)
    assert not check.damaged and check.data_crc == "ok" and check.intact_message_count == len(sizes)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_bags_written_with_zlib_ng_and_with_zlib_are_the_same_bytes(tmp_path, monkeypatch, compression):
    pytest.importorskip("zlib_ng")
    stream = messages([CHUNK * 2, 100, 120, CHUNK + 7, 90, *range(200, 260)])
    assert crc.IMPLEMENTATION == "zlib-ng"
    with_ng = write_bag(tmp_path / "ng" / "bag", stream, compression, flush_every=9).read_bytes()
    monkeypatch.setattr(crc, "_crc32", crc.crc32_zlib)  # the fallback without zlib-ng
    with_zlib = write_bag(tmp_path / "zlib" / "bag", stream, compression, flush_every=9)
    assert with_zlib.read_bytes() == with_ng
    assert (tmp_path / "zlib" / "bag" / rosbag.METADATA_FILE).read_bytes() == (tmp_path / "ng" / "bag" / rosbag.METADATA_FILE).read_bytes()
    monkeypatch.undo()
    for bag in (tmp_path / "ng" / "bag", tmp_path / "zlib" / "bag"):
        with open(bag / "bag_0.mcap", "rb") as stream_in:
            read = [m.data for _, _, m in make_reader(stream_in, validate_crcs=True).iter_messages(log_time_order=False)]
        assert read == [data for _, data, _ in stream]
        with RosbagsReader(bag) as reader:
            assert [data for _, _, data in reader.messages()] == [data for _, data, _ in stream]
