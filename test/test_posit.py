"""Pose estimation (pbvs_ros/perception/posit.py) against synthetic projections of known poses, and OpenCV."""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.posit import Posit, PoseError, PoseEstimator, object_matrix, object_vectors
from pbvs_ros.perception.target import TargetModel, regular_tetrahedron

CAMERA = CameraIntrinsics()
MODEL = regular_tetrahedron()
ESTIMATOR = PoseEstimator(MODEL)


def random_visible_pose(rng: np.random.Generator, model=MODEL, margin=10.0):
    """c_M_o at 0.5-2.0 m with a uniform random rotation and every point >= margin px inside."""
    while True:
        distance = rng.uniform(0.5, 2.0)
        c_R_o = se3.quaternion_to_matrix(rng.normal(size=4))
        pixel = rng.uniform([0, 0], [CAMERA.width, CAMERA.height])
        ray = np.array([(pixel[0] - CAMERA.cx) / CAMERA.fx, (pixel[1] - CAMERA.cy) / CAMERA.fy, 1.0])
        c_M_o = se3.transform(c_R_o, ray / np.linalg.norm(ray) * distance)
        uv = project(CAMERA, model @ c_R_o.T + c_M_o[:3, 3])
        if np.all((uv > margin) & (uv < [CAMERA.width - margin, CAMERA.height - margin])):
            return c_M_o, uv


def random_poses(seed: int, count: int):
    rng = np.random.default_rng(seed)
    return [random_visible_pose(rng) for _ in range(count)]


def test_posit_noise_free_errors_below_1e_minus_6_and_converges_on_99_percent():
    converged = 0
    poses = random_poses(11, 500)
    for c_M_o, uv in poses:
        estimate = ESTIMATOR.estimate(uv, CAMERA, "posit")
        if not estimate.converged:
            continue
        converged += 1
        translation, rotation = se3.pose_error(c_M_o, estimate.c_M_o)
        assert rotation < 1e-6
        assert translation < 1e-6 * np.linalg.norm(c_M_o[:3, 3])
        assert estimate.reprojection_rms_px < 1e-4
    assert converged >= 0.99 * len(poses)


def test_posit_lm_noise_free_errors_below_1e_minus_6():
    for c_M_o, uv in random_poses(12, 300):
        estimate = ESTIMATOR.estimate(uv, CAMERA, "posit_lm")
        translation, rotation = se3.pose_error(c_M_o, estimate.c_M_o)
        assert rotation < 1e-6
        assert translation < 1e-6 * np.linalg.norm(c_M_o[:3, 3])


def _sqpnp_or_none(uv):
    try:
        return ESTIMATOR.estimate(uv, CAMERA, "sqpnp")
    except PoseError:
        return None


def test_sqpnp_baseline_noise_free_accurate_on_98_percent():
    # OpenCV 5.1's SQPnP on 4 points returns a wrong pose (even behind the camera) on ~0.5 % of
    # these poses: the baseline is kept as it is, its failures are counted, not hidden.
    poses = random_poses(12, 300)
    good = 0
    for c_M_o, uv in poses:
        estimate = _sqpnp_or_none(uv)
        if estimate is not None and se3.pose_error(c_M_o, estimate.c_M_o)[1] < 1e-6:
            good += 1
    assert good >= 0.98 * len(poses)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), method=st.sampled_from(["posit", "posit_lm", "sqpnp"]))
def test_every_method_returns_a_proper_rotation_and_only_sqpnp_may_refuse(seed, method):
    rng = np.random.default_rng(seed)
    _, uv = random_visible_pose(rng)
    noisy = uv + rng.normal(0.0, 1.0, uv.shape)
    try:
        R = ESTIMATOR.estimate(noisy, CAMERA, method).c_M_o[:3, :3]
    except PoseError:
        # OpenCV's SQPnP sometimes returns a pose behind the camera: refused, never passed on
        assert method == "sqpnp"
        return
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


def test_posit_matches_opencv_projection_of_its_pose():
    c_M_o, uv = random_poses(13, 1)[0]
    estimate = ESTIMATOR.estimate(uv, CAMERA, "posit")
    rvec = cv2.Rodrigues(estimate.c_M_o[:3, :3])[0]
    projected, _ = cv2.projectPoints(MODEL, rvec, estimate.c_M_o[:3, 3], CAMERA.K, None)
    assert np.allclose(projected.reshape(-1, 2), uv, atol=1e-5)


def test_posit_handles_general_models_with_more_points_and_anisotropic_focal():
    rng = np.random.default_rng(4)
    model = rng.uniform(-0.05, 0.05, (7, 3))
    camera = CameraIntrinsics(fx=700.0, fy=760.0, cx=330.0, cy=250.0)
    c_M_o = se3.transform(se3.so3_exp([0.4, -0.3, 0.2]), [0.05, -0.02, 1.2])
    uv = project(camera, model @ c_M_o[:3, :3].T + c_M_o[:3, 3])
    estimate = Posit(model).estimate(uv, camera)
    assert estimate.converged
    translation, rotation = se3.pose_error(c_M_o, estimate.c_M_o)
    assert rotation < 1e-6 and translation < 1e-6


def test_posit_reprojection_rms_matches_an_independent_computation():
    rng = np.random.default_rng(5)
    c_M_o, uv = random_visible_pose(rng)
    noisy = uv + rng.normal(0.0, 0.5, uv.shape)
    estimate = ESTIMATOR.estimate(noisy, CAMERA, "posit")
    rvec = cv2.Rodrigues(estimate.c_M_o[:3, :3])[0]
    projected, _ = cv2.projectPoints(MODEL, rvec, estimate.c_M_o[:3, 3], CAMERA.K, None)
    expected = np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - noisy) ** 2, axis=1)))
    assert estimate.reprojection_rms_px == pytest.approx(expected, rel=1e-9)


def _noise_rms_errors(poses, sigma, seed):
    """RMS (translation [m], rotation [rad]) errors of both methods, and how many SQPnP failures.

    A pose where SQPnP fails outright (an error, or a reprojection RMS > 10 sigma) is dropped for
    both methods: the comparison is between the two estimators where both give an answer, so
    SQPnP's rare breakdowns neither help nor hurt posit_lm. posit_lm must answer every pose.
    """
    rng = np.random.default_rng(seed)
    errors = {"posit_lm": [], "sqpnp": []}
    failures = 0
    for c_M_o, uv in poses:
        noisy = uv + rng.normal(0.0, sigma, uv.shape)
        refined = ESTIMATOR.estimate(noisy, CAMERA, "posit_lm")
        baseline = _sqpnp_or_none(noisy)
        if baseline is None or baseline.reprojection_rms_px > 10 * sigma:
            failures += 1
            continue
        errors["posit_lm"].append(se3.pose_error(c_M_o, refined.c_M_o))
        errors["sqpnp"].append(se3.pose_error(c_M_o, baseline.c_M_o))
    rms = {method: np.sqrt(np.mean(np.square(values), axis=0)) for method, values in errors.items()}
    return rms, failures


def _assert_posit_lm_no_worse_than_sqpnp(count, sigma):
    rms, failures = _noise_rms_errors(random_poses(100 + int(sigma * 10), count), sigma, seed=int(sigma * 100))
    assert failures <= 0.02 * count
    assert np.all(rms["posit_lm"] <= 1.10 * rms["sqpnp"]), rms


@pytest.mark.parametrize("sigma", [0.1, 0.5])
def test_posit_lm_noise_errors_no_worse_than_sqpnp_by_10_percent_1000_poses(sigma):
    _assert_posit_lm_no_worse_than_sqpnp(1000, sigma)


def test_fewer_than_four_points_is_an_error():
    with pytest.raises(PoseError, match="at least 4"):
        Posit(MODEL[:3])
    with pytest.raises(PoseError, match="image points for a model of 4"):
        ESTIMATOR.estimate(np.zeros((3, 2)), CAMERA)


def test_coplanar_model_is_an_error():
    square = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], float)
    with pytest.raises(PoseError, match="coplanar"):
        Posit(square)
    with pytest.raises(PoseError, match="coplanar"):
        object_matrix(object_vectors(np.zeros((4, 3))))
    with pytest.raises(ValueError, match="coplanar"):
        TargetModel.from_parameters(square.ravel().tolist(), [0.01] * 4)


@pytest.mark.parametrize("method", ["posit", "posit_lm", "sqpnp"])
def test_non_finite_image_points_are_an_error(method):
    uv = random_poses(6, 1)[0][1].copy()
    uv[2, 0] = np.nan
    with pytest.raises(PoseError, match="finite"):
        ESTIMATOR.estimate(uv, CAMERA, method)


def test_coincident_image_points_are_an_error():
    with pytest.raises(PoseError, match="degenerate"):
        ESTIMATOR.estimate(np.full((4, 2), 100.0), CAMERA, "posit")


def test_model_behind_the_camera_is_an_error():
    c_M_o = se3.transform(se3.so3_exp([0.2, 0.1, 0.0]), [0.02, 0.01, 0.8])
    c_points = MODEL @ c_M_o[:3, :3].T + c_M_o[:3, 3]
    uv = project(CAMERA, c_points)
    # one LED far out of the others' scaled-orthographic reach: POS puts it behind the camera
    uv[3] = (CAMERA.cx + 5000.0, CAMERA.cy)
    with pytest.raises(PoseError, match="behind the camera"):
        ESTIMATOR.estimate(uv, CAMERA, "posit")


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="unknown pose method"):
        ESTIMATOR.estimate(random_poses(7, 1)[0][1], CAMERA, "epnp")
