"""Hostile input over DDS: hypothesis-generated messages, valid and invalid, to every node process.

Every generated message (NaN, inf, huge, empty, wrong sizes, encodings, frames and distortion
models, non-unit quaternions, short JointState lists...) goes to a real node, each followed by a
good message that the node must answer as it answered the same one before the fuzz. The node
must stay alive, never reach its last line of defence (an exception in a callback: bad input is
refused with a warning, not a traceback), and the controllers (twist and joint_velocity output,
listened to throughout) never publish a non-finite command or one above their speed limits.
Runs are reproducible: derandomized hypothesis (stamps relative to the wall clock), no shrinking
(each example costs DDS round trips).
"""
import math
import time
from collections import Counter

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from rclpy.clock import Clock
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from pbvs_ros.control import se3
from pbvs_ros.msgconv import array_to_twist, matrix_to_pose, pose_to_matrix, twist_to_array
from pbvs_ros.robot.kinematics import RobotModel
from pbvs_ros.robot.urdf import ROBOTS
from rosproc import listening, running_node, settled
from test_perception_nodes import CAMERA, INITIAL, MODEL, camera_info
from test_labelling import pinhole

pytestmark = pytest.mark.dds

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
FRAME = "camera_optical_frame"
PANDA = ROBOTS["panda"]
PANDA_HOME = np.array(PANDA.home)
C_M_O = se3.transform(se3.so3_exp([0.05, -0.1, 0.02]), [-0.253, -0.101, 1.5])  # a pose the controllers servo from
MAX_LINEAR, MAX_ANGULAR = 1.0, 1.99  # the controllers' default speed limits [m/s, rad/s]
ANSWER_TIMEOUT = 3.0  # [s] for a good message's answer (repeated every RETRY s)
RETRY = 0.05
FUZZ = settings(max_examples=150, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate],
                suppress_health_check=list(HealthCheck), database=None)

# --- hostile values -------------------------------------------------------------------------------

SPECIAL = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-308, 5e-324, 1e200, -1e200, 1e-12]
float64s = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True), st.floats(-10.0, 10.0))
float32s = st.one_of(st.sampled_from([0.0, math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-38]),
                     st.floats(width=32, allow_nan=True, allow_infinity=True), st.floats(-1000.0, 1000.0, width=32))
texts = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)
other_frames = st.one_of(st.sampled_from(["", "base_link", "camera_link", FRAME.upper(), FRAME + " "]), texts)
# the camera frame two times in three, so that most messages pass that rule and reach the next ones
frames = st.sampled_from([True, True, False]).flatmap(lambda camera: st.just(FRAME) if camera else other_frames)
uint32s = st.one_of(st.sampled_from([0, 1, 2**31 - 1, 2**31, 2**32 - 1]), st.integers(0, 2**32 - 1))


def now_stamp() -> Time:
    return Clock().now().to_msg()


@st.composite
def stamps(draw) -> Time:
    """Any Time: now (half the time), zero, in the past or the future, a non-normalised nanosec."""
    kind = draw(st.sampled_from(["now"] * 4 + ["zero", "any", "past", "future"]))
    if kind == "zero":
        return Time()
    if kind == "any":
        return Time(sec=draw(st.integers(-2**31, 2**31 - 1)), nanosec=draw(st.integers(0, 2**32 - 1)))
    offset = {"now": 0, "past": -draw(st.integers(1, 10**6)), "future": draw(st.integers(1, 10**6))}[kind]
    stamp = now_stamp()
    return Time(sec=stamp.sec + offset, nanosec=stamp.nanosec)


class Nodes:
    """The node processes under test and the listener that feeds and watches them."""

    def __init__(self, listener, processes: dict, logs) -> None:
        self.listener, self.processes, self.logs = listener, processes, logs
        self.publishers = {}
        self.good_sec = 2**31 - 10**6  # good messages' stamps: a range of their own

    def publisher(self, topic: str, msg_type: type):
        if topic not in self.publishers:
            self.publishers[topic] = self.listener.publisher(topic, msg_type, RELIABLE)
        return self.publishers[topic]

    def next_good_stamp(self) -> Time:
        self.good_sec += 1
        return Time(sec=self.good_sec, nanosec=0)

    def answer(self, publish_good, answered, timeout: float = ANSWER_TIMEOUT):
        """publish_good() every RETRY s until answered() returns a message (not None); that message.

        A retry covers a best-effort sample lost and a good message taken before the good one of
        another topic (no order holds between topics)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            publish_good()
            retry = time.monotonic() + RETRY
            while time.monotonic() < retry:
                found = answered()
                if found is not None:
                    return found
                time.sleep(0.0005)
        return None

    def check_alive_and_quiet(self, *names: str) -> None:
        """Every named node alive; its log without a callback failure (the last line of defence) or traceback."""
        for name in names:
            text = (self.logs / f"{name}.log").read_text()
            assert self.processes[name].poll() is None, f"{name} died:\n{text[-3000:]}"
            failures = [line for line in text.splitlines() if "callback of " in line and " failed: " in line]
            assert not failures, f"{name} reached its last line of defence:\n" + "\n".join(failures[:5])
            assert "Traceback" not in text, text[-3000:]


def _stamp_key(stamp) -> tuple[int, int]:
    return stamp.sec, stamp.nanosec


def _start(name: str, logs, **kwargs):
    return running_node(name, log_path=str(logs / f"{name}.log"), **kwargs)


def _image(width: int, height: int, encoding: str, data: bytes, step: int = 0) -> Image:
    image = Image(width=width, height=height, encoding=encoding, step=step, data=data)
    image.header.stamp, image.header.frame_id = Time(sec=1), FRAME
    return image


def _info(d: list, model: str = "plumb_bob", k_changes: dict | None = None) -> CameraInfo:
    info = camera_info(0)
    info.d, info.distortion_model = d, model
    k = list(info.k)
    for index, value in (k_changes or {}).items():
        k[index] = value
    info.k = k
    return info


def _pose(position, quaternion, frame: str = FRAME) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = now_stamp(), frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quaternion)
    return msg


def _joints(names, positions) -> JointState:
    msg = JointState(name=list(names), position=[float(v) for v in positions])
    msg.header.stamp = now_stamp()
    return msg


def _command_twist(c_T) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = now_stamp(), FRAME
    msg.twist = array_to_twist(np.asarray(c_T, float))
    return msg


# --- perception: led_detector and pose_estimator ----------------------------------------------------

def good_image(stamp: Time) -> Image:
    """64x48 mono8 with one 6x6 LED: one blob for the detector."""
    pixels = np.zeros((48, 64), np.uint8)
    pixels[20:26, 30:36] = 255
    image = Image(height=48, width=64, step=64, encoding="mono8", data=pixels.tobytes())
    image.header.stamp, image.header.frame_id = stamp, FRAME
    return image


def good_points(stamp: Time) -> PolygonStamped:
    """The LEDs of the target at INITIAL as the detector reports them (u, v, area)."""
    uv, z = pinhole(INITIAL)
    areas = np.pi * (CAMERA.fx * MODEL.led_radii / z) ** 2
    msg = PolygonStamped()
    msg.header.stamp, msg.header.frame_id = stamp, FRAME
    msg.polygon.points = [Point32(x=float(u), y=float(v), z=float(a)) for (u, v), a in zip(uv, areas)]
    return msg


class Perception(Nodes):
    """The detector and the estimator, and the good messages they must answer."""

    def answer_image(self, timeout: float = ANSWER_TIMEOUT):
        stamps_sent = set()
        images = self.publisher("/camera/image_raw", Image)

        def publish() -> None:
            stamp = self.next_good_stamp()
            stamps_sent.add(_stamp_key(stamp))
            images.publish(good_image(stamp))

        def answered():
            return next((m for m in reversed(self.listener.received("/fuzz/leds_points")) if _stamp_key(m.header.stamp) in stamps_sent), None)

        return self.answer(publish, answered, timeout)


    def answer_points(self, timeout: float = ANSWER_TIMEOUT):
        """A good CameraInfo then good points until the estimator answers them with the true pose."""
        stamps_sent = set()
        infos, points = self.publisher("/camera/camera_info", CameraInfo), self.publisher("/leds/points", PolygonStamped)

        def publish() -> None:
            stamp = self.next_good_stamp()
            stamps_sent.add(_stamp_key(stamp))
            infos.publish(camera_info(0))
            points.publish(good_points(stamp))

        def answered():
            for pose in reversed(self.listener.received("/fuzz/estimated_pose")):
                if _stamp_key(pose.header.stamp) in stamps_sent:
                    translation, rotation = se3.pose_error(pose_to_matrix(pose.pose), INITIAL)
                    if translation < 1e-5 and rotation < 1e-5:
                        return pose
            return None

        return self.answer(publish, answered, timeout)


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    logs = tmp_path_factory.mktemp("fuzz_perception")
    # outputs remapped: the detector's points do not reach the estimator, nor its poses a controller
    with _start("led_detector", logs, remaps={"/leds/points": "/fuzz/leds_points"}) as detector, \
            _start("pose_estimator", logs, remaps={"/target/pose": "/fuzz/estimated_pose"}) as estimator, \
            listening(name="fuzz_perception") as listener:
        listener.subscribe("/fuzz/leds_points", PolygonStamped, RELIABLE)
        listener.subscribe("/fuzz/estimated_pose", PoseStamped, RELIABLE)
        nodes = Perception(listener, {"led_detector": detector, "pose_estimator": estimator}, logs)
        assert nodes.answer_image(timeout=30.0) is not None, (logs / "led_detector.log").read_text()
        assert nodes.answer_points(timeout=30.0) is not None, (logs / "pose_estimator.log").read_text()
        yield nodes




@st.composite
def images(draw) -> Image:
    """Images of any size, encoding, step and data length (data kept small: a huge header lies)."""
    width = draw(st.one_of(st.integers(0, 24), st.sampled_from([640, 4097, 8000, 2**16, 2**31 - 1, 2**32 - 1])))
    height = draw(st.one_of(st.integers(0, 24), st.sampled_from([480, 4097, 8000, 2**32 - 1])))
    encoding = draw(st.one_of(st.sampled_from(["mono8", "rgb8", "bgr8"]), st.sampled_from(
        ["mono16", "rgba8", "bgra8", "bayer_rggb8", "16UC1", "32FC1", "yuv422", "MONO8", ""]), texts))
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3}.get(encoding, draw(st.integers(1, 4)))
    row = width * channels
    step = draw(st.one_of(st.just(row), st.just(0), st.just(max(row - 1, 0)), st.just(row + 7), uint32s))
    needed = (step or row) * height
    size = draw(st.one_of(st.just(needed), st.just(max(needed - 1, 0)), st.just(needed + 5), st.integers(0, 3000)))
    size = min(size, 20_000)
    fill = draw(st.sampled_from(["zeros", "white", "random", "blob"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    data = {"zeros": np.zeros(size, np.uint8), "white": np.full(size, 255, np.uint8),
            "random": rng.integers(0, 256, size, dtype=np.uint8),
            "blob": (rng.random(size) < 0.05).astype(np.uint8) * 255}[fill]
    image = Image(height=height, width=width, encoding=encoding, step=step, is_bigendian=draw(st.integers(0, 255)),
                  data=data.tobytes())
    image.header.stamp, image.header.frame_id = draw(stamps()), draw(frames)
    return image


@FUZZ
@given(image=images())
@example(image=_image(2, 3, "mono8", bytes([0, 0, 255, 0, 0, 0])))  # the issue's: IndexError in detect
@example(image=_image(8000, 8000, "mono8", bytes(100), 8000))  # the 8000x8000, its header only
@example(image=_image(640, 480, "rgb8", bytes(640 * 480), 640))  # a mono8 step for rgb8
def test_detector_survives_any_image_and_answers_the_next_good_one(perception, image):
    perception.publisher("/camera/image_raw", Image).publish(image)
    answer = perception.answer_image()
    assert answer is not None, "the detector answered no good image after the generated one"
    assert [c for p in answer.polygon.points for c in (p.x, p.y)] == pytest.approx([32.5, 22.5])
    perception.check_alive_and_quiet("led_detector")


@st.composite
def polygons(draw) -> PolygonStamped:
    """Blob lists: arbitrary points, or the true LEDs perturbed (dropped, doubled, moved, NaN'd)."""
    msg = PolygonStamped()
    msg.header.stamp, msg.header.frame_id = draw(stamps()), draw(frames)
    if draw(st.booleans()):
        values = draw(st.lists(st.tuples(float32s, float32s, float32s), max_size=9))
    else:
        truth = good_points(Time()).polygon.points
        values = [(p.x, p.y, p.z) for p in truth]
        for _ in range(draw(st.integers(1, 3))):
            action = draw(st.sampled_from(["drop", "double", "move", "replace", "area", "shuffle"]))
            i = draw(st.integers(0, max(len(values) - 1, 0)))
            if not values:
                break
            if action == "drop":
                values.pop(i)
            elif action == "double":
                values.insert(i, values[i])
            elif action == "move":
                u, v, a = values[i]
                values[i] = (u + draw(st.floats(-50, 50)), v + draw(st.floats(-50, 50)), a)
            elif action == "replace":
                values[i] = (draw(float32s), draw(float32s), draw(float32s))
            elif action == "area":
                values[i] = (values[i][0], values[i][1], draw(float32s))
            else:
                values = draw(st.permutations(values))
    msg.polygon.points = [Point32(x=x, y=y, z=z) for x, y, z in values]
    return msg


@FUZZ
@given(points=polygons())
def test_estimator_survives_any_points_and_answers_the_next_good_ones(perception, points):
    perception.publisher("/leds/points", PolygonStamped).publish(points)
    assert perception.answer_points() is not None, "the estimator gave no true pose for good points after the generated ones"
    perception.check_alive_and_quiet("pose_estimator")


@st.composite
def camera_infos(draw) -> CameraInfo:
    """CameraInfo: K with hostile entries, D of any length and values, any distortion model."""
    msg = camera_info(0)
    msg.header.stamp, msg.header.frame_id = draw(stamps()), draw(frames)
    msg.width, msg.height = draw(st.one_of(st.just(640), uint32s)), draw(st.one_of(st.just(480), uint32s))
    k = list(CAMERA.K.reshape(-1))
    if draw(st.booleans()):
        for index in draw(st.lists(st.integers(0, 8), min_size=1, max_size=3)):
            k[index] = draw(float64s)
    else:
        k = draw(st.lists(float64s, min_size=9, max_size=9))
    msg.k = k
    msg.distortion_model = draw(st.one_of(st.sampled_from(["plumb_bob", "rational_polynomial", "equidistant", "",
                                                           "fisheye", "kannala_brandt", "PLUMB_BOB"]), texts))
    msg.d = draw(st.one_of(st.lists(st.floats(-0.3, 0.3), max_size=20), st.lists(float64s, max_size=20)))
    return msg


@FUZZ
@given(info=camera_infos())
@example(info=_info([0.1]))  # the lengths OpenCV refuses
@example(info=_info([0.1, 0.01, 0.001]))
@example(info=_info([0.01] * 20, "rational_polynomial"))
@example(info=_info([0.01] * 14, "rational_polynomial"))  # accepted: 4, 5, 8, 12, 14
@example(info=_info([0.01] * 12))
@example(info=_info([0.0] * 5, k_changes={0: math.nan}))
@example(info=_info([0.0] * 5, k_changes={4: -800.0}))
def test_estimator_survives_any_camera_info_and_answers_the_next_good_one(perception, info):
    infos, points = perception.publisher("/camera/camera_info", CameraInfo), perception.publisher("/leds/points", PolygonStamped)
    infos.publish(info)
    points.publish(good_points(perception.next_good_stamp()))  # taken with whatever intrinsics are in use
    assert perception.answer_points() is not None, "the estimator gave no true pose with a good camera after the generated one"
    perception.check_alive_and_quiet("pose_estimator")


# --- controller: twist and joint_velocity output -----------------------------------------------------

def good_pose(stamp: Time) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp, FRAME
    msg.pose = matrix_to_pose(C_M_O)
    return msg


def good_joints() -> JointState:
    msg = JointState(name=list(PANDA.joint_names), position=[float(v) for v in PANDA_HOME])
    msg.header.stamp = now_stamp()
    return msg


class Commands:
    """Every command both controllers published, checked as they are read."""

    def __init__(self, listener) -> None:
        self.listener = listener
        self.limits = RobotModel("panda").velocity_limits

    def check_all(self) -> None:
        for msg in self.listener.received("/cmd_twist"):
            c_T = twist_to_array(msg.twist)
            assert np.all(np.isfinite(c_T)), f"non-finite twist {c_T}"
            assert np.linalg.norm(c_T[:3]) <= MAX_LINEAR * (1 + 1e-9), f"twist above {MAX_LINEAR} m/s: {c_T}"
            assert np.linalg.norm(c_T[3:]) <= MAX_ANGULAR * (1 + 1e-9), f"twist above {MAX_ANGULAR} rad/s: {c_T}"
        for msg in self.listener.received("/joint_velocity_controller/commands"):
            qdot = np.array(msg.data)
            assert qdot.shape == (7,) and np.all(np.isfinite(qdot)), f"bad joint command {qdot}"
            assert np.all(np.abs(qdot) <= self.limits * (1 + 1e-9)), f"joint command above the velocity limits: {qdot}"


class Controllers(Nodes):
    """The twist and the joint_velocity controller, and the good messages they must answer."""

    def answer_twist(self, expected: np.ndarray | None, timeout: float = ANSWER_TIMEOUT):
        """The twist answering a good pose stamped now (equal to `expected` when given)."""
        poses, sent = self.publisher("/target/pose", PoseStamped), set()

        def publish() -> None:
            stamp = now_stamp()
            sent.add(_stamp_key(stamp))
            poses.publish(good_pose(stamp))

        def answered():
            for msg in reversed(self.listener.received("/cmd_twist")):
                if _stamp_key(msg.header.stamp) in sent:
                    c_T = twist_to_array(msg.twist)
                    if expected is None or np.allclose(c_T, expected, rtol=0, atol=1e-9):
                        return c_T
            return None

        return self.answer(publish, answered, timeout)


    def answer_qdot(self, expected: np.ndarray | None, timeout: float = ANSWER_TIMEOUT):
        """Joint velocities answering good joint states and a good pose (equal to `expected` when given)."""
        poses, joints = self.publisher("/target/pose", PoseStamped), self.publisher("/joint_states", JointState)
        start = [len(self.listener.received("/joint_velocity_controller/commands"))]

        def publish() -> None:
            start[0] = len(self.listener.received("/joint_velocity_controller/commands"))
            joints.publish(good_joints())
            time.sleep(0.002)  # the joint states first (different topics: no order holds, hence the retries)
            poses.publish(good_pose(now_stamp()))

        def answered():
            for msg in self.listener.received("/joint_velocity_controller/commands")[start[0]:]:
                qdot = np.array(msg.data)
                if np.any(qdot) and (expected is None or (qdot.shape == expected.shape and np.allclose(qdot, expected, rtol=0, atol=1e-9))):
                    return qdot
            return None

        return self.answer(publish, answered, timeout)


@pytest.fixture(scope="module")
def controllers(tmp_path_factory):
    logs = tmp_path_factory.mktemp("fuzz_controller")
    joint_params = {"output": "joint_velocity", "robot": "panda"}
    with _start("controller", logs) as twist, \
            running_node("controller", log_path=str(logs / "controller_joint.log"), params=joint_params,
                         remaps={"__node": "controller_joint"}) as joint, \
            listening(name="fuzz_controller") as listener:
        listener.subscribe("/cmd_twist", TwistStamped, RELIABLE)
        listener.subscribe("/joint_velocity_controller/commands", Float64MultiArray, RELIABLE)
        nodes = Controllers(listener, {"controller": twist, "controller_joint": joint}, logs)
        nodes.commands = Commands(listener)
        for topic in ("/cmd_twist", "/joint_velocity_controller/commands"):
            settled(listener, topic)  # else the first answers wait, and on wall time only their stops outlive the hold
        nodes.baseline_twist = nodes.answer_twist(None, timeout=30.0)
        assert nodes.baseline_twist is not None, (logs / "controller.log").read_text()
        nodes.baseline_qdot = nodes.answer_qdot(None, timeout=30.0)
        assert nodes.baseline_qdot is not None, (logs / "controller_joint.log").read_text()
        assert np.linalg.norm(nodes.baseline_twist) > 0.1 and np.linalg.norm(nodes.baseline_qdot) > 0.01
        yield nodes




def quaternion_ok(q: np.ndarray) -> bool:
    """The documented rule: a pose's quaternion is finite with |q| in [0.5, 2]."""
    return bool(np.all(np.isfinite(q))) and 0.5 <= float(np.linalg.norm(q)) <= 2.0


@st.composite
def poses(draw) -> PoseStamped:
    """Poses: hostile positions, unit / scaled / zero / hostile quaternions, any frame and stamp."""
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = draw(stamps()), draw(frames)
    position = C_M_O[:3, 3].copy()
    for i in draw(st.lists(st.integers(0, 2), max_size=3)):
        position[i] = draw(float64s)
    unit = se3.matrix_to_quaternion(se3.so3_exp(np.array(draw(st.tuples(*[st.floats(-3, 3)] * 3)))))
    kind = draw(st.sampled_from(["unit", "scaled", "zero", "hostile"]))
    if kind == "scaled":
        quaternion = unit * draw(st.sampled_from([1e-300, 1e-3, 0.4, 0.5, 1.5, 2.0, 2.5, 1e3, 1e200]))
    elif kind == "zero":
        quaternion = np.zeros(4)
    elif kind == "hostile":
        quaternion = np.array(draw(st.tuples(*[float64s] * 4)))
    else:
        quaternion = unit
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quaternion)
    return msg


def _zero_unless_valid(nodes: Nodes, pose: PoseStamped, sent: float) -> None:
    """A pose that breaks a documented rule (finite, in front, unit-ish quaternion, camera frame,
    fresh: here, stamped at most 0.5 s before `sent`, its publication [s], 5 pose_max_age) is
    answered, if at all, by a zero twist."""
    q = np.array([pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w])
    p = np.array([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z])
    stale = pose.header.stamp.sec + 1e-9 * pose.header.stamp.nanosec < sent - 0.5
    if quaternion_ok(q) and np.all(np.isfinite(p)) and p[2] > 0 and pose.header.frame_id == FRAME and not stale:
        return
    key = _stamp_key(pose.header.stamp)
    for msg in nodes.listener.received("/cmd_twist"):
        if _stamp_key(msg.header.stamp) == key:
            assert not np.any(twist_to_array(msg.twist)), f"a bad pose {p} {q} in {pose.header.frame_id!r} was acted on"


@FUZZ
@given(pose=poses())
@example(pose=_pose(C_M_O[:3, 3], (1e200, 1e200, 0.0, 0.0)))  # the issue's: a bad pose, not the identity
@example(pose=_pose(C_M_O[:3, 3], (0.0, 0.0, 0.0, 0.0)))
@example(pose=_pose((1e308, -1e308, 1e308), (0.0, 0.0, 0.0, 1.0)))
@example(pose=_pose((math.nan, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0)))
def test_controllers_survive_any_pose_and_answer_the_next_good_one_within_limits(controllers, pose):
    controllers.publisher("/target/pose", PoseStamped).publish(pose)
    assert controllers.answer_twist(controllers.baseline_twist) is not None, "twist output: no answer to a good pose"
    assert controllers.answer_qdot(controllers.baseline_qdot) is not None, "joint output: no answer to a good pose"
    controllers.commands.check_all()
    controllers.check_alive_and_quiet("controller", "controller_joint")


@FUZZ
@given(pose=poses())
@example(pose=_pose(C_M_O[:3, 3], (1e200, 1e200, 0.0, 0.0)))  # the issue's: a bad pose, not the identity
@example(pose=_pose(C_M_O[:3, 3], (0.0, 0.0, 0.0, 2.5)))
@example(pose=_pose(C_M_O[:3, 3], (0.0, 0.0, 0.0, 1.0), "base_link"))
def test_controller_answers_every_pose_breaking_a_rule_with_zero(controllers, pose):
    sent = Clock().now().nanoseconds * 1e-9
    controllers.publisher("/target/pose", PoseStamped).publish(pose)
    assert controllers.answer_twist(controllers.baseline_twist) is not None, "twist output: no answer to a good pose"
    _zero_unless_valid(controllers, pose, sent)  # its answer, if any, came before the good one's


@st.composite
def joint_states(draw) -> JointState:
    """JointState: names shuffled, missing, doubled or foreign; positions of any length and value."""
    names = list(PANDA.joint_names)
    kind = draw(st.sampled_from(["right", "shuffled", "short", "doubled", "foreign", "empty"]))
    if kind == "shuffled":
        names = draw(st.permutations(names))
    elif kind == "short":
        names = names[: draw(st.integers(0, 6))]
    elif kind == "doubled":
        names = names + names[: draw(st.integers(1, 7))]
    elif kind == "foreign":
        names = names + draw(st.lists(texts, max_size=3))
    elif kind == "empty":
        names = []
    count = draw(st.one_of(st.just(len(names)), st.integers(0, 10)))
    positions = [float(v) for v in PANDA_HOME[: min(count, 7)]] + [0.0] * max(count - 7, 0)
    for i in draw(st.lists(st.integers(0, max(count - 1, 0)), max_size=3)) if count else []:
        positions[i] = draw(float64s)
    msg = JointState(name=names, position=positions)
    msg.velocity = draw(st.lists(float64s, max_size=8))
    msg.effort = draw(st.lists(float64s, max_size=8))
    msg.header.stamp = draw(stamps())
    return msg


@FUZZ
@given(joints=joint_states())
@example(joints=_joints(PANDA.joint_names, []))  # the issue's: empty / short positions, NaN position
@example(joints=_joints(PANDA.joint_names, PANDA_HOME[:3]))
@example(joints=_joints(PANDA.joint_names, [math.nan] + list(PANDA_HOME[1:])))
def test_joint_controller_survives_any_joint_state_and_answers_the_next_good_one(controllers, joints):
    controllers.publisher("/joint_states", JointState).publish(joints)
    controllers.publisher("/target/pose", PoseStamped).publish(good_pose(now_stamp()))  # acted on with those joints
    assert controllers.answer_qdot(controllers.baseline_qdot) is not None, "joint output: no answer after the generated joints"
    controllers.commands.check_all()
    controllers.check_alive_and_quiet("controller", "controller_joint")


# --- sim (panda, free-running) -----------------------------------------------------------------------

# the sim's command topics, remapped: the controllers of this module's other fixture still publish
# their zero commands on /cmd_twist and /joint_velocity_controller/commands, and the sim would follow them
SIM_TWIST, SIM_JOINTS = "/fuzz_sim/cmd_twist", "/fuzz_sim/joint_commands"


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    logs = tmp_path_factory.mktemp("fuzz_sim")
    params = {"robot": "panda", "scenario": "panda-approach", "lockstep": False, "rate_hz": 25.0}
    with listening(name="fuzz_sim") as listener:
        listener.subscribe("/camera/image_raw", Image, RELIABLE)  # the sim starts once an image reader is matched
        listener.subscribe("/joint_states", JointState, RELIABLE)
        listener.subscribe("/sim/target_pose_true", PoseStamped, RELIABLE)
        remaps = {"/cmd_twist": SIM_TWIST, "/joint_velocity_controller/commands": SIM_JOINTS}
        with _start("sim", logs, params=params, remaps=remaps) as process:
            nodes = Nodes(listener, {"sim": process}, logs)
            assert listener.wait_for(lambda: len(listener.received("/joint_states")) >= 3, 30.0), (logs / "sim.log").read_text()
            for topic, msg_type in ((SIM_TWIST, TwistStamped), (SIM_JOINTS, Float64MultiArray)):
                publisher = nodes.publisher(topic, msg_type)
                assert listener.wait_for(lambda: publisher.get_subscription_count() > 0, 10.0)
            yield nodes


def _sim_states_finite(nodes: Nodes) -> None:
    for msg in nodes.listener.received("/joint_states"):
        assert np.all(np.isfinite(msg.position)) and np.all(np.isfinite(msg.velocity)), f"sim published {list(msg.position)}"
    for msg in nodes.listener.received("/sim/target_pose_true"):
        assert np.all(np.isfinite(pose_to_matrix(msg.pose))), "sim published a non-finite true pose"


def _sim_moves_with(nodes: Nodes, publish_good) -> None:
    """While a good command is repeated, consecutive joint states differ (the robot answers it)."""
    def answered():
        states = nodes.listener.received("/joint_states")[-2:]
        if len(states) == 2 and states[0].header.stamp != states[1].header.stamp and \
                np.abs(np.subtract(states[1].position, states[0].position)).max() > 1e-6:
            return states[1]
        return None

    time.sleep(0.1)
    nodes.listener.messages["/joint_states"].clear()
    assert nodes.answer(publish_good, answered) is not None, "the sim did not move on a good command: " + \
        f"{[list(m.position) for m in nodes.listener.received('/joint_states')[-2:]]}\n" + (nodes.logs / "sim.log").read_text()[-2000:]


def _twist(c_T, frame: str = FRAME) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = now_stamp(), frame
    msg.twist = array_to_twist(np.asarray(c_T, float))
    return msg


@st.composite
def twists(draw) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = draw(stamps()), draw(frames)
    component = st.one_of(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), float64s)  # physical two times in three
    msg.twist = array_to_twist(np.array(draw(st.tuples(*[component] * 6))))
    return msg


@st.composite
def joint_commands(draw) -> Float64MultiArray:
    msg = Float64MultiArray(data=draw(st.one_of(st.lists(st.floats(-0.5, 0.5), min_size=7, max_size=7),
                                                st.lists(float64s, max_size=10))))
    msg.layout.dim = [MultiArrayDimension(label=draw(texts), size=draw(uint32s), stride=draw(uint32s))
                      for _ in range(draw(st.integers(0, 2)))]
    msg.layout.data_offset = draw(uint32s)
    return msg


def test_sim_survives_any_command_then_is_finite_and_moves_on_good_ones(sim):
    sent: Counter = Counter()

    @settings(FUZZ, max_examples=300)  # about half of each type
    @given(command=st.one_of(twists(), joint_commands()))
    @example(command=_command_twist([1e308] * 6))  # the issue's: SVD did not converge on the panda
    @example(command=_command_twist([1e308, 0.0, 0.0, 0.0, 0.0, 0.0]))
    @example(command=Float64MultiArray(data=[1e308] * 7))
    @example(command=Float64MultiArray(data=[]))
    def publish(command) -> None:
        topic = SIM_TWIST if isinstance(command, TwistStamped) else SIM_JOINTS
        sim.publisher(topic, type(command)).publish(command)
        sent[type(command).__name__] += 1
        time.sleep(0.004)  # a few commands per frame: each is taken, most are executed for a substep or more
        assert sim.processes["sim"].poll() is None, "the sim died on this command or one shortly before:\n" + \
            (sim.logs / "sim.log").read_text()[-3000:]

    publish()
    assert sent["TwistStamped"] >= 100 and sent["Float64MultiArray"] >= 100, sent
    time.sleep(0.3)  # the last generated command times out (command_timeout 0.2 s)
    _sim_states_finite(sim)
    sim.check_alive_and_quiet("sim")
    twists_pub = sim.publisher(SIM_TWIST, TwistStamped)
    _sim_moves_with(sim, lambda: twists_pub.publish(_twist([0.0, 0.0, 0.05, 0.0, 0.0, 0.1])))
    joints_pub = sim.publisher(SIM_JOINTS, Float64MultiArray)
    q = np.array(sim.listener.received("/joint_states")[-1].position)
    panda = RobotModel("panda")
    toward_middle = 0.2 * np.sign(0.5 * (panda.lower + panda.upper) - q)  # away from any limit the fuzz drove it to
    _sim_moves_with(sim, lambda: joints_pub.publish(Float64MultiArray(data=[float(v) for v in toward_middle])))
    _sim_states_finite(sim)
    sim.check_alive_and_quiet("sim")

