"""The controller node's gain schedule, switched at run time over DDS: its command, its refusals."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter

from pbvs_ros.control import se3
from pbvs_ros.msgconv import matrix_to_pose, twist_to_array

from rosproc import controller_harness

pytestmark = pytest.mark.dds
CD_M_O = se3.transform(se3.so3_exp([np.deg2rad(15), 0.0, 0.0]), [0.0, 0.0, 0.75])  # the node's default goal
# 2 cm and 1 deg from the goal: every gain here commands less than the speed limits, so the gain shows
NEAR = se3.transform(se3.so3_exp([np.deg2rad(16), 0.0, 0.0]), [0.012, -0.02, 0.765])


def expected_twist(gain: float) -> np.ndarray:
    """The paper's law at S* (our sign convention) in closed form with SciPy's rotations: lambda (e_X + X* x e_theta, e_theta)."""
    e_X = NEAR[:3, 3] - CD_M_O[:3, 3]
    e_theta = Rotation.from_matrix(NEAR[:3, :3]).as_rotvec() - Rotation.from_matrix(CD_M_O[:3, :3]).as_rotvec()
    return gain * np.concatenate([e_X + np.cross(CD_M_O[:3, 3], e_theta), e_theta])


def visp_gain(e: np.ndarray, gain_at_zero: float, gain_at_infinity: float, slope_at_zero: float) -> float:
    """vpAdaptiveGain of |e|_inf, written out."""
    a = gain_at_zero - gain_at_infinity
    return a * np.exp(-slope_at_zero / a * np.max(np.abs(e))) + gain_at_infinity


@pytest.fixture(scope="module")
def graph():
    with controller_harness({"pose_max_age": 1.0}) as listener:
        yield listener


def command(graph) -> np.ndarray:
    """The twist answering the pose NEAR, stamped now (sent again every 0.2 s until answered)."""
    msg = PoseStamped()
    msg.header.frame_id = "camera_optical_frame"
    msg.pose = matrix_to_pose(NEAR)
    graph.messages["/cmd_twist"].clear()
    sent = set()

    def answered():
        return any(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec in sent for m in graph.received("/cmd_twist"))

    for _ in range(25):
        msg.header.stamp = graph.node.get_clock().now().to_msg()
        sent.add(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        graph.poses.publish(msg)
        if graph.wait_for(answered, 0.2):
            break
    reply = next(m for m in graph.received("/cmd_twist") if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec in sent)
    return twist_to_array(reply.twist)


def set_params(graph, values: dict):
    future = graph.params.set_parameters([Parameter(name, value=value) for name, value in values.items()])
    assert graph.wait_for(future.done, 5.0)
    return future.result().results


def get(graph, name: str):
    future = graph.params.get_parameters([name])
    assert graph.wait_for(future.done, 5.0)
    return future.result().values[0]


def test_the_gain_schedule_switches_at_run_time_and_back(graph):
    e = se3.signal_from_pose(NEAR) - se3.signal_from_pose(CD_M_O)
    np.testing.assert_allclose(command(graph), expected_twist(1.5), atol=1e-9)  # constant: the paper's gain
    assert all(r.successful for r in set_params(graph, {"task_function.gain_schedule": "adaptive"}))
    adaptive = visp_gain(e, 15.0, 1.5, 30.0)  # the defaults of task_function.adaptive.*
    assert adaptive > 8.0
    np.testing.assert_allclose(command(graph), expected_twist(adaptive), atol=1e-9)
    # its parameters take effect on the next pose too
    assert all(r.successful for r in set_params(graph, {"task_function.adaptive.gain_at_zero": 10.0,
                                                        "task_function.adaptive.slope_at_zero": 5.0}))
    np.testing.assert_allclose(command(graph), expected_twist(visp_gain(e, 10.0, 1.5, 5.0)), atol=1e-9)
    assert all(r.successful for r in set_params(graph, {"task_function.gain_schedule": "constant"}))
    np.testing.assert_allclose(command(graph), expected_twist(1.5), atol=1e-9)


@pytest.mark.parametrize("values,reason", [
    ({"task_function.adaptive.gain_at_infinity": 20.0}, "must be at least gain_at_infinity"),
    ({"task_function.adaptive.gain_at_zero": 1.0}, "must be at least gain_at_infinity"),
    ({"task_function.gain_schedule": "linear"}, "task_function.gain_schedule must be one of"),
])
def test_a_refused_schedule_keeps_the_old_values_and_says_why(graph, values, reason):
    assert all(r.successful for r in set_params(graph, {"task_function.gain_schedule": "adaptive"}))
    before = {name: get(graph, name) for name in values}
    e = se3.signal_from_pose(NEAR) - se3.signal_from_pose(CD_M_O)
    expected = expected_twist(visp_gain(e, get(graph, "task_function.adaptive.gain_at_zero").double_value,
                                        get(graph, "task_function.adaptive.gain_at_infinity").double_value,
                                        get(graph, "task_function.adaptive.slope_at_zero").double_value))
    result = set_params(graph, values)[0]
    assert not result.successful and reason in result.reason, result.reason
    assert {name: get(graph, name) for name in values} == before
    np.testing.assert_allclose(command(graph), expected, atol=1e-9)


def test_the_status_reports_the_gain_each_iteration_used(graph):
    """A report draws the theory from the status: with the adaptive schedule its gain is lambda(|e|_inf) of that iteration."""
    assert all(r.successful for r in set_params(graph, {"task_function.gain_schedule": "adaptive",
                                                        "task_function.adaptive.gain_at_zero": 15.0,
                                                        "task_function.adaptive.gain_at_infinity": 1.5,
                                                        "task_function.adaptive.slope_at_zero": 30.0}))
    seen = len(graph.received("/controller/status"))
    c_T = command(graph)  # every pose sent is NEAR: any status after it is of NEAR
    assert graph.wait_for(lambda: len(graph.received("/controller/status")) > seen, 5.0)
    fields = {kv.key: kv.value for kv in graph.received("/controller/status")[-1].values}
    e = np.array([float(fields[f"e{i}"]) for i in range(6)])
    np.testing.assert_allclose(e, se3.signal_from_pose(NEAR) - se3.signal_from_pose(CD_M_O), atol=1e-12)
    assert fields["gain_schedule"] == "adaptive"
    assert float(fields["gain"]) == pytest.approx(visp_gain(e, 15.0, 1.5, 30.0), rel=1e-12)
    np.testing.assert_allclose(c_T, expected_twist(float(fields["gain"])), atol=1e-9)
    assert all(r.successful for r in set_params(graph, {"task_function.gain_schedule": "constant"}))
    seen = len(graph.received("/controller/status"))
    command(graph)
    assert graph.wait_for(lambda: len(graph.received("/controller/status")) > seen, 5.0)
    fields = {kv.key: kv.value for kv in graph.received("/controller/status")[-1].values}
    assert (fields["gain_schedule"], float(fields["gain"])) == ("constant", 1.5)
