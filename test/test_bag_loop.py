"""Bags of whole-loop runs: `pbvs launch --record` loses nothing, a replay re-records the same bytes,
a replay into fresh perception nodes gives the recorded poses, `pbvs bag info` of the sample bag.

Every bag is read back by independent readers (rosbags' CDR, mcap_ros2's schema-text decoder).
The replay tests use the committed sample bag (bags/sample_demo, bags/README.md); the recording
test records a fresh run.
"""
from __future__ import annotations

import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PolygonStamped, PoseStamped, TwistStamped
from mcap_ros2.reader import read_ros2_messages
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

import rosproc
from test_recorder_player import wait_recorded
from pbvs_ros import exit_status, graph, rosbag
from pbvs_ros.msgconv import pose_to_matrix
from pbvs_ros.names import CLOCK, resolve
from pbvs_ros.run import GraphRun

pytestmark = pytest.mark.dds
JAZZY = get_typestore(Stores.ROS2_JAZZY)
SAMPLE = Path(rosproc.ROOT) / "bags" / "sample_demo"
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
FRAMES = 30
PERIOD_NS = 40_000_000  # 25 Hz
SIM_TOPICS = (*(resolve(t) for t in graph.SIM_TOPICS), CLOCK)  # outside a namespace: as before
ANSWERS = {"/leds/points": PolygonStamped, "/target/pose": PoseStamped, "/cmd_twist": TwistStamped}
# published by the nodes about themselves (the recorder and player included): not the run's data
NODE_TOPICS = ("/rosout", "/parameter_events")


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def message_stamp(topic: str, msg) -> int:
    return stamp_ns(msg.clock if topic == "/clock" else msg.header.stamp)


def rosbags_messages(path: Path) -> dict[str, list]:
    """{topic: [message]} of a bag directory, deserialized by rosbags' own CDR code."""
    out: dict[str, list] = {}
    with RosbagsReader(path) as reader:
        for connection in reader.connections:
            out.setdefault(connection.topic, [])
        for connection, _, raw in reader.messages():
            out[connection.topic].append(JAZZY.deserialize_cdr(raw, connection.msgtype))
    return out


def mcap_ros2_messages(path: Path) -> dict[str, list]:
    """{topic: [message]} of every .mcap of a bag, decoded by mcap_ros2 from the schema text alone."""
    out: dict[str, list] = {}
    for mcap_file in sorted(path.glob("*.mcap")):
        for decoded in read_ros2_messages(str(mcap_file)):
            out.setdefault(decoded.channel.topic, []).append(decoded.ros_msg)
    return out


def test_launch_record_holds_every_message_of_every_frame(tmp_path):
    """A lockstep run of FRAMES frames: one message per frame on each sim topic, one per answered
    frame on each pipeline topic, against the frames the sim published and what a second
    subscriber (the run's monitor node) received."""
    out = tmp_path / "run"
    answered: dict[str, list[int]] = {topic: [] for topic in ANSWERS}

    def listen(node) -> None:
        for topic, msg_type in ANSWERS.items():
            node.create_subscription(msg_type, topic, lambda msg, t=topic: answered[t].append(stamp_ns(msg.header.stamp)), RELIABLE)

    # max_frames: the sim stops by itself after a complete frame and drains; the run then stops the
    # pipeline and waits until the recorder's counts settle before stopping it. A long lockstep
    # timeout: on a loaded machine a late answer still answers its frame.
    sim = {"max_frames": FRAMES, "lockstep_timeout": 10.0}
    # frame 0 also waits for the monitor node's own subscriptions to the answers
    monitor = tuple(f"{topic}@{graph.MONITOR_NODE}" for topic in ANSWERS)
    spec = graph.RunSpec(law="screw", theta_x_deg=15.0, record=str(out), overrides={"sim": sim}, extra_readers=monitor)
    with GraphRun(spec, tmp_path / "logs", on_node=listen) as run:
        process = run.processes.running["sim"]
        assert run.wait_until(lambda: process.poll() is not None, timeout=90), "the sim did not finish its frames"
        assert process.returncode == 0
    published = [k * PERIOD_NS for k in range(FRAMES)]
    assert [round(t * 1e9) for t, _ in run.progress.history] == published  # the monitor saw each frame
    assert all(stamps == published for stamps in answered.values()), answered  # lockstep: every frame answered

    by_rosbags, by_mcap = rosbags_messages(out), mcap_ros2_messages(out)
    for topic in SIM_TOPICS:
        assert [message_stamp(topic, m) for m in by_rosbags[topic]] == published, topic
        assert [message_stamp(topic, m) for m in by_mcap[topic]] == published, topic
    for topic, stamps in answered.items():
        assert [message_stamp(topic, m) for m in by_rosbags[topic]] == stamps, topic
        assert [message_stamp(topic, m) for m in by_mcap[topic]] == stamps, topic
    # one status and one task error per pose answered; the status names the pose's stamp
    assert [v.value for s in by_rosbags["/controller/status"] for v in s.values if v.key == "stamp"] == [
        f"{t // 1_000_000_000}.{t % 1_000_000_000:09d}" for t in answered["/target/pose"]
    ]
    assert len(by_mcap["/controller/task_error"]) == len(answered["/target/pose"])
    # the recorded ground truth is what the monitor received
    truth = [pose_to_matrix(msg.pose) for msg in by_rosbags["/sim/target_pose_true"]]
    np.testing.assert_array_equal(truth, [c_M_o for _, c_M_o in run.progress.history])
    metadata = rosbag.read_metadata_file(out)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in metadata["topics_with_message_count"]}
    assert counts == {topic: len(messages) for topic, messages in by_rosbags.items()}


def played_topics(path: Path) -> list[str]:
    with rosbag.Bag(path) as sample:
        return [t.name for t in sample.topics if t.name not in NODE_TOPICS]


def test_replaying_the_sample_while_recording_gives_the_same_bytes_per_topic(tmp_path):
    again = tmp_path / "again"
    topics = played_topics(SAMPLE)
    with rosbag.Bag(SAMPLE) as sample:
        recorded = {t: [m.data for m in sample.messages([t])] for t in topics}
    assert sum(map(len, recorded.values())) > 500  # the sample is a whole run, not a stub
    play = {"bag": str(SAMPLE), "topics": topics, "rate": 2.0, "qos_depth": 100, "wait_for_subscribers": 1, "delay": 0.3}
    with rosproc.listening(name="roundtrip_probe") as listener:
        with rosproc.running_node("recorder", params={"output": str(again), "topics": topics},
                                  log_path=str(tmp_path / "recorder.log")) as recorder:
            with rosproc.running_node("player", params=play, log_path=str(tmp_path / "player.log")) as player:
                assert player.wait(60) == 0
            counts = {t: len(v) for t, v in recorded.items()}
            assert wait_recorded(listener, counts) == counts
            assert rosproc.stop(recorder) == exit_status.SIGINT
    with rosbag.Bag(again) as replayed:
        assert {t: [m.data for m in replayed.messages([t])] for t in topics} == recorded


def test_the_launch_file_graph_records_frame_0_of_every_topic_without_a_monitor(tmp_path):
    # as `ros2 launch ... record:=DIR` runs it: every process at once, no ground-truth monitor and no
    # wait of the launcher's own; the sim's startup_readers alone hold frame 0 for the recorder
    out = tmp_path / "bag"
    spec = graph.RunSpec(law="screw", record=str(out), monitor=False, overrides={"sim": {"max_frames": FRAMES}})
    run_params = graph.write_run_params(graph.node_parameters(spec), tmp_path / "run_params.yaml")
    processes = graph.Processes()
    try:
        for name in graph.run_nodes(spec):  # the recorder too, with the run's file
            processes.start(name, graph.node_argv(name, run_params), tmp_path / f"{name}.log")
        assert processes.running["sim"].wait(90) == 0
    finally:
        processes.stop_all()
    sim_log = (tmp_path / "sim.log").read_text()
    assert "startup: starting without" not in sim_log, sim_log  # nothing waited for in vain
    by_rosbags = rosbags_messages(out)
    published = [k * PERIOD_NS for k in range(FRAMES)]
    for topic in (*SIM_TOPICS, *ANSWERS):  # lockstep: every frame answered, frame 0 included
        assert [message_stamp(topic, m) for m in by_rosbags[topic]] == published, topic
    status_stamps = [v.value for s in by_rosbags["/controller/status"] for v in s.values if v.key == "stamp"]
    assert status_stamps == [f"{t // 1_000_000_000}.{t % 1_000_000_000:09d}" for t in published]
    assert len(by_rosbags["/controller/task_error"]) == FRAMES


def test_the_large_data_profile_keeps_the_lockstep_graph_whole_with_and_without_it(tmp_path, monkeypatch):
    """config/fastdds_large_data.xml (README, Recording) on the sim, the led_detector and the
    recorder, not on the others: the images go sim -> detector and sim -> recorder between two
    participants with the profile, the answers between participants with and without it. Every
    frame is answered in lockstep and recorded, as without the profile."""
    from pbvs_ros import scenario

    profile = scenario.config_dir() / "fastdds_large_data.xml"
    with_profile = {graph.RECORDER_NODE, "sim", "led_detector"}
    out = tmp_path / "bag"
    spec = graph.RunSpec(law="screw", record=str(out), monitor=False, overrides={"sim": {"max_frames": FRAMES}})
    run_params = graph.write_run_params(graph.node_parameters(spec), tmp_path / "run_params.yaml")
    processes = graph.Processes()
    try:
        for name in graph.run_nodes(spec):
            if name in with_profile:
                monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
            else:
                monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
            processes.start(name, graph.node_argv(name, run_params), tmp_path / f"{name}.log")
        assert processes.running["sim"].wait(90) == 0, (tmp_path / "sim.log").read_text()[-2000:]
    finally:
        processes.stop_all()
    assert set(graph.run_nodes(spec)) > with_profile  # some nodes ran without it
    by_rosbags = rosbags_messages(out)
    published = [k * PERIOD_NS for k in range(FRAMES)]
    for topic in (*SIM_TOPICS, *ANSWERS):
        assert [message_stamp(topic, m) for m in by_rosbags[topic]] == published, topic


def test_replayed_images_into_fresh_perception_nodes_give_the_recorded_poses(tmp_path):
    # config/pbvs.yaml, then the detector's reliable image subscription (a later file's section wins)
    run_params = tmp_path / "replay_params.yaml"
    run_params.write_text(yaml.safe_dump({"led_detector": {"ros__parameters": {"image_qos": "reliable"}}}))
    recorded = rosbags_messages(SAMPLE)
    images = [stamp_ns(m.header.stamp) for m in recorded["/camera/image_raw"]]
    poses = {stamp_ns(m.header.stamp): m for m in recorded["/target/pose"]}
    assert len(images) > 50 and len(poses) >= len(images) - 1
    play = {"bag": str(SAMPLE), "topics": ["/camera/image_raw", "/camera/camera_info", "/clock"],
            "qos_reliability": "reliable", "qos_depth": 100, "wait_for_subscribers": 1, "delay": 1.0}
    processes = graph.Processes()
    try:
        with rosproc.listening(name="replay_probe") as listener:
            listener.subscribe("/target/pose", PoseStamped, RELIABLE)
            for node in ("led_detector", "pose_estimator"):
                processes.start(node, graph.node_argv(node, run_params), tmp_path / f"{node}.log")
            # the detector -> estimator -> probe links are up before the player starts
            assert listener.wait_for(lambda: listener.node.count_publishers("/target/pose") >= 1
                                     and listener.node.count_subscribers("/leds/points") >= 1, 30.0)
            with rosproc.running_node("player", params=play, log_path=str(tmp_path / "player.log")) as player:
                assert player.wait(60) == 0
            fresh = listener.wait_for_count("/target/pose", len(images), 10.0)
        assert not processes.dead(), processes.dead()
    finally:
        processes.stop_all()
    assert [stamp_ns(m.header.stamp) for m in fresh] == images  # every frame answered, in order
    for msg in fresh:
        stamp = stamp_ns(msg.header.stamp)
        if stamp not in poses:  # the last frame of a run stopped at convergence may be unanswered
            continue
        np.testing.assert_allclose(pose_to_matrix(msg.pose), pose_to_matrix(poses[stamp].pose), rtol=0, atol=1e-9)
    assert len([m for m in fresh if stamp_ns(m.header.stamp) in poses]) == len(poses)


def rosbag2_size(n: int) -> str:
    """rosbag2's format_file_size: B, KiB, MiB, ... one decimal beyond bytes."""
    size, units = float(n), ["B", "KiB", "MiB", "GiB", "TiB"]
    index = 0
    while size >= 1024 and index < 4:
        size /= 1024
        index += 1
    return f"{size:.{0 if index == 0 else 1}f} {units[index]}"


def rosbag2_time(ns: int) -> str:
    seconds, rest = divmod(ns, 1_000_000_000)
    return f"{datetime.fromtimestamp(seconds).strftime('%b %d %Y %H:%M:%S')}.{rest:09d} ({seconds}.{rest:09d})"


def test_bag_info_of_the_sample_prints_what_ros2_bag_info_does():
    shown = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bag", "info", str(SAMPLE)],
                           cwd=rosproc.ROOT, capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    fields: dict[str, list[str]] = {}
    label = None
    for line in shown.stdout.splitlines():
        if not line.strip():
            continue
        if not line.startswith(" "):
            label, _, line = line.partition(":")
        fields.setdefault(label, []).append(line.strip())
    files = sorted(SAMPLE.glob("*.mcap"))
    with RosbagsReader(SAMPLE) as reader:  # the expectation, read by rosbags
        # rosbags' span is half-open (last message + 1 ns); rosbag2's duration is last - first
        duration = reader.duration - 1
        expected_topics = [
            f"Topic: {c.topic} | Type: {c.msgtype} | Count: {c.msgcount} | Serialization Format: cdr"
            for c in reader.connections
        ]
        expected = {
            "Files": [f.name for f in files],
            "Bag size": [rosbag2_size(sum(f.stat().st_size for f in files))],
            "Storage id": ["mcap"],
            "ROS Distro": ["jazzy"],
            "Duration": [f"{duration // 10**9}.{duration % 10**9:09d}s"],
            "Start": [rosbag2_time(reader.start_time)],
            "End": [rosbag2_time(reader.start_time + duration)],
            "Messages": [str(reader.message_count)],
        }
    assert {k: fields[k] for k in expected} == expected
    assert sorted(fields["Topic information"]) == sorted(expected_topics)
    assert fields["Service"] == ["0"]


def test_a_recorder_frozen_as_the_run_ends_still_gets_the_sims_last_frames(tmp_path, monkeypatch):
    """The recorder stops taking messages (SIGSTOP) for 1.5 s over the last frames and the sim's
    stop: the samples it missed are sent again only at the writers' next heartbeat, which the sim,
    waiting for its readers' acknowledgements before it exits, still makes."""
    import os
    import signal
    import threading

    # Fast DDS's own heartbeat period (3 s), not the test run's (conftest.py): the wait it is about
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    out = tmp_path / "run"
    spec = graph.RunSpec(law="screw", theta_x_deg=15.0, record=str(out))
    with GraphRun(spec, tmp_path / "logs") as run:
        assert run.wait_until(lambda: run.progress.frames >= 12, timeout=120), "the run did not start"
        recorder = run.processes.running["recorder"].pid
        os.kill(recorder, signal.SIGSTOP)  # the screw law converges at frame 27, the run ends at frame 31
        threading.Timer(1.5, os.kill, (recorder, signal.SIGCONT)).start()
        assert run.wait(max_iterations=200, timeout=120) == exit_status.OK
    frames = [round(t * 1e9) for t, _ in run.progress.history]
    assert run.recording["ok"]
    by_rosbags = rosbags_messages(out)
    image = resolve(graph.SIM_TOPICS[0])
    for topic in SIM_TOPICS:
        recorded = [message_stamp(topic, m) for m in by_rosbags[topic]]
        if topic != image:  # a history of 100: every frame the monitor saw, the last ones included
            assert recorded[:len(frames)] == frames, topic
            continue
        # the image's history is 10 frames: those overwritten while the recorder was frozen are
        # lost, and counted; the last frames are not
        assert frames[-1] in recorded
        published = [k * PERIOD_NS for k in range(recorded[-1] // PERIOD_NS + 1)]
        assert set(recorded) <= set(published)
        assert run.recording["dropped"].get(image, 0) == len(published) - len(recorded), run.recording
