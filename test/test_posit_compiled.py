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
from pbvs_ros.perception.posit import Posit, PoseError, PoseEstimator, reprojection
from pbvs_ros.perception.target import TargetModel, regular_tetrahedron
from c_compiler import c_compiler_works

CAMERA = CameraIntrinsics()
ANISOTROPIC = CameraIntrinsics(fx=700.0, fy=760.0, cx=330.0, cy=250.0)
_posit = posit_module._posit
# on a host without a C compiler the package installs without _posit (setup.py): nothing to compare
needs_compiled = pytest.mark.skipif(_posit is None, reason="POSIT's C extension is not built here")


def _pair(model, **options):
    return Posit(model, compiled=True, **options), Posit(model, compiled=False, **options)


def _outcome(posit, uv, camera):
    """(pose, iterations, converged, rms) or the PoseError's message."""
    try:
        estimate = posit.estimate(uv, camera)
    except PoseError as error:
        return str(error)
    return estimate.c_M_o, estimate.iterations, estimate.converged, estimate.reprojection_rms_px


def _assert_same(compiled, python, atol=1e-12):
    """The same refusal, or the same iterations and stop, and where both converged the same pose and
    RMS: an iteration that does not converge amplifies their round-off from step to step."""
    if isinstance(python, str) or isinstance(compiled, str):
        assert compiled == python
        return
    assert compiled[1:3] == python[1:3]
    assert np.all(np.isfinite(compiled[0])) and np.all(np.isfinite(python[0]))
    if python[2]:
        assert np.allclose(compiled[0], python[0], rtol=0, atol=atol)
        assert compiled[3] == pytest.approx(python[3], rel=1e-9, abs=atol)


def test_posit_is_compiled_wherever_a_c_compiler_works():
    if not c_compiler_works():
        pytest.skip("no working C compiler: the package runs POSIT's Python steps")
    # make setup builds it where it can: a missing module would leave the compiled steps untested
    assert posit_module._posit is not None and Posit(regular_tetrahedron()).compiled


@needs_compiled
def test_the_compiled_module_is_built_from_the_current_source():
    source = Path(posit_module.__file__).with_name("_posit.c")
    if not source.exists():
        pytest.skip("an installed package: its source is not beside it")
    assert os.path.getmtime(_posit.__file__) >= os.path.getmtime(source), "run make setup: _posit.c changed"


def _case(rng, points, noise, anisotropic):
    camera = ANISOTROPIC if anisotropic else CAMERA
    model = random_model(rng, points)
    c_M_o = random_visible_pose(rng, TargetModel(model, np.full(points, 0.004)), camera)
    return model, reprojection(c_M_o, model, camera)[0] + rng.normal(0.0, noise, (points, 2)), camera


@settings(max_examples=300, deadline=None)
@given(points=st.sampled_from([4, 5, 8, 16, 32]), seed=st.integers(0, 2**32 - 1),
       noise=st.sampled_from([0.0, 0.3, 3.0, 30.0]), anisotropic=st.booleans(),
       max_iterations=st.sampled_from([1, 2, 3, 10, 100, 10000]), log_tolerance=st.floats(-15.0, -2.0))
@needs_compiled
def test_the_compiled_steps_give_the_python_steps_pose_to_round_off_at_any_tolerance(
        points, seed, noise, anisotropic, max_iterations, log_tolerance):
    # the pose estimator's ranges: posit.tolerance 1e-15..1e-2, posit.max_iterations 1..10000;
    # near 1e-15 the stop test is round-off, and the two may stop apart, at the same fixed point
    model, uv, camera = _case(np.random.default_rng(seed), points, noise, anisotropic)
    compiled, python = _pair(model, tolerance=10.0 ** log_tolerance, max_iterations=max_iterations)
    expected, actual = _outcome(python, uv, camera), _outcome(compiled, uv, camera)
    if isinstance(expected, str) or isinstance(actual, str):
        assert actual == expected
    else:
        assert np.all(np.isfinite(actual[0])) and np.isfinite(actual[3])
        if actual[2] and expected[2]:
            assert np.allclose(actual[0], expected[0], rtol=0, atol=1e-9)
            assert actual[3] == pytest.approx(expected[3], rel=1e-6, abs=1e-9)


@needs_compiled
def test_the_compiled_steps_stop_where_the_python_steps_do_above_round_off():
    rng = np.random.default_rng(18)
    for _ in range(1500):
        model, uv, camera = _case(rng, int(rng.choice([4, 5, 8, 16, 32])), float(rng.choice([0.0, 0.5, 5.0])),
                                  bool(rng.integers(2)))
        compiled, python = _pair(model, tolerance=10.0 ** rng.uniform(-12, -2),
                                 max_iterations=int(rng.choice([1, 2, 3, 5, 10, 100])))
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
    rng = np.random.default_rng(len(uv))
    for k in range(20):  # where the sums of a path without the bound overflow, each its own way
        yield f"huge {k}", rng.choice([-1.0, 1.0], uv.shape) * 10.0 ** rng.uniform(303, 308, uv.shape)
    limit = posit_module.MAX_PIXEL
    for bad in (np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, limit, -limit, np.nextafter(limit, np.inf), 1e12):
        for index in (0, len(uv) - 1):
            broken = uv.copy()
            broken[index, index % 2] = bad
            yield f"{bad} at {index}", broken
    for scale in (1e5, 1e6, 1e7, 1e150, 1e-150):
        yield f"scaled by {scale}", uv * scale


@needs_compiled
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
    assert {posit_module._NOT_FINITE, posit_module._NO_SCALED_ROTATION} <= refused
    assert points != 4 or posit_module._BEHIND in refused


def _arguments(points=8):
    model = random_model(np.random.default_rng(1), points)
    posit = Posit(model)
    uv = reprojection(random_visible_pose(np.random.default_rng(2), TargetModel(model, np.full(points, 0.004)), CAMERA),
                      model, CAMERA)[0]
    return [posit.W, uv, posit.object_points, np.empty((4, 4)), CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy,
            (posit.tolerance / posit._radius) ** 2, 100]


@needs_compiled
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
@needs_compiled
def test_the_compiled_call_refuses_a_wrong_argument_without_writing(index, value, error):
    arguments = _arguments()
    arguments[index] = value(arguments)
    out = arguments[3] if index != 3 else np.empty((4, 4))
    before = out.copy() if index != 3 else None
    with pytest.raises(error):
        _posit.posit(*arguments)
    if before is not None:
        assert np.array_equal(out, before, equal_nan=True)


@needs_compiled
def test_the_compiled_call_refuses_a_wrong_number_of_arguments():
    with pytest.raises(TypeError, match="10 arguments"):
        _posit.posit(*_arguments()[:9])


def test_without_the_compiled_module_posit_runs_its_python_steps(monkeypatch):
    model = regular_tetrahedron()
    uv = reprojection(random_visible_pose(np.random.default_rng(3), TargetModel(model, np.full(4, 0.004)), CAMERA),
                      model, CAMERA)[0]
    expected = Posit(model, compiled=False).estimate(uv, CAMERA)
    monkeypatch.setattr(posit_module, "_posit", None)
    with pytest.raises(PoseError, match="not built"):
        Posit(model, compiled=True)
    fallback = Posit(model)
    assert not fallback.compiled
    assert np.allclose(fallback.estimate(uv, CAMERA).c_M_o, expected.c_M_o, rtol=0, atol=1e-12)


@needs_compiled
def test_a_model_or_image_in_any_memory_layout_gives_the_same_pose():
    rng = np.random.default_rng(4)
    model, uv, camera = _case(rng, 8, 0.5, False)
    expected = Posit(model, compiled=False).estimate(uv, camera).c_M_o
    packed = np.frombuffer(b"\0" + uv.tobytes(), dtype=float, count=uv.size, offset=1).reshape(uv.shape)
    assert not packed.flags.aligned
    layouts = [(np.asfortranarray(model), uv), (model, packed), (model, np.asfortranarray(uv)),
               (model, uv.astype(">f8")), (model, np.hstack([uv, uv])[:, :2])]
    for compiled in (True, False):
        for layout_model, layout_uv in layouts:
            pose = Posit(layout_model, compiled=compiled).estimate(layout_uv, camera).c_M_o
            assert np.allclose(pose, expected, rtol=0, atol=1e-12)


def test_no_iteration_or_focal_length_that_cannot_give_a_pose_is_taken():
    model = regular_tetrahedron()
    for max_iterations in (0, -1, 2**31, 2**63):
        with pytest.raises(ValueError, match="max_iterations must be in"):
            Posit(model, max_iterations=max_iterations)
    uv = reprojection(random_visible_pose(np.random.default_rng(5), TargetModel(model, np.full(4, 0.004)), CAMERA),
                      model, CAMERA)[0]
    for compiled in (True, False) if _posit is not None else (False,):
        for fx, fy in ((0.0, 800.0), (800.0, -1.0), (np.nan, 800.0), (1e-310, 1e-310), (800.0, np.inf), (1e13, 800.0)):
            for method in ("posit", "posit_lm", "sqpnp"):
                with pytest.raises(PoseError, match="focal lengths must be in"):
                    PoseEstimator(model, compiled=compiled).estimate(uv, CameraIntrinsics(fx=fx, fy=fy), method)


class _Refuses:
    def __float__(self):
        raise RuntimeError("no float here")


@needs_compiled
def test_the_compiled_call_refuses_what_cannot_give_a_pose_and_passes_on_an_argument_s_own_error():
    for index, value in ((9, 0), (9, -1), (4, 0.0), (5, -800.0), (4, float("nan")), (4, 1e-310), (5, 1e13)):
        arguments = _arguments()
        arguments[index] = value
        with pytest.raises(ValueError, match=r"max_iterations must be >= 1 and fx, fy in \[1e-6, 1e12\]"):
            _posit.posit(*arguments)
    arguments = _arguments()
    arguments[4], arguments[5] = "800", _Refuses()
    with pytest.raises(TypeError):  # the first argument's error, not a SystemError over it
        _posit.posit(*arguments)
    arguments[4] = 800.0
    with pytest.raises(RuntimeError, match="no float here"):
        _posit.posit(*arguments)


@pytest.mark.parametrize("points", [8, 32])  # the Python steps' plain-float and numpy paths
def test_an_image_point_beyond_max_pixel_is_refused_by_every_method_and_one_at_it_is_not(points):
    rng = np.random.default_rng(6)
    model, uv, camera = _case(rng, points, 0.0, False)
    limit = posit_module.MAX_PIXEL
    estimators = [PoseEstimator(model, compiled=compiled) for compiled in (True, False) if compiled is False or _posit]
    for value in (limit, -limit, np.nextafter(limit, np.inf), -np.nextafter(limit, np.inf), 1e12):
        image = uv.copy()
        image[3, 1] = value
        for estimator in estimators:
            for method in ("posit", "posit_lm", "sqpnp"):
                try:
                    estimator.estimate(image, camera, method)
                    refused = None
                except PoseError as error:
                    refused = str(error)
                if abs(value) > limit:
                    assert refused == posit_module._NOT_FINITE, (value, method)
                else:
                    assert refused != posit_module._NOT_FINITE, (value, method)
