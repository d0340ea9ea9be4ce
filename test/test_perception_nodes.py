"""led_detector and pose_estimator as real processes on DDS, fed synthetic camera images.

The two nodes run once for the module; before each test that uses them, the estimator is put
back to its start-up state (method, undistorted intrinsics) and that state checked, so that
the tests hold in any order.
"""
import itertools
import time

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosproc import listening, running_node
from sensor_msgs.msg import CameraInfo, Image
from test_labelling import pinhole
from test_leds import render_discs

from pbvs_ros import scenario

from pbvs_ros.control import se3
from pbvs_ros.msgconv import pose_to_matrix
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.leds import detect
from pbvs_ros.perception.target import TargetModel

pytestmark = pytest.mark.dds

CAMERA = CameraIntrinsics()
MODEL = TargetModel.default()
FRAME = "camera_optical_frame"
INITIAL = scenario.load("paper-exp").c_M_o  # the paper's initial pose



def stamp(k: float) -> Time:
    """Stamp of frame k at 25 Hz, starting at 100 s (clear of zero); k - 0.5 is between two frames."""
    nanoseconds = 100_000_000_000 + round(k * 40_000_000)
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def key(header) -> tuple[int, int]:
    return header.stamp.sec, header.stamp.nanosec


def led_pixels(c_M_o: np.ndarray, encoding: str = "mono8") -> np.ndarray:
    """The target at c_M_o as a 640x480 array: LED discs of radius f r / z at the pinhole projections.

    Colour images differ per channel, so that an RGB/BGR swap would show: red LEDs (grey 76) and
    a larger blue disc off the target (grey 29, below the LEDs' threshold; 76 if swapped).
    """
    uv, z = pinhole(c_M_o)
    pixels = render_discs(uv, CAMERA.fx * MODEL.led_radii / z)
    if encoding == "mono8":
        return pixels
    blue = render_discs([(560.3, 400.6)], [9.0])
    rgb = np.dstack([pixels, np.zeros_like(pixels), blue])
    return rgb if encoding == "rgb8" else np.ascontiguousarray(rgb[:, :, ::-1])


def led_image(c_M_o: np.ndarray, k: int, encoding: str = "mono8") -> Image:
    """`led_pixels` as an Image message stamped for frame k."""
    pixels = led_pixels(c_M_o, encoding)
    msg = Image(height=CAMERA.height, width=CAMERA.width, encoding=encoding, is_bigendian=0)
    msg.header.stamp, msg.header.frame_id = stamp(k), FRAME
    msg.step = CAMERA.width * (1 if encoding == "mono8" else 3)
    msg.data = pixels.tobytes()
    return msg


def camera_info(k: int) -> CameraInfo:
    msg = CameraInfo(height=CAMERA.height, width=CAMERA.width, distortion_model="plumb_bob")
    msg.header.stamp, msg.header.frame_id = stamp(k), FRAME
    msg.d = [0.0] * 5
    msg.k = CAMERA.K.reshape(-1).tolist()
    msg.p = np.hstack([CAMERA.K, np.zeros((3, 1))]).reshape(-1).tolist()
    return msg


def trajectory(frames: int) -> list[np.ndarray]:
    """A slow screw motion of the target about its own frame from the paper's initial pose."""
    xi = np.array([0.004, 0.002, -0.01, 0.02, -0.03, 0.01])
    return [INITIAL @ se3.se3_exp(xi * k) for k in range(frames)]


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    logs = tmp_path_factory.mktemp("logs")
    # log_period 0 (1 ms): each refused camera_info is logged, so that a test can wait for it
    with running_node("led_detector", log_path=str(logs / "led_detector.log")) as detector, \
            running_node("pose_estimator", log_path=str(logs / "pose_estimator.log"), params={"log_period": 0.0}) as estimator, \
            listening([("/leds/points", PolygonStamped), ("/target/pose", PoseStamped)]) as listener:
        image_pub = listener.publisher("/camera/image_raw", Image)
        info_pub = listener.publisher("/camera/camera_info", CameraInfo)
        points_pub = listener.publisher("/leds/points", PolygonStamped)
        # discovery: repeat a warm-up frame (k < 0 stamps are not used by the tests) until a pose
        warm = -1000
        deadline = time.monotonic() + 30.0
        while not listener.received("/target/pose") and time.monotonic() < deadline:
            info_pub.publish(camera_info(warm))
            image_pub.publish(led_image(INITIAL, warm))
            listener.wait_for(lambda: bool(listener.received("/target/pose")), 0.3)
        assert listener.received("/target/pose"), "the nodes never answered (see their logs in " + str(logs) + ")"
        yield {"listener": listener, "image": image_pub, "info": info_pub, "points": points_pub,
               "processes": (detector, estimator), "logs": logs}


_RESET_FRAMES = itertools.count(2000)


@pytest.fixture(autouse=True)
def known_state(request):
    """For a test of the module's graph: the estimator's method back to posit and its intrinsics
    back to the undistorted camera, checked by a pose from pinhole points (each try a frame stamped
    before every test frame, so the track restarts)."""
    if "graph" not in request.fixturenames:
        return
    graph = request.getfixturevalue("graph")
    assert _set_method(graph["listener"], "posit").successful
    in_use = False
    deadline = time.monotonic() + 10.0
    while not in_use and time.monotonic() < deadline:
        k = -next(_RESET_FRAMES)
        in_use = _pose_through(graph, [camera_info(k)], k, INITIAL, np.zeros(5), timeout=1.0)
    assert in_use, "the estimator did not take the undistorted camera back"


def messages_at(listener, topic: str, k: int) -> list:
    wanted = (stamp(k).sec, stamp(k).nanosec)
    return [m for m in listener.received(topic) if key(m.header) == wanted]


def wait_for_stamp(listener, topic: str, k: int, timeout: float = 5.0) -> list:
    listener.wait_for(lambda: bool(messages_at(listener, topic, k)), timeout)
    return messages_at(listener, topic, k)


def test_detector_publishes_led_barycenters_with_the_image_header(graph):
    listener = graph["listener"]
    c_M_o = INITIAL
    graph["info"].publish(camera_info(1))
    graph["image"].publish(led_image(c_M_o, 1))
    (points,) = wait_for_stamp(listener, "/leds/points", 1)
    assert points.header.frame_id == FRAME
    uv, z = pinhole(c_M_o)
    found = np.array([(p.x, p.y) for p in points.polygon.points])
    assert found.shape == (4, 2)
    # largest first: LED 0, then LED 1, then LEDs 2 and 3
    assert np.allclose(found[:2], uv[:2], atol=0.05)
    areas = np.array([p.z for p in points.polygon.points])
    assert np.allclose(areas[:2], np.pi * (CAMERA.fx * MODEL.led_radii[:2] / z[:2]) ** 2, rtol=0.02)


def test_pose_estimator_publishes_the_true_pose_at_every_image_stamp(graph):
    listener = graph["listener"]
    poses = trajectory(20)
    for k, c_M_o in enumerate(poses, start=10):
        graph["info"].publish(camera_info(k))
        graph["image"].publish(led_image(c_M_o, k))
        time.sleep(0.04)  # a 25 Hz camera
    for k, c_M_o in enumerate(poses, start=10):
        received = wait_for_stamp(listener, "/target/pose", k)
        assert len(received) == 1, f"frame {k}"
        assert received[0].header.frame_id == FRAME
        translation, rotation = se3.pose_error(c_M_o, pose_to_matrix(received[0].pose))
        assert translation < 0.001 and rotation < np.deg2rad(0.1), f"frame {k}"


def test_colour_images_give_the_mono_points_through_a_reliable_image_subscription(tmp_path):
    # 900 kB colour frames exceed Fast DDS's shared-memory segment: over best effort UDP they are
    # often lost whole, so this detector subscribes reliable (image_qos), as a lockstep run may
    remaps = {"/camera/image_raw": "/camera/image_colour", "/leds/points": "/leds/points_colour"}
    with running_node("led_detector", log_path=str(tmp_path / "log"), params={"image_qos": "reliable"}, remaps=remaps), \
            listening([("/leds/points_colour", PolygonStamped)], name="colour_listener") as listener:
        image_pub = listener.publisher("/camera/image_colour", Image)
        deadline = time.monotonic() + 20.0
        while not listener.received("/leds/points_colour") and time.monotonic() < deadline:
            image_pub.publish(led_image(INITIAL, -1000, "rgb8"))
            listener.wait_for(lambda: bool(listener.received("/leds/points_colour")), 0.3)
        uv, _ = pinhole(INITIAL)
        for k, encoding in ((30, "rgb8"), (31, "bgr8")):
            image_pub.publish(led_image(INITIAL, k, encoding))
            (points,) = wait_for_stamp(listener, "/leds/points_colour", k)
            assert np.allclose([(p.x, p.y) for p in points.polygon.points[:2]], uv[:2], atol=0.05), encoding
            # the truth: OpenCV's conversion of the encoding's own channel order, then the detector
            code = cv2.COLOR_RGB2GRAY if encoding == "rgb8" else cv2.COLOR_BGR2GRAY
            truth = detect(cv2.cvtColor(led_pixels(INITIAL, encoding), code))
            assert len(truth) == len(points.polygon.points) == 4, encoding
            found = np.array([(p.x, p.y, p.z) for p in points.polygon.points])
            assert np.allclose(found, [(b.u, b.v, b.area) for b in truth], rtol=1e-6, atol=1e-4), encoding


def test_bad_images_publish_nothing_and_the_detector_survives(graph):
    listener = graph["listener"]
    empty = Image(height=0, width=0, encoding="mono8")
    wrong = led_image(INITIAL, 41)
    wrong.encoding = "mono16"
    truncated = led_image(INITIAL, 42)
    truncated.data = truncated.data[: len(truncated.data) // 2]
    empty.header.stamp = stamp(40)
    for msg in (empty, wrong, truncated):
        graph["image"].publish(msg)
    graph["image"].publish(led_image(INITIAL, 43))
    assert wait_for_stamp(listener, "/leds/points", 43), "a good image after bad ones is answered"
    for k in (40, 41, 42):
        assert not messages_at(listener, "/leds/points", k)
    assert all(process.poll() is None for process in graph["processes"])


def _refused_after(graph, bad: Image, k: int) -> str:
    """Publish `bad`, then a good image k; the detector's log lines written meanwhile (after its
    1 s warning throttle has let earlier warnings pass)."""
    log = graph["logs"] / "led_detector.log"
    time.sleep(1.1)  # a duration, not a wait: the detector's image warnings are throttled to one a second (fixed)
    start = len(log.read_text())
    graph["image"].publish(bad)
    for _ in range(3):  # a 300 kB frame over best effort may be lost whole on a loaded machine: sent again
        graph["image"].publish(led_image(INITIAL, k))
        if wait_for_stamp(graph["listener"], "/leds/points", k):
            break
    assert messages_at(graph["listener"], "/leds/points", k), "a good image after a refused one is answered"
    refused = lambda: "image refused" in log.read_text()[start:]  # noqa: E731
    for _ in range(2):  # a 300 kB frame over best effort may be lost whole on a loaded machine: sent again
        if graph["listener"].wait_for(refused, 2.0):
            break
        graph["image"].publish(bad)
    graph["listener"].wait_for(refused, 2.0)
    assert not messages_at(graph["listener"], "/leds/points", k - 1)
    return log.read_text()[start:]


def test_image_above_max_pixels_is_refused_from_its_header_before_its_data(graph):
    # the header says 8000x8000 while the data holds one 640x480 frame: the size rule is the one named
    huge = led_image(INITIAL, 44)
    huge.width, huge.height, huge.step = 8000, 8000, 8000
    assert "image of 8000x8000 = 64000000 pixels is above max_pixels = 16777216" in _refused_after(graph, huge, 45)


def test_rgb8_step_shorter_than_a_row_is_refused_naming_the_step_it_needs(graph):
    # 100 rows of a 640-px rgb8 image with a mono8 step (a full rgb8 frame, 900 kB, is often lost
    # whole over the best-effort subscription)
    short = Image(height=100, width=CAMERA.width, encoding="rgb8", step=CAMERA.width)
    short.header.stamp, short.header.frame_id = stamp(46), FRAME
    short.data = led_pixels(INITIAL, "rgb8")[:100].tobytes()
    text = _refused_after(graph, short, 47)
    assert "step of 640 bytes" in text and "width * channels = 640 * 3 = 1920 bytes" in text


def test_dark_image_gives_empty_points_and_no_pose(graph):
    listener = graph["listener"]
    dark = led_image(INITIAL, 50)
    dark.data = bytes(len(dark.data))
    graph["image"].publish(dark)
    (points,) = wait_for_stamp(listener, "/leds/points", 50)
    assert len(points.polygon.points) == 0
    # the next image's pose comes after frame 50's points were taken (one chain, in order)
    graph["image"].publish(led_image(INITIAL, 51))
    assert wait_for_stamp(listener, "/target/pose", 51)
    assert not messages_at(listener, "/target/pose", 50)


def _points(k: int, uv: np.ndarray, areas: np.ndarray) -> PolygonStamped:
    msg = PolygonStamped()
    msg.header.stamp, msg.header.frame_id = stamp(k), FRAME
    msg.polygon.points = [Point32(x=float(u), y=float(v), z=float(a)) for (u, v), a in zip(uv, areas)]
    return msg


def test_three_points_or_non_finite_points_publish_no_pose(graph):
    listener = graph["listener"]
    uv, z = pinhole(INITIAL)
    areas = np.pi * (CAMERA.fx * MODEL.led_radii / z) ** 2
    graph["points"].publish(_points(60, uv[:3], areas[:3]))
    bad = uv.copy()
    bad[1, 0] = np.nan
    graph["points"].publish(_points(61, bad, areas))
    graph["points"].publish(_points(62, uv, areas))
    assert wait_for_stamp(listener, "/target/pose", 62), "valid points after invalid ones are answered"
    assert not messages_at(listener, "/target/pose", 60)
    assert not messages_at(listener, "/target/pose", 61)
    assert all(process.poll() is None for process in graph["processes"])


def _set_parameter(listener, node: str, name: str, value: ParameterValue):
    client = listener.node.create_client(SetParameters, f"/{node}/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
    listener.wait_for(future.done, 10.0)
    listener.node.destroy_client(client)
    return future.result().results[0]


def _set_method(listener, value: str):
    return _set_parameter(listener, "pose_estimator", "method",
                          ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))


def test_method_changes_at_run_time_and_an_unknown_one_is_refused_with_a_reason(graph):
    listener = graph["listener"]
    refused = _set_method(listener, "epnp")
    assert not refused.successful and "method" in refused.reason
    for k, method in ((70, "sqpnp"), (71, "posit"), (72, "posit_lm")):
        assert _set_method(listener, method).successful
        c_M_o = se3.transform(se3.so3_exp([0.1, -0.1, 0.05]), [-0.2, -0.08, 1.4])
        graph["info"].publish(camera_info(k))
        graph["image"].publish(led_image(c_M_o, k))
        (pose,) = wait_for_stamp(listener, "/target/pose", k)
        translation, rotation = se3.pose_error(c_M_o, pose_to_matrix(pose.pose))
        assert translation < 0.001 and rotation < np.deg2rad(0.1), method


def test_detector_refuses_inconsistent_area_limits_and_keeps_detecting(graph):
    listener = graph["listener"]
    result = _set_parameter(listener, "led_detector", "min_area",
                            ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=10_000))
    assert not result.successful and "min_area" in result.reason
    graph["image"].publish(led_image(INITIAL, 80))
    (points,) = wait_for_stamp(listener, "/leds/points", 80)
    assert len(points.polygon.points) == 4


def test_distorted_camera_points_are_undistorted_before_the_pose(graph):
    distortion = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    info = camera_info(90)
    info.d = distortion.tolist()
    _assert_pose_through(graph, [info], 90, se3.transform(se3.so3_exp([0.05, 0.1, 0.0]), [0.15, 0.1, 1.0]), distortion)


def _pose_through(graph, infos: list, k: int, c_M_o: np.ndarray, distortion: np.ndarray, timeout: float = 5.0) -> bool:
    """Send `infos`, then the LEDs at c_M_o as OpenCV's lens model with `distortion` images them
    in frame k: whether the estimator's one pose of frame k is c_M_o."""
    for info in infos:
        graph["info"].publish(info)
    rvec = cv2.Rodrigues(c_M_o[:3, :3])[0]
    uv = cv2.projectPoints(MODEL.points, rvec, c_M_o[:3, 3], CAMERA.K, distortion)[0].reshape(-1, 2)
    _, z = pinhole(c_M_o)
    graph["points"].publish(_points(k, uv, np.pi * (CAMERA.fx * MODEL.led_radii / z) ** 2))
    poses = wait_for_stamp(graph["listener"], "/target/pose", k, timeout)
    if len(poses) != 1:
        return False
    translation, rotation = se3.pose_error(c_M_o, pose_to_matrix(poses[0].pose))
    return translation < 1e-4 and rotation < 1e-3


def _assert_pose_through(graph, infos: list, k: int, c_M_o: np.ndarray, distortion: np.ndarray, why: str = "") -> None:
    """The estimator, sent `infos` (a new camera: taken before frame k) and then the LEDs at c_M_o
    as OpenCV's lens model with `distortion` images them in frame k, finds c_M_o.

    camera_info and the points are two topics with no order between them: the infos are sent
    again, with the LEDs of earlier frames, until the estimator's pose shows the camera in use."""
    tries = itertools.count(1)
    if infos:
        assert graph["listener"].wait_for(
            lambda: _pose_through(graph, infos, k - 0.5 / next(tries), c_M_o, distortion, timeout=0.5), 10.0), why
    assert _pose_through(graph, [], k, c_M_o, distortion), why


def test_camera_info_of_a_length_opencv_refuses_is_refused_and_the_previous_intrinsics_stay(graph):
    log = graph["logs"] / "pose_estimator.log"
    c_M_o = se3.transform(se3.so3_exp([-0.05, 0.08, 0.02]), [-0.1, 0.12, 1.1])
    rational = np.array([-0.2, 0.05, 0.001, -0.001, 0.002, 0.01, -0.005, 0.003])  # 8: rational_polynomial
    info = camera_info(100)
    info.distortion_model, info.d = "rational_polynomial", rational.tolist()
    _assert_pose_through(graph, [info], 100, c_M_o, rational)

    start = len(log.read_text())
    bad_infos = []
    for d in ([0.1, 0.01, 0.001], [0.01] * 20, [0.1]):
        bad = camera_info(101)
        bad.d = d
        bad_infos.append(bad)
    for index, value in ((0, np.nan), (0, 0.0), (4, -800.0)):
        bad = camera_info(101)
        k = list(bad.k)
        k[index] = value
        bad.k = k
        bad_infos.append(bad)
    # each refusal is logged (log_period 0): every bad camera_info is taken before the LEDs are sent
    for n, bad in enumerate(bad_infos, start=1):
        before = log.read_text().count("camera_info refused")
        refused = lambda: log.read_text().count("camera_info refused") > before  # noqa: E731
        deadline = time.monotonic() + 10.0
        while not refused() and time.monotonic() < deadline:
            graph["info"].publish(bad)  # again only if lost (best effort)
            graph["listener"].wait_for(refused, 0.5)
        assert refused(), f"bad camera_info {n} not refused"
    _assert_pose_through(graph, [], 101, c_M_o, rational, "the rational_polynomial camera is still the one in use")
    text = log.read_text()[start:]
    assert "camera_info refused: D has 3 coefficients; plumb_bob takes one of 4, 5, 8, 12, 14; the previous intrinsics stay in use" in text
    assert all(process.poll() is None for process in graph["processes"])
