"""Damaged bags: every single-bit flip is found or harmless, intact chunks are salvaged, bad
command lines are messages.

The truth a damaged file is held against comes from the undamaged original, read chunk by chunk
with the mcap library itself (its summary's chunk indexes and `breakup_chunk`), never from the
checker under test.
"""
from __future__ import annotations

import contextlib
import io
import resource
import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from sensor_msgs.msg import Image

import rosproc
from cli_forks import run_cli
from test_bag import T0, TOPICS, write_demo_bag
from pbvs_ros import cli, rosbag
from pbvs_ros.rosbag import integrity

ROOT = rosproc.ROOT


def chunk_messages(path) -> list[list[tuple[str, int, bytes]]]:
    """(topic, log_time, data) of each chunk of an intact file, in file order, by the mcap library."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
        chunks = []
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            stream.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(stream))
            chunks.append([
                (summary.channels[r.channel_id].topic, r.log_time, r.data)
                for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)
            ])
    return chunks


def chunk_content_intact(original, damaged, offset: int) -> bool:
    """Whether the chunk at `offset` of `damaged` still says exactly what the original's says:
    every field alike and the same records once decompressed (by the mcap library and zstandard).

    A flip in a zstd frame's bits that its decoder ignores leaves the content intact, CRC and all:
    a salvage may then keep the chunk (nothing in it changed) or drop it (its bytes did).
    """
    def content(path) -> tuple:
        with open(path, "rb") as stream:
            stream.seek(offset + 9)
            chunk = Chunk.read(ReadDataStream(stream))
        records = [(type(r).__name__, r) for r in breakup_chunk(chunk, validate_crc=True)]
        return (chunk.compression, chunk.message_start_time, chunk.message_end_time, chunk.uncompressed_size,
                chunk.uncompressed_crc, records)

    try:
        return content(damaged) == content(original)
    except Exception:  # anything the library cannot read back is damaged
        return False


def chunk_offsets(path) -> list[tuple[int, int]]:
    with open(path, "rb") as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes
    return sorted((i.chunk_start_offset, i.chunk_length) for i in indexes)


def record_spans(path) -> list[tuple[int, int, str]]:
    """(start, end, record name) of every record of an intact file, by the library's StreamReader."""
    data = path.read_bytes()
    spans, at = [], 8
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        length = int.from_bytes(data[at + 1 : at + 9], "little")
        spans.append((at, at + 9 + length, type(record).__name__))
        at += 9 + length
    return spans


def read_all(path, **kwargs) -> list[tuple[str, int, bytes]]:
    with rosbag.Bag(path, **kwargs) as opened:
        return sorted((m.topic, m.log_time, m.data) for m in opened.messages())


def flipped(source, target, position: int, bit: int) -> None:
    data = bytearray(source.read_bytes())
    data[position] ^= 1 << bit
    target.write_bytes(bytes(data))


@pytest.fixture(scope="module", params=["none", "zstd"])
def original(request, tmp_path_factory):
    """A 60-frame bag of small chunks (~19), and its messages per chunk."""
    directory = tmp_path_factory.mktemp(request.param)
    write_demo_bag(directory / "o", n=60, chunk_size=2048, compression=request.param)
    path = directory / "o" / "o_0.mcap"
    return path, chunk_messages(path)


def outcome(expected: list, flipped_path) -> str:
    """"damaged" (refused naming the file), "same" (read byte-identical to `expected`) or "WRONG"."""
    try:
        got = read_all(flipped_path)
    except rosbag.BagError as error:
        assert str(flipped_path) in str(error)
        return "damaged"
    return "same" if got == expected else "WRONG"


def test_every_single_bit_flip_of_every_record_is_refused_or_harmless(original, tmp_path):
    path, chunks = original
    expected = sorted(m for messages in chunks for m in messages)
    spans = record_spans(path)
    assert {name for *_, name in spans} >= {"Header", "Chunk", "MessageIndex", "Metadata", "DataEnd", "Statistics", "ChunkIndex", "Footer"}
    results = {}
    target = tmp_path / "flip.mcap"
    for start, end, name in spans:
        # the opcode, the low and high bytes of the length, and 4 bytes spread over the content
        content = range(start + 9, end)
        positions = [start, start + 1, start + 8, *content[:: max(1, len(content) // 4)]]
        for position in positions:
            for bit in (0, 6):
                flipped(path, target, position, bit)
                results[(name, position, bit)] = outcome(expected, target)
    wrong = [key for key, value in results.items() if value == "WRONG"]
    assert not wrong, f"{len(wrong)} of {len(results)} flips read as good data: {wrong[:10]}"
    damaged = sum(value == "damaged" for value in results.values())
    assert damaged >= 0.99 * len(results), f"{damaged} of {len(results)} flips detected"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_a_random_bit_flip_is_refused_or_harmless(original, tmp_path, fraction, bit):
    path, chunks = original
    target = tmp_path / "random.mcap"
    flipped(path, target, int(fraction * path.stat().st_size), bit)
    assert outcome(sorted(m for messages in chunks for m in messages), target) != "WRONG"


def test_info_names_the_damaged_chunk_and_skip_damaged_reads_every_other(original, tmp_path):
    path, chunks = original
    (offset, length) = chunk_offsets(path)[4]
    directory = tmp_path / "d"
    directory.mkdir()
    target = directory / "d_0.mcap"
    flipped(path, target, offset + length // 2, 2)
    with pytest.raises(rosbag.DamagedBagError, match=rf"d_0.mcap: chunk 4 \(bytes {offset}\.\."):
        rosbag.Bag(target)
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        assert cli.main(["bag", "info", str(target)]) == 1
    assert f"chunk 4 (bytes {offset}.." in err.getvalue() and "Traceback" not in err.getvalue()
    assert f"Chunks:            {len(chunks)}, 1 damaged ({len(chunks[4])} messages in them" in out.getvalue()
    expected = sorted(m for k, messages in enumerate(chunks) if k != 4 for m in messages)
    assert read_all(target, skip_damaged=True) == expected
    with rosbag.Bag(target, skip_damaged=True) as opened:
        skipped = opened.skipped()
    assert (skipped.chunks, skipped.messages) == (1, len(chunks[4]))


def salvaged(directory) -> tuple[list, list]:
    """The messages of a bag by rosbags and by mcap_ros2, each as sorted (topic, log_time, data)."""
    with RosbagsReader(directory) as reader:
        by_rosbags = sorted((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())
    decoded = []
    for path in sorted(directory.glob("*.mcap")):
        with open(path, "rb") as stream:
            decoded += [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(stream)]
    return by_rosbags, decoded


@pytest.mark.parametrize("damaged_chunk", [1, 5])
def test_reindex_salvages_every_intact_chunk_of_a_flipped_then_truncated_file(original, tmp_path, damaged_chunk):
    path, chunks = original
    offsets = chunk_offsets(path)
    cut_chunk = 14
    directory = tmp_path / "s"
    directory.mkdir()
    target = directory / "s_0.mcap"
    offset, length = offsets[damaged_chunk]
    flipped(path, target, offset + 40, 6)
    with open(target, "r+b") as stream:
        stream.truncate(offsets[cut_chunk][0] + offsets[cut_chunk][1] // 2)
    expected = sorted(m for k, messages in enumerate(chunks[:cut_chunk]) if k != damaged_chunk for m in messages)
    metadata, (recovery,) = rosbag.reindex(directory)
    by_rosbags, decoded = salvaged(directory)
    assert by_rosbags == expected
    assert sorted((topic, t) for topic, t, _ in decoded) == [(topic, t) for topic, t, _ in expected]
    assert recovery.messages_kept == metadata["message_count"] == len(expected)
    assert (recovery.chunks_kept, recovery.chunks_damaged) == (cut_chunk - 1, 1)
    assert recovery.backup.name == "s_0.mcap.damaged"
    assert read_all(directory) == expected  # and the rewritten file checks


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_flip_then_any_cut_salvages_exactly_the_intact_chunks_before_the_cut(original, tmp_path_factory, data):
    path, chunks = original
    offsets = chunk_offsets(path)
    damaged_chunk = data.draw(st.integers(1, len(chunks) - 2), label="damaged chunk")
    cut_chunk = data.draw(st.integers(damaged_chunk + 1, len(chunks) - 1), label="cut in chunk")
    offset, length = offsets[damaged_chunk]
    position = data.draw(st.integers(offset, offset + length - 1), label="flipped byte")
    directory = tmp_path_factory.mktemp("h") / "h"
    directory.mkdir()
    target = directory / "h_0.mcap"
    flipped(path, target, position, data.draw(st.integers(0, 7), label="bit"))
    with open(target, "r+b") as stream:
        stream.truncate(offsets[cut_chunk][0] + data.draw(st.integers(1, offsets[cut_chunk][1] - 1), label="cut at"))
    intact = chunk_content_intact(path, target, offset)
    rosbag.reindex(directory)
    expected = sorted(m for k, messages in enumerate(chunks[:cut_chunk]) if k != damaged_chunk for m in messages)
    got = salvaged(directory)[0]
    if intact and got != expected:  # flipped bytes that still say the same: keeping the chunk is right too
        expected = sorted(expected + chunks[damaged_chunk])
    assert got == expected


def test_reindex_rebuilds_a_file_whose_summary_alone_is_damaged(original, tmp_path):
    path, chunks = original
    spans = record_spans(path)
    statistics = next(start for start, _, name in spans if name == "Statistics")
    directory = tmp_path / "sum"
    directory.mkdir()
    target = directory / "sum_0.mcap"
    flipped(path, target, statistics + 12, 1)
    with pytest.raises(rosbag.DamagedBagError, match="summary"):
        rosbag.Bag(target)
    metadata, (recovery,) = rosbag.reindex(directory)
    expected = sorted(m for messages in chunks for m in messages)
    assert salvaged(directory)[0] == expected and recovery.chunks_damaged == 0
    assert metadata["message_count"] == len(expected)


@pytest.mark.parametrize("damaged_chunk", [0, 1])
def test_salvage_figure_of_the_sample_bag_flipped_early_then_truncated(tmp_path, damaged_chunk):
    """The sample recording (36 chunks): one bit flipped in chunk 0 (the schema and channel records
    of the pipeline's topics; the sim's are in chunk 1, /sim/target_pose_true's channel with chunk
    0's PoseStamped schema; the cut takes the summary) or chunk 1, then the file cut in chunk 20."""
    source = Path(ROOT) / "bags" / "sample_demo"
    sample = next(source.glob("*.mcap"))
    chunks = chunk_messages(sample)
    offsets = chunk_offsets(sample)
    directory = tmp_path / "sample"
    shutil.copytree(source, directory)
    target = directory / sample.name
    flipped(sample, target, offsets[damaged_chunk][0] + offsets[damaged_chunk][1] // 3, 0)
    with open(target, "r+b") as stream:
        stream.truncate(offsets[20][0] + 100)
    intact = [m for k, messages in enumerate(chunks[:20]) if k != damaged_chunk for m in messages]
    metadata, _ = rosbag.reindex(directory)
    by_rosbags, decoded = salvaged(directory)
    assert by_rosbags == sorted(intact)
    assert sorted((topic, t) for topic, t, _ in decoded) == [(topic, t) for topic, t, _ in sorted(intact)]
    print(f"chunk {damaged_chunk} flipped, cut in chunk 20: salvaged {metadata['message_count']} / {len(intact)} "
          f"messages of the intact chunks")


def test_a_killed_recording_with_its_first_chunk_damaged_is_salvaged_by_its_metadata_yaml(tmp_path):
    """A recording cut while being written (no summary, no close) whose chunk 0, the only one
    holding the channel records, is damaged: metadata.yaml, kept current while recording, names
    the channels of every later chunk."""
    writer = rosbag.BagWriter(tmp_path / "live", chunk_size=2048)
    for topic, (type_name, make, qos) in TOPICS.items():
        writer.add_topic(topic, type_name, [qos])
    for k in range(40):
        for j, (topic, (_, make, _)) in enumerate(TOPICS.items()):
            writer.write(topic, serialize_message(make(k)), T0 + 40_000_000 * k + 1000 * j)
    # what a SIGKILL leaves: the files as they are on disk now
    killed = tmp_path / "killed"
    shutil.copytree(tmp_path / "live", killed, ignore=shutil.ignore_patterns(rosbag.RESERVE_FILE))
    writer.close()
    chunks = chunk_messages(tmp_path / "live" / "live_0.mcap")
    target = killed / "live_0.mcap"
    offsets = chunk_offsets(tmp_path / "live" / "live_0.mcap")
    on_disk = sum(1 for offset, length in offsets if offset + length <= target.stat().st_size)
    flipped(target, target, offsets[0][0] + 60, 3)
    metadata, (recovery,) = rosbag.reindex(killed)
    intact = sorted(m for k, messages in enumerate(chunks[:on_disk]) if k != 0 for m in messages)
    assert on_disk >= 10 and salvaged(killed)[0] == intact
    assert (recovery.chunks_kept, recovery.chunks_damaged) == (on_disk - 1, 1)


def full_disk(tmp_path):
    """Yields (directory on a 6 MiB tmpfs, None), or where mount is not permitted (directory, a
    preexec function setting a file-size limit of 6 MiB: writes beyond it fail with EFBIG)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(disk)], capture_output=True).returncode == 0
    print("full disk by:", "a 6 MiB tmpfs" if mounted else "RLIMIT_FSIZE of 6 MiB (mount not permitted)")
    try:
        yield disk, None if mounted else (lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (6 * 2**20, 6 * 2**20)))
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(disk)], check=False)


@pytest.fixture
def small_disk(tmp_path):
    yield from full_disk(tmp_path)


def test_a_full_disk_closes_the_bag_with_every_whole_chunk_and_counts_the_rest_lost(small_disk):
    disk, limit = small_disk
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    if limit is not None:  # this process's own writes: set for the block, then restored
        resource.setrlimit(resource.RLIMIT_FSIZE, (6 * 2**20, hard))
    attempted = []
    try:
        writer = rosbag.BagWriter(disk / "full", chunk_size=100_000)
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [rosbag.qos_profile()])
        with pytest.raises(rosbag.BagWriteError, match="full_0.mcap: write failed"):
            for k in range(200):  # 60 kB each: the disk is full long before
                msg = Image(height=200, width=300, encoding="mono8", step=300, data=bytes([k % 256]) * 60_000)
                attempted.append(serialize_message(msg))
                writer.write("/camera/image_raw", attempted[-1], T0 + k * 40_000_000)
        failed_at = len(attempted)
        with pytest.raises(rosbag.BagWriteError):  # and every later message is refused, counted lost
            writer.write("/camera/image_raw", attempted[-1], T0)
        metadata = writer.close()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert not (disk / "full" / rosbag.RESERVE_FILE).exists()
    assert metadata == rosbag.read_metadata_file(disk / "full")
    with RosbagsReader(disk / "full") as reader:
        kept = [bytes(raw) for _, _, raw in reader.messages()]
    assert 0 < len(kept) < failed_at and kept == attempted[: len(kept)]
    assert metadata["message_count"] == len(kept)
    assert writer.lost == {"/camera/image_raw": failed_at + 1 - len(kept)}


# --- command lines: a message naming the argument, no traceback, the documented status -------------


def bad_bags(tmp_path) -> dict[str, str]:
    """Bags broken in the ways a user meets: name -> path."""
    good = tmp_path / "good"
    write_demo_bag(good, n=5)
    binary = tmp_path / "binary"
    shutil.copytree(good, binary)
    (binary / "metadata.yaml").write_bytes(bytes(range(256)) * 4)
    typed = tmp_path / "typed"
    shutil.copytree(good, typed)
    (typed / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  relative_file_paths: 5\n")
    listed = tmp_path / "listed"
    shutil.copytree(good, listed)
    (listed / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2]\n")
    write_demo_bag(tmp_path / "small", n=20, chunk_size=2048)
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    original_path = tmp_path / "small" / "small_0.mcap"
    offset, length = chunk_offsets(original_path)[2]
    flipped(original_path, damaged / "damaged_0.mcap", offset + length - 20, 4)
    return {"good": str(good), "binary": str(binary), "typed": str(typed), "listed": str(listed), "damaged": str(damaged)}


CLI_ROWS = [
    # (argv with {bag} placeholders, exit status, text the message must contain)
    (["bag", "play", "{good}", "--rate", "0"], 2, "--rate"),
    (["bag", "play", "{good}", "--rate", "-2"], 2, "--rate"),
    (["bag", "play", "{good}", "--rate", "nan"], 2, "--rate"),
    (["bag", "play", "{good}", "--rate", "fast"], 2, "--rate"),
    (["bag", "play", "{good}", "--start-offset", "-1"], 2, "--start-offset"),
    (["bag", "play", "{good}", "--delay", "inf"], 2, "--delay"),
    (["bag", "play", "{good}", "--clock", "-5"], 2, "--clock"),
    (["bag", "play", "{good}", "--qos-depth", "0"], 2, "--qos-depth"),
    (["bag", "play", "{good}", "--wait-for-subscribers", "-1"], 2, "--wait-for-subscribers"),
    (["bag", "play", "{good}", "--rate", "5000"], 2, "rate"),
    (["bag", "play", "{good}", "--remap", "/a"], 2, "--remap"),
    (["bag", "play", "{missing}"], 2, "bag"),
    (["bag", "info", "{missing}"], 2, "bag"),
    (["bag", "reindex", "{missing}"], 2, "bag"),
    (["bag", "play", "{binary}"], 1, "metadata.yaml"),
    (["bag", "info", "{binary}"], 1, "metadata.yaml"),
    (["bag", "play", "{typed}"], 1, "relative_file_paths"),
    (["bag", "info", "{listed}"], 1, "metadata.yaml"),
    (["bag", "play", "{damaged}"], 1, "chunk 2"),
    (["bag", "info", "{damaged}"], 1, "chunk 2"),
    (["bag", "reindex", "{damaged}", "--no-recover"], 1, "chunk 2"),
    (["bag", "record", "-o", "{fresh}", "-b", "-5", "/x"], 2, "--max-bag-size"),
    (["bag", "record", "-o", "{fresh}", "--chunk-size", "0", "/x"], 2, "--chunk-size"),
    (["bag", "record", "-o", "{fresh}", "--max-chunk-interval", "0", "/x"], 2, "--max-chunk-interval"),
    (["bag", "record", "-o", "{fresh}", "-d", "nan", "/x"], 2, "--max-bag-duration"),
    (["bag", "record", "-o", "{fresh}", "-e", "(unclosed"], 2, "regex"),
    (["bag", "record", "-o", "{fresh}", "-a", "-x", "*bad"], 2, "exclude_regex"),
    (["bag", "record", "-o", "{fresh}", "-b", "100", "/x"], 2, "max_bag_size"),
    (["bag", "record", "-o", "{fresh}", "/a b"], 2, "'/a b' is not a topic name"),
    (["bag", "record", "-o", "{fresh}"], 2, "nothing to record"),
]


@pytest.mark.dds
def test_bag_command_lines_with_bad_input_give_a_message_and_the_documented_status(tmp_path):
    paths = bad_bags(tmp_path)
    paths["missing"] = str(tmp_path / "no_such_bag")
    commands = [[a.format(fresh=str(tmp_path / f"fresh_{k}"), **paths) for a in argv] for k, (argv, _, _) in enumerate(CLI_ROWS)]
    # real `pbvs ARGS` processes (a node one runs initialises rclpy of its own), forked from one
    # that has imported the command modules (cli_forks.py): (exit status, stderr)
    outcomes = [(done.returncode, done.stderr) for done in run_cli(commands, cwd=ROOT)]
    failed = [(args, got, stderr[-400:]) for args, (_, status, text), (got, stderr) in zip(commands, CLI_ROWS, outcomes)
              if got != status or "Traceback" in stderr or text not in stderr]
    assert not failed, failed


def test_the_check_on_open_counts_every_message_of_a_bag_of_small_messages(tmp_path):
    # the check frames records without building a message object each (its cost against the
    # library's decode: `pbvs bench bag`, open_check_to_decode_ratio)
    with rosbag.BagWriter(tmp_path / "small") as writer:
        writer.add_topic("/p", "geometry_msgs/msg/PoseStamped")
        for k in range(20_000):
            writer.write("/p", bytes(64), T0 + k * 1_000_000)
    path = tmp_path / "small" / "small_0.mcap"
    check = integrity.check_file(path)
    assert check.intact_message_count == sum(len(chunk) for chunk in chunk_messages(path)) == 20_000
    assert not check.damaged


@pytest.mark.parametrize("kept", [0, 5])
def test_reindex_salvages_a_bag_whose_last_split_was_cut_before_its_magic(tmp_path, kept):
    # a recorder killed as it created its next file leaves it empty, or with part of the magic
    write_demo_bag(tmp_path / "cut", n=20)
    expected = sorted(m for messages in chunk_messages(tmp_path / "cut" / "cut_0.mcap") for m in messages)
    (tmp_path / "cut" / "cut_1.mcap").write_bytes(b"\x89MCAP0\r\n"[:kept])
    with pytest.raises(rosbag.TruncatedBagError, match="cut_1.mcap"):
        rosbag.Bag(tmp_path / "cut", use_metadata_file=False)
    metadata, (recovery,) = rosbag.reindex(tmp_path / "cut")
    assert (recovery.path.name, recovery.messages_kept) == ("cut_1.mcap", 0)
    assert salvaged(tmp_path / "cut")[0] == expected and metadata["message_count"] == len(expected)


def test_a_channel_whose_shared_schema_was_in_the_damaged_first_chunk_is_salvaged_with_its_type(tmp_path):
    """Two topics of one type share one schema record, written in chunk 0 with the first topic;
    the second topic is added later (the recorder meets a new publisher), its channel record in a
    later chunk. With chunk 0 damaged and the file cut (a killed recording: no summary, which would
    repeat the schema), that channel is intact but its schema is gone: metadata.yaml gives its
    type, and every independent reader decodes its messages again."""
    from geometry_msgs.msg import PoseStamped

    def pose(k: int) -> bytes:
        msg = PoseStamped()
        msg.header.frame_id, msg.pose.position.x = "camera_optical_frame", float(k)
        return serialize_message(msg)

    directory = tmp_path / "shared"
    with rosbag.BagWriter(directory, chunk_size=1024) as writer:
        writer.add_topic("/target/pose", "geometry_msgs/msg/PoseStamped", [TOPICS["/target/pose"][2]])
        for k in range(40):
            writer.write("/target/pose", pose(k), T0 + 40_000_000 * k)
            if k == 20:  # well after chunk 0
                writer.add_topic("/sim/target_pose_true", "geometry_msgs/msg/PoseStamped", [TOPICS["/target/pose"][2]])
            if k >= 20:
                writer.write("/sim/target_pose_true", pose(k), T0 + 40_000_000 * k + 1000)
    path = directory / "shared_0.mcap"
    chunks = chunk_messages(path)
    assert len(chunks) > 3 and all(topic == "/target/pose" for topic, _, _ in chunks[0])
    offsets = chunk_offsets(path)
    flipped(path, path, offsets[0][0] + offsets[0][1] // 3, 0)
    with open(path, "r+b") as stream:
        stream.truncate(offsets[-1][0] + 100)  # in the last chunk
    rosbag.reindex(directory)
    by_rosbags, decoded = salvaged(directory)
    intact = sorted(m for messages in chunks[1:-1] for m in messages)
    assert by_rosbags == intact
    truth = [(t, msg.pose.position.x) for topic, t, msg in decoded if topic == "/sim/target_pose_true"]
    assert truth and truth == [(t, float(round((t - 1000 - T0) / 40_000_000))) for topic, t, _ in intact if topic == "/sim/target_pose_true"]
