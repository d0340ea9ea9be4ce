"""pbvs_ros.rosbag against independent readers (rosbags, mcap + mcap_ros2), docs/bags.md item by item, and recovery."""
from __future__ import annotations

import io
import contextlib

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from pbvs_ros import cli, rosbag
from pbvs_ros.rosbag import msgdefs

JAZZY = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000  # ns
V9_FIELDS = {
    "version", "storage_identifier", "duration", "starting_time", "message_count", "topics_with_message_count",
    "compression_format", "compression_mode", "relative_file_paths", "files", "custom_data", "ros_distro",
}
QOS_KEYS = [
    "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
    "liveliness_lease_duration", "avoid_ros_namespace_conventions",
]


def image(k: int) -> Image:
    msg = Image(height=4, width=6, encoding="mono8", step=6)
    msg.header.frame_id = "camera_optical_frame"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 40_000_000 * k
    msg.data = bytes((k + i) % 256 for i in range(24))
    return msg


def camera_info(k: int) -> CameraInfo:
    msg = CameraInfo(height=4, width=6, distortion_model="plumb_bob")
    msg.header.stamp.sec = 100 + k
    msg.d = [0.0] * 5
    msg.k = [500.0 + k, 0.0, 3.0, 0.0, 500.0, 2.0, 0.0, 0.0, 1.0]
    return msg


def pose(k: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "camera_optical_frame"
    msg.pose.position.x, msg.pose.position.z = 0.01 * k, 0.75
    msg.pose.orientation.w = 1.0
    return msg


TOPICS = {
    "/camera/image_raw": ("sensor_msgs/msg/Image", image, rosbag.qos_profile(reliability="best_effort", depth=5)),
    "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", camera_info, rosbag.qos_profile(reliability="best_effort")),
    "/target/pose": ("geometry_msgs/msg/PoseStamped", pose, rosbag.qos_profile()),
    "/latched": ("std_msgs/msg/String", lambda k: String(data=f"latched {k}"), rosbag.qos_profile(durability="transient_local", depth=1)),
}


def write_demo_bag(path, n=20, **writer_kwargs):
    """A bag of the graph's message types (docs/design.md) at 25 Hz; returns {topic: [(log_time, bytes), ...]}."""
    written = {topic: [] for topic in TOPICS}
    with rosbag.BagWriter(path, **writer_kwargs) as writer:
        for topic, (type_name, _, qos) in TOPICS.items():
            writer.add_topic(topic, type_name, [qos], msgdefs.type_hash(type_name))
        for k in range(n):
            for j, (topic, (_, make, _)) in enumerate(TOPICS.items()):
                if topic == "/latched" and k > 0:
                    continue
                data = serialize_message(make(k))
                log_time = T0 + 40_000_000 * k + 1000 * j
                writer.write(topic, data, log_time, log_time - 500)
                written[topic].append((log_time, data))
    return written


@pytest.fixture
def demo(tmp_path):
    path = tmp_path / "demo"
    return path, write_demo_bag(path)


def test_rosbags_reader_lists_topics_and_deserializes_every_message(demo):
    path, written = demo
    with RosbagsReader(path) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {t: v[0] for t, v in TOPICS.items()}
        got = {topic: [] for topic in TOPICS}
        for connection, timestamp, raw in reader.messages():
            got[connection.topic].append((timestamp, JAZZY.deserialize_cdr(raw, connection.msgtype)))
    for topic, messages in written.items():
        assert [t for t, _ in got[topic]] == [t for t, _ in messages]
    images = [m for _, m in got["/camera/image_raw"]]
    assert [bytes(m.data) for m in images] == [bytes(image(k).data) for k in range(20)]
    assert [m.header.stamp.sec for m in images] == [100 + k for k in range(20)]
    assert [m.k[0] for _, m in got["/camera/camera_info"]] == [500.0 + k for k in range(20)]
    assert [m.pose.position.x for _, m in got["/target/pose"]] == pytest.approx([0.01 * k for k in range(20)])
    assert got["/latched"][0][1].data == "latched 0"


def test_mcap_ros2_decodes_every_message_from_the_schema_text_alone(demo):
    path, written = demo
    decoded = list(read_ros2_messages(str(path / "demo_0.mcap")))
    assert len(decoded) == sum(len(v) for v in written.values())
    poses = [m.ros_msg for m in decoded if m.channel.topic == "/target/pose"]
    assert [p.pose.position.x for p in poses] == pytest.approx([0.01 * k for k in range(20)])
    infos = [m.ros_msg for m in decoded if m.channel.topic == "/camera/camera_info"]
    np.testing.assert_array_equal(infos[3].k, camera_info(3).k)


def test_payloads_deserialize_with_rclpy_to_the_messages_written(demo):
    path, written = demo
    with rosbag.Bag(path) as opened:
        stored = [m.data for m in opened.messages(["/target/pose", "/camera/image_raw"])]
    assert stored == [data for pair in zip(written["/camera/image_raw"], written["/target/pose"]) for _, data in pair]
    assert [deserialize_message(d, PoseStamped) for d in stored[1::2]] == [pose(k) for k in range(20)]
    assert [deserialize_message(d, Image) for d in stored[0::2]] == [image(k) for k in range(20)]


def test_mcap_file_follows_bags_md_items_1_to_7(demo):
    path, _ = demo
    with open(path / "demo_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
        metadata_records = list(reader.iter_metadata())
    assert header.profile == "ros2" and header.library  # item 1
    for schema in summary.schemas.values():  # item 2
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == msgdefs.definition(schema.name)[1]
    assert sorted(s.name for s in summary.schemas.values()) == sorted(v[0] for v in TOPICS.values())
    for channel in summary.channels.values():  # item 3
        type_name, _, qos = TOPICS[channel.topic]
        assert channel.message_encoding == "cdr"
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert [list(p) for p in profiles] == [QOS_KEYS]
        assert profiles[0] == qos
        assert channel.metadata["topic_type_hash"] == JAZZY.hash_rihs01(type_name)
    assert summary.statistics.message_count == 61 and summary.chunk_indexes  # item 6
    assert all(index.message_index_offsets for index in summary.chunk_indexes)
    (record,) = metadata_records  # item 7: complete and equal to metadata.yaml
    assert record.name == "rosbag2" and set(record.metadata) == {"serialized_metadata"}
    on_disk = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert yaml.safe_load(record.metadata["serialized_metadata"]) == on_disk


def test_log_time_is_receive_time_and_publish_time_the_source_time(demo):
    path, written = demo
    with open(path / "demo_0.mcap", "rb") as stream:
        messages = [(c.topic, m) for _, c, m in make_reader(stream).iter_messages()]
    for topic, message in messages:
        assert message.publish_time == message.log_time - 500
    assert [m.log_time for t, m in messages if t == "/target/pose"] == [t for t, _ in written["/target/pose"]]


def test_metadata_yaml_has_every_v9_field_and_matches_the_mcap(demo):
    path, _ = demo
    document = yaml.safe_load((path / "metadata.yaml").read_text())
    assert list(document) == ["rosbag2_bagfile_information"]
    info = document["rosbag2_bagfile_information"]
    assert set(info) == V9_FIELDS
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == (9, "mcap", "jazzy")
    assert (info["compression_format"], info["compression_mode"]) == ("", "")
    assert info["relative_file_paths"] == ["demo_0.mcap"]
    with open(path / "demo_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    stats = summary.statistics
    assert info["message_count"] == stats.message_count
    assert info["starting_time"] == {"nanoseconds_since_epoch": stats.message_start_time}
    assert info["duration"] == {"nanoseconds": stats.message_end_time - stats.message_start_time}
    assert info["files"] == [
        {
            "path": "demo_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": stats.message_start_time},
            "duration": {"nanoseconds": stats.message_end_time - stats.message_start_time},
            "message_count": stats.message_count,
        }
    ]
    by_topic = {c.topic: stats.channel_message_counts[i] for i, c in summary.channels.items()}
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        assert set(meta) == {"name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"}
        assert isinstance(meta["offered_qos_profiles"], list)  # version 9: a sequence, not a string
        assert meta["offered_qos_profiles"] == [TOPICS[meta["name"]][2]]
        assert entry["message_count"] == by_topic[meta["name"]]
        assert meta["type_description_hash"] == JAZZY.hash_rihs01(meta["type"])


def test_a_buffer_of_wider_items_is_written_as_its_bytes(tmp_path):
    """BagWriter.write takes any buffer without copying it where it can: an array of doubles, in a
    chunk of its own (larger than chunk_size) and in a chunk with others, reads back byte for byte."""
    import array

    payload = array.array("d", [float(k) for k in range(1000)])  # 8000 bytes, 1000 items
    with rosbag.BagWriter(tmp_path / "bag", chunk_size=1024) as writer:
        writer.add_topic("/p", "std_msgs/msg/String")
        writer.write("/p", serialize_message(String(data="x")), 1_000)
        writer.write("/p", memoryview(payload), 2_000)  # alone: beyond chunk_size
        writer.write("/p", memoryview(payload)[:100], 3_000)  # 800 bytes, in a chunk being built
        writer.write("/p", np.arange(6.0)[::2], 4_000)  # not contiguous: copied
    with open(next((tmp_path / "bag").glob("*.mcap")), "rb") as stream:
        messages = [bytes(m.data) for _, _, m in make_reader(stream).iter_messages()]
    assert messages[1:] == [payload.tobytes(), payload[:100].tobytes(), np.arange(6.0)[::2].tobytes()]


def test_zstd_chunks_are_read_by_rosbags(tmp_path):
    written = write_demo_bag(tmp_path / "z", compression="zstd", chunk_size=4096)
    with open(tmp_path / "z" / "z_0.mcap", "rb") as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes
    assert len(indexes) > 1 and {i.compression for i in indexes} == {"zstd"}
    with RosbagsReader(tmp_path / "z") as reader:
        count = sum(1 for _ in reader.messages())
    assert count == sum(len(v) for v in written.values())


def test_split_by_size_lists_every_numbered_file_and_loses_nothing(tmp_path):
    written = write_demo_bag(tmp_path / "s", n=60, chunk_size=4096, max_bag_size=16384)
    info = rosbag.read_metadata_file(tmp_path / "s")
    names = info["relative_file_paths"]
    assert len(names) > 2 and names == [f"s_{i}.mcap" for i in range(len(names))]
    assert sorted(p.name for p in (tmp_path / "s").glob("*.mcap")) == sorted(names)
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"] == sum(len(v) for v in written.values())
    with RosbagsReader(tmp_path / "s") as reader:
        order = [(c.topic, t) for c, t, _ in reader.messages()]
    assert len(order) == info["message_count"]
    with rosbag.Bag(tmp_path / "s") as opened:
        ours = [(m.topic, m.log_time) for m in opened.messages()]
    assert ours == sorted(ours, key=lambda item: item[1]) and sorted(ours) == sorted(order)


def test_split_by_duration_starts_a_file_per_span(tmp_path):
    write_demo_bag(tmp_path / "d", n=50, max_bag_duration=500_000_000)  # 2 s of log time, 0.5 s per file
    info = rosbag.read_metadata_file(tmp_path / "d")
    assert len(info["files"]) == 4
    assert all(f["duration"]["nanoseconds"] <= 500_000_000 for f in info["files"])


def test_existing_bag_is_refused_unless_overwrite(tmp_path, demo):
    path, _ = demo
    with pytest.raises(rosbag.BagExistsError, match=str(path)):
        rosbag.BagWriter(path)
    with rosbag.BagWriter(path, overwrite=True) as writer:
        writer.add_topic("/a", "std_msgs/msg/String")
        writer.write("/a", serialize_message(String(data="x")), T0)
    with rosbag.Bag(path) as opened:
        assert [t.name for t in opened.topics] == ["/a"]


def test_overwrite_refuses_a_directory_that_is_not_a_bag_and_keeps_its_files(tmp_path, demo):
    # `pbvs bag record -a --overwrite -o .` from a project folder: nothing of it may go
    project = tmp_path / "project"
    project.mkdir()
    (project / "notes.txt").write_text("mine")
    (project / "src").mkdir()
    with pytest.raises(rosbag.BagExistsError, match="not a bag directory"):
        rosbag.BagWriter(project, overwrite=True)
    assert (project / "notes.txt").read_text() == "mine" and (project / "src").is_dir()
    with pytest.raises(rosbag.BagExistsError, match="not a bag directory"):
        rosbag.BagWriter(project / "notes.txt", overwrite=True)
    assert (project / "notes.txt").read_text() == "mine"
    # a bag with what reindex left of a salvaged file is a bag
    path, _ = demo
    (path / f"{path.name}_0.mcap.truncated").write_bytes(b"cut")
    with rosbag.BagWriter(path, overwrite=True) as writer:
        writer.add_topic("/a", "std_msgs/msg/String")
    assert sorted(p.name for p in path.iterdir()) == sorted(["metadata.yaml", f"{path.name}_0.mcap"])


def test_a_metadata_yaml_listing_a_file_twice_is_refused_not_read_twice(demo):
    path, written = demo
    info = rosbag.read_metadata_file(path)
    info["relative_file_paths"] = [info["relative_file_paths"][0], f"sub/{info['relative_file_paths'][0]}"]
    rosbag.write_metadata_file(path, info)
    with pytest.raises(rosbag.BagError, match="relative_file_paths lists demo_0.mcap more than once"):
        rosbag.Bag(path)
    rosbag.reindex(path)
    with rosbag.Bag(path) as opened:
        assert opened.message_count == sum(len(messages) for messages in written.values())


def test_bag_written_by_rosbags_is_read_with_its_qos(tmp_path):
    qos = Qos(
        QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
        QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
    )
    writer = RosbagsWriter(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connection = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=JAZZY, offered_qos_profiles=[qos])
    String_ = JAZZY.types["std_msgs/msg/String"]
    for k in range(5):
        writer.write(connection, T0 + k * 10_000_000, JAZZY.serialize_cdr(String_(data=f"hello {k}"), "std_msgs/msg/String"))
    writer.close()
    with rosbag.Bag(tmp_path / "rb") as opened:
        (topic,) = opened.topics
        assert (topic.name, topic.type, topic.message_count) == ("/chatter", "std_msgs/msg/String", 5)
        assert topic.offered_qos_profiles[0]["durability"] == "transient_local"
        assert topic.offered_qos_profiles[0]["depth"] == 1
        data = [deserialize_message(m.data, String).data for m in opened.messages()]
    assert data == [f"hello {k}" for k in range(5)]


def test_bare_mcap_file_is_a_bag_of_one_file(demo):
    path, written = demo
    with rosbag.Bag(path / "demo_0.mcap") as opened:
        assert opened.message_count == sum(len(v) for v in written.values())
        assert {t.name for t in opened.topics} == set(TOPICS)


def test_qos_of_older_metadata_versions_reads_as_version_9_names():
    v8 = "- history: 1\n  depth: 10\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n" \
         "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n" \
         "  avoid_ros_namespace_conventions: false"
    (profile,) = rosbag.load_qos_profiles(v8)
    assert (profile["history"], profile["reliability"], profile["durability"], profile["liveliness"]) == (
        "keep_last", "best_effort", "transient_local", "automatic",
    )
    assert rosbag.load_qos_profiles(rosbag.dump_qos_profiles([profile])) == [profile]


def truncate_in_a_chunk(path, keep_chunks):
    """Cut `path` in the middle of chunk number `keep_chunks`; the messages of the chunks before it."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        indexes = sorted(reader.get_summary().chunk_indexes, key=lambda i: i.chunk_start_offset)
        kept = [m.data for _, _, m in reader.iter_messages(ending_before=indexes[keep_chunks].message_start_time, log_time_order=False)]
    cut = indexes[keep_chunks].chunk_start_offset + indexes[keep_chunks].chunk_length // 2
    with open(path, "r+b") as stream:
        stream.truncate(cut)
    return kept


def test_truncated_file_gives_an_error_naming_it(tmp_path):
    write_demo_bag(tmp_path / "cut", chunk_size=2048)
    truncate_in_a_chunk(tmp_path / "cut" / "cut_0.mcap", 2)
    with pytest.raises(rosbag.TruncatedBagError, match=str(tmp_path / "cut" / "cut_0.mcap")):
        rosbag.Bag(tmp_path / "cut")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["bag", "info", str(tmp_path / "cut")]) == 1
    assert "cut_0.mcap" in err.getvalue() and "truncated" in err.getvalue()


def test_reindex_of_a_cut_file_keeps_every_complete_chunk(tmp_path):
    written = write_demo_bag(tmp_path / "cut", chunk_size=2048)
    path = tmp_path / "cut" / "cut_0.mcap"
    kept = truncate_in_a_chunk(path, 3)
    metadata, (recovery,) = rosbag.reindex(tmp_path / "cut")
    assert recovery.chunks_kept == 3 and recovery.messages_kept == len(kept) > 0
    assert recovery.backup.name == "cut_0.mcap.truncated" and recovery.backup.exists()
    with RosbagsReader(tmp_path / "cut") as reader:  # an independent reader accepts the result
        recovered = [raw for _, _, raw in reader.messages()]
    assert sorted(recovered) == sorted(kept)
    assert metadata["message_count"] == len(kept)
    assert metadata == rosbag.read_metadata_file(tmp_path / "cut")
    assert sum(len(v) for v in written.values()) > len(kept)


def test_reindex_rebuilds_the_metadata_the_writer_wrote(demo):
    path, _ = demo
    original = rosbag.read_metadata_file(path)
    (path / "metadata.yaml").unlink()
    metadata, recoveries = rosbag.reindex(path)
    assert recoveries == [] and metadata == original == rosbag.read_metadata_file(path)


def test_messages_come_in_log_time_order_across_split_files(tmp_path):
    write_demo_bag(tmp_path / "o", n=30, chunk_size=4096, max_bag_size=8192)
    with rosbag.Bag(tmp_path / "o") as opened:
        assert len(opened.files) > 1
        times = [m.log_time for m in opened.messages()]
        later = [m.log_time for m in opened.messages(start_time=T0 + 400_000_000)]
    assert times == sorted(times) and len(times) == 91
    assert later == [t for t in times if t >= T0 + 400_000_000]


def test_info_prints_files_times_and_per_topic_type_count_format(demo, capsys):
    path, written = demo
    assert cli.main(["bag", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Files:             demo_0.mcap" in out
    assert "Duration:          0.760002000s" in out  # last: /target/pose of frame 19
    with RosbagsReader(path) as reader:  # rosbags' end time is exclusive: one ns past the last message
        assert reader.duration - 1 == 760_002_000
    assert f"Messages:          {sum(len(v) for v in written.values())}" in out
    assert "Topic: /camera/image_raw | Type: sensor_msgs/msg/Image | Count: 20 | Serialization Format: cdr" in out
    assert "Topic: /latched | Type: std_msgs/msg/String | Count: 1 | Serialization Format: cdr" in out


# --- the writer's per-message path (pbvs bench bag: 1920x1080 images at 30 Hz) -----------------


def test_crc32_combine_is_zlib_of_the_concatenation():
    import os
    import zlib

    from pbvs_ros.rosbag.crc import crc32_combine

    for length in (0, 1, 2, 3, 255, 4096, 2_073_668):
        a, b = os.urandom(49), os.urandom(length)
        assert crc32_combine(zlib.crc32(a), zlib.crc32(b), length) == zlib.crc32(a + b)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_data_section_crc_of_image_sized_chunks_is_zlibs_over_the_file(tmp_path, compression):
    """An uncompressed chunk's data is not read a second time for the DataEnd CRC: the CRC must
    still be zlib's over every byte before DataEnd, as the mcap specification defines it."""
    import struct
    import zlib

    rng = np.random.default_rng(0)
    with rosbag.BagWriter(tmp_path / "hd", compression=compression) as writer:
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        writer.add_topic("/p", "geometry_msgs/msg/PoseStamped")
        for k in range(6):
            writer.write("/camera/image_raw", rng.integers(0, 256, 1_500_000 + k, dtype=np.uint8).tobytes(), T0 + k)
            writer.write("/p", serialize_message(pose(k)), T0 + k)
            if k % 2:
                writer.flush()
    data = (tmp_path / "hd" / "hd_0.mcap").read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)  # the Footer: summary start, offsets, crc
    data_end = summary_start - 13  # DataEnd: opcode, length 4, its crc
    assert data[data_end] == 0x0F
    (crc,) = struct.unpack_from("<I", data, data_end + 9)
    assert crc == zlib.crc32(data[:data_end])
    with open(tmp_path / "hd" / "hd_0.mcap", "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == 12


def test_chunk_indexes_of_a_long_recording_are_kept_packed(tmp_path):
    """The summary needs one ChunkIndex per chunk: kept as the mcap library's objects, a chunk per
    second and one per ~3 images of 640x480 made the recorder grow ~1 kB per chunk without bound;
    serialized ~120 B (one channel), compressed in blocks ~20."""
    import tracemalloc

    payload = serialize_message(pose(0))
    with rosbag.BagWriter(tmp_path / "long") as writer:
        writer.add_topic("/p", "geometry_msgs/msg/PoseStamped")
        tracemalloc.start()
        for k in range(3000):
            writer.write("/p", payload, T0 + k)
            writer.flush()  # a chunk per message
            if k == 499:
                before = tracemalloc.get_traced_memory()[0]
        after = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
    # bytes per chunk, with at most one block (64 KiB) not compressed yet: serialized they were ~120,
    # the ChunkIndex objects ~490 (one channel)
    assert (after - before) / 2500 < 60, (after - before) / 2500
    with open(tmp_path / "long" / "long_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        indexes = reader.get_summary().chunk_indexes
        assert len(indexes) == 3000 and sum(1 for _ in reader.iter_messages()) == 3000
    check = rosbag.check_file(tmp_path / "long" / "long_0.mcap")
    assert [(c.chunk_start_offset, c.chunk_length) for c in indexes] == [(c.offset, c.length) for c in check.chunks]


def test_an_mcap_library_without_the_pinned_private_state_still_writes_a_valid_bag(tmp_path, monkeypatch):
    """Another mcap version than the pinned one (its Writer without the attributes the packed indexes
    and the CRC reach): the bag is written with the library's own CRC and indexes, the same valid file."""
    import struct
    import zlib

    from pbvs_ros.rosbag import writer as bag_writer

    monkeypatch.setattr(bag_writer, "_WRITER_CHUNK_INDEXES", "_Writer__not_in_this_version")
    with rosbag.BagWriter(tmp_path / "other", compression="none") as writer:
        writer.add_topic("/p", "geometry_msgs/msg/PoseStamped")
        for k in range(5):
            writer.write("/p", serialize_message(pose(k)), T0 + k)
            writer.flush()
    data = (tmp_path / "other" / "other_0.mcap").read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    (crc,) = struct.unpack_from("<I", data, summary_start - 13 + 9)
    assert crc == zlib.crc32(data[:summary_start - 13])
    with open(tmp_path / "other" / "other_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        assert len(reader.get_summary().chunk_indexes) == 5 and sum(1 for _ in reader.iter_messages()) == 5


def test_closing_a_long_recording_does_not_unpack_every_chunk_index_at_once():
    """The summary is written from the packed indexes one record at a time; the
    iteration must not hold every block decompressed at once (the size the packing saved, at close)."""
    import tracemalloc

    from mcap.records import ChunkIndex

    from pbvs_ros.rosbag.writer import PACKED_BLOCK_BYTES, _PackedChunkIndexes

    packed = _PackedChunkIndexes()
    for k in range(20_000):
        packed.append(ChunkIndex(message_start_time=k, message_end_time=k + 1, chunk_start_offset=1000 * k, chunk_length=1000,
                                 message_index_offsets={c: 1000 * k + c for c in range(14)}, message_index_length=100,
                                 compression="zstd", compressed_size=900, uncompressed_size=1000))
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    count = sum(1 for _ in packed)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    assert count == 20_000
    assert peak < 4 * PACKED_BLOCK_BYTES, f"{peak} B held while iterating {packed.packed_bytes()} B of packed indexes"
