"""The target's following errors through the whole graph (lockstep, ground truth): a moving target
tracked with and without the pose filter's feedforward, clutter in the image, and acceleration limits.
"""
import numpy as np
import pytest

from pbvs_ros import scenario as scenarios
from pbvs_ros.bench import following
from pbvs_ros.control import se3

pytestmark = pytest.mark.dds
TOLERANCE_M, TOLERANCE_RAD = 1e-3, np.deg2rad(0.2)
CASE = scenarios.load("paper-exp")
THETA_X = 15.0
GOAL = CASE.with_theta_x(THETA_X).cd_M_o
DT = CASE.dt
V = following.TARGET_SPEED
LOOP_GAIN = {"task_function": 1.5 * DT, "screw": 0.5}  # the error's decay per period: gain dt, lambda


def steady_error(law: str, omega: float) -> float:
    """|e| of the proportional loop e_(k+1) = (1 - g) e_k + d_k tracking a target whose displacement
    per period d_k has length |d| and turns by omega dt each period (a circle; omega = 0: a line):
    e_k = E exp(i omega k dt) gives |E| = |d| / |exp(i omega dt) - 1 + g|; for a line v dt / g = v / lambda."""
    g = LOOP_GAIN[law]
    chord = V * DT if omega == 0.0 else 2.0 * (V / omega) * np.sin(omega * DT / 2.0)
    return chord / abs(np.exp(1j * omega * DT) - 1.0 + g)


def motion(kind: str) -> dict:
    across, optical = following.goal_axes(THETA_X)
    if kind == "linear":
        return {"target.motion": "linear", "target.speed": V, "target.direction": across.tolist()}
    return {"target.motion": "circle", "target.speed": V, "target.radius": following.CIRCLE_RADIUS,
            "target.direction": optical.tolist()}


def tracking_error(tmp_path, law: str, kind: str, **controller) -> dict:
    run = following.spec_of(following.Condition("track"), law, THETA_X, sim=motion(kind), controller=controller)
    history, _ = following.run_frames(run, tmp_path, frames=250)
    return following.figures(history, GOAL, tracking=True)


@pytest.mark.parametrize("law,kind", [("task_function", "linear"), ("screw", "linear"),
                                      pytest.param("task_function", "circle", marks=pytest.mark.slow), ("screw", "circle")])
def test_a_moving_target_lags_by_v_over_lambda_and_the_filters_feedforward_takes_out_four_fifths(law, kind, tmp_path):
    omega = 0.0 if kind == "linear" else V / following.CIRCLE_RADIUS
    expected = steady_error(law, omega)
    plain = tracking_error(tmp_path / "plain", law, kind)
    assert plain["tracking_error_mean_m"] == pytest.approx(expected, rel=0.1), (plain, expected)
    filtered = tracking_error(tmp_path / "kalman", law, kind, pose_filter="kalman", feedforward=True)
    assert filtered["tracking_error_mean_m"] <= plain["tracking_error_mean_m"] / 5, (filtered, plain)
    print(f"\n{law} {kind}: tracking error {plain['tracking_error_mean_m'] * 1e3:.3f} mm (v/lambda form "
          f"{expected * 1e3:.3f} mm), with kalman + feedforward {filtered['tracking_error_mean_m'] * 1e3:.3f} mm")


def test_clutter_never_flips_the_labels_and_every_gated_pose_is_truly_off(tmp_path):
    run = following.spec_of(following.Condition("clutter", following.CLUTTER), "screw", THETA_X)
    history, observer = following.run_frames(run, tmp_path, frames=300)
    truth = {following.stamp_ns(stamp): c_M_o for stamp, c_M_o in history}
    assert len(truth) >= 300
    poses = {stamp: pose for stamp, pose in observer.poses.items() if stamp in truth}
    assert len(poses) >= 250, len(poses)  # most frames give a pose
    errors = {stamp: se3.pose_error(pose, truth[stamp]) for stamp, pose in poses.items()}
    # a flipped labelling turns the target by a symmetry of the tetrahedron: 90 deg and more
    assert max(rotation for _, rotation in errors.values()) < np.deg2rad(10.0), max(errors.values(), key=lambda e: e[1])
    # the controller's status of (nearly) every pose: what the gate and the estimate checks below run over
    assert len(observer.status) >= 250 and all("gated" in values for values in observer.status.values()), len(observer.status)
    gated = [stamp for stamp, values in observer.status.items() if values.get("gated") == "true"]
    accepted = [stamp for stamp in errors if stamp not in gated]
    typical_t = np.percentile([errors[s][0] for s in accepted], 95)
    typical_r = np.percentile([errors[s][1] for s in accepted], 95)
    for stamp in gated:
        translation, rotation = errors[stamp]
        assert translation > typical_t or rotation > typical_r, (stamp, errors[stamp], typical_t, typical_r)
    # and the law never ran on a pose far from the truth: the filter's estimate (the status' e = S - S*)
    S_desired = se3.signal_from_pose(GOAL)
    for stamp, values in observer.status.items():
        estimate = se3.pose_from_signal(np.array([float(values[f"e{i}"]) for i in range(6)]) + S_desired)
        translation, rotation = se3.pose_error(estimate, truth[stamp])
        assert translation < 3 * typical_t and rotation < 3 * typical_r, (stamp, translation, rotation)
    # 0.5 px of jitter is about 1 deg of POSIT's orientation at the goal: the loop holds the goal to
    # that, not to 0.2 deg
    result = following.figures(history, GOAL)
    assert result["final_translation_error_m"] < 5 * typical_t and result["final_rotation_error_rad"] < 5 * typical_r, result
    print(f"\nclutter: {len(poses)} poses of {len(truth)} frames, {len(gated)} gated, {len(observer.status)} commands, 95th percentile error "
          f"{typical_t * 1e3:.2f} mm / {np.rad2deg(typical_r):.3f} deg; {result}")


@pytest.mark.parametrize("law", ["task_function", "screw"])
def test_acceleration_limits_hold_between_true_poses_and_the_paper_still_converges(law, tmp_path):
    limits = {"max_linear_acceleration": 5.0, "max_angular_acceleration": 10.0}
    run = following.spec_of(following.Condition("accel"), law, THETA_X, controller=limits)
    history, _ = following.run_frames(run, tmp_path, frames=300, goal=GOAL)
    result = following.figures(history, GOAL)
    assert result["iterations"] is not None, result
    assert result["final_translation_error_m"] <= TOLERANCE_M and result["final_rotation_error_rad"] <= TOLERANCE_RAD
    # from rest: the first period's twist counts as a change from zero (figures measures it so)
    assert result["max_linear_acceleration"] <= limits["max_linear_acceleration"] * (1 + 1e-6), result
    assert result["max_angular_acceleration"] <= limits["max_angular_acceleration"] * (1 + 1e-6), result
    unlimited, _ = following.run_frames(following.spec_of(following.Condition("free"), law, THETA_X), tmp_path / "free",
                                        frames=300, goal=GOAL)
    assert following.figures(unlimited, GOAL)["max_linear_acceleration"] > limits["max_linear_acceleration"]  # they bite
