"""Which blob is which LED: labelling from the size cue, then tracking, so labels never flip.

A regular tetrahedron of identical LEDs has 12 rotational symmetries, so one image gives 12 poses
that fit equally well (docs/design.md, The target). The target model breaks them by LED size
(target.py: LED 0 largest, LED 1 medium, LEDs 2 and 3 small). Per frame, `LedLabeller.update`:

1. Tracking (`track`): when the last frame had a pose, the model is projected at the pose
   predicted for this frame (constant camera-frame screw from the last two poses, the motion model
   of the paper's screw law), and each LED takes its nearest blob, within `gate_px`, unambiguously
   (the second-nearest blob at least `ambiguity_ratio` times farther, no blob taken twice). Extra
   blobs (reflections, noise) are ignored. The pose must then reproject within
   `max_reprojection_px` and the blob sizes must still be consistent with the labels.
2. Acquisition (`acquire`), when there is no track or tracking failed: with at least as many
   blobs as LEDs and at most `max_acquire_blobs`, every assignment of distinct blobs to the LEDs is
   tried (24 for 4 blobs, 120 for 5, 360 for 6: a reflection there from the first frame is left
   out by the fit itself); POSIT + LM fits each (a proper rotation, det +1), and those that reproject
   within `max_reprojection_px` are scored by two cues, as chi-square terms:
   - geometry: sum of squared reprojection residuals / `pixel_sigma_px`^2. It rejects the mirror
     labelling of LEDs 2 and 3 wherever perspective shows it (not in the centred, symmetric view
     of the paper's desired pose, where both reproject exactly), and says nothing about the 12
     rotational symmetries;
   - LED size: with the candidate's depths Z_i, the blob area a_i should be proportional to
     (r_i / Z_i)^2; the log residuals, weighted mean removed (the area scale depends on threshold
     and blur), weighted by their expected noise (`size_sigma` plus pixelisation of the rim,
     `rim_px` / blob radius). Normalising by depth is what tells LED 0 from a nearer LED 1, and
     the apex-front pose from its mirror.
   The candidate of lowest total wins if its size term is at most `max_size_chi2` and the
   runner-up's total exceeds it by at least `min_evidence` (a log-likelihood ratio of
   min_evidence / 2); otherwise the frame is ambiguous.
3. Anything else is "no pose" with the reason (too few blobs, more than `max_acquire_blobs`, ambiguous
   sizes or assignment, no fit), never a guess. After `max_lost_frames` frames without a pose
   the track is dropped and labels are re-derived from the cue.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.posit import METHODS, PoseError, PoseEstimate, PoseEstimator, reprojection
from pbvs_ros.perception.target import TargetModel


@dataclass(frozen=True)
class LabellingConfig:
    """Thresholds of labelling and tracking (pixels, log-area units, frames)."""

    max_reprojection_px: float = 2.0  # RMS; a labelled pose must fit this well
    # Assumed noise of the detector's output. Defaults fit leds.py on anti-aliased LED images (the
    # simulator's): centres to ~0.01 px, equivalent areas to ~0.3 %; kept a few times larger.
    pixel_sigma_px: float = 0.1  # of a blob centre, per coordinate
    size_sigma: float = 0.02  # relative, of a blob area (log units), besides the rim's
    rim_px: float = 0.05  # pixelisation: relative area noise += rim_px / blob radius [px]
    max_size_chi2: float = 16.0  # size term of an accepted labelling (3 dof for 4 LEDs: p ~ 0.001)
    min_evidence: float = 16.0  # acquisition: runner-up's total chi-square minus the winner's
    gate_px: float = 20.0  # tracking: an LED's blob lies within this distance of its prediction
    ambiguity_ratio: float = 2.0  # tracking: second-nearest blob at least this many times farther
    max_lost_frames: int = 5  # frames without a pose before the track is dropped
    max_acquire_blobs: int = 5  # acquisition: most blobs whose assignments are tried (120 fits for 5; times in docs/benchmarks.md)

    def validate(self) -> None:
        positive = (self.max_reprojection_px, self.pixel_sigma_px, self.size_sigma, self.max_size_chi2, self.gate_px)
        if not all(value > 0 for value in positive) or self.rim_px < 0 or self.min_evidence < 0:
            raise ValueError("labelling thresholds and sigmas must be > 0 (rim_px, min_evidence >= 0)")
        if self.ambiguity_ratio < 1.0 or self.max_lost_frames < 0:
            raise ValueError("ambiguity_ratio must be >= 1 and max_lost_frames >= 0")
        if not 1 <= self.max_acquire_blobs <= 10:
            raise ValueError("max_acquire_blobs must be in [1, 10] (10 blobs: 5040 fits per acquisition)")


@dataclass(frozen=True)
class LabelledPose:
    """The outcome of one frame: a pose, or None with the reason.

    `blob_of_led[i]` is the index (into the input blobs) of LED i; `acquired` says whether the
    labels came from the size cue this frame (else from tracking).
    """

    estimate: PoseEstimate | None
    reason: str = ""
    blob_of_led: tuple[int, ...] = ()
    acquired: bool = False

    @property
    def c_M_o(self) -> np.ndarray | None:
        return None if self.estimate is None else self.estimate.c_M_o


def size_chi2(areas: np.ndarray, led_radii: np.ndarray, depths: np.ndarray, size_sigma: float, rim_px: float) -> float:
    """Chi-square of the size cue: 0 when blob areas are exactly proportional to (r_i / Z_i)^2.

    `areas` (N,) [px] of the blobs labelled as LEDs of radii `led_radii` (N,) [m] at `depths` (N,)
    [m]. Residuals d_i = log(a_i) - 2 log(r_i / Z_i), with variance size_sigma^2 + (rim_px / R_i)^2
    (R_i = sqrt(a_i / pi), the blob radius: small blobs have noisier areas); their weighted mean
    (the unknown area scale) removed.
    """
    areas = np.maximum(areas, 1e-9)
    residuals = np.log(areas) - 2.0 * np.log(led_radii / depths)
    weights = 1.0 / (size_sigma**2 + rim_px**2 * np.pi / areas)
    mean = float(np.sum(weights * residuals) / np.sum(weights))
    return float(np.sum(weights * (residuals - mean) ** 2))


def predicted_pose(poses: list[tuple[float, np.ndarray]], stamp: float) -> np.ndarray:
    """c_M_o at `stamp` from the last poses [(t, c_M_o), ...]: constant screw in the camera frame.

    With c_M_o(t2) = exp(xi) c_M_o(t1), the prediction is exp(xi (t - t2) / (t2 - t1)) c_M_o(t2).
    At a steady frame rate the ratio is 1 and exp(log) is skipped: the prediction is
    exp(xi) c_M_o(t2), the last motion applied once more.
    """
    t2, M2 = poses[-1]
    if len(poses) < 2:
        return M2
    t1, M1 = poses[-2]
    if not t2 > t1:
        return M2
    motion = M2 @ se3.inverse(M1)
    ratio = (stamp - t2) / (t2 - t1)
    if math.isclose(ratio, 1.0, rel_tol=1e-9):
        return motion @ M2
    return se3.se3_exp(se3.se3_log(motion) * ratio) @ M2


def nearest_assignment(predicted: np.ndarray, points: np.ndarray, gate: float, ratio: float) -> tuple[list[int] | None, str]:
    """Blob index per LED: nearest to its prediction (N, 2), unique and unambiguous, else (None, why)."""
    distances = np.linalg.norm(predicted[:, None, :] - points[None, :, :], axis=2)
    order = np.argsort(distances, axis=1)
    chosen = []
    for led, row in enumerate(order):
        nearest = distances[led, row[0]]
        if nearest > gate:
            return None, f"LED {led}: no blob within {gate:.0f} px of its predicted position"
        if len(row) > 1 and distances[led, row[1]] < max(ratio * nearest, 1.0):
            return None, f"LED {led}: two blobs near its predicted position"
        chosen.append(int(row[0]))
    if len(set(chosen)) < len(chosen):
        return None, "two LEDs predicted onto the same blob"
    return chosen, ""


class LedLabeller:
    """Labels the blobs of successive frames as the model's LEDs and estimates the pose.

    `update(points (M, 2) [px], areas (M,) [px], stamp [s], method)` -> LabelledPose. One instance
    per image stream: it holds the track (the last poses and labels).
    """

    def __init__(self, model: TargetModel, config: LabellingConfig = LabellingConfig(),
                 estimator: PoseEstimator | None = None) -> None:
        """`estimator` for `model.points` (e.g. with its own POSIT tolerance); a default one if None."""
        model.validate()
        config.validate()
        self.model = model
        self.config = config
        self.estimator = estimator if estimator is not None else PoseEstimator(model.points)
        self._poses: list[tuple[float, np.ndarray]] = []
        self._lost = 0

    @property
    def tracking(self) -> bool:
        return bool(self._poses)

    def reset(self) -> None:
        """Forget the track: the next frame is labelled from the size cue."""
        self._poses = []
        self._lost = 0

    def update(self, points: np.ndarray, areas: np.ndarray, stamp: float, intrinsics: CameraIntrinsics,
               method: str = "posit_lm") -> LabelledPose:
        if method not in METHODS:
            raise ValueError(f"unknown pose method {method!r}: choose one of {', '.join(METHODS)}")
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        areas = np.asarray(areas, dtype=float).reshape(-1)
        result = self._label(points, areas, stamp, intrinsics, method)
        if result.estimate is None:
            self._lost += 1
            if self._lost > self.config.max_lost_frames:
                self._poses = []
        else:
            self._lost = 0
            self._poses = [*self._poses[-1:], (stamp, result.estimate.c_M_o)]
        return result

    def _label(self, points, areas, stamp, intrinsics, method) -> LabelledPose:
        n = len(self.model.points)
        if len(points) != len(areas):
            return LabelledPose(None, f"{len(points)} points but {len(areas)} areas")
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(areas))):
            return LabelledPose(None, "non-finite blob coordinates or areas")
        if len(points) < n:
            return LabelledPose(None, f"{len(points)} blobs, {n} LEDs needed")
        why_not_tracked = ""
        if self._poses:
            tracked = self.track(points, areas, stamp, intrinsics, method)
            if tracked.estimate is not None:
                return tracked
            why_not_tracked = f"tracking lost ({tracked.reason}); "
        acquired = self.acquire(points, areas, intrinsics, method)
        if acquired.estimate is None:
            return LabelledPose(None, why_not_tracked + acquired.reason)
        return acquired

    # --- tracking ---------------------------------------------------------------------------------

    def track(self, points: np.ndarray, areas: np.ndarray, stamp: float, intrinsics: CameraIntrinsics,
              method: str) -> LabelledPose:
        """Labels by nearest neighbour to the model projected at the predicted pose."""
        c_M_o = predicted_pose(self._poses, stamp)
        predicted, depths = reprojection(c_M_o, self.model.points, intrinsics)
        if not np.all(depths > 0.0):
            return LabelledPose(None, "predicted pose puts LEDs behind the camera")
        blob_of_led, why = nearest_assignment(predicted, points, self.config.gate_px, self.config.ambiguity_ratio)
        if blob_of_led is None:
            return LabelledPose(None, why)
        return self._checked_pose(points, areas, blob_of_led, intrinsics, method, acquired=False)

    def _checked_pose(self, points, areas, blob_of_led, intrinsics, method, acquired,
                      estimate: PoseEstimate | None = None) -> LabelledPose:
        """The pose of these labels (fitted here unless `estimate` is that fit), if it passes every check.

        A returned estimate is always finite: a non-finite c_M_o fails the reprojection check
        (its RMS is NaN or inf, and `not rms <= max` rejects it), and is refused here explicitly too.
        """
        if estimate is None:
            try:
                estimate = self.estimator.estimate(points[blob_of_led], intrinsics, method)
            except PoseError as error:
                return LabelledPose(None, f"pose: {error}")
        if not np.isfinite(estimate.c_M_o).all():
            return LabelledPose(None, "non-finite pose")
        if method == "posit" and not estimate.converged:
            return LabelledPose(None, f"POSIT did not converge in {estimate.iterations} iterations")
        if not estimate.reprojection_rms_px <= self.config.max_reprojection_px:
            return LabelledPose(None, f"reprojection RMS {estimate.reprojection_rms_px:.2f} px > "
                                      f"{self.config.max_reprojection_px:.2f} px")
        chi2 = self._size_chi2(estimate.c_M_o, areas[blob_of_led])
        if not chi2 <= self.config.max_size_chi2:
            return LabelledPose(None, f"blob sizes do not match the labels (chi-square {chi2:.1f})")
        return LabelledPose(estimate, "", tuple(blob_of_led), acquired)

    def _size_chi2(self, c_M_o: np.ndarray, areas: np.ndarray) -> float:
        depths = self.model.points @ c_M_o[2, :3] + c_M_o[2, 3]
        return size_chi2(areas, self.model.led_radii, depths, self.config.size_sigma, self.config.rim_px)

    # --- acquisition from the size cue ---------------------------------------------------------------

    def acquire(self, points: np.ndarray, areas: np.ndarray, intrinsics: CameraIntrinsics,
                method: str) -> LabelledPose:
        """Labels from geometry and the LED size cue alone (no history); see the module docstring."""
        if len(points) > self.config.max_acquire_blobs:
            return LabelledPose(None, f"{len(points)} blobs: labelling from the size cue tries at most "
                                      f"{self.config.max_acquire_blobs} (labelling.max_acquire_blobs)")
        candidates = sorted(self._fitting_candidates(points, areas, intrinsics), key=lambda c: c[:3])
        if not candidates:
            return LabelledPose(None, "no labelling of the blobs fits the target model")
        best_total, best_size, best, best_estimate = candidates[0]
        if best_size > self.config.max_size_chi2:
            return LabelledPose(None, f"blob sizes match no labelling (best size chi-square {best_size:.1f})")
        if len(candidates) > 1 and candidates[1][0] - best_total < self.config.min_evidence:
            return LabelledPose(None, f"labelling ambiguous (chi-square {best_total:.1f} vs {candidates[1][0]:.1f})")
        # the candidates were fitted with posit_lm: reuse that fit rather than fitting the winner again
        reuse = best_estimate if method == "posit_lm" else None
        return self._checked_pose(points, areas, list(best), intrinsics, method, acquired=True, estimate=reuse)

    def _fitting_candidates(self, points, areas, intrinsics) -> list[tuple[float, float, tuple[int, ...], PoseEstimate]]:
        """(total chi-square, size chi-square, assignment, posit_lm fit) of every assignment that reprojects well.

        An assignment gives each LED a distinct blob. They are distinct, so sorting the tuples
        never reaches (compares) the estimates.
        """
        candidates = []
        for assignment in itertools.permutations(range(len(points)), len(self.model.points)):
            try:
                estimate = self.estimator.estimate(points[list(assignment)], intrinsics, "posit_lm")
            except PoseError:
                continue
            rms = estimate.reprojection_rms_px
            if not rms <= self.config.max_reprojection_px:
                continue
            # the RMS is over the model's points, the assigned blobs: N rms^2 is their residuals' sum
            geometry = len(self.model.points) * (rms / self.config.pixel_sigma_px) ** 2
            size = self._size_chi2(estimate.c_M_o, areas[list(assignment)])
            if math.isfinite(size):
                candidates.append((geometry + size, size, assignment, estimate))
        return candidates
