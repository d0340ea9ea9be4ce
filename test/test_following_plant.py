"""The plant's following errors through the whole graph (lockstep, ground truth): a delayed command,
a robot with dynamics, a wrong camera model or hand-eye, and the reference learned by teaching.

Every figure is on the simulator's truth against the true goal (pbvs_ros.bench.following.figures).
"""
import cv2
import numpy as np
import pytest

from pbvs_ros import scenario as scenarios
from pbvs_ros.bench import following
from pbvs_ros.control import laws, se3
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.target import TargetModel

pytestmark = pytest.mark.dds
TOLERANCE_M, TOLERANCE_RAD = 1e-3, np.deg2rad(0.2)
CASE = scenarios.load("paper-exp")


def spec(law, theta_x=15.0, output="twist", **overrides):
    return following.spec_of(following.Condition("test", output=output), law, theta_x, **overrides)


def goal(theta_x=15.0):
    return CASE.with_theta_x(theta_x).cd_M_o


def spectral_radius(lam: float, delay: int) -> float:
    """The largest |root| of z^(d+1) - z^d + lambda, the loop e_(k+1) = e_k - lambda e_(k-d) (numpy's roots)."""
    return float(np.abs(np.roots([1.0, -1.0] + [0.0] * (delay - 1) + [lam])).max())


@pytest.mark.parametrize("lam", [0.8, 1.2])
def test_one_frame_of_delay_shrinks_the_screw_interval_to_the_closed_form_bound(lam, tmp_path):
    from pbvs_ros.control import delay

    bound = delay.stability_bound(1)
    assert bound == pytest.approx(1.0, abs=1e-12)  # 2 sin(pi / 6)
    assert (spectral_radius(lam, 1) < 1.0) == (lam < bound)  # numpy's roots put lam on the same side
    # the run tells the controller the sim's delay (graph.node_parameters): the status shows its bound
    run = spec("screw", sim={"command_delay_frames": 1}, controller={"screw.lambda": lam})
    # beyond the bound the error can pass through the goal on its way: no stop at the goal there
    history, observer = following.run_frames(run, tmp_path, frames=200, goal=goal() if lam < bound else None)
    result = following.figures(history, goal())
    statuses = list(observer.status.values())
    assert statuses and all(float(s["delay_bound"]) == pytest.approx(bound) for s in statuses)
    if lam < bound:
        assert result["iterations"] is not None and result["iterations"] <= 300, result
        assert result["final_translation_error_m"] <= TOLERANCE_M and result["final_rotation_error_rad"] <= TOLERANCE_RAD
    else:
        # beyond the bound the error does not die out: the speed limits hold it in an oscillation
        assert result["iterations"] is None, result
        errors = np.array([se3.pose_error(c_M_o, goal())[0] for _, c_M_o in history[-50:]])
        assert errors.max() > 0.01, errors
        assert "beyond" in (tmp_path / "controller.log").read_text()  # the controller warned


# each law at one angle in `make test`, the other eight cases with `make test-all`
DYNAMIC_CASES = [pytest.param(law, theta_x, marks=() if (law, theta_x) in (("task_function", 15.0), ("screw", -20.0)) else (pytest.mark.slow,))
                 for law in ("task_function", "screw") for theta_x in CASE.theta_x_deg]


@pytest.mark.parametrize("law,theta_x", DYNAMIC_CASES)
def test_a_robot_with_dynamics_still_converges(law, theta_x, tmp_path):
    run = spec(law, theta_x, sim={"robot_dynamics": "dynamic"})
    history, _ = following.run_frames(run, tmp_path, frames=301, goal=goal(theta_x))
    result = following.figures(history, goal(theta_x))
    # the plant is the dynamic one: from rest the gantry's axes gain at most effort / mass * dt
    # (about 0.25 m/s) in the first period, where a kinematic robot executes the law's first
    # twist (1 m/s here) exactly
    first = laws.camera_twist(CASE.with_theta_x(theta_x).c_M_o, goal(theta_x), laws.LawConfig(law=law), CASE.dt)
    moved = following.camera_twists(history)[0]
    assert np.linalg.norm(moved[:3]) < 0.5 * np.linalg.norm(first[:3]), (moved, first)
    assert result["iterations"] is not None and result["iterations"] <= 300, result
    assert result["final_translation_error_m"] <= TOLERANCE_M and result["final_rotation_error_rad"] <= TOLERANCE_RAD


def biased_goal(cd_M_o: np.ndarray, focal_error: float) -> np.ndarray:
    """Where servoing with the focal length off by `focal_error` puts the target (the true c_M_o).

    The loop stops where the pose estimated from the image equals the goal: the true pose P with
    E(P) = cd_M_o, E the pose OpenCV's solvePnP (not the graph's POSIT) finds from P's exact
    projection through the true K when told the wrong K. Found by the fixed point
    P <- cd_M_o E(P)^-1 P (move the camera by what the estimate says is left).
    """
    model = TargetModel.default()
    true_K = CameraIntrinsics()
    wrong = CameraIntrinsics(fx=true_K.fx * (1 + focal_error), fy=true_K.fy * (1 + focal_error), cx=true_K.cx, cy=true_K.cy,
                             width=true_K.width, height=true_K.height)

    def estimate(P):
        pixels = project(true_K, model.points @ P[:3, :3].T + P[:3, 3])
        ok, rvec, tvec = cv2.solvePnP(model.points, pixels, wrong.K, None, flags=cv2.SOLVEPNP_SQPNP)
        ok, rvec, tvec = cv2.solvePnP(model.points, pixels, wrong.K, None, rvec, tvec, useExtrinsicGuess=True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        return se3.transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3))

    P = cd_M_o.copy()
    for _ in range(50):
        P = cd_M_o @ se3.inverse(estimate(P)) @ P
    assert np.allclose(estimate(P), cd_M_o, atol=1e-6)  # the solver's own tolerance
    return P


def test_a_focal_length_5_percent_off_ends_where_the_wrong_K_predicts_and_teaching_cancels_it(tmp_path):
    focal = {"camera_info_error.focal": 0.05}
    predicted = biased_goal(goal(), 0.05)
    offset = se3.pose_error(predicted, goal())
    assert offset[0] > 0.02  # measurably off: about 0.75 m * 0.05 / 1.05 along the optical axis

    numeric, _ = following.run_frames(spec("screw", sim=focal), tmp_path / "numeric", frames=120)
    final = numeric[-1][1]
    translation_off, rotation_off = se3.pose_error(final, goal())
    assert translation_off == pytest.approx(offset[0], abs=1e-3), (translation_off, offset)
    assert se3.pose_error(final, predicted)[0] <= 1e-3 and se3.pose_error(final, predicted)[1] <= np.deg2rad(0.1)

    learned = following.teach(spec("screw", sim=focal), tmp_path / "teach")
    taught, _ = following.run_frames(spec("screw", sim=focal, controller=learned), tmp_path / "taught", frames=150, goal=goal())
    result = following.figures(taught, goal())
    assert result["iterations"] is not None, result
    assert result["final_translation_error_m"] <= TOLERANCE_M and result["final_rotation_error_rad"] <= TOLERANCE_RAD
    print(f"\nfocal +5 %: numeric goal ends {translation_off * 1e3:.2f} mm / {np.rad2deg(rotation_off):.3f} deg off "
          f"(predicted {offset[0] * 1e3:.2f} mm / {np.rad2deg(offset[1]):.3f} deg); taught: {result}")


HAND_EYE_ERROR = {"hand_eye_error.translation": [0.01, -0.01, 0.02], "hand_eye_error.rotation": [0.02, -0.03, 0.01]}


def test_a_hand_eye_error_bends_the_joint_path_but_the_image_loop_and_teaching_end_at_the_goal(tmp_path):
    # the controller resolves joint velocities with the nominal mount, the camera sits on the true one
    exact, _ = following.run_frames(spec("screw", output="joint_velocity"), tmp_path / "exact", frames=200, goal=goal())
    wrong, _ = following.run_frames(spec("screw", output="joint_velocity", sim=HAND_EYE_ERROR), tmp_path / "wrong", frames=200, goal=goal())
    paths = [np.array([c_M_o[:3, 3] for _, c_M_o in history]) for history in (exact, wrong)]
    steps = min(len(p) for p in paths)
    assert np.abs(paths[0][:steps] - paths[1][:steps]).max() > 1e-3  # the error is there: another path
    for history in (exact, wrong):
        result = following.figures(history, goal())
        assert result["iterations"] is not None and result["iterations"] <= 200, result
    learned = following.teach(spec("screw", output="joint_velocity", sim=HAND_EYE_ERROR), tmp_path / "teach")
    taught, _ = following.run_frames(spec("screw", output="joint_velocity", sim=HAND_EYE_ERROR, controller=learned),
                                     tmp_path / "taught", frames=200, goal=goal())
    result = following.figures(taught, goal())
    assert result["final_translation_error_m"] <= TOLERANCE_M and result["final_rotation_error_rad"] <= TOLERANCE_RAD
