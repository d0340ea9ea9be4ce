"""LED labelling (pbvs_ros/perception/labelling.py): the true labels or no pose, along servo trajectories."""
import numpy as np
import pytest
from scipy.linalg import expm

from pbvs_ros import scenario

from pbvs_ros.control import se3

from pbvs_ros.perception import camera
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.labelling import (LabellingConfig, LedLabeller, nearest_assignment, predicted_pose,
                                size_chi2)
from pbvs_ros.perception.target import TargetModel

CAMERA = CameraIntrinsics()
MODEL = TargetModel.default()
DT = 0.04
INITIAL = scenario.load("paper-exp").c_M_o  # the paper's initial pose


def pinhole(c_M_o, points=None):
    """Pixels (N, 2) and depths (N,) of model points at c_M_o: the camera model, not posit.reprojection."""
    points = MODEL.points if points is None else points
    c_points = points @ c_M_o[:3, :3].T + c_M_o[:3, 3]
    return camera.project(CAMERA, c_points), c_points[:, 2]


def blobs_of(c_M_o, rng, pixel_sigma=0.05, area_sigma=0.01, model=MODEL):
    """Detector-like output of the target at c_M_o: shuffled (points, areas) and the true LED of each."""
    uv, z = pinhole(c_M_o, model.points)
    areas = np.pi * (CAMERA.fx * model.led_radii / z) ** 2 * (1.0 + rng.normal(0.0, area_sigma, len(z)))
    points = uv + rng.normal(0.0, pixel_sigma, uv.shape)
    order = rng.permutation(len(z))
    return points[order], areas[order], order


def servo_trajectory(axis, degrees=60.0, frames=300):
    """c_M_o from the paper's initial pose to (0, 0, 0.75) m rotated by `degrees` about `axis`,
    decaying exponentially along the constant screw (like the screw law), one pose per 40 ms."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    desired = se3.transform(se3.so3_exp(axis * np.deg2rad(degrees)), [0.0, 0.0, 0.75])
    xi = se3.se3_log(desired @ se3.inverse(INITIAL))
    return [se3.se3_exp(xi * (1.0 - np.exp(-k / 50.0))) @ INITIAL for k in range(frames)]


def run(labeller, poses, rng, spurious_frame=None, **noise):
    """Feed the frames; return per answered frame (true LED of each labelled blob, pose errors)."""
    answered = []
    for k, c_M_o in enumerate(poses):
        points, areas, truth = blobs_of(c_M_o, rng, **noise)
        if k == spurious_frame:
            # a reflection: a bright blob of LED-like size 60 px away from the target's centroid
            centre = points.mean(axis=0) + (60.0, -45.0)
            points, areas = np.vstack([points, centre]), np.append(areas, areas.max())
            truth = np.append(truth, -1)
        result = labeller.update(points, areas, k * DT, CAMERA)
        if result.estimate is not None:
            answered.append((k, truth[list(result.blob_of_led)], se3.pose_error(c_M_o, result.c_M_o)))
    return answered


@pytest.mark.parametrize("axis", [(1, 1, 0), (1, -1, 0.5), (0, 0, 1)])
def test_labels_never_flip_along_a_60_degree_servo_with_noise_and_a_spurious_blob(axis):
    rng = np.random.default_rng(sum(map(hash, axis)) % 1000)
    poses = servo_trajectory(axis)
    answered = run(LedLabeller(MODEL), poses, rng, spurious_frame=120)
    assert len(answered) >= len(poses) - 1  # at most the spurious frame unanswered
    for k, labels, (translation, rotation) in answered:
        assert list(labels) == [0, 1, 2, 3], f"frame {k}"
        assert translation < 0.005 and rotation < np.deg2rad(0.5), f"frame {k}"


def test_labels_never_flip_with_5x_more_noise_than_assumed_when_the_config_says_so():
    rng = np.random.default_rng(8)
    config = LabellingConfig(pixel_sigma_px=0.5, size_sigma=0.1, max_reprojection_px=3.0)
    poses = servo_trajectory((1, 1, 0))
    answered = run(LedLabeller(MODEL, config), poses, rng, spurious_frame=200, pixel_sigma=0.3, area_sigma=0.05)
    assert answered, "some frames must be labelled"
    for k, labels, (translation, rotation) in answered:
        assert list(labels) == [0, 1, 2, 3], f"frame {k}"
        assert translation < 0.03 and rotation < np.deg2rad(3.0), f"frame {k}"


def test_acquisition_labels_random_poses_correctly_and_answers_nearly_all():
    rng = np.random.default_rng(3)
    labeller = LedLabeller(MODEL)
    answered = 0
    for _ in range(60):
        distance = rng.uniform(0.5, 2.0)
        c_M_o = se3.transform(se3.quaternion_to_matrix(rng.normal(size=4)), [0.0, 0.0, distance])
        points, areas, truth = blobs_of(c_M_o, rng)
        labeller.reset()
        result = labeller.update(points, areas, 0.0, CAMERA)
        if result.estimate is not None:
            answered += 1
            assert result.acquired
            assert list(truth[list(result.blob_of_led)]) == [0, 1, 2, 3]
    assert answered >= 57


def test_acquisition_resolves_the_symmetric_desired_view_by_led_size():
    # centred, apex towards the camera: both labellings of LEDs 2 and 3 reproject exactly
    c_M_o = se3.transform(np.eye(3), [0.0, 0.0, 0.75])
    uv, _ = pinhole(c_M_o)
    mirrored = LedLabeller(MODEL).estimator.estimate(uv[[0, 1, 3, 2]], CAMERA, "posit_lm")
    assert mirrored.reprojection_rms_px < 1e-6
    points, areas, truth = blobs_of(c_M_o, np.random.default_rng(1))
    result = LedLabeller(MODEL).update(points, areas, 0.0, CAMERA)
    assert list(truth[list(result.blob_of_led)]) == [0, 1, 2, 3]


def test_identical_leds_are_ambiguous_no_pose():
    model = TargetModel(MODEL.points, np.full(4, 0.006))
    points, areas, _ = blobs_of(INITIAL, np.random.default_rng(2), model=model)
    result = LedLabeller(model).update(points, areas, 0.0, CAMERA)
    assert result.estimate is None and "ambiguous" in result.reason


def test_fewer_blobs_than_leds_is_no_pose_with_reason():
    points, areas, _ = blobs_of(INITIAL, np.random.default_rng(4))
    result = LedLabeller(MODEL).update(points[:3], areas[:3], 0.0, CAMERA)
    assert result.estimate is None and "3 blobs" in result.reason


def test_sizes_contradicting_every_labelling_is_no_pose():
    points, areas, _ = blobs_of(INITIAL, np.random.default_rng(6))
    result = LedLabeller(MODEL).update(points, np.full(4, areas.max()), 0.0, CAMERA)
    assert result.estimate is None and "sizes" in result.reason


def test_non_finite_blobs_are_no_pose():
    points, areas, _ = blobs_of(INITIAL, np.random.default_rng(7))
    points[1, 0] = np.nan
    assert "non-finite" in LedLabeller(MODEL).update(points, areas, 0.0, CAMERA).reason


def test_lost_track_is_dropped_and_labels_rederived_from_the_cue():
    rng = np.random.default_rng(9)
    config = LabellingConfig(max_lost_frames=3)
    labeller = LedLabeller(MODEL, config)
    labeller.update(*blobs_of(INITIAL, rng)[:2], 0.0, CAMERA)
    assert labeller.tracking
    for k in range(1, 5):  # the target leaves the view: no blobs
        assert labeller.update(np.empty((0, 2)), np.empty(0), k * DT, CAMERA).estimate is None
    assert not labeller.tracking
    elsewhere = se3.transform(se3.so3_exp([0.0, 0.0, 2.0]), [0.1, 0.05, 1.0])  # 115 deg about z
    points, areas, truth = blobs_of(elsewhere, rng)
    result = labeller.update(points, areas, 5 * DT, CAMERA)
    assert result.acquired and list(truth[list(result.blob_of_led)]) == [0, 1, 2, 3]


@pytest.mark.parametrize("extra", [1, 2])
def test_acquisition_leaves_out_reflections(extra):
    # LED-sized blobs away from the target, there from the first frame: no track to ignore them by
    rng = np.random.default_rng(11 + extra)
    points, areas, truth = blobs_of(INITIAL, rng)
    centre = points.mean(axis=0)
    reflections = centre + np.array([(60.0, -45.0), (-50.0, 70.0)])[:extra]
    points = np.vstack([points, reflections])
    areas = np.append(areas, areas[:extra])
    truth = np.append(truth, [-1] * extra)
    result = LedLabeller(MODEL, LabellingConfig(max_acquire_blobs=6)).update(points, areas, 0.0, CAMERA)
    assert result.acquired, result.reason
    assert list(truth[list(result.blob_of_led)]) == [0, 1, 2, 3]
    # the pose of the LEDs' own blobs, as if the reflections were not there
    alone = LedLabeller(MODEL).update(points[:4], areas[:4], 0.0, CAMERA)
    np.testing.assert_allclose(result.c_M_o, alone.c_M_o, rtol=0, atol=1e-12)


def test_acquisition_geometry_term_is_the_assigned_blobs_residuals():
    # with a reflection, the chi-square of the true labelling sums the four LEDs' residuals only
    rng = np.random.default_rng(16)
    points, areas, truth = blobs_of(INITIAL, rng)
    points = np.vstack([points, points.mean(axis=0) + (60.0, -45.0)])
    areas = np.append(areas, areas[0])
    labeller = LedLabeller(MODEL)
    true_assignment = tuple(int(np.flatnonzero(truth == led)[0]) for led in range(4))
    total, size, _, estimate = next(c for c in labeller._fitting_candidates(points, areas, CAMERA) if c[2] == true_assignment)
    residuals = pinhole(estimate.c_M_o)[0] - points[list(true_assignment)]
    assert total - size == pytest.approx(np.sum(residuals**2) / labeller.config.pixel_sigma_px**2, rel=1e-9)


def test_acquisition_refuses_more_blobs_than_it_tries():
    rng = np.random.default_rng(14)
    points, areas, _ = blobs_of(INITIAL, rng)
    points, areas = np.vstack([points, points + 80.0]), np.append(areas, areas)  # 8 blobs
    result = LedLabeller(MODEL, LabellingConfig(max_acquire_blobs=6)).update(points, areas, 0.0, CAMERA)
    assert result.estimate is None and "labelling.max_acquire_blobs" in result.reason


def test_tracking_survives_a_short_gap_without_reacquiring():
    rng = np.random.default_rng(10)
    labeller = LedLabeller(MODEL)
    poses = servo_trajectory((1, 1, 0), frames=40)
    for k, c_M_o in enumerate(poses):
        points, areas, truth = blobs_of(c_M_o, rng)
        if k in (20, 21):
            points, areas = points[:2], areas[:2]
        result = labeller.update(points, areas, k * DT, CAMERA)
        if k in (20, 21):
            assert result.estimate is None
        else:
            assert list(truth[list(result.blob_of_led)]) == [0, 1, 2, 3]
            assert result.acquired == (k == 0)


def test_blob_too_close_to_a_prediction_is_ambiguous_while_tracking():
    rng = np.random.default_rng(11)
    labeller = LedLabeller(MODEL)
    labeller.update(*blobs_of(INITIAL, rng)[:2], 0.0, CAMERA)
    points, areas, _ = blobs_of(INITIAL, rng)
    # the LED moved 3 px right, a decoy 3 px left of where it was: equally near its prediction
    decoy = points[0] - (3.0, 0.0)
    points[0] += (3.0, 0.0)
    result = labeller.update(np.vstack([points, decoy]), np.append(areas, areas[0]), DT, CAMERA)
    assert result.estimate is None and "two blobs" in result.reason


def test_predicted_pose_extrapolates_a_constant_screw_exactly():
    xi = np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.05])
    poses = [(k * DT, se3.se3_exp(xi * k) @ INITIAL) for k in range(3)]
    assert np.allclose(predicted_pose(poses[:2], 2 * DT), poses[2][1], atol=1e-12)
    assert np.allclose(predicted_pose(poses[:1], 2 * DT), poses[0][1])


@pytest.mark.parametrize("frames_ahead", [0.5, 2.0, 3.0])
def test_predicted_pose_scales_the_screw_off_the_frame_rate(frames_ahead):
    # a late or early frame: the last motion's screw, scaled; SciPy's matrix exponential is the truth
    xi = np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.05])
    twist = np.zeros((4, 4))
    twist[:3, :3], twist[:3, 3] = se3.skew(xi[3:]), xi[:3]
    poses = [(0.0, INITIAL), (DT, expm(twist) @ INITIAL)]
    expected = expm(twist * frames_ahead) @ poses[1][1]
    assert np.allclose(predicted_pose(poses, DT + frames_ahead * DT), expected, atol=1e-12)


def test_nearest_assignment_refuses_a_blob_taken_twice():
    predicted = np.array([[100.0, 100.0], [104.0, 100.0]])
    chosen, why = nearest_assignment(predicted, np.array([[102.0, 100.0], [300.0, 300.0]]), 20.0, 2.0)
    assert chosen is None and "same blob" in why


def test_size_chi2_is_zero_for_exact_areas_of_any_scale():
    _, z = pinhole(INITIAL)
    areas = np.pi * (CAMERA.fx * MODEL.led_radii / z) ** 2
    assert size_chi2(areas, MODEL.led_radii, z, 0.02, 0.05) == pytest.approx(0.0, abs=1e-9)
    assert size_chi2(1.3 * areas, MODEL.led_radii, z, 0.02, 0.05) == pytest.approx(0.0, abs=1e-9)
    assert size_chi2(areas[[1, 0, 2, 3]], MODEL.led_radii, z, 0.02, 0.05) > 100.0


def test_invalid_config_and_method_are_refused():
    with pytest.raises(ValueError):
        LedLabeller(MODEL, LabellingConfig(gate_px=0.0))
    with pytest.raises(ValueError, match="unknown pose method"):
        LedLabeller(MODEL).update(np.zeros((4, 2)), np.ones(4), 0.0, CAMERA, method="dlt")


@pytest.fixture(scope="module")
def led_scene():
    from pbvs_ros.sim.render import LedScene

    scene = LedScene(MODEL, CAMERA, supersampling=4)
    yield scene
    scene.close()


@pytest.mark.parametrize("axis, degrees", [((1, 0, 0), 15.0), ((1, 0, 0), -20.0), ((1, 1, 0), 60.0)])
def test_labels_never_flip_on_simulator_images_detected_by_leds(led_scene, axis, degrees):
    # the simulator's renderer (camera at the world origin) -> leds.detect -> labelling, with noise
    from pbvs_ros.perception.leds import detect
    from pbvs_ros.sim.render import expose

    rng = np.random.default_rng(12)
    labeller = LedLabeller(MODEL)
    poses = servo_trajectory(axis, degrees, frames=150)
    for k, c_M_o in enumerate(poses):
        led_scene.set_target_pose(c_M_o)
        blobs = [b for b in detect(expose(led_scene.render(np.eye(4)), 2.0, rng)) if not b.flagged]
        points = np.array([(b.u, b.v) for b in blobs])
        result = labeller.update(points, np.array([b.area for b in blobs]), k * DT, CAMERA)
        assert result.estimate is not None, f"frame {k}: {result.reason}"
        uv, _ = pinhole(c_M_o)
        true_led = [int(np.argmin(np.linalg.norm(uv - points[j], axis=1))) for j in result.blob_of_led]
        assert true_led == [0, 1, 2, 3], f"frame {k}"
        translation, rotation = se3.pose_error(c_M_o, result.c_M_o)
        assert translation < 0.003 and rotation < np.deg2rad(0.3), f"frame {k}"
