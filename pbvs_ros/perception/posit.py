"""Pose of a known 3D model from one image: POSIT, POSIT + Levenberg-Marquardt, OpenCV SQPnP.

POSIT is DeMenthon & Davis, "Model-Based Object Pose in 25 Lines of Code" (IJCV 15, 1995),
implemented from the algorithm, not by calling OpenCV:

- POS (pose from orthography and scaling): with object vectors A_i = M0M_i and image points
  corrected for perspective, x'_i = x_i (1 + eps_i), the scaled rotation rows are the least-squares
  solutions I = B (x' - x0), J = B (y' - y0) with B = A^+ the model's pseudo-inverse (the paper's
  "object matrix", computed once per model); s = (|I| + |J|) / 2, Z0 = f / s, i = I/|I|,
  j = J/|J|, k = i x j.
- POSIT: eps_i = A_i . k / Z0 from the last pose, POS again, until eps stops changing.

Because x'_i is affine in q = k / Z0, so are I and J: I = a_x + C_x q, J = a_y + C_y q with
a_x = B (x - x0), C_x = B diag(x) A (and likewise for y), linear in the image coordinates: one
matrix product with W (`pos_terms_matrix`, once per model) gives a and C per image, and the
iteration then runs on 3-vectors in plain floats. It is the same
fixed-point iteration as the paper's, rearranged so that its cost does not depend on the number of
points and has no numpy per-call overhead (4 points: a few microseconds, see `pbvs bench perception`).
What does depend on N (the normalised points, the reprojection RMS) runs on plain floats for
small models and on numpy arrays from `Posit.VECTOR_POINTS` points on, where a Python loop over
the points would cost more than numpy's per-call overhead.

Image points are normalised by the intrinsics first (x = (u - cx) / fx), so f = 1 below.
`posit_lm` refines POSIT on the reprojection error (cv2.solvePnPRefineLM); `sqpnp` is OpenCV's
cv2.solvePnP(SOLVEPNP_SQPNP), the baseline. All return a `PoseEstimate` with c_M_o (det +1).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics, project

METHODS = ("posit", "posit_lm", "sqpnp")

# Default stop of the POSIT loop: the largest change of any eps_i between two iterations. 1e-8
# moves an image point by < 1e-5 px at f = 800 px, far below any pixel noise; on noise-free random
# poses of the default target it leaves rotation errors below 1e-7 rad in about 10 iterations.
DEFAULT_TOLERANCE = 1e-8
DEFAULT_MAX_ITERATIONS = 100


class PoseError(ValueError):
    """The input cannot give a pose (too few points, coplanar model, degenerate image, behind camera)."""


class PoseEstimate(NamedTuple):
    """c_M_o (4, 4) with det R = +1; `iterations` of the method; `reprojection_rms_px` over all points.

    A NamedTuple rather than a dataclass: built once per pose, and a frozen dataclass costs ~1 us.
    """

    c_M_o: np.ndarray
    iterations: int
    converged: bool
    reprojection_rms_px: float
    method: str


# --- model preparation (once per model) ---------------------------------------------------------


def object_vectors(object_points: np.ndarray) -> np.ndarray:
    """A of D&D step 1: the vectors M0M_i from the reference point M0 (point 0) to the others, (N-1, 3)."""
    return object_points[1:] - object_points[0]


def object_matrix(A: np.ndarray) -> np.ndarray:
    """B = A^+ of D&D step 1, the pseudo-inverse of the object vectors, (3, N-1).

    Raises PoseError for fewer than 4 points or a coplanar model (rank A < 3): POSIT's linear system
    has no unique solution there (coplanar targets need D&D's coplanar variant).
    """
    if A.shape[0] < 3:
        raise PoseError(f"POSIT needs at least 4 model points, got {A.shape[0] + 1}")
    scale = float(np.abs(A).max())
    singular = np.linalg.svd(A, compute_uv=False)
    if scale == 0.0 or singular[-1] < 1e-6 * singular[0]:
        raise PoseError("model points are coplanar or degenerate: POSIT needs a 3D (non-coplanar) model")
    return np.linalg.pinv(A)


# --- per-image steps ------------------------------------------------------------------------------


def pos_terms_matrix(B: np.ndarray, A: np.ndarray) -> np.ndarray:
    """W (N-1, 12) such that [x; y] W gives C_x, C_y (9 each, row-major) and B x, B y (3 each).

    x'_i - x0 = (x_i - x0) + x_i (A_i . q), so I = B (x - x0) + C_x q with C_x = B diag(x) A:
    C_x[r, c] = sum_i x_i B[r, i] A[i, c], linear in x with coefficients B[r, i] A[i, c].
    """
    outer = np.einsum("ri,ic->irc", B, A).reshape(len(A), 9)
    return np.hstack([outer, B.T])


def _orthonormal_rows(I: tuple, J: tuple, nI: float, nJ: float) -> list[list[float]]:
    """c_R_o rows i, j, k from POS's I, J: the nearest orthonormal pair, symmetric in i and j.

    With unit i, j, m = i + j and n = i - j are orthogonal; rotating them back by 45 degrees gives
    an exactly orthonormal pair that moves i and j by the same amount; k = i x j, so det = +1.
    """
    i0, i1, i2 = I[0] / nI, I[1] / nI, I[2] / nI
    j0, j1, j2 = J[0] / nJ, J[1] / nJ, J[2] / nJ
    m0, m1, m2 = i0 + j0, i1 + j1, i2 + j2
    n0, n1, n2 = i0 - j0, i1 - j1, i2 - j2
    sm = _SQRT_HALF / math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
    sn = _SQRT_HALF / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    m0, m1, m2, n0, n1, n2 = m0 * sm, m1 * sm, m2 * sm, n0 * sn, n1 * sn, n2 * sn
    i0, i1, i2 = m0 + n0, m1 + n1, m2 + n2
    j0, j1, j2 = m0 - n0, m1 - n1, m2 - n2
    return [[i0, i1, i2], [j0, j1, j2], [i1 * j2 - i2 * j1, i2 * j0 - i0 * j2, i0 * j1 - i1 * j0]]


_SQRT_HALF = math.sqrt(0.5)


def reprojection(c_M_o: np.ndarray, object_points: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Projected pixels (N, 2) and depths (N,) of the model points (N, 3) in pose c_M_o."""
    c_points = object_points @ c_M_o[:3, :3].T + c_M_o[:3, 3]
    return project(intrinsics, c_points), c_points[:, 2]


def reprojection_rms(c_M_o: np.ndarray, object_points: np.ndarray, image_points: np.ndarray,
                     intrinsics: CameraIntrinsics) -> float:
    """RMS pixel distance between the projected model and the image points; PoseError if behind."""
    uv, z = reprojection(c_M_o, object_points, intrinsics)
    if not np.all(z > 0.0):
        raise PoseError("pose puts model points behind the camera (z <= 0)")
    return float(np.sqrt(np.mean(np.sum((uv - image_points) ** 2, axis=1))))


def _reprojection_rms_floats(R: list, t: list, model: list, xy: list, intrinsics: CameraIntrinsics) -> float:
    """reprojection_rms on plain lists (a few points: no numpy call overhead).

    `xy` are the normalised image points; residuals are scaled back to pixels by fx and fy.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    t0, t1, t2 = t
    fx, fy = intrinsics.fx, intrinsics.fy
    total = 0.0
    for (X, Y, Z), (x, y) in zip(model, xy):
        z = r20 * X + r21 * Y + r22 * Z + t2
        if not z > 0.0:
            raise PoseError("pose puts model points behind the camera (z <= 0)")
        du = fx * ((r00 * X + r01 * Y + r02 * Z + t0) / z - x)
        dv = fy * ((r10 * X + r11 * Y + r12 * Z + t1) / z - y)
        total += du * du + dv * dv
    return math.sqrt(total / len(model))


def _reprojection_rms_array(c_M_o: np.ndarray, model_h: np.ndarray, xy: np.ndarray, focal: np.ndarray) -> float:
    """reprojection_rms on arrays (many points: one numpy call per step, not a Python loop per point).

    `model_h` (N, 4) are the model points in homogeneous coordinates, `xy` (N, 2) the normalised
    image points; `focal` (fx, fy) scales the residuals to pixels.
    """
    c_points = np.dot(model_h, c_M_o[:3].T)
    z = c_points[:, 2:]
    if not z.min() > 0.0:
        raise PoseError("pose puts model points behind the camera (z <= 0)")
    residuals = c_points[:, :2] / z
    residuals -= xy
    residuals *= focal
    return math.sqrt(float(np.vdot(residuals, residuals)) / len(model_h))


def validate_image_points(image_points: np.ndarray, n_model: int) -> np.ndarray:
    """(N, 2) float array of finite image points matching the model's N points, else PoseError."""
    image_points = np.asarray(image_points, dtype=float)
    if image_points.ndim != 2 or image_points.shape[1] != 2:
        raise PoseError(f"image points must have shape (N, 2), got {image_points.shape}")
    if len(image_points) != n_model:
        raise PoseError(f"{len(image_points)} image points for a model of {n_model} points")
    if len(image_points) < 4:
        raise PoseError(f"pose needs at least 4 points, got {len(image_points)}")
    if not np.all(np.isfinite(image_points)):
        raise PoseError("image points must be finite")
    return image_points


class Posit:
    """POSIT for one model: object vectors, their pseudo-inverse and W are computed once here.

    `object_points` (N, 3) [m] in the target frame, N >= 4, not coplanar; point 0 is M0, the
    reference point of D&D (its image is taken as exact under scaled orthography).
    The iteration's cost does not depend on N; the per-image steps that do (the normalised points
    and the reprojection RMS) run on plain floats below VECTOR_POINTS points and on numpy arrays
    from there on, where a Python loop over the points would cost more than numpy's per-call
    overhead.
    """

    VECTOR_POINTS = 16

    def __init__(self, object_points: np.ndarray, tolerance: float = DEFAULT_TOLERANCE,
                 max_iterations: int = DEFAULT_MAX_ITERATIONS) -> None:
        self.object_points = np.array(object_points, dtype=float)
        if self.object_points.ndim != 2 or self.object_points.shape[1] != 3:
            raise PoseError(f"model points must have shape (N, 3), got {self.object_points.shape}")
        if not np.all(np.isfinite(self.object_points)):
            raise PoseError("model points must be finite")
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.A = object_vectors(self.object_points)
        self.B = object_matrix(self.A)
        self.W = pos_terms_matrix(self.B, self.A)
        self._B_sums = self.B.sum(axis=1).tolist()
        # |delta eps_i| <= |A_i| |delta q|: the stop test on eps needs only |delta q|
        self._radius = float(np.linalg.norm(self.A, axis=1).max())
        self._M0 = self.object_points[0].tolist()
        self._model = self.object_points.tolist()
        self._vectorised = len(self.object_points) >= self.VECTOR_POINTS
        self._model_h = np.hstack([self.object_points, np.ones((len(self.object_points), 1))])
        self._intrinsics: CameraIntrinsics | None = None

    def _normalisation(self, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(cx, cy) and (1/fx, 1/fy) as arrays, kept for the last intrinsics (numpy from tuples costs)."""
        if intrinsics is not self._intrinsics:
            self._intrinsics = intrinsics
            self._centre = np.array([intrinsics.cx, intrinsics.cy])
            self._inverse_focal = np.array([1.0 / intrinsics.fx, 1.0 / intrinsics.fy])
            self._focal = np.array([intrinsics.fx, intrinsics.fy])
        return self._centre, self._inverse_focal

    def estimate(self, image_points: np.ndarray, intrinsics: CameraIntrinsics) -> PoseEstimate:
        """POSIT pose from image points (N, 2) [px], in the model's point order."""
        a, C, xy_list = self._setup(image_points, intrinsics)
        I, J, nI, nJ, iterations, converged = self._iterate(a, C)
        c_M_o, rms = self._finish(I, J, nI, nJ, xy_list, intrinsics)
        return PoseEstimate(c_M_o, iterations, converged, rms, "posit")

    def _setup(self, image_points: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[list, list, list | np.ndarray]:
        """Per-image set-up: validation, normalised points (lists, or (N, 2) when vectorised), POS's a and C."""
        uv = np.asarray(image_points, dtype=float)
        if uv.shape != (len(self._model), 2):
            validate_image_points(uv, len(self._model))
        centre, inverse_focal = self._normalisation(intrinsics)
        xy = (uv - centre) * inverse_focal
        if self._vectorised:
            xy_list = xy
            x0, y0 = xy[0].tolist()
        else:
            xy_list = xy.tolist()
            x0, y0 = xy_list[0]
        G = (xy[1:].T @ self.W).tolist()
        a, C = self._linear_terms(G, x0, y0)
        if not math.isfinite(sum(a) + sum(C)):
            raise PoseError("image points must be finite")
        return a, C, xy_list

    def _finish(self, I: tuple, J: tuple, nI: float, nJ: float, xy_list: list | np.ndarray,
                intrinsics: CameraIntrinsics) -> tuple[np.ndarray, float]:
        """c_M_o (4, 4) and its reprojection RMS [px] from the last POS (I, J)."""
        if self._vectorised:
            x0, y0 = xy_list[0].tolist()
            R, t = self._pose(I, J, nI, nJ, x0, y0)
            c_M_o = np.array([[*R[0], t[0]], [*R[1], t[1]], [*R[2], t[2]], [0.0, 0.0, 0.0, 1.0]])
            self._normalisation(intrinsics)
            return c_M_o, _reprojection_rms_array(c_M_o, self._model_h, xy_list, self._focal)
        x0, y0 = xy_list[0]
        R, t = self._pose(I, J, nI, nJ, x0, y0)
        rms = _reprojection_rms_floats(R, t, self._model, xy_list, intrinsics)
        c_M_o = np.array([[*R[0], t[0]], [*R[1], t[1]], [*R[2], t[2]], [0.0, 0.0, 0.0, 1.0]])
        return c_M_o, rms

    def _linear_terms(self, G: list, x0: float, y0: float) -> tuple[list, list]:
        """a (6,) and C (18,) with (I, J) = a + C q, q = k / Z0, from G = [x; y] W (2, 12).

        a = (B (x - x0), B (y - y0)) and C = (C_x, C_y) row-major (see pos_terms_matrix).
        """
        gx, gy = G
        s0, s1, s2 = self._B_sums
        a = [gx[9] - x0 * s0, gx[10] - x0 * s1, gx[11] - x0 * s2, gy[9] - y0 * s0, gy[10] - y0 * s1, gy[11] - y0 * s2]
        return a, gx[:9] + gy[:9]

    def _iterate(self, a: list, C: list) -> tuple:
        """D&D steps 2-5: POS, then eps from the new k / Z0, until max |delta eps| < tolerance.

        Plain floats on purpose: 3-vectors in numpy cost ~1 us per operation in call overhead.
        """
        ax, ay, az, bx, by, bz = a
        c00, c01, c02, c10, c11, c12, c20, c21, c22, d00, d01, d02, d10, d11, d12, d20, d21, d22 = C
        # eps = 0 first: plain scaled orthography, I = a_x and J = a_y
        q0 = q1 = q2 = 0.0
        I0, I1, I2, J0, J1, J2 = ax, ay, az, bx, by, bz
        limit = (self.tolerance / self._radius) ** 2
        sqrt = math.sqrt
        for iteration in range(1, self.max_iterations + 1):
            if iteration > 1:
                # POS: I = a_x + C_x q, J = a_y + C_y q (the least-squares I, J of the corrected points)
                I0 = ax + c00 * q0 + c01 * q1 + c02 * q2
                I1 = ay + c10 * q0 + c11 * q1 + c12 * q2
                I2 = az + c20 * q0 + c21 * q1 + c22 * q2
                J0 = bx + d00 * q0 + d01 * q1 + d02 * q2
                J1 = by + d10 * q0 + d11 * q1 + d12 * q2
                J2 = bz + d20 * q0 + d21 * q1 + d22 * q2
            nI = sqrt(I0 * I0 + I1 * I1 + I2 * I2)
            nJ = sqrt(J0 * J0 + J1 * J1 + J2 * J2)
            if nI < 1e-12 or nJ < 1e-12:
                raise PoseError("degenerate image points: POS found no scaled rotation (points coincide or collinear)")
            # k = i x j (unit), Z0 = f / s with s = (|I| + |J|) / 2, then q = k / Z0 = k s
            k0 = I1 * J2 - I2 * J1
            k1 = I2 * J0 - I0 * J2
            k2 = I0 * J1 - I1 * J0
            nk = sqrt(k0 * k0 + k1 * k1 + k2 * k2)
            if nk < 1e-9 * nI * nJ:
                raise PoseError("degenerate image points: i and j are parallel")
            scale = 0.5 * (nI + nJ) / nk
            p0, p1, p2 = k0 * scale, k1 * scale, k2 * scale
            e0, e1, e2 = p0 - q0, p1 - q1, p2 - q2
            q0, q1, q2 = p0, p1, p2
            if e0 * e0 + e1 * e1 + e2 * e2 < limit:
                return (I0, I1, I2), (J0, J1, J2), nI, nJ, iteration, True
        return (I0, I1, I2), (J0, J1, J2), nI, nJ, self.max_iterations, False

    def _pose(self, I: tuple, J: tuple, nI: float, nJ: float, x0: float, y0: float) -> tuple[list, list]:
        """c_R_o (rows i, j, k) and t: M0 at Z0 (x0, y0, 1) with Z0 = f / s (D&D step 3)."""
        R = _orthonormal_rows(I, J, nI, nJ)
        Z0 = 2.0 / (nI + nJ)
        X0, Y0, W0 = self._M0
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R
        t = [x0 * Z0 - (a0 * X0 + a1 * Y0 + a2 * W0), y0 * Z0 - (b0 * X0 + b1 * Y0 + b2 * W0),
             Z0 - (c0 * X0 + c1 * Y0 + c2 * W0)]
        return R, t


# --- the two other methods ------------------------------------------------------------------------


def _rvec_tvec(c_M_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(c_M_o[:3, :3])[0], c_M_o[:3, 3].reshape(3, 1).copy()


def _from_rvec_tvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return se3.transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


_LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 1e-10)


def refine_lm(initial: PoseEstimate, object_points: np.ndarray, image_points: np.ndarray,
              intrinsics: CameraIntrinsics) -> PoseEstimate:
    """Levenberg-Marquardt on the reprojection error from `initial` (cv2.solvePnPRefineLM)."""
    rvec, tvec = _rvec_tvec(initial.c_M_o)
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, intrinsics.K, None, rvec, tvec, _LM_CRITERIA)
    c_M_o = _from_rvec_tvec(rvec, tvec)
    rms = reprojection_rms(c_M_o, object_points, image_points, intrinsics)
    # LM only lowers the cost; keep POSIT's pose if rounding made it worse
    if not rms <= initial.reprojection_rms_px:
        return PoseEstimate(initial.c_M_o, initial.iterations, initial.converged, initial.reprojection_rms_px, "posit_lm")
    return PoseEstimate(c_M_o, initial.iterations, True, rms, "posit_lm")


def sqpnp(object_points: np.ndarray, image_points: np.ndarray, intrinsics: CameraIntrinsics) -> PoseEstimate:
    """The baseline: OpenCV's SQPnP (Terzakis & Lourakis 2020), a global minimiser of the algebraic error."""
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, intrinsics.K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise PoseError("SQPnP found no pose")
    c_M_o = _from_rvec_tvec(rvec, tvec)
    return PoseEstimate(c_M_o, 1, True, reprojection_rms(c_M_o, object_points, image_points, intrinsics), "sqpnp")


class PoseEstimator:
    """One model, three methods: `estimate(image_points, intrinsics, method)` -> PoseEstimate.

    Validation is the same for every method: PoseError for fewer than 4 points, a coplanar model,
    non-finite or degenerate image points, or a pose with points behind the camera.
    """

    def __init__(self, object_points: np.ndarray, tolerance: float = DEFAULT_TOLERANCE,
                 max_iterations: int = DEFAULT_MAX_ITERATIONS) -> None:
        self.posit = Posit(object_points, tolerance=tolerance, max_iterations=max_iterations)
        self.object_points = self.posit.object_points

    def estimate(self, image_points: np.ndarray, intrinsics: CameraIntrinsics, method: str = "posit") -> PoseEstimate:
        if method == "posit":
            return self.posit.estimate(image_points, intrinsics)
        image_points = validate_image_points(image_points, len(self.object_points))
        if method == "posit_lm":
            return refine_lm(self.posit.estimate(image_points, intrinsics), self.object_points, image_points, intrinsics)
        if method == "sqpnp":
            return sqpnp(self.object_points, image_points, intrinsics)
        raise ValueError(f"unknown pose method {method!r}: choose one of {', '.join(METHODS)}")
