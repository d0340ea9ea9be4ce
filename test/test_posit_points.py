"""POSIT (pbvs_ros/perception/posit.py) on models of 4 to 32 points: the true pose, OpenCV's, and
its numpy path for many points against its plain-float path, compiled and in Python."""
import warnings

import cv2
import numpy as np
import pytest

from pbvs_ros.bench.perception import random_model, random_visible_pose
from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception import posit as posit_module
from pbvs_ros.perception.posit import Posit, PoseError, _reprojection_rms_array, reprojection, reprojection_rms
from pbvs_ros.perception.target import TargetModel, regular_tetrahedron

CAMERA = CameraIntrinsics()
# the compiled steps where setup.py built them (test_posit_compiled.py), the Python ones always
COMPILED = [True, False] if posit_module._posit is not None else [False]


def _model_and_pose(rng, points):
    model = random_model(rng, points)
    c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), CAMERA)
    return model, c_M_o, reprojection(c_M_o, model, CAMERA)[0]


@pytest.mark.parametrize("compiled", COMPILED)
@pytest.mark.parametrize("points", [4, 8, 16, 32])
def test_posit_finds_the_true_pose_and_opencvs_for_any_number_of_points(points, compiled):
    rng = np.random.default_rng(points)
    agree = 0
    for _ in range(40):
        model, c_M_o, uv = _model_and_pose(rng, points)
        estimate = Posit(model, compiled=compiled).estimate(uv, CAMERA)
        assert estimate.converged
        translation, rotation = se3.pose_error(c_M_o, estimate.c_M_o)
        assert rotation < 1e-6 and translation < 1e-6 * np.linalg.norm(c_M_o[:3, 3])
        assert estimate.reprojection_rms_px < 1e-4
        ok, rvec, tvec = cv2.solvePnP(model, uv, CAMERA.K, None, flags=cv2.SOLVEPNP_SQPNP)
        opencv = se3.transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        agree += ok and se3.pose_error(opencv, estimate.c_M_o)[1] < 1e-6
    assert agree >= 39  # OpenCV's SQPnP is off on ~0.5 % of 4-point images (test_posit.py)


def _both_paths(model):
    """The Python steps' two reprojection paths (the compiled steps have one: test_posit_compiled.py)."""
    floats, vectorised = Posit(model, compiled=False), Posit(model, compiled=False)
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


def _projection_rows(c_M_o):
    """(4, 4) rows z, 1, u z, v z of [K [R | t]; 0 0 0 1], as _reprojection_rms_array takes them."""
    P = np.vstack([CAMERA.K @ c_M_o[:3], [0.0, 0.0, 0.0, 1.0]])
    return P[[2, 3, 0, 1]]


def test_the_numpy_path_refuses_points_behind_the_camera_and_non_finite_points():
    rng = np.random.default_rng(3)
    model, c_M_o, uv = _model_and_pose(rng, 32)
    _, vectorised = _both_paths(model)
    with pytest.raises(PoseError, match="finite"):
        vectorised.estimate(np.where(np.arange(32)[:, None] == 5, np.nan, uv), CAMERA)
    behind = c_M_o.copy()
    behind[2, 3] = -behind[2, 3]  # the model's points now behind the camera, as a pose from POS can put them
    for pose, refused in ((c_M_o, False), (behind, True)):
        if refused:
            with pytest.raises(PoseError, match="behind the camera"):
                _reprojection_rms_array(_projection_rows(pose), vectorised._model_hT, uv)
        else:
            assert _reprojection_rms_array(_projection_rows(pose), vectorised._model_hT, uv) < 1e-6


ANISOTROPIC = CameraIntrinsics(fx=700.0, fy=760.0, cx=330.0, cy=250.0)


@pytest.mark.parametrize("points", [4, 8, 16, 32])
def test_one_product_of_the_pixels_gives_pos_terms_of_the_normalised_points(points):
    # the paper's terms on normalised points: I = B (x' - x0) with x'_i = x_i (1 + A_i . q), so
    # a_x = B (x - x0) and C_x = B diag(x) A; the set-up gives them times fx, from pixels
    rng = np.random.default_rng(200 + points)
    model, _, _ = _model_and_pose(rng, points)
    uv = rng.uniform([0, 0], [640, 480], (points, 2))
    posit = Posit(model)
    gu, gv, sx, sy = posit._setup(uv, ANISOTROPIC)
    x = (uv[:, 0] - ANISOTROPIC.cx) / ANISOTROPIC.fx
    y = (uv[:, 1] - ANISOTROPIC.cy) / ANISOTROPIC.fy
    B, A = posit.B, posit.A
    for g, c, f, s in ((gu, x, ANISOTROPIC.fx, sx), (gv, y, ANISOTROPIC.fy, sy)):
        assert np.allclose(np.array(g[:9]) / f, (B @ np.diag(c[1:]) @ A).ravel(), rtol=0, atol=1e-12)
        assert np.allclose(np.array(g[9:12]) / f, B @ (c[1:] - c[0]), rtol=0, atol=1e-12)
        assert (g[12] - (ANISOTROPIC.cx if c is x else ANISOTROPIC.cy)) / f == pytest.approx(c[0], abs=1e-12)
        assert s == 1.0 / f


def _reference_posit(model, uv, camera, tolerance=1e-8, max_iterations=100):
    """POSIT as D&D write it, on normalised points with numpy: (c_M_o, iterations, converged).

    Stops as Posit does: when |delta q| max_i |A_i| < tolerance, which bounds every |delta eps_i|.
    """
    x = (uv[:, 0] - camera.cx) / camera.fx
    y = (uv[:, 1] - camera.cy) / camera.fy
    A = model[1:] - model[0]
    B = np.linalg.pinv(A)
    radius = np.linalg.norm(A, axis=1).max()
    q = np.zeros(3)
    for iteration in range(1, max_iterations + 1):
        eps = A @ q
        I = B @ (x[1:] * (1 + eps) - x[0])
        J = B @ (y[1:] * (1 + eps) - y[0])
        s = (np.linalg.norm(I) + np.linalg.norm(J)) / 2
        k = np.cross(I, J)
        new_q = k / np.linalg.norm(k) * s
        done = np.linalg.norm(new_q - q) * radius < tolerance
        q = new_q
        if done:
            break
    i, j = I / np.linalg.norm(I), J / np.linalg.norm(J)
    m, n = (i + j) / np.linalg.norm(i + j), (i - j) / np.linalg.norm(i - j)
    i, j = (m + n) / np.sqrt(2), (m - n) / np.sqrt(2)
    R = np.array([i, j, np.cross(i, j)])
    Z0 = 1 / s
    return se3.transform(R, Z0 * np.array([x[0], y[0], 1.0]) - R @ model[0]), iteration, done


@pytest.mark.parametrize("compiled", COMPILED)
@pytest.mark.parametrize("points", [4, 8, 16, 32])
def test_the_pixel_unit_iteration_follows_the_papers_iteration(points, compiled):
    rng = np.random.default_rng(300 + points)
    same_count = 0
    for trial in range(30):
        camera = ANISOTROPIC if trial % 2 else CAMERA
        model = random_model(rng, points)
        c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), camera)
        uv = reprojection(c_M_o, model, camera)[0] + rng.normal(0.0, 0.5, (points, 2))
        expected, iterations, converged = _reference_posit(model, uv, camera)
        estimate = Posit(model, compiled=compiled).estimate(uv, camera)
        assert estimate.converged == converged
        same_count += estimate.iterations == iterations
        assert np.allclose(estimate.c_M_o, expected, rtol=0, atol=1e-9)
    assert same_count >= 29  # round-off may move a stop test that lands on the tolerance


@pytest.mark.parametrize("points", [4, 32])
@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_every_non_finite_image_point_is_refused_on_every_path_without_a_warning(points, bad):
    rng = np.random.default_rng(400 + points)
    model, _, uv = _model_and_pose(rng, points)
    for path in (*_both_paths(model), *(Posit(model, compiled=True) for _ in COMPILED[:-1])):
        for index in (0, points - 1):
            broken = uv.copy()
            broken[index, index % 2] = bad
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a node logs a RuntimeWarning as noise
                with pytest.raises(PoseError, match="finite"):
                    path.estimate(broken, CAMERA)


def test_image_points_of_the_wrong_shape_are_refused_with_their_shape():
    posit = Posit(random_model(np.random.default_rng(5), 8))
    with pytest.raises(PoseError, match=r"shape \(N, 2\), got \(8, 3\)"):
        posit.estimate(np.zeros((8, 3)), CAMERA)
    with pytest.raises(PoseError, match="7 image points for a model of 8"):
        posit.estimate(np.zeros((7, 2)), CAMERA)
    assert posit.estimate(reprojection(random_visible_pose(np.random.default_rng(6), TargetModel(
        posit.object_points, np.full(8, 0.004)), CAMERA), posit.object_points, CAMERA)[0].tolist(), CAMERA).converged


def test_a_pose_beyond_twice_the_models_extent_has_every_point_in_front():
    # the array path skips its per-point depth test when t_z > 2 max |M_i|: check the premise
    rng = np.random.default_rng(7)
    model = random_model(rng, 32) + [0.2, 0.0, 0.0]  # points off the target frame's origin
    posit = Posit(model)
    for _ in range(2000):
        R = se3.quaternion_to_matrix(rng.normal(size=4))
        t_z = posit._extent * (1 + 1e-9 + rng.exponential(0.01))
        assert np.all(model @ R[2] + t_z > 0)
