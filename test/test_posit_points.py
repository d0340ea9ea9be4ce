"""POSIT (pbvs_ros/perception/posit.py) on models of 4 to 32 points: the true pose, OpenCV's, and
its numpy path for many points against its plain-float path."""
import cv2
import numpy as np
import pytest

from pbvs_ros.bench.perception import random_model, random_visible_pose
from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.posit import Posit, PoseError, _reprojection_rms_array, reprojection, reprojection_rms
from pbvs_ros.perception.target import TargetModel, regular_tetrahedron

CAMERA = CameraIntrinsics()


def _model_and_pose(rng, points):
    model = random_model(rng, points)
    c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), CAMERA)
    return model, c_M_o, reprojection(c_M_o, model, CAMERA)[0]


@pytest.mark.parametrize("points", [4, 8, 16, 32])
def test_posit_finds_the_true_pose_and_opencvs_for_any_number_of_points(points):
    rng = np.random.default_rng(points)
    agree = 0
    for _ in range(40):
        model, c_M_o, uv = _model_and_pose(rng, points)
        estimate = Posit(model).estimate(uv, CAMERA)
        assert estimate.converged
        translation, rotation = se3.pose_error(c_M_o, estimate.c_M_o)
        assert rotation < 1e-6 and translation < 1e-6 * np.linalg.norm(c_M_o[:3, 3])
        assert estimate.reprojection_rms_px < 1e-4
        ok, rvec, tvec = cv2.solvePnP(model, uv, CAMERA.K, None, flags=cv2.SOLVEPNP_SQPNP)
        opencv = se3.transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        agree += ok and se3.pose_error(opencv, estimate.c_M_o)[1] < 1e-6
    assert agree >= 39  # OpenCV's SQPnP is off on ~0.5 % of 4-point images (test_posit.py)


def _both_paths(model):
    floats, vectorised = Posit(model), Posit(model)
    floats._vectorised, vectorised._vectorised = False, True
    return floats, vectorised


@pytest.mark.parametrize("points", [4, 8, 16, 32])
def test_the_numpy_path_gives_the_float_paths_pose_and_rms_to_round_off(points):
    rng = np.random.default_rng(100 + points)
    for _ in range(20):
        model, c_M_o, uv = _model_and_pose(rng, points)
        noisy = uv + rng.normal(0.0, 0.5, uv.shape)
        floats, vectorised = (path.estimate(noisy, CAMERA) for path in _both_paths(model))
        assert np.allclose(vectorised.c_M_o, floats.c_M_o, rtol=0, atol=1e-12)
        assert vectorised.iterations == floats.iterations
        assert vectorised.reprojection_rms_px == pytest.approx(floats.reprojection_rms_px, rel=1e-9)
        expected = reprojection_rms(vectorised.c_M_o, model, noisy, CAMERA)
        assert vectorised.reprojection_rms_px == pytest.approx(expected, rel=1e-9)


def test_many_points_take_the_numpy_path_and_the_default_target_the_float_path():
    assert not Posit(regular_tetrahedron())._vectorised
    assert Posit(random_model(np.random.default_rng(0), Posit.VECTOR_POINTS))._vectorised


def test_the_numpy_path_refuses_points_behind_the_camera_and_non_finite_points():
    rng = np.random.default_rng(3)
    model, c_M_o, uv = _model_and_pose(rng, 32)
    _, vectorised = _both_paths(model)
    with pytest.raises(PoseError, match="finite"):
        vectorised.estimate(np.where(np.arange(32)[:, None] == 5, np.nan, uv), CAMERA)
    behind = c_M_o.copy()
    behind[2, 3] = -behind[2, 3]  # the model's points now behind the camera, as a pose from POS can put them
    xy = (uv - [CAMERA.cx, CAMERA.cy]) / [CAMERA.fx, CAMERA.fy]
    for pose, refused in ((c_M_o, False), (behind, True)):
        if refused:
            with pytest.raises(PoseError, match="behind the camera"):
                _reprojection_rms_array(pose, vectorised._model_h, xy, np.array([CAMERA.fx, CAMERA.fy]))
        else:
            assert _reprojection_rms_array(pose, vectorised._model_h, xy, np.array([CAMERA.fx, CAMERA.fy])) < 1e-6
