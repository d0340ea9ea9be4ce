"""recorder and player processes under faults, over real DDS: SIGKILL, a full disk, late
publishers, damaged bags, parameter sets that cannot take effect."""
from __future__ import annotations

import json
import os
import signal
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import PoseStamped
from mcap_ros2.reader import read_ros2_messages
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import String

import rosproc
from test_bag import write_demo_bag
from test_bag_damage import chunk_messages, chunk_offsets, flipped, full_disk
from test_recorder_player import RELIABLE, trigger, wait_recorded, wait_subscribed
from pbvs_ros import exit_status, rosbag

pytestmark = pytest.mark.dds
ROOT = rosproc.ROOT


def test_sigkill_loses_at_most_the_last_max_chunk_interval(tmp_path):
    out = tmp_path / "killed"
    # the default 1 MiB chunk is never reached by these 16 kB: only max_chunk_interval closes chunks
    params = {"output": str(out), "topics": ["/kill/chatter"], "max_chunk_interval": 0.5}
    sent = [String(data=f"{k:04d} " + "x" * 100) for k in range(150)]
    rate = 50.0
    with rosproc.listening(name="kill_interval") as listener:
        chatter = listener.publisher("/kill/chatter", String, RELIABLE)
        with rosproc.running_node("recorder", params=params) as process:
            wait_subscribed(listener, ["/kill/chatter"])
            for msg in sent:
                chatter.publish(msg)
                time.sleep(1 / rate)
            assert wait_recorded(listener, {"/kill/chatter": len(sent)})["/kill/chatter"] == len(sent)
            process.kill()
            process.wait()
    metadata, (recovery,) = rosbag.reindex(out)
    with RosbagsReader(out) as reader:
        recovered = [deserialize_message(raw, String) for _, _, raw in reader.messages()]
    assert recovered == sent[: len(recovered)] and len(recovered) == metadata["message_count"]
    # killed ~0.1 s after the last message: at most one interval (0.5 s, 25 messages) plus that
    assert len(recovered) >= len(sent) - int(0.6 * rate) - 5, f"{len(recovered)} of {len(sent)} recovered"


def test_a_recorder_stopped_by_sigint_keeps_every_message_acknowledged_before_the_stop(tmp_path):
    """A burst the recorder is still taking when Ctrl-C comes, while another topic goes on live:
    DDS acknowledged every message of the burst to its publisher on reception (it will not send
    them again), so the bag must hold them all, in order; the live topic's messages after the
    stop end that topic's drain, not the burst's."""
    out = tmp_path / "burst"
    log = tmp_path / "recorder.log"
    burst = 20_000
    params = {"output": str(out), "topics": ["/burst/chatter", "/burst/live"], "qos_depth": burst}
    qos = QoSProfile(depth=burst, reliability=ReliabilityPolicy.RELIABLE)
    sent = [String(data=f"{k:05d}") for k in range(burst)]
    with rosproc.listening(name="burst_stop") as listener:
        chatter = listener.publisher("/burst/chatter", String, qos)
        live = listener.publisher("/burst/live", String, RELIABLE)
        with rosproc.running_node("recorder", params=params, log_path=str(log)) as process:
            wait_subscribed(listener, ["/burst/chatter", "/burst/live"])
            assert listener.wait_for(lambda: chatter.get_subscription_count() >= 1 and live.get_subscription_count() >= 1, 10.0)
            going = threading.Event()

            def publish_live() -> None:
                while not going.wait(0.01):  # 100 Hz, through the stop
                    live.publish(String(data="live"))

            ticker = threading.Thread(target=publish_live, daemon=True)
            ticker.start()
            try:
                for msg in sent:
                    chatter.publish(msg)
                assert chatter.wait_for_all_acked(Duration(seconds=30)), "the recorder did not acknowledge the burst"
                process.send_signal(signal.SIGINT)
                assert process.wait(timeout=30) == exit_status.SIGINT
            finally:
                going.set()
                ticker.join()
    with RosbagsReader(out) as reader:
        recorded = [deserialize_message(raw, String) for connection, _, raw in reader.messages() if connection.topic == "/burst/chatter"]
    assert recorded == sent, f"{len(recorded)} of {burst} in the bag"
    text = log.read_text()
    # the burst was still being taken at the signal (else this test shows nothing), and not cut short
    assert re.search(r"took [1-9][0-9]* messages received before the stop", text), text[-2000:]
    assert "stopped taking what was received before the stop" not in text


@pytest.fixture
def small_disk(tmp_path):
    yield from full_disk(tmp_path)


def test_a_full_disk_fails_the_launch_and_closes_the_bag_with_what_was_written(small_disk, tmp_path):
    disk, limit = small_disk
    out = disk / "run"
    logs = tmp_path / "logs"
    launch = [sys.executable, "-m", "pbvs_ros.cli", "launch", "--record", str(out), "--max-iterations", "30",
              "--json", "--log-dir", str(logs)]
    done = subprocess.run(launch, cwd=ROOT, capture_output=True, text=True, timeout=180, preexec_fn=limit)
    assert done.returncode == 1, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and "recording failed" in done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["recording"]["ok"] is False and summary["recording"]["lost"] > 0
    # what never reached the recorder is told apart from what it failed to write
    assert isinstance(summary["recording"]["dropped"], dict) and isinstance(summary["recording"]["missed"], dict)
    # the bag is closed: metadata.yaml matches the MCAP, which both outside readers read in full
    metadata = rosbag.read_metadata_file(out)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in metadata["topics_with_message_count"]}
    with RosbagsReader(out) as reader:
        by_rosbags: dict[str, int] = {}
        for connection, _, _ in reader.messages():
            by_rosbags[connection.topic] = by_rosbags.get(connection.topic, 0) + 1
    by_mcap: dict[str, int] = {}
    for path in sorted(out.glob("*.mcap")):
        with open(path, "rb") as stream:
            for m in read_ros2_messages(stream):
                by_mcap[m.channel.topic] = by_mcap.get(m.channel.topic, 0) + 1
    assert {t: n for t, n in counts.items() if n} == by_rosbags == by_mcap
    assert metadata["message_count"] == sum(by_rosbags.values()) > 0
    assert "/camera/image_raw" in by_rosbags
    # the failure is logged once per topic that lost messages, with its counts
    log = (logs / "recorder.log").read_text()
    lost_topics = re.findall(r"recording failed: (/\S+): (\d+) messages in the bag, (\d+) lost so far", log)
    assert lost_topics and len({t for t, _, _ in lost_topics}) == len(lost_topics)
    assert all(int(n) == counts.get(t, 0) for t, n, _ in lost_topics)


def test_the_standalone_recorder_subscribes_to_every_topic_of_a_graph_started_after_it(tmp_path):
    """DDS discovery shows the publishers of processes started together up to seconds late (1.6 s
    measured for 3 of 5, about 3 s at worst: Fast DDS's announcement period): a run of 120 frames
    at 25 Hz of wall time (4.8 s) that never converges (tolerances of 1e-9) outlasts that, and
    every topic must be recorded. Not in lockstep, where 120 frames can take under a second."""
    out = tmp_path / "all"
    record = [sys.executable, "-m", "pbvs_ros.cli", "bag", "record", "-a", "-o", str(out), "-x", "/rosout|/parameter_events"]
    recorder = subprocess.Popen(record, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with rosproc.listening(name="recorder_probe") as probe:  # spinning, on a graph with none of the run's topics
            assert probe.wait_spinning(["/recorder"], 60.0)
        launch = [sys.executable, "-m", "pbvs_ros.cli", "launch", "--realtime", "--max-iterations", "120", "--json",
                  "--translation-tolerance", "1e-9", "--rotation-tolerance-deg", "1e-9"]
        done = subprocess.run(launch, cwd=ROOT, capture_output=True, text=True, timeout=180)
        assert json.loads(done.stdout.strip().splitlines()[-1])["iterations"] >= 120, done.stderr[-2000:]
    finally:
        assert rosproc.stop(recorder) == exit_status.SIGINT
    # the truth: every topic the launcher's own recorder holds in the sample recording
    with rosbag.Bag(Path(ROOT) / "bags" / "sample_demo") as sample:
        expected = {t.name for t in sample.topics} - {"/rosout", "/parameter_events"}
        silent = {t.name for t in sample.topics if t.message_count == 0}
    with RosbagsReader(out) as reader:
        recorded = {c.topic for c in reader.connections}
        with_messages = {c.topic for c, _, _ in reader.messages()}
    assert expected <= recorded, sorted(expected - recorded)
    assert expected - silent <= with_messages, sorted(expected - silent - with_messages)


def test_messages_published_before_the_subscription_are_reported_missed(tmp_path):
    out = tmp_path / "late"
    with rosproc.listening(name="late_source") as listener:
        chatter = listener.publisher("/late/chatter", String, RELIABLE)
        for k in range(5):  # nobody records these
            chatter.publish(String(data=f"early {k}"))
        with rosproc.running_node("recorder", params={"output": str(out), "topics": ["/late/chatter"]}):
            wait_subscribed(listener, ["/late/chatter"])
            for k in range(5):
                chatter.publish(String(data=f"late {k}"))
                time.sleep(0.01)
            assert wait_recorded(listener, {"/late/chatter": 5}) == {"/late/chatter": 5}
            status = json.loads(trigger(listener, "/recorder/status").message)
    assert status == {"ok": True, "lost": {}, "error": "", "missed": {"/late/chatter": 5}, "dropped": {}, "untracked": []}
    with RosbagsReader(out) as reader:
        assert [deserialize_message(raw, String).data for _, _, raw in reader.messages()] == [f"late {k}" for k in range(5)]


def recorder_status(listener: rosproc.Listener) -> dict:
    return json.loads(trigger(listener, "/recorder/status").message)


def test_a_burst_overrunning_the_recorders_history_is_reported_dropped_exactly(tmp_path):
    """KEEP_LAST 1 (qos_depth:=1): a sample the recorder has not taken yet is overwritten by the
    next, so a burst faster than the recorder writes leaves gaps in the sequence numbers it takes.
    The truth: what was sent, minus what the bag holds (read by rosbags)."""
    out, log = tmp_path / "burst", tmp_path / "recorder.log"
    topic = "/burst/chatter"
    sent = [String(data=f"{k:05d} " + "x" * 2000) for k in range(3000)]
    with rosproc.listening(name="burst_source") as listener:
        chatter = listener.publisher(topic, String, RELIABLE)
        params = {"output": str(out), "topics": [topic], "qos_depth": 1}
        with rosproc.running_node("recorder", params=params, log_path=str(log)) as process:
            wait_subscribed(listener, [topic])
            # the first message taken alone: a gap before it would count as missed, not dropped
            chatter.publish(sent[0])
            assert wait_recorded(listener, {topic: 1}) == {topic: 1}
            for msg in sent[1:]:
                chatter.publish(msg)
            # the last message always arrives (KEEP_LAST keeps the newest): then every gap is counted
            assert listener.wait_for(lambda: wait_recorded(listener, {})[topic] + recorder_status(listener)["dropped"].get(topic, 0)
                                     >= len(sent), 30.0)
            status = recorder_status(listener)
            assert rosproc.stop(process) == exit_status.SIGINT
    with RosbagsReader(out) as reader:
        recorded = [deserialize_message(raw, String).data for _, _, raw in reader.messages()]
    assert recorded[-1] == sent[-1].data and recorded == sorted(recorded)  # in order, a subsequence of what was sent
    assert status["dropped"] == {topic: len(sent) - len(recorded)} and status["dropped"][topic] > 0
    assert status["missed"] == {} and status["untracked"] == [] and status["ok"]
    # the warnings: each line's count adds up to its running total; the last line has the total
    lines = re.findall(rf"{topic}: (\d+) messages dropped in transport \((\d+) so far\); they are not in the bag", log.read_text())
    assert lines and all(int(total) == sum(int(n) for n, _ in lines[: k + 1]) for k, (_, total) in enumerate(lines))
    assert f"{len(sent) - len(recorded)} messages dropped in transport, not in the bag ({topic}: {len(sent) - len(recorded)})" in log.read_text()


def test_a_paced_publisher_loses_nothing_and_a_topic_of_two_publishers_is_untracked(tmp_path):
    """Nothing dropped at a pace the recorder keeps up with (qos_depth 1000); two publishers on
    one topic number their messages each on its own (interleaved, a false gap per switch): the topic
    is reported untracked, not as dropped messages."""
    out = tmp_path / "paced"
    params = {"output": str(out), "topics": ["/paced/chatter", "/paced/two"], "qos_depth": 1000}
    with rosproc.listening(name="paced_source") as listener:
        chatter = listener.publisher("/paced/chatter", String, RELIABLE)
        first, second = (listener.publisher("/paced/two", String, RELIABLE) for _ in range(2))
        with rosproc.running_node("recorder", params=params):
            wait_subscribed(listener, ["/paced/chatter", "/paced/two"])
            assert listener.wait_for(lambda: recorder_status(listener)["untracked"] == ["/paced/two"], 10.0)
            for k in range(100):
                chatter.publish(String(data=f"paced {k}"))
                (second if k % 4 == 3 else first).publish(String(data=f"two {k}"))
                time.sleep(0.004)  # a pace, not a synchronisation: the counts are waited for below
            counts = wait_recorded(listener, {"/paced/chatter": 100, "/paced/two": 100})
            status = recorder_status(listener)
    assert counts == {"/paced/chatter": 100, "/paced/two": 100}
    assert status == {"ok": True, "lost": {}, "error": "", "missed": {}, "dropped": {}, "untracked": ["/paced/two"]}
    with RosbagsReader(out) as reader:
        assert reader.message_count == 200


def test_play_refuses_a_damaged_zstd_bag_and_skip_damaged_plays_its_intact_chunks(tmp_path):
    write_demo_bag(tmp_path / "z", n=40, chunk_size=1024, compression="zstd")
    source = tmp_path / "z" / "z_0.mcap"
    chunks = chunk_messages(source)
    damaged = tmp_path / "dz"
    damaged.mkdir()
    offset, length = chunk_offsets(source)[3]
    flipped(source, damaged / "dz_0.mcap", offset + length - 8, 5)  # inside the zstd frame
    refused = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bag", "play", str(damaged)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1 and "Traceback" not in refused.stderr
    assert f"{damaged / 'dz_0.mcap'}: chunk 3 (bytes {offset}.." in refused.stderr
    intact = [m for k, messages in enumerate(chunks) if k != 3 for m in messages if m[0] == "/target/pose"]
    with rosproc.listening(name="skip_probe") as listener:
        listener.subscribe("/target/pose", PoseStamped, RELIABLE)
        played = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bag", "play", str(damaged), "--skip-damaged",
                                 "--topics", "/target/pose", "--rate", "5", "--wait-for-subscribers", "1"],
                                cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert played.returncode == 0, played.stderr[-2000:]
        received = listener.wait_for_count("/target/pose", len(intact), 5.0)
    assert len(received) == len(intact)
    assert f"skipped 1 damaged chunks ({len(chunks[3])} messages)" in played.stderr


def set_and_get(listener: rosproc.Listener, node: str, name: str, value: ParameterValue):
    """(SetParametersResult, the value after) of one parameter set by the standard services."""
    setter = listener.node.create_client(SetParameters, f"/{node}/set_parameters")
    getter = listener.node.create_client(GetParameters, f"/{node}/get_parameters")
    try:
        assert setter.wait_for_service(timeout_sec=10.0) and getter.wait_for_service(timeout_sec=10.0)
        future = setter.call_async(SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
        assert listener.wait_for(future.done, 10.0)
        (result,) = future.result().results
        future = getter.call_async(GetParameters.Request(names=[name]))
        assert listener.wait_for(future.done, 10.0)
        return result, future.result().values[0]
    finally:
        listener.node.destroy_client(setter)
        listener.node.destroy_client(getter)


def string_value(text: str) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=text)


def test_recorder_and_player_parameters_are_refused_read_only_with_restart_the_node(tmp_path):
    write_demo_bag(tmp_path / "p", n=5)
    sets = {
        "recorder": [
            ("compression", string_value("zstd"), "string_value", "none"),
            ("output", string_value(str(tmp_path / "elsewhere")), "string_value", str(tmp_path / "r")),
            ("topics", ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=["/b"]), "string_array_value", ["/a"]),
            ("max_chunk_interval", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=5.0), "double_value", 1.0),
        ],
        "player": [
            ("rate", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=3.0), "double_value", 1.0),
            ("loop", ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False), "bool_value", True),
            ("bag", string_value(str(tmp_path / "other")), "string_value", str(tmp_path / "p")),
        ],
    }
    recorder_params = {"output": str(tmp_path / "r"), "topics": ["/a"]}
    player_params = {"bag": str(tmp_path / "p"), "loop": True}
    refused = []
    with rosproc.listening(name="param_probe") as listener:
        with rosproc.running_node("recorder", params=recorder_params), rosproc.running_node("player", params=player_params):
            for node, rows in sets.items():
                for name, value, field, before in rows:
                    result, after = set_and_get(listener, node, name, value)
                    kept = getattr(after, field)
                    kept = list(kept) if field.endswith("array_value") else kept
                    refused.append((node, name, result.successful, result.reason, kept == before))
    # refused, with the reason naming the parameter and what to do, and the old value kept
    assert all(not ok and reason.startswith(f"{name}: read-only: restart the node") and kept
               for _, name, ok, reason, kept in refused), refused


def test_an_unknown_pbvs_executor_refuses_the_recorder_before_it_creates_its_bag(tmp_path):
    """As for every node, PBVS_EXECUTOR is checked before the node exists: a usage error (exit 2)
    leaves no bag behind (the same command run again would fail on the existing output)."""
    out = tmp_path / "bag"
    env = dict(os.environ, PBVS_EXECUTOR="multi")
    result = subprocess.run([sys.executable, "-m", "pbvs_ros.nodes.recorder", "--ros-args", "-p", "topics:=[/a]",
                             "-p", f"output:={out}"], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == exit_status.USAGE
    assert "PBVS_EXECUTOR must be one of" in result.stderr
    assert not out.exists(), sorted(p.name for p in out.iterdir())
