"""`pbvs bench perception`: LED detection per frame, POSIT vs posit_lm vs OpenCV SQPnP per pose.

All figures are medians of single calls timed with perf_counter, measured in the same run on the
same inputs, interleaved so that machine load affects every method alike:
- detection: `leds.detect_image` on mono8 frames of the default target, anti-aliased discs of the
  LEDs' projected radii at random poses (0.5-2 m), with sensor noise, at 640x480 (`detect_ms_median`,
  also `detect_ms_median_640x480`), 1280x960 and 1920x1080 (`detect_ms_median_WxH`). The
  intrinsics scale with the image width (f = 800 px x W / 640, principal point at the centre):
  the default camera's field across the width, so an LED spans the same fraction of the width at
  every size (3 x its 640x480 radius at 1920x1080); the same poses (visible in the narrowest
  field, 1920x1080's) at every size.
  `detect_ms_per_megapixel` is the slope of the least-squares line through the three
  (megapixels, median ms) points: the cost that grows with the image, without the fixed part;
- pose: each method on the same noise-free 4-point images of random poses (SQPnP: the bare
  cv2.solvePnP call, its wrong poses counted in `sqpnp_failures`). POSIT is timed as the pose
  estimator runs it (`posit_us_median`: compiled where `_posit.c` was built, `posit_compiled`)
  and in its Python steps (`posit_python_us_median`), whose time is split into its parts (set-up
  per image: one product of the pixels with the model's W; the float iteration; pose +
  reprojection RMS), to show where the time goes on four points (per-call overhead, not
  arithmetic);
- pose against the model's size: POSIT (`Posit.estimate`, as the pose estimator calls it,
  validation and reprojection RMS included), its Python steps and the bare SQPnP call on random
  non-coplanar models of N = 4, 8, 16, 32 points (uniform in a 0.1 m cube) at random visible
  poses, noise-free: `posit_us_median_N`, `sqpnp_us_median_N`, their ratio `posit_over_sqpnp_N`
  and the worst ratio `posit_over_sqpnp_max`; the same for the Python steps
  (`posit_python_us_median_N`, `posit_python_over_sqpnp_N`, `posit_python_over_sqpnp_max`);
- labelling: one tracked frame, and one acquisition (24 assignments fitted) from the size cue.
"""
from __future__ import annotations

import argparse
import time
from typing import Callable

import cv2
import numpy as np

from pbvs_ros import scenario

from pbvs_ros.commands._arguments import non_negative_int, positive_int
from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.labelling import LabellingConfig, LedLabeller
from pbvs_ros.perception.leds import detect_image
from pbvs_ros.perception.posit import Posit, PoseError, PoseEstimator, reprojection, sqpnp
from pbvs_ros.perception.target import TargetModel

HELP = "LED detection, POSIT, posit_lm and OpenCV SQPnP timings (medians)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--poses", type=positive_int, default=200, help="random poses (default 200)")
    parser.add_argument("--repeats", type=positive_int, default=20, help="timed calls per pose (default 20)")
    parser.add_argument("--seed", type=non_negative_int, default=0)


def random_visible_pose(rng: np.random.Generator, model: TargetModel, camera: CameraIntrinsics) -> np.ndarray:
    """c_M_o at 0.5-2 m, uniform random rotation, every LED at least 20 px inside the image."""
    while True:
        c_R_o = se3.quaternion_to_matrix(rng.normal(size=4))
        pixel = rng.uniform([0, 0], [camera.width, camera.height])
        ray = np.array([(pixel[0] - camera.cx) / camera.fx, (pixel[1] - camera.cy) / camera.fy, 1.0])
        c_M_o = se3.transform(c_R_o, ray / np.linalg.norm(ray) * rng.uniform(0.5, 2.0))
        uv, z = reprojection(c_M_o, model.points, camera)
        if np.all(z > 0) and np.all((uv > 20) & (uv < [camera.width - 20, camera.height - 20])):
            return c_M_o


def led_frame(c_M_o: np.ndarray, model: TargetModel, camera: CameraIntrinsics, rng: np.random.Generator) -> np.ndarray:
    """(H, W) uint8: the LEDs as anti-aliased discs (1/16 px positions), dark noisy background."""
    uv, z = reprojection(c_M_o, model.points, camera)
    radii = camera.fx * model.led_radii / z
    frame = np.zeros((camera.height, camera.width), np.uint8)
    for (u, v), r in zip(uv, radii):
        centre = (int(round(u * 16)), int(round(v * 16)))
        cv2.circle(frame, centre, int(round(r * 16)), 230, -1, cv2.LINE_AA, shift=4)
    noise = rng.normal(8.0, 2.0, frame.shape)
    return np.clip(frame + noise, 0, 255).astype(np.uint8)


DETECT_SIZES = ((640, 480), (1280, 960), (1920, 1080))
MODEL_SIZES = (4, 8, 16, 32)


def scaled_camera(width: int, height: int) -> CameraIntrinsics:
    """The default camera's intrinsics for a (width, height) image: f x width / 640, centred."""
    f = CameraIntrinsics().fx * width / 640.0
    return CameraIntrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def random_model(rng: np.random.Generator, points: int) -> np.ndarray:
    """(points, 3) [m] uniform in a 0.1 m cube, well away from coplanar (POSIT needs a 3D model)."""
    while True:
        model = rng.uniform(-0.05, 0.05, (points, 3))
        singular = np.linalg.svd(model - model.mean(axis=0), compute_uv=False)
        if singular[-1] > 0.2 * singular[0]:
            return model


def least_squares_slope(x: list[float], y: list[float]) -> float:
    """Slope of the least-squares line y = a + b x."""
    return float(np.polyfit(x, y, 1)[0])


def time_call(call: Callable[[], object], repeats: int) -> list[float]:
    """Durations [s] of `repeats` calls."""
    durations = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        durations.append(time.perf_counter() - start)
    return durations


def run(args: argparse.Namespace) -> dict:
    rng = np.random.default_rng(args.seed)
    camera = CameraIntrinsics()
    model = TargetModel.default()
    estimator = PoseEstimator(model.points)
    posit = estimator.posit
    python = Posit(model.points, compiled=False)
    poses = [random_visible_pose(rng, model, camera) for _ in range(args.poses)]
    K = camera.K

    cameras = {size: scaled_camera(*size) for size in DETECT_SIZES}
    narrowest = cameras[DETECT_SIZES[-1]]
    detect_s: dict[tuple[int, int], list[float]] = {size: [] for size in DETECT_SIZES}
    for _ in range(max(args.poses // 4, 1)):
        c_M_o = random_visible_pose(rng, model, narrowest)
        for size, sized in cameras.items():  # interleaved: load hits every size alike
            frame = led_frame(c_M_o, model, sized, rng)
            detect_s[size] += time_call(lambda: detect_image(frame, "mono8"), max(args.repeats // 4, 1))
    detect_ms = {size: 1e3 * float(np.median(values)) for size, values in detect_s.items()}
    megapixels = [w * h / 1e6 for w, h in DETECT_SIZES]

    methods = ("posit", "posit_python", "sqpnp")
    by_points: dict[str, list[float]] = {f"{method}_{n}": [] for n in MODEL_SIZES for method in methods}
    for _ in range(max(args.poses // 4, 1)):
        for n in MODEL_SIZES:
            points = random_model(rng, n)
            shaped = TargetModel(points, np.full(n, 0.004))
            n_posit, n_python = PoseEstimator(points).posit, Posit(points, compiled=False)
            n_uv, _ = reprojection(random_visible_pose(rng, shaped, camera), points, camera)
            by_points[f"posit_{n}"] += time_call(lambda: n_posit.estimate(n_uv, camera), args.repeats)
            by_points[f"posit_python_{n}"] += time_call(lambda: n_python.estimate(n_uv, camera), args.repeats)
            by_points[f"sqpnp_{n}"] += time_call(
                lambda: cv2.solvePnP(points, n_uv, K, None, flags=cv2.SOLVEPNP_SQPNP), args.repeats)
    n_us = {key: 1e6 * float(np.median(values)) for key, values in by_points.items()}
    ratios = {f"{method}_{n}": n_us[f"{method}_{n}"] / n_us[f"sqpnp_{n}"] for n in MODEL_SIZES
              for method in ("posit", "posit_python")}

    times: dict[str, list[float]] = {k: [] for k in ("posit", "posit_python", "posit_lm", "sqpnp", "setup", "iterate", "finish")}
    iterations = []
    sqpnp_failures = 0
    for c_M_o in poses:
        uv, _ = reprojection(c_M_o, model.points, camera)
        times["posit"] += time_call(lambda: posit.estimate(uv, camera), args.repeats)
        times["posit_python"] += time_call(lambda: python.estimate(uv, camera), args.repeats)
        times["posit_lm"] += time_call(lambda: estimator.estimate(uv, camera, "posit_lm"), args.repeats)
        # the bare OpenCV call (no reprojection RMS, which POSIT's time includes)
        times["sqpnp"] += time_call(lambda: cv2.solvePnP(model.points, uv, K, None, flags=cv2.SOLVEPNP_SQPNP), args.repeats)
        try:  # a failure: no pose, or one off the truth (the noise-free image has one exact pose)
            sqpnp_failures += se3.pose_error(c_M_o, sqpnp(model.points, uv, camera).c_M_o)[1] > 1e-6
        except PoseError:
            sqpnp_failures += 1
        iterations.append(posit.estimate(uv, camera).iterations)
        parts = _posit_parts(python, uv, camera, args.repeats)
        for key, values in parts.items():
            times[key] += values

    labeller = LedLabeller(model)
    c_M_o = scenario.load("paper-exp").c_M_o  # the paper's initial pose
    uv, z = reprojection(c_M_o, model.points, camera)
    areas = np.pi * (camera.fx * model.led_radii / z) ** 2

    def acquire() -> None:
        labeller.reset()
        labeller.update(uv, areas, 0.0, camera)

    acquire_s = time_call(acquire, max(args.repeats // 4, 1))
    # acquisition with extra blobs (a reflection, another light) of the LEDs' mean area, away from
    # them: every assignment of distinct blobs to the LEDs is fitted, 120 for 5 blobs, 360 for 6
    extras = np.array([[100.0, 100.0], [540.0, 380.0]])
    acquire_more_s = {}
    for blobs in (5, 6):
        more = LedLabeller(model, LabellingConfig(max_acquire_blobs=blobs))
        more_uv = np.vstack([uv, extras[: blobs - 4]])
        more_areas = np.concatenate([areas, np.full(blobs - 4, areas.mean())])

        def acquire_more() -> None:
            more.reset()
            more.update(more_uv, more_areas, 0.0, camera)

        acquire_more_s[blobs] = time_call(acquire_more, max(args.repeats // 20, 1))
    labeller.update(uv, areas, 0.0, camera)
    track_s = time_call(lambda: labeller.update(uv, areas, 0.04, camera), args.repeats * 5)

    us = {key: 1e6 * float(np.median(values)) for key, values in times.items()}
    return {
        "detect_ms_median": detect_ms[DETECT_SIZES[0]],
        **{f"detect_ms_median_{w}x{h}": detect_ms[(w, h)] for w, h in DETECT_SIZES},
        "detect_ms_per_megapixel": least_squares_slope(megapixels, [detect_ms[size] for size in DETECT_SIZES]),
        "posit_compiled": posit.compiled,
        "posit_us_median": us["posit"],
        "posit_python_us_median": us["posit_python"],
        "posit_iterations_median": float(np.median(iterations)),
        "posit_setup_us_median": us["setup"],
        "posit_iterate_us_median": us["iterate"],
        "posit_finish_us_median": us["finish"],
        "posit_lm_us_median": us["posit_lm"],
        "sqpnp_us_median": us["sqpnp"],
        "posit_over_sqpnp": us["posit"] / us["sqpnp"],
        "label_track_us_median": 1e6 * float(np.median(track_s)),
        "label_acquire_ms_median": 1e3 * float(np.median(acquire_s)),
        "label_acquire_5_blobs_ms_median": 1e3 * float(np.median(acquire_more_s[5])),
        "label_acquire_6_blobs_ms_median": 1e3 * float(np.median(acquire_more_s[6])),
        **{f"posit_us_median_{n}": n_us[f"posit_{n}"] for n in MODEL_SIZES},
        **{f"sqpnp_us_median_{n}": n_us[f"sqpnp_{n}"] for n in MODEL_SIZES},
        **{f"posit_python_us_median_{n}": n_us[f"posit_python_{n}"] for n in MODEL_SIZES},
        **{f"posit_over_sqpnp_{n}": ratios[f"posit_{n}"] for n in MODEL_SIZES},
        **{f"posit_python_over_sqpnp_{n}": ratios[f"posit_python_{n}"] for n in MODEL_SIZES},
        "posit_over_sqpnp_max": max(ratios[f"posit_{n}"] for n in MODEL_SIZES),
        "posit_python_over_sqpnp_max": max(ratios[f"posit_python_{n}"] for n in MODEL_SIZES),
        "sqpnp_failures": sqpnp_failures,
        "poses": args.poses,
    }


def _posit_parts(posit, uv: np.ndarray, camera: CameraIntrinsics, repeats: int) -> dict[str, list[float]]:
    """POSIT's Python steps timed apart (Posit._setup, _iterate, _finish, as in Posit.estimate)."""
    terms = posit._setup(uv, camera)
    result = posit._iterate(terms)
    return {
        "setup": time_call(lambda: posit._setup(uv, camera), repeats),
        "iterate": time_call(lambda: posit._iterate(terms), repeats),
        "finish": time_call(lambda: posit._finish(result, terms, uv, camera), repeats),
    }
