"""`pose_estimator`: /leds/points + /camera/camera_info -> /target/pose (labelling.py, posit.py).

Each /leds/points message (x = u, y = v [px], z = blob area [px]) is labelled as the target's
LEDs (size cue, then tracking) and its pose estimated with `method` (posit | posit_lm | sqpnp,
changeable at run time). The pose of the target frame in the camera frame is published with the
points' header stamp (the image's) and frame (camera_optical_frame if empty). A frame without a
valid pose publishes nothing; the reason is logged at most once per `log_period`. The intrinsics
are those of the latest valid /camera/camera_info (K; blob centres are undistorted when D is not
zero); an invalid one (camera.py says what is valid) is refused with the reason, throttled, and
the previous intrinsics stay in use.

QoS: both subscriptions are best effort, depth 10 (they match reliable and best-effort
publishers, e.g. a bag player, and keep every frame of a lockstep run); /target/pose is published
reliable, depth 10, which best-effort and reliable subscribers both accept.
"""
from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import PolygonStamped, PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo

from pbvs_ros import names
from pbvs_ros.msgconv import matrix_to_pose
from pbvs_ros.nodes._first_readers import FirstReaders
from pbvs_ros.nodes._ros import CAMERA_FRAME, GuardedNode, Param, declare, main_for
from pbvs_ros.nodes._throttle import ThrottledWarnings
from pbvs_ros.perception.camera import CameraIntrinsics, Distortion, camera_matrix_intrinsics, lens_distortion, undistort_points
from pbvs_ros.perception.labelling import LabellingConfig, LedLabeller
from pbvs_ros.perception.posit import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, METHODS, PoseEstimator
from pbvs_ros.perception.target import TargetModel

_TARGET = TargetModel.default()
_LABELLING = LabellingConfig()
PARAMS = [
    Param("method", "posit", "pose method: POSIT (the paper's), POSIT + Levenberg-Marquardt, or OpenCV SQPnP", choices=METHODS),
    Param("target.points", _TARGET.points.reshape(-1).tolist(), "LED centres in the target frame, x y z per LED [m]"),
    Param("target.led_radii", _TARGET.led_radii.tolist(), "LED sphere radii [m], the labelling's size cue"),
    Param("posit.tolerance", DEFAULT_TOLERANCE, "POSIT stops when no eps_i changes by more than this [-]", 1e-15, 1e-2),
    Param("posit.max_iterations", DEFAULT_MAX_ITERATIONS, "POSIT iteration limit [-]", 1, 10000),
    Param("labelling.max_reprojection_px", _LABELLING.max_reprojection_px, "largest reprojection RMS of a published pose [px]", 1e-3, 1000.0),
    Param("labelling.pixel_sigma_px", _LABELLING.pixel_sigma_px, "assumed blob-centre noise per coordinate [px]", 1e-4, 100.0),
    Param("labelling.size_sigma", _LABELLING.size_sigma, "assumed relative blob-area noise [-, log units]", 1e-4, 10.0),
    Param("labelling.rim_px", _LABELLING.rim_px, "pixelisation: relative area noise += rim_px / blob radius [px]", 0.0, 10.0),
    Param("labelling.max_size_chi2", _LABELLING.max_size_chi2, "size-cue chi-square above which labels are refused [-]", 1e-3, 1e6),
    Param("labelling.min_evidence", _LABELLING.min_evidence, "acquisition: chi-square lead of the best labelling over the next [-]", 0.0, 1e6),
    Param("labelling.gate_px", _LABELLING.gate_px, "tracking: largest distance of a blob from its predicted LED [px]", 1e-3, 10000.0),
    Param("labelling.ambiguity_ratio", _LABELLING.ambiguity_ratio, "tracking: second-nearest blob at least this many times farther [-]", 1.0, 1000.0),
    Param("labelling.max_lost_frames", _LABELLING.max_lost_frames, "frames without a pose before the track is dropped [-]", 0, 100000),
    Param("labelling.max_acquire_blobs", _LABELLING.max_acquire_blobs, "acquisition: most blobs whose assignments to the LEDs are tried (4: 24 fits, 5: 120, 6: 360; their times: docs/benchmarks.md) [-]", 1, 10),
    Param("log_period", 1.0, "at most one 'no pose' log line per this period [s]", 0.0, 3600.0),
]


def labelling_config(values: dict) -> LabellingConfig:
    """LabellingConfig from the `labelling.*` parameters; ValueError if invalid."""
    config = LabellingConfig(
        max_reprojection_px=float(values["labelling.max_reprojection_px"]),
        pixel_sigma_px=float(values["labelling.pixel_sigma_px"]),
        size_sigma=float(values["labelling.size_sigma"]),
        rim_px=float(values["labelling.rim_px"]),
        max_size_chi2=float(values["labelling.max_size_chi2"]),
        min_evidence=float(values["labelling.min_evidence"]),
        gate_px=float(values["labelling.gate_px"]),
        ambiguity_ratio=float(values["labelling.ambiguity_ratio"]),
        max_lost_frames=int(values["labelling.max_lost_frames"]),
        max_acquire_blobs=int(values["labelling.max_acquire_blobs"]),
    )
    config.validate()
    return config


def build_labeller(values: dict) -> LedLabeller:
    """The labeller (model, thresholds, POSIT settings) of parameter values; ValueError if invalid."""
    if values["method"] not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {values['method']!r}")
    model = TargetModel.from_parameters(list(values["target.points"]), list(values["target.led_radii"]))
    estimator = PoseEstimator(model.points, float(values["posit.tolerance"]), int(values["posit.max_iterations"]))
    return LedLabeller(model, labelling_config(values), estimator)


def intrinsics_of(msg: CameraInfo) -> tuple[CameraIntrinsics, Distortion | None]:
    """(intrinsics from K, lens distortion or None); ValueError naming what makes the CameraInfo unusable."""
    return camera_matrix_intrinsics(msg.k, msg.width, msg.height), lens_distortion(msg.distortion_model, msg.d)


def stamp_seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class PoseEstimatorNode(GuardedNode):
    def __init__(self) -> None:
        super().__init__("pose_estimator")
        self.warnings = ThrottledWarnings(self.get_logger())
        self.values = declare(self, PARAMS)
        self.labeller = build_labeller(self.values)
        self.intrinsics: CameraIntrinsics | None = None
        self.distortion: Distortion | None = None
        self._camera_key: tuple | None = None
        self.last_stamp: float | None = None

        best_effort = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10,
            reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
        )
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10,
            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
        )
        self.pose_out = FirstReaders(self, PoseStamped, names.TARGET_POSE, reliable)  # the first poses wait for their readers
        self.create_subscription(CameraInfo, names.CAMERA_INFO, self.on_camera_info, best_effort)
        self.create_subscription(PolygonStamped, names.LED_POINTS, self.on_points, best_effort)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(self.after_set_parameters)
        self.get_logger().info(f"method {self.values['method']}")

    # --- parameters ---------------------------------------------------------------------------

    def on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        candidate.update({p.name: p.value for p in parameters})
        try:
            build_labeller(candidate)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def after_set_parameters(self, parameters: list[Parameter]) -> None:
        self.values.update({p.name: p.value for p in parameters})
        names = {p.name for p in parameters}
        if names & {"target.points", "target.led_radii", "posit.tolerance", "posit.max_iterations"}:
            self.labeller = build_labeller(self.values)  # a new model: labels are derived afresh
        elif any(name.startswith("labelling.") for name in names):
            self.labeller.config = labelling_config(self.values)  # same model: the track is kept
        self.get_logger().info("set " + ", ".join(f"{p.name}={p.value}" for p in parameters))

    # --- callbacks ------------------------------------------------------------------------------

    def on_camera_info(self, msg: CameraInfo) -> None:
        key = (tuple(msg.k), tuple(msg.d), msg.distortion_model, msg.width, msg.height)
        if key == self._camera_key:
            return  # same camera: keep the intrinsics object (POSIT caches its normalisation)
        try:
            self.intrinsics, self.distortion = intrinsics_of(msg)
        except ValueError as error:
            kept = "the previous intrinsics stay in use" if self.intrinsics is not None else "no intrinsics yet"
            self.warnings.warn("camera_info refused", f"camera_info refused: {error}; {kept}", self.values["log_period"])
            return
        self._camera_key = key

    def on_points(self, msg: PolygonStamped) -> None:
        if self.intrinsics is None:
            self.no_pose(f"no {self.topic(names.CAMERA_INFO)} received yet")
            return
        stamp = stamp_seconds(msg.header.stamp)
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.labeller.reset()  # time went back (a replayed bag restarted): the track is void
        self.last_stamp = stamp
        blobs = np.array([(p.x, p.y, p.z) for p in msg.polygon.points], dtype=float).reshape(-1, 3)
        points = self.undistorted(blobs[:, :2])
        result = self.labeller.update(points, blobs[:, 2], stamp, self.intrinsics, self.values["method"])
        if result.estimate is None:  # the labeller never returns a non-finite pose (see _checked_pose)
            self.no_pose(result.reason)
            return
        pose = PoseStamped()
        pose.header.stamp = msg.header.stamp
        pose.header.frame_id = msg.header.frame_id or CAMERA_FRAME
        pose.pose = matrix_to_pose(result.c_M_o)
        self.pose_out.publish(pose)

    def undistorted(self, points: np.ndarray) -> np.ndarray:
        """Blob centres (N, 2) as ideal pinhole pixels (through D when the camera has distortion)."""
        return undistort_points(self.intrinsics, self.distortion, points)

    def no_pose(self, reason: str) -> None:
        self.warnings.warn("no pose", f"no pose: {reason}", self.values["log_period"])


main = main_for(PoseEstimatorNode)

if __name__ == "__main__":
    sys.exit(main())
