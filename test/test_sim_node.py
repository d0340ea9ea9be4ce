"""The `sim` node in its own process, seen over DDS: topics, frames, stamps, lockstep, refusals."""
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros import names, scenario

from pbvs_ros.control import se3
from pbvs_ros.msgconv import array_to_twist, pose_to_matrix
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.target import TargetModel
from rosproc import Listener, listening, running_node

pytestmark = pytest.mark.dds

TOPICS = [
    (names.IMAGE, Image),
    (names.CAMERA_INFO, CameraInfo),
    (names.JOINT_STATES, JointState),
    (names.TRUE_POSE, PoseStamped),
    (names.CLOCK, Clock),
]
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
INITIAL = scenario.load("paper-exp").c_M_o  # the sim's default scenario: the paper's initial pose
CARTESIAN6_JOINTS = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def as_array(image: Image) -> np.ndarray:
    return np.frombuffer(bytes(image.data), np.uint8).reshape(image.height, image.width)


def blob_barycenters(image: np.ndarray, around: np.ndarray, half: int = 10) -> np.ndarray:
    """Intensity-weighted barycenter (u, v) of the pixels within `half` of each expected point (N, 2)."""
    out = []
    for u, v in around:
        u0, v0 = int(round(u)) - half, int(round(v)) - half
        window = image[v0 : v0 + 2 * half + 1, u0 : u0 + 2 * half + 1].astype(float)
        vv, uu = np.mgrid[v0 : v0 + window.shape[0], u0 : u0 + window.shape[1]]
        out.append([(uu * window).sum() / window.sum(), (vv * window).sum() / window.sum()])
    return np.array(out)


def listen(listener: Listener) -> None:
    for topic, msg_type in TOPICS:
        listener.subscribe(topic, msg_type, RELIABLE)


@pytest.fixture(scope="module")
def free_run(tmp_path_factory):
    """Messages of a free-running sim (its first ~1.5 s), collected once for the topic tests."""
    log = str(tmp_path_factory.mktemp("sim") / "sim.log")
    with listening(name="free_run_listener") as listener:
        listen(listener)
        with running_node("sim", params={"lockstep": False, "max_frames": 30}, log_path=log) as process:
            listener.wait_for_count(names.TRUE_POSE, 30, timeout=30.0)
            process.wait(30.0)
        yield {topic: listener.received(topic) for topic, _ in TOPICS}


def test_sim_publishes_every_topic_with_frames_and_one_stamp_per_frame(free_run):
    images, infos, truths = free_run[names.IMAGE], free_run[names.CAMERA_INFO], free_run[names.TRUE_POSE]
    assert len(images) == len(infos) == len(truths) == 30
    for image, info, truth in zip(images, infos, truths):
        assert image.header.frame_id == info.header.frame_id == truth.header.frame_id == "camera_optical_frame"
        assert image.header.stamp == info.header.stamp == truth.header.stamp
        assert image.encoding == "mono8" and (image.width, image.height, image.step) == (640, 480, 640)
    stamps = [stamp_ns(image.header.stamp) for image in images]
    assert stamps == [k * 40_000_000 for k in range(30)]  # sim time from 0, 25 Hz
    assert [stamp_ns(c.clock) for c in free_run[names.CLOCK]] == stamps
    joints = free_run[names.JOINT_STATES]
    assert [stamp_ns(j.header.stamp) for j in joints] == stamps
    assert list(joints[0].name) == CARTESIAN6_JOINTS and len(joints[0].position) == 6


def test_camera_info_is_plumb_bob_with_k_equal_to_p_left_block(free_run):
    info = free_run[names.CAMERA_INFO][0]
    K, P = np.reshape(info.k, (3, 3)), np.reshape(info.p, (3, 4))
    assert info.distortion_model == "plumb_bob" and list(info.d) == [0.0] * 5
    assert np.array_equal(K, P[:, :3]) and np.array_equal(P[:, 3], np.zeros(3))
    assert np.array_equal(K, CameraIntrinsics().K)


def test_leds_appear_where_camera_info_and_true_pose_project_them(free_run):
    model = TargetModel.default()
    for image, info, truth in list(zip(*(free_run[t] for t in (names.IMAGE, names.CAMERA_INFO, names.TRUE_POSE))))[::10]:
        K = CameraIntrinsics.from_K(np.reshape(info.k, (3, 3)), info.width, info.height)
        c_M_o = pose_to_matrix(truth.pose)
        expected = project(K, model.points @ c_M_o[:3, :3].T + c_M_o[:3, 3])
        measured = blob_barycenters(as_array(image), expected)
        assert np.abs(measured - expected).max() < 0.2


def test_free_run_true_pose_is_the_scenario_initial_pose_when_no_command(free_run):
    c_M_o = pose_to_matrix(free_run[names.TRUE_POSE][-1].pose)
    translation, rotation = se3.pose_error(c_M_o, INITIAL)
    assert translation < 1e-6 and rotation < 1e-6


def run_lockstep_controller(c_T: np.ndarray, frames: int, log: str, seed: int = 5) -> tuple[list, list]:
    """Act as the controller: answer each frame with c_T stamped with its stamp; (images, truths)."""
    params = {"lockstep": True, "lockstep_timeout": 5.0, "max_frames": frames, "noise_stddev": 2.0, "seed": seed}
    with listening(name="lockstep_controller") as listener:
        listen(listener)
        publisher = listener.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
        answered = 0
        with running_node("sim", params=params, log_path=log) as process:
            deadline = time.monotonic() + 60.0
            while answered < frames and time.monotonic() < deadline:
                images = listener.received(names.IMAGE)
                if len(images) > answered:
                    msg = TwistStamped()
                    msg.header.stamp, msg.header.frame_id = images[answered].header.stamp, "camera_optical_frame"
                    msg.twist = array_to_twist(c_T)
                    publisher.publish(msg)
                    answered += 1
                time.sleep(0.002)
            listener.wait_for_count(names.TRUE_POSE, frames, timeout=10.0)
            process.wait(30.0)
        return listener.received(names.IMAGE), listener.received(names.TRUE_POSE)


def test_lockstep_frames_advance_by_the_answered_twist_and_repeat_exactly(tmp_path):
    c_T = np.array([0.05, -0.02, 0.25, 0.0, 0.1, 0.05])
    runs = [run_lockstep_controller(c_T, 8, str(tmp_path / f"sim{i}.log")) for i in range(2)]
    for images, truths in runs:
        assert len(images) == len(truths) == 8
    # frame k sees the target after k periods of the twist: c_M_o(k) = exp(-k dt c_T) c_M_o(0)
    truths = [pose_to_matrix(t.pose) for t in runs[0][1]]
    for k, c_M_o in enumerate(truths):
        expected = se3.inverse(se3.se3_exp(c_T * 0.04 * k)) @ truths[0]
        translation, rotation = se3.pose_error(c_M_o, expected)
        assert translation < 1e-6 and rotation < 1e-6
    (images_a, truths_a), (images_b, truths_b) = runs
    for a, b in zip(images_a, images_b):
        assert a.header.stamp == b.header.stamp and bytes(a.data) == bytes(b.data)
    for a, b in zip(truths_a, truths_b):
        assert pose_to_matrix(a.pose).tolist() == pose_to_matrix(b.pose).tolist()


def test_lockstep_frame_0_waits_for_a_late_answer_up_to_the_startup_timeout_later_frames_do_not(tmp_path):
    """A pipeline whose first callbacks come late (a loaded machine): frame 0's answer, 1.5 s after
    the frame, still answers it with lockstep_timeout 0.5 s; frame 1's, 1 s late, no longer does."""
    c_T = np.array([0.05, -0.02, 0.25, 0.0, 0.1, 0.05])
    frames, log = 5, tmp_path / "sim.log"
    params = {"lockstep": True, "lockstep_timeout": 0.5, "max_frames": frames}
    delays = {0: 1.5, 1: 1.0}  # [s] after the frame's image
    with listening(name="late_controller") as listener:
        listen(listener)
        publisher = listener.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
        with running_node("sim", params=params, log_path=str(log)) as process:
            answered, seen_at = 0, {}
            deadline = time.monotonic() + 60.0
            while answered < frames and time.monotonic() < deadline and process.poll() is None:
                images = listener.received(names.IMAGE)
                for k in range(len(seen_at), len(images)):
                    seen_at[k] = time.monotonic()
                if answered in seen_at and time.monotonic() >= seen_at[answered] + delays.get(answered, 0.0):
                    msg = TwistStamped()
                    msg.header.stamp, msg.header.frame_id = images[answered].header.stamp, "camera_optical_frame"
                    msg.twist = array_to_twist(-c_T if answered == 1 else c_T)  # frame 1's, if executed, would turn back
                    publisher.publish(msg)
                    answered += 1
                time.sleep(0.002)
            listener.wait_for_count(names.TRUE_POSE, frames, timeout=10.0)
            process.wait(30.0)
        truths = [pose_to_matrix(t.pose) for t in listener.received(names.TRUE_POSE)]
    assert len(truths) == frames
    # frame 0's late twist was executed, frame 1's was not (frame 0's stays in force for
    # command_timeout, 0.2 s of sim time): every frame moved on by the same twist
    for k, c_M_o in enumerate(truths):
        translation, rotation = se3.pose_error(c_M_o, se3.inverse(se3.se3_exp(c_T * 0.04 * k)) @ truths[0])
        assert translation < 1e-6 and rotation < 1e-6, k
    text = log.read_text()
    assert "no command answered frame 0" not in text
    assert "lockstep: no command answered frame 1 within 0.5 s" in text
    assert "/cmd_twist stamped 0.040000000 answers no pending frame: ignored" in text


def test_bad_length_nan_or_wrong_frame_commands_are_refused_and_robot_holds_still(tmp_path):
    log = tmp_path / "sim.log"
    with listening(name="joint_commander") as listener:
        listen(listener)  # the sim starts once an image subscriber is matched
        publisher = listener.publisher(names.JOINT_COMMANDS, Float64MultiArray, RELIABLE)
        with running_node("sim", params={"lockstep": False}, log_path=str(log)):
            first = listener.wait_for_count(names.JOINT_STATES, 3, timeout=30.0)[-1]
            listener.wait_for(lambda: publisher.get_subscription_count() > 0, timeout=10.0)
            for bad in ([0.1] * 5, [0.1, float("nan"), 0.0, 0.0, 0.0, 0.0]):
                for _ in range(5):
                    publisher.publish(Float64MultiArray(data=bad))
                    time.sleep(0.04)
            twists = listener.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
            wrong_frame = TwistStamped()
            wrong_frame.header.frame_id = "base_link"
            wrong_frame.twist = array_to_twist(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
            listener.wait_for(lambda: twists.get_subscription_count() > 0, timeout=10.0)
            for _ in range(5):
                twists.publish(wrong_frame)
                time.sleep(0.04)
            later = listener.received(names.JOINT_STATES)[-1]
            assert stamp_ns(later.header.stamp) > stamp_ns(first.header.stamp)
            assert list(later.position) == list(first.position)
            # a good command does move it
            for _ in range(5):
                publisher.publish(Float64MultiArray(data=[0.2, 0.0, 0.0, 0.0, 0.0, 0.0]))
                time.sleep(0.04)
            moved = listener.received(names.JOINT_STATES)[-1]
    assert moved.position[0] > first.position[0]
    text = log.read_text()
    assert "expected 6 joint velocities" in text and "must be finite" in text and "'base_link'" in text


def test_lockstep_joint_commands_answer_frames_and_integrate_exactly(tmp_path):
    qdot = np.array([0.1, -0.05, 0.02, 0.1, -0.1, 0.2])
    frames = 6
    params = {"lockstep": True, "lockstep_timeout": 5.0, "max_frames": frames}
    with listening(name="joint_lockstep") as listener:
        listen(listener)  # the sim starts once an image subscriber is matched
        publisher = listener.publisher(names.JOINT_COMMANDS, Float64MultiArray, RELIABLE)
        with running_node("sim", params=params, log_path=str(tmp_path / "sim.log")) as process:
            listener.answer_joint_frames(publisher, Float64MultiArray(data=[float(v) for v in qdot]), frames, timeout=60.0)
            process.wait(30.0)
        states = listener.received(names.JOINT_STATES)
    assert len(states) == frames
    q0 = np.array(states[0].position)
    for k, state in enumerate(states):
        assert np.allclose(state.position, q0 + qdot * 0.04 * k, atol=1e-12)
        assert stamp_ns(state.header.stamp) == k * 40_000_000


def test_panda_sim_publishes_its_seven_joints_and_sees_the_scenario_pose(tmp_path):
    with listening(name="panda_listener") as listener:
        listen(listener)
        with running_node("sim", params={"robot": "panda", "max_frames": 2}, log_path=str(tmp_path / "sim.log")) as process:
            listener.wait_for_count(names.TRUE_POSE, 2, timeout=30.0)
            process.wait(30.0)
        joints = listener.received(names.JOINT_STATES)[0]
        truth = pose_to_matrix(listener.received(names.TRUE_POSE)[0].pose)
    assert list(joints.name) == [f"panda_joint{i}" for i in range(1, 8)]
    translation, rotation = se3.pose_error(truth, INITIAL)
    assert translation < 1e-6 and rotation < 1e-6


def test_every_sim_parameter_is_listed_in_config_pbvs_yaml():
    import re

    import yaml

    from pbvs_ros.nodes.sim import PARAMS
    from rosproc import ROOT

    with open(f"{ROOT}/config/pbvs.yaml") as f:
        text = f.read()
    listed = yaml.safe_load(text)["/**/sim"]["ros__parameters"]
    # the per-run ones are listed as comments ("# name: default  # unit"): a node section outranks -p
    section = text.split("\n/**/sim:\n", 1)[1].split("\n\n", 1)[0]
    for name, value in re.findall(r"^\s*#\s*([\w.]+):\s*(\S+)\s+#", section, re.MULTILINE):
        listed[name] = yaml.safe_load(value)
    assert set(listed) == {p.name for p in PARAMS}
    for p in PARAMS:
        if isinstance(p.default, (float, list)):
            assert listed[p.name] == pytest.approx(p.default), p.name
        else:
            assert listed[p.name] == p.default, p.name


@pytest.mark.parametrize("named_reader_present", [False, True])
def test_frame_0_waits_for_a_named_reader_not_for_any_subscriber(named_reader_present, tmp_path):
    # a stray subscriber (a Foxglove bridge, say) on the same topic must not stand in for the named one
    log = tmp_path / "sim.log"
    params = {"lockstep": False, "max_frames": 2, "startup_timeout": 3.0,
              "startup_readers": ["/sim/target_pose_true@truth_reader"]}
    with listening(name="stray_reader") as stray:
        listen(stray)
        named = Listener("truth_reader") if named_reader_present else None
        if named is not None:
            named.subscribe(names.TRUE_POSE, PoseStamped, RELIABLE)
        try:
            with running_node("sim", params=params, log_path=str(log)) as process:
                assert process.wait(30.0) == 0
        finally:
            if named is not None:
                named.close()
    text = log.read_text()
    warned = "startup: starting without /sim/target_pose_true (no subscription of node truth_reader)" in text
    assert warned != named_reader_present, text


def test_one_command_source_followed_another_ignored_by_name_until_the_first_is_silent(tmp_path):
    """Commander A (camera +x, the target's x in the camera falls) first, then B (-x) as well: only A
    moves the robot until it stops, then B does once A has been silent for command_timeout."""
    log = tmp_path / "sim.log"
    a, b = Listener("commander_a"), Listener("commander_b")
    try:
        with listening(name="watcher") as listener:
            listen(listener)
            with running_node("sim", params={"lockstep": False}, log_path=str(log)):
                listener.wait_for_count(names.TRUE_POSE, 3, timeout=30.0)
                pub_a = a.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
                pub_b = b.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
                assert listener.wait_for(lambda: pub_a.get_subscription_count() > 0 and pub_b.get_subscription_count() > 0, 10.0)

                def twist(vx: float) -> TwistStamped:
                    msg = TwistStamped()
                    msg.header.frame_id = "camera_optical_frame"
                    msg.twist = array_to_twist(np.array([vx, 0.0, 0.0, 0.0, 0.0, 0.0]))
                    return msg

                def target_x() -> float:
                    return listener.received(names.TRUE_POSE)[-1].pose.position.x

                def drive(seconds: float, *publishers) -> None:
                    end = time.monotonic() + seconds
                    while time.monotonic() < end:
                        for publisher, vx in publishers:
                            publisher.publish(twist(vx))
                        time.sleep(0.02)

                drive(0.3, (pub_a, 0.1))  # A is heard first
                x0 = target_x()
                drive(1.0, (pub_a, 0.1), (pub_b, -0.1))
                x1 = target_x()
                assert x1 < x0 - 0.05  # A alone: -0.1 m/s; A and B in turn would cancel out
                drive(1.0, (pub_b, -0.1))  # A silent: B is followed after command_timeout (0.2 s)
                x2 = target_x()
                assert x2 > x1 + 0.05
    finally:
        a.close()
        b.close()
    text = log.read_text()
    assert "/cmd_twist from /commander_b ignored: following /commander_a" in text
    assert "/cmd_twist: following /commander_b" in text


def test_lockstep_twists_that_answer_no_frame_do_not_keep_the_controller_out(tmp_path):
    """A bag player looping /cmd_twist (stamped 999 s: no frame's), heard before the controller:
    its twists are ignored and not heard, so the controller's answers are followed and executed."""
    c_T = np.array([0.05, -0.02, 0.25, 0.0, 0.1, 0.05])
    frames = 6
    params = {"lockstep": True, "lockstep_timeout": 1.0, "max_frames": frames}
    player = Listener("player")
    try:
        with listening(name="lockstep_controller") as listener:
            listen(listener)
            replayed = player.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
            answers = listener.publisher(names.CMD_TWIST, TwistStamped, RELIABLE)
            with running_node("sim", params=params, log_path=str(tmp_path / "sim.log")) as process:
                assert player.wait_for(lambda: replayed.get_subscription_count() > 0, 20.0)
                old = TwistStamped()
                old.header.stamp.sec, old.header.frame_id = 999, "camera_optical_frame"
                old.twist = array_to_twist(-c_T)
                answered = 0
                deadline = time.monotonic() + 30.0
                while process.poll() is None and time.monotonic() < deadline:
                    replayed.publish(old)
                    images = listener.received(names.IMAGE)
                    if len(images) > answered:
                        msg = TwistStamped()
                        msg.header.stamp, msg.header.frame_id = images[answered].header.stamp, "camera_optical_frame"
                        msg.twist = array_to_twist(c_T)
                        answers.publish(msg)
                        answered += 1
                    time.sleep(0.005)
                listener.wait_for_count(names.TRUE_POSE, frames, timeout=10.0)
            truths = [pose_to_matrix(t.pose) for t in listener.received(names.TRUE_POSE)]
    finally:
        player.close()
    assert len(truths) == frames
    for k, c_M_o in enumerate(truths):  # every frame answered by the controller's twist
        translation, rotation = se3.pose_error(c_M_o, se3.inverse(se3.se3_exp(c_T * 0.04 * k)) @ truths[0])
        assert translation < 1e-6 and rotation < 1e-6, k
