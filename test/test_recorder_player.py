"""recorder and player nodes in their own processes over real DDS: counts, QoS, signals, timing, replay."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

import rosproc
from test_bag import T0, TOPICS, write_demo_bag
from pbvs_ros import exit_status, rosbag
from pbvs_ros.rosbag import msgdefs

pytestmark = pytest.mark.dds

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
ROOT = rosproc.ROOT


def wait_subscribed(listener: rosproc.Listener, topics, timeout: float = 10.0) -> None:
    assert listener.wait_for(lambda: all(listener.node.count_subscribers(t) >= 1 for t in topics), timeout), topics


def call(listener: rosproc.Listener, client, timeout: float = 10.0) -> Trigger.Response:
    """One Trigger call on an existing client (its service waited for)."""
    assert client.wait_for_service(timeout_sec=timeout), client.srv_name
    future = client.call_async(Trigger.Request())
    assert listener.wait_for(future.done, timeout), client.srv_name
    return future.result()


def trigger(listener: rosproc.Listener, service: str, timeout: float = 10.0) -> Trigger.Response:
    client = listener.node.create_client(Trigger, service)
    try:
        return call(listener, client, timeout)
    finally:
        listener.node.destroy_client(client)


def wait_recorded(listener: rosproc.Listener, counts: dict[str, int], timeout: float = 10.0) -> dict[str, int]:
    """Poll the recorder's ~/counts (one client for every poll) until every topic has its count."""
    deadline = time.monotonic() + timeout
    client = listener.node.create_client(Trigger, "/recorder/counts")
    try:
        while True:
            got = json.loads(call(listener, client).message)
            if all(got.get(t, 0) >= n for t, n in counts.items()) or time.monotonic() > deadline:
                return got
            time.sleep(0.05)
    finally:
        listener.node.destroy_client(client)


def test_recorder_records_every_message_with_the_publishers_qos_and_type_hash(tmp_path):
    out = tmp_path / "rec"
    with rosproc.listening(name="rec_source") as listener:
        reliable = listener.publisher("/rt/reliable", String, RELIABLE)
        latched = listener.publisher("/rt/latched", String, LATCHED)
        sensor = listener.publisher("/rt/sensor", Image, qos_profile_sensor_data)
        other = listener.publisher("/rt/other", String, RELIABLE)
        latched.publish(String(data="published before the recorder started"))
        params = {"output": str(out), "all_topics": True, "exclude_regex": "/rt/other|/rosout|/parameter_events"}
        with rosproc.running_node("recorder", params=params, log_path=str(tmp_path / "recorder.log")) as process:
            wait_subscribed(listener, ["/rt/reliable", "/rt/latched", "/rt/sensor"])
            started = time.time_ns()
            sent = []
            for k in range(100):
                msg = String(data=f"reliable {k}")
                reliable.publish(msg)
                sent.append(msg)
                other.publish(msg)
                if k % 4 == 0:
                    sensor.publish(Image(height=24, width=32, encoding="mono8", step=32, data=bytes([k]) * 768))
                time.sleep(0.004)
            counts = wait_recorded(listener, {"/rt/reliable": 100, "/rt/latched": 1, "/rt/sensor": 25})
            assert rosproc.stop(process) == exit_status.SIGINT
        stopped = time.time_ns()
    assert counts == {"/rt/reliable": 100, "/rt/latched": 1, "/rt/sensor": 25}
    with rosbag.Bag(out) as recorded:  # complete: summary and metadata.yaml written on SIGINT
        topics = {t.name: t for t in recorded.topics}
        assert set(topics) == {"/rt/reliable", "/rt/latched", "/rt/sensor"}
        messages = list(recorded.messages())
    # DDS pads the payload it delivers to 4 bytes: the bag holds the bytes as received
    assert [deserialize_message(m.data, String) for m in messages if m.topic == "/rt/reliable"] == sent
    assert deserialize_message(next(m.data for m in messages if m.topic == "/rt/latched"), String).data.startswith("published before")
    assert sum(m.topic == "/rt/sensor" for m in messages) == 25
    qos = {name: (t.offered_qos_profiles[0]["reliability"], t.offered_qos_profiles[0]["durability"]) for name, t in topics.items()}
    assert qos == {
        "/rt/reliable": ("reliable", "volatile"),
        "/rt/latched": ("reliable", "transient_local"),
        "/rt/sensor": ("best_effort", "volatile"),
    }
    assert topics["/rt/sensor"].type_description_hash == msgdefs.type_hash("sensor_msgs/msg/Image")
    live = [m for m in messages if m.topic != "/rt/latched"]
    assert all(started <= m.log_time <= stopped for m in live)
    assert all(m.publish_time <= m.log_time for m in live)  # DDS source time precedes receipt
    metadata = rosbag.read_metadata_file(out)
    with rosbag.Bag(out) as recorded:
        assert metadata["message_count"] == 126 and metadata == recorded.metadata()
    # and against an independent reader: rosbags' counts of the bag's messages
    with RosbagsReader(out) as reader:
        by_rosbags = {c.topic: 0 for c in reader.connections}
        for connection, _, _ in reader.messages():
            by_rosbags[connection.topic] += 1
        assert reader.message_count == metadata["message_count"] == sum(by_rosbags.values())
    by_metadata = {t["topic_metadata"]["name"]: t["message_count"] for t in metadata["topics_with_message_count"]}
    assert by_metadata == by_rosbags == {"/rt/reliable": 100, "/rt/latched": 1, "/rt/sensor": 25}


def test_sigterm_finalizes_a_sim_time_recording_split_on_request(tmp_path):
    out = tmp_path / "simtime"
    params = {"output": str(out), "topics": ["/st/chatter"], "use_sim_time": True}
    with rosproc.listening(name="simtime_source") as listener:
        clock = listener.publisher("/clock", Clock, 10)
        chatter = listener.publisher("/st/chatter", String, RELIABLE)
        with rosproc.running_node("recorder", params=params) as process:
            wait_subscribed(listener, ["/st/chatter", "/clock"])
            for k in range(20):
                if k == 10:
                    wait_recorded(listener, {"/st/chatter": 10})
                    assert trigger(listener, "/recorder/split").message.endswith("simtime_1.mcap")
                stamp = Clock()
                stamp.clock.sec, stamp.clock.nanosec = 1000 + k, 0
                clock.publish(stamp)
                time.sleep(0.02)
                chatter.publish(String(data=f"tick {k}"))
                time.sleep(0.02)
            wait_recorded(listener, {"/st/chatter": 20})
            process.send_signal(signal.SIGTERM)
            assert process.wait(10) == exit_status.SIGTERM
    with RosbagsReader(out) as reader:  # an independent reader opens the finalized bag
        times = [t for _, t, _ in reader.messages()]
    assert len(times) == 20
    # log_time is the node clock: /clock's 1000 + k s, not the wall time
    assert [t // 1_000_000_000 for t in times] == [1000 + k for k in range(20)]
    files = rosbag.read_metadata_file(out)["files"]
    assert [(f["path"], f["message_count"]) for f in files] == [("simtime_0.mcap", 10), ("simtime_1.mcap", 10)]


def test_sigkill_then_reindex_recovers_every_complete_chunk(tmp_path):
    out = tmp_path / "killed"
    params = {"output": str(out), "topics": ["/kill/chatter"], "chunk_size": 4096}
    sent = [String(data=f"{k:04d} " + "x" * 300) for k in range(60)]
    with rosproc.listening(name="kill_source") as listener:
        chatter = listener.publisher("/kill/chatter", String, RELIABLE)
        with rosproc.running_node("recorder", params=params) as process:
            wait_subscribed(listener, ["/kill/chatter"])
            for msg in sent:
                chatter.publish(msg)
                time.sleep(0.002)
            assert wait_recorded(listener, {"/kill/chatter": 60})["/kill/chatter"] == 60
            process.kill()
            process.wait()
    with pytest.raises(rosbag.TruncatedBagError, match="killed_0.mcap"):
        rosbag.Bag(out)
    metadata, (recovery,) = rosbag.reindex(out)
    with RosbagsReader(out) as reader:
        recovered = [deserialize_message(raw, String) for _, _, raw in reader.messages()]
    # every finished 4 KiB chunk is kept: only the one being built (< 13 messages of 320 B) is lost
    assert recovered == sent[: len(recovered)]
    assert len(sent) - 13 <= len(recovered) == metadata["message_count"] == recovery.messages_kept
    assert recovery.chunks_kept >= 3


def timing_bag(path) -> np.ndarray:
    """40 messages at irregular intervals of 20..60 ms; their log times [ns]."""
    intervals = np.random.default_rng(6).uniform(0.020, 0.060, 39)
    times = T0 + np.concatenate([[0], np.cumsum(intervals * 1e9)]).astype(np.int64)
    with rosbag.BagWriter(path) as writer:
        writer.add_topic("/timing", "std_msgs/msg/String", [rosbag.qos_profile()])
        for k, t in enumerate(times):
            writer.write("/timing", serialize_message(String(data=str(k))), int(t))
    return times


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_playback_intervals_follow_the_recorded_ones_divided_by_rate(tmp_path, rate):
    times = timing_bag(tmp_path / "timing")
    # delay: the player's side of the DDS match can complete before the listener's side
    params = {"bag": str(tmp_path / "timing"), "rate": rate, "wait_for_subscribers": 1, "delay": 0.2}
    with rosproc.listening(name=f"timing_{int(rate)}") as listener:
        listener.subscribe("/timing", String, RELIABLE)
        with rosproc.running_node("player", params=params) as process:
            received = listener.wait_for_count("/timing", 40, 15.0)
            process.wait(10)
        arrivals = np.array(listener.receive_times["/timing"])
    assert [m.data for m in received] == [str(k) for k in range(40)]
    played, recorded = np.diff(arrivals), np.diff(times) / 1e9
    error = np.abs(played - recorded / rate)
    assert np.median(error) < 0.005, f"interval errors [ms]: {np.round(error * 1e3, 2)}"
    assert np.median(played / recorded) == pytest.approx(1 / rate, rel=0.05)


def publish_demo(listener: rosproc.Listener, frames: int = 20) -> dict[str, int]:
    """The graph's topics (docs/design.md) at 25 Hz from the test process (plus one latched message); counts."""
    publishers = {t: listener.publisher(t, message_class, RELIABLE if t != "/latched" else LATCHED)
                  for t, message_class in (("/camera/image_raw", Image), ("/camera/camera_info", CameraInfo),
                                           ("/target/pose", PoseStamped), ("/latched", String))}
    makers = {t: make for t, (_, make, _) in TOPICS.items()}
    publishers["/latched"].publish(makers["/latched"](0))
    wait_subscribed(listener, list(publishers))
    for k in range(frames):
        for topic in ("/camera/image_raw", "/camera/camera_info", "/target/pose"):
            publishers[topic].publish(makers[topic](k))
        time.sleep(0.04)
    return {"/camera/image_raw": frames, "/camera/camera_info": frames, "/target/pose": frames, "/latched": 1}


def test_replay_while_recording_gives_byte_identical_payloads_per_topic(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    play = {"bag": str(first), "qos_reliability": "reliable", "qos_depth": 100, "wait_for_subscribers": 1}
    with rosproc.listening(name="roundtrip_source") as listener:
        with rosproc.running_node("recorder", params={"output": str(first), "topics": list(TOPICS)}) as recorder:
            counts = publish_demo(listener)
            assert wait_recorded(listener, counts) == counts
            assert rosproc.stop(recorder) == exit_status.SIGINT
    with rosproc.listening(name="roundtrip_probe") as listener:
        with rosproc.running_node("recorder", params={"output": str(second), "topics": list(TOPICS)}) as recorder:
            with rosproc.running_node("player", params=play) as player:
                assert player.wait(20) == 0
            assert wait_recorded(listener, counts) == counts
            assert rosproc.stop(recorder) == exit_status.SIGINT
    with rosbag.Bag(first) as recorded, rosbag.Bag(second) as replayed:
        original = {t: [m.data for m in recorded.messages([t])] for t in TOPICS}
        again = {t: [m.data for m in replayed.messages([t])] for t in TOPICS}
        durability = {t.name: t.offered_qos_profiles[0]["durability"] for t in replayed.topics}
    assert {t: len(v) for t, v in original.items()} == counts
    assert again == original
    assert durability["/latched"] == "transient_local" and durability["/target/pose"] == "volatile"


def test_player_plays_a_bare_mcap_written_by_rosbags(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    writer = RosbagsWriter(tmp_path / "rosbags", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connection = writer.add_connection("/rosbags/chatter", "std_msgs/msg/String", typestore=store)
    for k in range(10):
        msg = store.types["std_msgs/msg/String"](data=f"from rosbags {k}")
        writer.write(connection, T0 + k * 20_000_000, store.serialize_cdr(msg, "std_msgs/msg/String"))
    writer.close()
    (mcap_file,) = (tmp_path / "rosbags").glob("*.mcap")
    params = {"bag": str(mcap_file), "wait_for_subscribers": 1}
    with rosproc.listening(name="rosbags_probe") as listener:
        listener.subscribe("/rosbags/chatter", String, RELIABLE)
        with rosproc.running_node("player", params=params) as player:
            received = listener.wait_for_count("/rosbags/chatter", 10, 10.0)
            assert player.wait(10) == 0
    assert [m.data for m in received] == [f"from rosbags {k}" for k in range(10)]


def test_pause_holds_playback_and_resume_releases_it(tmp_path):
    times = timing_bag(tmp_path / "paused")
    params = {"bag": str(tmp_path / "paused"), "start_paused": True, "rate": 4.0, "wait_for_subscribers": 1}
    with rosproc.listening(name="pause_probe") as listener:
        listener.subscribe("/timing", String, RELIABLE)
        with rosproc.running_node("player", params=params) as player:
            assert listener.wait_for(lambda: listener.node.count_publishers("/timing") >= 1, 10.0)
            assert trigger(listener, "/player/is_paused").success
            time.sleep(0.5)
            assert listener.received("/timing") == []
            assert trigger(listener, "/player/resume").success
            assert not trigger(listener, "/player/is_paused").success
            received = listener.wait_for_count("/timing", len(times), 10.0)
            assert player.wait(10) == 0
    assert [m.data for m in received] == [str(k) for k in range(len(times))]


def test_clock_follows_bag_time_and_remap_and_topics_select_what_is_played(tmp_path):
    with rosbag.BagWriter(tmp_path / "two") as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String", [rosbag.qos_profile()])
        writer.add_topic("/ignored", "std_msgs/msg/String", [rosbag.qos_profile()])
        writer.add_topic("/fast", "std_msgs/msg/String", [rosbag.qos_profile()])
        for k in range(25):
            writer.write("/chatter", serialize_message(String(data=f"c{k}")), T0 + k * 40_000_000)
            writer.write("/ignored", serialize_message(String(data=f"i{k}")), T0 + k * 40_000_000 + 1)
        # 200 Hz, faster than /clock: /clock must keep its own 50 Hz, not follow the messages
        for k in range(192):
            writer.write("/fast", serialize_message(String(data=f"f{k}")), T0 + k * 5_000_000 + 2)
    params = {"bag": str(tmp_path / "two"), "topics": ["/chatter", "/fast"], "clock": 50.0, "wait_for_subscribers": 1}
    with rosproc.listening(name="remap_probe") as listener:
        for topic in ("/renamed", "/chatter", "/ignored", "/fast"):
            listener.subscribe(topic, String, RELIABLE)
        listener.subscribe("/clock", Clock, 10)
        with rosproc.running_node("player", params=params, remaps={"/chatter": "/renamed"}) as player:
            received = listener.wait_for_count("/renamed", 25, 10.0)
            fast = listener.wait_for_count("/fast", 192, 10.0)
            assert player.wait(10) == 0
        clocks = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in listener.received("/clock")]
    assert [m.data for m in received] == [f"c{k}" for k in range(25)]
    assert [m.data for m in fast] == [f"f{k}" for k in range(192)]
    assert listener.received("/chatter") == [] and listener.received("/ignored") == []
    assert len(clocks) >= 20  # ~1 s at 50 Hz
    assert clocks == sorted(clocks) and T0 <= clocks[0] and clocks[-1] <= T0 + 1_100_000_000
    # /clock at the requested 50 Hz (20 ms of bag time apart at rate 1), not once per message
    span = (clocks[-1] - clocks[0]) / 1e9
    assert span / (len(clocks) - 1) == pytest.approx(1 / 50.0, rel=0.2), f"{len(clocks)} /clock messages over {span:.3f} s"


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pbvs_ros.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_cli_refuses_a_truncated_bag_and_an_existing_output_naming_them(tmp_path):
    write_demo_bag(tmp_path / "cut", chunk_size=2048)
    path = tmp_path / "cut" / "cut_0.mcap"
    os.truncate(path, path.stat().st_size // 2)
    played = run_cli("bag", "play", str(tmp_path / "cut"))
    assert played.returncode == 1 and str(path) in played.stderr and "truncated" in played.stderr
    recorded = run_cli("bag", "record", "-o", str(tmp_path / "cut"), "/anything")
    # an existing output is a bad value (exit 2), as for `pbvs launch --record`; a damaged bag is a failure (1)
    assert recorded.returncode == exit_status.USAGE and str(tmp_path / "cut") in recorded.stderr and "exists" in recorded.stderr


def chatter_bag(path, n: int = 10, period_ns: int = 20_000_000) -> None:
    with rosbag.BagWriter(path) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String", [rosbag.qos_profile()])
        for k in range(n):
            writer.write("/chatter", serialize_message(String(data=f"c{k}")), T0 + k * period_ns)


def test_loop_repeats_the_bag_and_start_offset_skips_its_beginning(tmp_path):
    chatter_bag(tmp_path / "ten")
    looped = {"bag": str(tmp_path / "ten"), "loop": True, "rate": 2.0, "wait_for_subscribers": 1}
    offset = {"bag": str(tmp_path / "ten"), "start_offset": 0.1, "wait_for_subscribers": 1}  # 5 of 10 at 20 ms
    with rosproc.listening(name="loop_probe") as listener:
        listener.subscribe("/chatter", String, RELIABLE)
        with rosproc.running_node("player", params=looped) as player:
            received = listener.wait_for_count("/chatter", 25, 10.0)
            assert rosproc.stop(player) == exit_status.SIGINT
        listener.subscribe("/offset/chatter", String, RELIABLE)
        with rosproc.running_node("player", params=offset, remaps={"/chatter": "/offset/chatter"}) as player:
            assert player.wait(10) == 0
            skipped = listener.wait_for_count("/offset/chatter", 5, 5.0)
    assert [m.data for m in received[:25]] == [f"c{k % 10}" for k in range(25)]
    assert [m.data for m in skipped] == [f"c{k}" for k in range(5, 10)]


def test_cli_record_and_play_turn_flags_into_node_parameters(tmp_path):
    out = tmp_path / "cli"
    record = [sys.executable, "-m", "pbvs_ros.cli", "bag", "record", "-o", str(out), "--all",
              "-x", "/rosout|/parameter_events", "--compression", "zstd"]
    with rosproc.listening(name="cli_probe") as listener:
        chatter = listener.publisher("/cli/chatter", String, RELIABLE)
        recorder = subprocess.Popen(record, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_subscribed(listener, ["/cli/chatter"])
            for k in range(10):
                chatter.publish(String(data=f"cli {k}"))
                time.sleep(0.01)
            assert wait_recorded(listener, {"/cli/chatter": 10}) == {"/cli/chatter": 10}
        finally:
            assert rosproc.stop(recorder) == exit_status.SIGINT
        listener.subscribe("/cli/renamed", String, RELIABLE)
        played = run_cli("bag", "play", str(out), "--remap", "/cli/chatter:=/cli/renamed", "--rate", "4", "--wait-for-subscribers", "1")
        assert played.returncode == 0, played.stderr
        received = listener.wait_for_count("/cli/renamed", 10, 5.0)
    assert [m.data for m in received] == [f"cli {k}" for k in range(10)]
    with open(out / "cli_0.mcap", "rb") as stream:
        assert {i.compression for i in make_reader(stream).get_summary().chunk_indexes} == {"zstd"}
