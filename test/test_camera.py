"""Camera model checks and undistortion (pbvs_ros/perception/camera.py) against OpenCV's own lens models."""
import cv2
import numpy as np
import pytest

from pbvs_ros.perception.camera import CameraIntrinsics, camera_matrix_intrinsics, lens_distortion, undistort_points

CAMERA = CameraIntrinsics()
PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")


def _coefficients(n: int, seed: int = 0) -> np.ndarray:
    """n mild OpenCV coefficients: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 taux tauy (a few % at the corners)."""
    scale = np.array([0.1, 0.02, 1e-3, 1e-3, 0.005, 0.01, 0.005, 0.002, 1e-3, 1e-4, 1e-3, 1e-4, 1e-3, 1e-3])
    return np.random.default_rng(seed).uniform(-1, 1, n) * scale[:n]


def _opencv_takes(n: int) -> bool:
    """Whether cv2.undistortPoints itself accepts n coefficients."""
    try:
        cv2.undistortPoints(np.zeros((1, 1, 2)), CAMERA.K, np.full(n, 0.01), P=CAMERA.K)
    except cv2.error:
        return False
    return True


def _scene(seed: int = 1) -> np.ndarray:
    """(50, 3) points in front of the camera filling the 640x480 view at 1-3 m."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(1.0, 3.0, 50)
    uv = rng.uniform([20, 20], [620, 460], (50, 2))
    return np.column_stack([(uv[:, 0] - CAMERA.cx) / CAMERA.fx * z, (uv[:, 1] - CAMERA.cy) / CAMERA.fy * z, z])


@pytest.mark.parametrize("model", PINHOLE_MODELS)
def test_distortion_lengths_accepted_are_exactly_those_opencv_takes(model):
    for n in range(1, 21):
        d = np.full(n, 1e-3)
        if _opencv_takes(n):
            assert lens_distortion(model, d).coefficients.tolist() == d.tolist(), n
        else:
            with pytest.raises(ValueError, match=f"D has {n} coefficients; {model} takes one of 4, 5, 8, 12, 14"):
                lens_distortion(model, d)
    assert [n for n in range(21) if _opencv_takes(n)] == [0, 4, 5, 8, 12, 14]


@pytest.mark.parametrize("model", PINHOLE_MODELS)
@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_undistortion_is_opencvs_for_every_accepted_length(model, n):
    d = _coefficients(n, seed=n)
    points = _scene()
    distorted = cv2.projectPoints(points, np.zeros(3), np.zeros(3), CAMERA.K, d)[0].reshape(-1, 2)
    ours = undistort_points(CAMERA, lens_distortion(model, d), distorted)
    theirs = cv2.undistortPoints(distorted.reshape(-1, 1, 2), CAMERA.K, d, P=CAMERA.K).reshape(-1, 2)
    assert np.allclose(ours, theirs, atol=1e-9, rtol=0)
    # and it inverts OpenCV's forward model: back to the plain pinhole projection
    pinhole = np.column_stack([CAMERA.fx * points[:, 0] / points[:, 2] + CAMERA.cx, CAMERA.fy * points[:, 1] / points[:, 2] + CAMERA.cy])
    assert np.abs(ours - pinhole).max() < 0.05


def test_equidistant_is_opencvs_fisheye_model_with_four_coefficients():
    d = np.array([0.05, -0.01, 0.002, -0.0005])
    points = _scene()
    distorted = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), CAMERA.K, d)[0].reshape(-1, 2)
    ours = undistort_points(CAMERA, lens_distortion("equidistant", d), distorted)
    theirs = cv2.fisheye.undistortPoints(distorted.reshape(-1, 1, 2), CAMERA.K, d, P=CAMERA.K).reshape(-1, 2)
    assert np.allclose(ours, theirs, atol=1e-9, rtol=0)
    pinhole = np.column_stack([CAMERA.fx * points[:, 0] / points[:, 2] + CAMERA.cx, CAMERA.fy * points[:, 1] / points[:, 2] + CAMERA.cy])
    assert np.abs(ours - pinhole).max() < 0.05
    with pytest.raises(ValueError, match="D has 5 coefficients; equidistant takes 4"):
        lens_distortion("equidistant", np.append(d, 0.001))


@pytest.mark.parametrize("model,d", [("equidistant", [0.204, -0.256, 0.042, -0.057]), ("equidistant", [1e300] * 4),
                                     ("plumb_bob", [-0.2, 0.05, 0.001, -0.001, 0.0])])
def test_a_non_finite_pixel_stays_non_finite_through_undistortion(model, d):
    """OpenCV's fisheye undistortion maps NaN to (-1e6, -1e6) for such coefficients: a made-up blob."""
    uv = np.array([[np.nan, 240.0], [np.inf, 0.0], [320.0, -np.inf], [400.0, 300.0]])
    ideal = undistort_points(CAMERA, lens_distortion(model, d), uv)
    assert np.all(np.isnan(ideal[:3])) and np.all(np.isfinite(ideal[3]))


def test_zero_or_empty_distortion_is_none_for_every_model():
    for model in ("plumb_bob", "rational_polynomial", "equidistant", "", "unknown"):
        assert lens_distortion(model, []) is None
        assert lens_distortion(model, [0.0] * 3) is None
    uv = np.array([[1.5, 2.5]])
    assert undistort_points(CAMERA, None, uv) is uv


def test_unknown_model_and_non_finite_coefficients_are_refused_by_name():
    with pytest.raises(ValueError, match="distortion_model 'fisheye62' is not one of plumb_bob, rational_polynomial, equidistant"):
        lens_distortion("fisheye62", [0.1, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="distortion_model '' is not one of"):
        lens_distortion("", [0.1])
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="D is not finite"):
            lens_distortion("plumb_bob", [0.1, bad, 0.0, 0.0, 0.0])


def test_camera_matrix_must_be_finite_with_positive_focal_lengths_and_no_skew():
    assert camera_matrix_intrinsics(CAMERA.K.reshape(-1), 640, 480) == CAMERA
    cases = {
        "not finite": [(0, 0, np.nan), (1, 2, np.inf)],
        "fx > 0 and fy > 0": [(0, 0, 0.0), (1, 1, -800.0), (0, 0, -1e-300)],
        "skew is not modelled": [(0, 1, 0.5), (1, 0, 1.0), (2, 0, 1e-3), (2, 2, 0.0), (2, 2, 2.0)],
    }
    for reason, changes in cases.items():
        for row, column, value in changes:
            K = CAMERA.K.copy()
            K[row, column] = value
            with pytest.raises(ValueError, match=reason):
                camera_matrix_intrinsics(K, 640, 480)
