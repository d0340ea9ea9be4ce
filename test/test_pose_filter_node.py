"""The controller's pose filter and feed-forward over DDS: a real controller process, the test as the world.

The test plays a kinematic world at 25 Hz: the target translates at a constant velocity in the
world with a fixed orientation, and the camera moves with each twist the controller answers,
held until the next pose (exactly what the filter assumes of the camera, as the sim does in
lockstep). Each pose is published, stamped on a 40 ms grid, and the next one waits for the answer.
"""
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from pbvs_ros.control import laws, se3
from pbvs_ros.msgconv import matrix_to_pose, twist_to_array

from rosproc import controller_harness, parameter_values

pytestmark = pytest.mark.dds
PERIOD_NS = 40_000_000
CD_M_O = se3.transform(se3.so3_exp([np.deg2rad(15), 0.0, 0.0]), [0.0, 0.0, 0.75])
# the target's velocity in the world [m/s], the world frame being the camera's first one
W_SPEED = np.array([0.05, -0.02, 0.01])
C_M_O_START = se3.transform(se3.so3_exp([np.deg2rad(18), 0.03, -0.02]), [0.02, -0.01, 0.8])
O_XI = np.concatenate([C_M_O_START[:3, :3].T @ W_SPEED, np.zeros(3)])  # constant: the orientation is fixed


@pytest.fixture(scope="module")
def graph():
    # pose_max_age one hour: the poses are stamped on a 25 Hz grid that runs ahead of the wall
    # clock (the test answers faster than 25 Hz); freshness is not what these tests are about
    with controller_harness({"pose_timeout": 0.3, "pose_max_age": 3600.0}) as listener:
        listener.initial = parameter_values(listener)
        listener.next_stamp_ns = listener.node.get_clock().now().nanoseconds
        yield listener


@pytest.fixture(autouse=True)
def node(graph):
    """Every parameter back at its start-up value (feedforward before pose_filter: one atomic set)."""
    changed = {name: value for name, value in parameter_values(graph).items() if value != graph.initial[name]}
    if changed:
        future = graph.params.set_parameters_atomically(
            [Parameter.from_parameter_msg(ParameterMsg(name=name, value=graph.initial[name])) for name in changed]
        )
        assert graph.wait_for(future.done, 5.0) and future.result().result.successful, future.result()
    return graph


def set_params(graph, **values) -> list:
    future = graph.params.set_parameters([Parameter(k.replace("__", "."), value=v) for k, v in values.items()])
    assert graph.wait_for(future.done, 5.0)
    return future.result().results


def get_param(graph, name: str):
    future = graph.params.get_parameters([name])
    assert graph.wait_for(future.done, 5.0)
    return Parameter.from_parameter_msg(ParameterMsg(name=name, value=future.result().values[0])).value


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def answer(graph, c_M_o: np.ndarray, t_ns: int, frame_id: str = "camera_optical_frame") -> tuple[np.ndarray, dict[str, str] | None]:
    """Publish the pose c_M_o stamped t_ns (again, same stamp, until answered: the best-effort
    subscription may not have matched yet) -> (the twist answering it, the status of that pose).
    A pose in another frame is refused: its answer is a twist and no status (None)."""
    refused = frame_id != "camera_optical_frame"
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.pose = matrix_to_pose(c_M_o)
    stamp = f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}"
    twist = lambda: [m for m in graph.received("/cmd_twist") if stamp_ns(m) == t_ns]  # noqa: E731
    status = lambda: [s for s in graph.received("/controller/status") if status_values(s).get("stamp") == stamp]  # noqa: E731
    for _ in range(10):
        graph.poses.publish(msg)
        if graph.wait_for(lambda: twist() and (refused or status()), 2.0):
            break
    assert twist() and (refused or status()), "no answer in 20 s"
    return twist_to_array(twist()[0].twist), None if refused else status_values(status()[0])


def play(graph, steps: int, outlier_at: int | None = None, offset: np.ndarray = np.eye(4), refused_at: int | None = None,
         delay: int = 0) -> list[tuple]:
    """The world for `steps` periods: (true c_M_o, published c_M_o, twist answered, status) each.
    `refused_at`: that frame's pose is published in another frame (refused: answered by zero, no status).
    `delay`: the twist answering frame k moves the camera during period k + delay, as the sim's command_delay_frames."""
    graph.messages["/cmd_twist"].clear()
    graph.messages["/controller/status"].clear()
    t_ns = graph.next_stamp_ns = max(graph.next_stamp_ns, graph.node.get_clock().now().nanoseconds) + 1_000_000_000
    c_M_o, record, answered = C_M_O_START, [], [np.zeros(6)] * delay
    for k in range(steps):
        if k:
            t_ns += PERIOD_NS
            c_M_o = se3.se3_exp(-answered[k - 1] * PERIOD_NS * 1e-9) @ c_M_o @ se3.se3_exp(O_XI * PERIOD_NS * 1e-9)
        published = c_M_o @ offset if k == outlier_at else c_M_o
        c_T, status = answer(graph, published, t_ns, "elsewhere" if k == refused_at else "camera_optical_frame")
        answered.append(c_T)
        record.append((c_M_o, published, c_T, status))
    graph.next_stamp_ns = t_ns
    return record


def velocity(status: dict[str, str]) -> np.ndarray:
    return np.array([float(v) for v in status["target_velocity"].split()])


def test_target_velocity_converges_to_the_true_one_and_an_outlier_is_gated(graph):
    assert set_params(graph, pose_filter="kalman")[0].successful
    outlier_at = 50
    offset = se3.transform(np.eye(3), [0.1, 0.0, 0.0])  # 10 cm off: 50 sigmas of the default 2 mm
    record = play(graph, 60, outlier_at, offset)
    statuses = [status for *_, status in record]
    assert all(s["pose_filter"] == "kalman" and s["feedforward"] == "false" for s in statuses)
    # the target's own velocity in the camera frame, c_R_o o_v: the camera turns, so it changes
    for c_M_o, _, _, status in record[30:outlier_at]:
        np.testing.assert_allclose(velocity(status), c_M_o[:3, :3] @ O_XI[:3], atol=1e-6)
    assert [s["gated"] for s in statuses] == ["false"] * outlier_at + ["true"] + ["false"] * 9
    outliers = [int(s["outliers"]) for s in statuses]
    assert outliers[outlier_at] == outliers[outlier_at - 1] + 1 and outliers[-1] == outliers[outlier_at]
    # the command answering the outlier is the law's on the true pose (the prediction), not on the outlier
    config, dt = laws.LawConfig(), 0.04
    c_M_o, published, c_T, _ = record[outlier_at]
    expected = laws.camera_twist(c_M_o, CD_M_O, config, dt)
    raw = laws.camera_twist(published, CD_M_O, config, dt)
    assert np.linalg.norm(raw - expected) > 0.1  # what the controller without the filter would send
    np.testing.assert_allclose(c_T, expected, atol=1e-6)
    for c_M_o, _, c_T, _ in record[outlier_at + 1:]:
        np.testing.assert_allclose(c_T, laws.camera_twist(c_M_o, CD_M_O, config, dt), atol=1e-6)


def test_feedforward_adds_the_targets_motion_to_the_law(graph):
    assert set_params(graph, pose_filter="kalman")[0].successful
    assert set_params(graph, feedforward=True)[0].successful
    record = play(graph, 50)
    assert record[-1][3]["feedforward"] == "true"
    config, dt = laws.LawConfig(), 0.04
    for c_M_o, _, c_T, _ in record[30:]:
        # saturate(law + Ad(c_M_o) o_xi) from the truth: the camera follows the target
        expected = laws.camera_twist(c_M_o, CD_M_O, config, dt, c_T_ff=se3.adjoint(c_M_o) @ O_XI)
        np.testing.assert_allclose(c_T, expected, atol=1e-6)
    without = laws.camera_twist(record[-1][0], CD_M_O, config, dt)
    assert np.linalg.norm(record[-1][2] - without) > 0.03  # and that is not the law alone


def test_feedforward_is_refused_without_the_filter_and_the_filter_kept_while_it_is_on(graph):
    result = set_params(graph, feedforward=True)[0]
    assert not result.successful and "feedforward true needs pose_filter kalman" in result.reason
    assert get_param(graph, "feedforward") is False
    assert set_params(graph, pose_filter="kalman")[0].successful
    assert set_params(graph, feedforward=True)[0].successful
    result = set_params(graph, pose_filter="none")[0]
    assert not result.successful and "feedforward true needs pose_filter kalman" in result.reason
    assert get_param(graph, "pose_filter") == "kalman"
    result = set_params(graph, pose_filter="particle")[0]
    assert not result.successful and "pose_filter must be one of" in result.reason


def test_without_the_filter_the_status_says_so_and_the_law_runs_on_the_pose(graph):
    record = play(graph, 3)
    c_M_o, _, c_T, status = record[-1]
    assert (status["pose_filter"], status["feedforward"], status["gated"], status["target_velocity"]) == ("none", "false", "false", "")
    np.testing.assert_allclose(c_T, laws.camera_twist(c_M_o, CD_M_O, laws.LawConfig(), 0.04), atol=1e-9)


def test_setting_pose_filter_resets_the_filter(graph):
    assert set_params(graph, pose_filter="kalman")[0].successful
    record = play(graph, 20)
    c_M_o, _, c_T, status = record[-1]
    np.testing.assert_allclose(velocity(status), c_M_o[:3, :3] @ O_XI[:3], atol=1e-5)
    assert set_params(graph, pose_filter="none")[0].successful
    assert set_params(graph, pose_filter="kalman")[0].successful
    # the next period's pose, no gap: the filter starts again from it, with xi = 0
    c_M_o = se3.se3_exp(-c_T * PERIOD_NS * 1e-9) @ c_M_o @ se3.se3_exp(O_XI * PERIOD_NS * 1e-9)
    graph.next_stamp_ns += PERIOD_NS
    c_T, status = answer(graph, c_M_o, graph.next_stamp_ns)
    assert np.all(velocity(status) == 0.0) and status["gated"] == "false"
    np.testing.assert_allclose(c_T, laws.camera_twist(c_M_o, CD_M_O, laws.LawConfig(), 0.04), atol=1e-9)


def test_a_refused_pose_between_two_leaves_the_filter_on_the_camera_s_real_motion(graph):
    # the refused pose is answered by zero, so the camera moved with the twist before it, then stood
    # still: the next prediction must hold both, not the zero alone (which is 4 cm off at 1 m/s)
    assert set_params(graph, pose_filter="kalman")[0].successful
    refused_at = 6
    record = play(graph, 40, refused_at=refused_at)
    assert record[refused_at][3] is None and np.all(record[refused_at][2] == 0.0)
    assert np.linalg.norm(record[refused_at - 1][2][:3]) > 0.05  # the camera was moving fast
    statuses = [status for *_, status in record if status is not None]
    assert all(s["gated"] == "false" for s in statuses) and int(statuses[-1]["outliers"]) == int(statuses[0]["outliers"])
    config, dt = laws.LawConfig(), 0.04
    for c_M_o, _, c_T, status in record[refused_at + 1:]:
        # the estimate stays on the true pose (the measurements are exact): the law's twist on it
        np.testing.assert_allclose(c_T, laws.camera_twist(c_M_o, CD_M_O, config, dt), atol=1e-4)
    for c_M_o, _, _, status in record[30:]:
        np.testing.assert_allclose(velocity(status), c_M_o[:3, :3] @ O_XI[:3], atol=1e-5)


def test_with_a_delayed_plant_the_filter_predicts_with_the_twist_in_force(graph):
    # command_delay_frames 1: the camera moves during period k with the twist answering frame k - 1;
    # a prediction with the last twist instead reads the difference as the target's own motion
    assert set_params(graph, pose_filter="kalman")[0].successful
    assert set_params(graph, command_delay_frames=1)[0].successful
    # the world starts at rest: wait for the watchdog's stop (no pose for pose_timeout), which ends
    # the last test's twists still in force for the controller; a controller that never had a pose
    # has none in force and its watchdog sends nothing (this test run alone)
    had_poses = bool(graph.received("/cmd_twist"))
    graph.messages["/cmd_twist"].clear()
    if had_poses:
        assert graph.wait_for(lambda: any(not np.any(twist_to_array(m.twist)) for m in graph.received("/cmd_twist")), 10.0)
    record = play(graph, 40, delay=1)
    assert all(status["gated"] == "false" for *_, status in record)
    for c_M_o, _, _, status in record[10:]:
        np.testing.assert_allclose(velocity(status), c_M_o[:3, :3] @ O_XI[:3], atol=1e-4)


def test_learn_reference_learns_the_pose_the_law_runs_on_not_a_gated_outlier(graph):
    # the law servos the filter's estimate to S*: what is taught must be that estimate, and the
    # last pose heard being an outlier must not make it the reference
    assert all(r.successful for r in set_params(graph, pose_filter="kalman", pose_timeout=30.0))
    record = play(graph, 40, outlier_at=39, offset=se3.transform(np.eye(3), [0.1, 0.0, 0.0]))
    assert record[-1][3]["gated"] == "true"
    client = graph.node.create_client(Trigger, "/controller/learn_reference")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert graph.wait_for(future.done, 5.0) and future.result().success, future.result()
    learned = np.concatenate([get_param(graph, "desired.translation"), get_param(graph, "desired.rotation")])
    np.testing.assert_allclose(learned, se3.signal_from_pose(record[-1][0]), atol=1e-5)  # the true pose: the estimate
