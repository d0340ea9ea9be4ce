"""POSIT's compiled steps (pbvs_ros/perception/_posit.c) against its Python steps (posit.py): the
same pose, iterations and RMS to round-off, the same refusals, and no crash on a bad buffer."""
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_ros.bench.perception import random_model, random_visible_pose
from pbvs_ros.perception import posit as posit_module
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.posit import Posit, PoseError, reprojection
from pbvs_ros.perception.target import TargetModel, regular_tetrahedron

CAMERA = CameraIntrinsics()
ANISOTROPIC = CameraIntrinsics(fx=700.0, fy=760.0, cx=330.0, cy=250.0)
_posit = posit_module._posit


def _pair(model, **options):
    return Posit(model, compiled=True, **options), Posit(model, compiled=False, **options)


def _outcome(posit, uv, camera):
    """(pose, iterations, converged, rms) or the PoseError's message."""
    try:
        estimate = posit.estimate(uv, camera)
    except PoseError as error:
        return str(error)
    return estimate.c_M_o, estimate.iterations, estimate.converged, estimate.reprojection_rms_px


def _assert_same(compiled, python):
    if isinstance(python, str) or isinstance(compiled, str):
        assert compiled == python
        return
    assert np.allclose(compiled[0], python[0], rtol=1e-12, atol=1e-12)
    assert compiled[1:3] == python[1:3]
    assert compiled[3] == pytest.approx(python[3], rel=1e-9, abs=1e-12)


def test_posit_is_compiled_here():
    # make setup builds it: a missing module means every pose below was computed twice in Python
    assert _posit is not None and Posit(regular_tetrahedron()).compiled


def test_the_compiled_module_is_built_from_the_current_source():
    source = Path(posit_module.__file__).with_name("_posit.c")
    assert os.path.getmtime(_posit.__file__) >= os.path.getmtime(source), "run make setup: _posit.c changed"


@settings(max_examples=300, deadline=None)
@given(points=st.sampled_from([4, 5, 8, 16, 32]), seed=st.integers(0, 2**32 - 1),
       noise=st.sampled_from([0.0, 0.3, 3.0, 30.0]), anisotropic=st.booleans(),
       max_iterations=st.sampled_from([1, 3, 100]), tolerance=st.sampled_from([1e-8, 1e-12, 1e-3]))
def test_the_compiled_steps_give_the_python_steps_pose_iterations_and_rms(points, seed, noise, anisotropic,
                                                                          max_iterations, tolerance):
    rng = np.random.default_rng(seed)
    camera = ANISOTROPIC if anisotropic else CAMERA
    model = random_model(rng, points)
    c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), camera)
    uv = reprojection(c_M_o, model, camera)[0] + rng.normal(0.0, noise, (points, 2))
    compiled, python = _pair(model, tolerance=tolerance, max_iterations=max_iterations)
    _assert_same(_outcome(compiled, uv, camera), _outcome(python, uv, camera))


def _degenerate_images(uv):
    """Images that POS cannot take, or takes to a pose behind the camera, with what they break."""
    far = uv.copy()
    far[-1] = (CAMERA.cx + 5000.0, CAMERA.cy)  # out of the others' reach: POS puts it behind
    collinear = np.column_stack([np.linspace(100, 300, len(uv)), np.linspace(50, 250, len(uv))])
    yield "behind", far
    yield "coincident", np.full(uv.shape, 100.0)
    yield "collinear", collinear
    yield "one coordinate", np.column_stack([uv[:, 0], np.full(len(uv), 240.0)])
    for bad in (np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300):
        for index in (0, len(uv) - 1):
            broken = uv.copy()
            broken[index, index % 2] = bad
            yield f"{bad} at {index}", broken
    yield "huge", uv * 1e150
    yield "tiny", uv * 1e-150


@pytest.mark.parametrize("points", [4, 32])
def test_both_steps_refuse_the_same_images_with_the_same_reason(points):
    rng = np.random.default_rng(points)
    model = regular_tetrahedron() if points == 4 else random_model(rng, points)
    c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), CAMERA)
    uv = reprojection(c_M_o, model, CAMERA)[0]
    compiled, python = _pair(model)
    refused = set()
    for name, image in _degenerate_images(uv):
        with np.errstate(divide="raise", over="raise", invalid="raise"):  # numpy would warn: a node logs it
            expected = _outcome(python, image, CAMERA)
        actual = _outcome(compiled, image, CAMERA)
        _assert_same(actual, expected)
        if isinstance(actual, str):
            refused.add(actual)
        else:
            assert np.all(np.isfinite(actual[0])) and np.isfinite(actual[3]), name
    assert {"image points must be finite", posit_module._NO_SCALED_ROTATION} <= refused
    assert points != 4 or posit_module._BEHIND in refused


def _arguments(points=8):
    model = random_model(np.random.default_rng(1), points)
    posit = Posit(model)
    uv = reprojection(random_visible_pose(np.random.default_rng(2), TargetModel(model, np.full(points, 0.004)), CAMERA),
                      model, CAMERA)[0]
    return [posit.W, uv, posit.object_points, np.empty((4, 4)), CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy,
            (posit.tolerance / posit._radius) ** 2, 100]


def test_the_compiled_call_takes_its_own_arguments():
    status, iterations, converged, rms = _posit.posit(*_arguments())
    assert status == 0 and converged and iterations > 1 and rms < 1e-4


@pytest.mark.parametrize("index, value, error", [
    (1, lambda a: a[1].astype(np.float32), ValueError),        # uv of float32
    (1, lambda a: np.asfortranarray(a[1]), ValueError) ,       # uv not in C order
    (1, lambda a: a[1][:3], ValueError),                        # too few points
    (1, lambda a: a[1].ravel()[:15], ValueError),               # not whole points
    (1, lambda a: a[1].tolist(), TypeError),                    # no buffer
    (0, lambda a: a[0][:-1], ValueError),                       # W of the wrong size
    (2, lambda a: a[2][:, :2].copy(), ValueError),              # model of the wrong size
    (3, lambda a: np.empty((3, 4)), ValueError),                # out of the wrong size
    (3, lambda a: np.frombuffer(bytes(128)), ValueError) ,      # out read-only
    (4, lambda a: "800", TypeError),                            # fx not a number
    (9, lambda a: 2**70, OverflowError),                        # max_iterations beyond a C long
])
def test_the_compiled_call_refuses_a_wrong_argument_without_writing(index, value, error):
    arguments = _arguments()
    arguments[index] = value(arguments)
    out = arguments[3] if index != 3 else np.empty((4, 4))
    before = out.copy() if index != 3 else None
    with pytest.raises(error):
        _posit.posit(*arguments)
    if before is not None:
        assert np.array_equal(out, before, equal_nan=True)


def test_the_compiled_call_refuses_a_wrong_number_of_arguments():
    with pytest.raises(TypeError, match="10 arguments"):
        _posit.posit(*_arguments()[:9])


def test_without_the_compiled_module_posit_runs_its_python_steps(monkeypatch):
    model = regular_tetrahedron()
    uv = reprojection(random_visible_pose(np.random.default_rng(3), TargetModel(model, np.full(4, 0.004)), CAMERA),
                      model, CAMERA)[0]
    expected = Posit(model, compiled=True).estimate(uv, CAMERA)
    monkeypatch.setattr(posit_module, "_posit", None)
    with pytest.raises(PoseError, match="not built"):
        Posit(model, compiled=True)
    fallback = Posit(model)
    assert not fallback.compiled
    assert np.allclose(fallback.estimate(uv, CAMERA).c_M_o, expected.c_M_o, rtol=0, atol=1e-12)
