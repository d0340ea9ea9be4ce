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
a_x = B (x - x0), C_x = B diag(x) A (and likewise for y), linear in the image coordinates. One
matrix product of the pixels (u, v) with W (`pos_terms_matrix`, once per model) gives a and C,
scaled by fx (fy), for every image: the normalisation x = (u - cx) / fx is folded in (f = 1 in
the algorithm), and the iteration runs on 3-vectors in plain floats on I' = fx I, J' = fy J,
whose directions are those of I and J (|I| = |I'| / fx). It is the same fixed-point iteration
as the paper's, with the same iterates and stop, rearranged so that its cost does not depend on
the number of points and has no numpy per-call overhead (see `pbvs bench perception`). The
reprojection RMS, the one step that depends on N, runs on plain floats for small models and on
numpy arrays from `Posit.VECTOR_POINTS` points on.

The same steps also run compiled (`_posit.c`, a C extension that setup.py builds where a
compiler is found; `Posit(compiled=None)` takes it when it is there). The C file follows this
module step for step; its arithmetic differs only where numpy's or Python's is its own (the
product with W, which numpy hands to BLAS, math.hypot, and numpy's reprojection RMS from
VECTOR_POINTS on), so the two give the same pose to round-off where the iteration converges,
and the same iterations and refusals except where a test lands within round-off of its
threshold (a tolerance near 1e-15, say; tested). This module stays the algorithm's text and
the fallback. Compiled, POSIT costs a few microseconds a pose, well under OpenCV's SQPnP (`pbvs
bench perception`).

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

try:
    from pbvs_ros.perception import _posit
except ImportError:  # built without a C compiler: the Python steps below do the same
    _posit = None

METHODS = ("posit", "posit_lm", "sqpnp")

# Default stop of the POSIT loop: the largest change of any eps_i between two iterations. 1e-8
# moves an image point by < 1e-5 px at f = 800 px, far below any pixel noise; on noise-free random
# poses of the default target it leaves rotation errors below 1e-7 rad in about 10 iterations.
DEFAULT_TOLERANCE = 1e-8
DEFAULT_MAX_ITERATIONS = 100
# image points beyond this [px] are refused with the non-finite ones: no camera has such pixels,
# and below it none of POSIT's sums overflows (_posit.c refuses the same)
MAX_PIXEL = 1e9
# focal lengths [px] outside this range are refused: no camera has them, and within it 1/f is finite
FOCAL_RANGE = (1e-6, 1e12)
MAX_ITERATIONS_LIMIT = 2**31 - 1  # a C long on every platform (_posit.c)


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
    """W (N, 13) such that [x; y] W gives C_x, C_y (9 each, row-major), B (x - x0), B (y - y0) (3 each) and x0, y0.

    x'_i - x0 = (x_i - x0) + x_i (A_i . q), so I = B (x - x0) + C_x q with C_x = B diag(x) A:
    C_x[r, c] = sum_i x_i B[r, i] A[i, c] over the points i >= 1, linear in x; row 0 (the reference
    point) carries -sum_i B[r, i] for B (x - x0) and a 1 that copies x0. Every column but the
    last sums to (BA, 0) = (identity, 0), so the same product on pixels u = fx x + cx gives
    fx C_x + cx I, fx B (x - x0) and u0: the intrinsics need no per-point step.
    """
    outer = np.einsum("ri,ic->irc", B, A).reshape(len(A), 9)
    W = np.zeros((len(A) + 1, 13))
    W[1:, :9] = outer
    W[1:, 9:12] = B.T
    W[0, 9:12] = -B.sum(axis=1)
    W[0, 12] = 1.0
    return W


def _orthonormal_rows(I: tuple, J: tuple, nI: float, nJ: float) -> list[list[float]]:
    """c_R_o rows i, j, k from POS's I, J: the nearest orthonormal pair, symmetric in i and j.

    With unit i, j, m = i + j and n = i - j are orthogonal; rotating them back by 45 degrees gives
    an exactly orthonormal pair that moves i and j by the same amount; k = i x j, so det = +1.
    Only the directions of I and J count: any positive scale of each (with its norm) gives the same rows.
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


_BEHIND = "pose puts model points behind the camera (z <= 0)"
_NOT_FINITE = f"image points must be finite and within {MAX_PIXEL:g} px"
_NO_SCALED_ROTATION = "degenerate image points: POS found no scaled rotation (points coincide or collinear)"
_PARALLEL = "degenerate image points: i and j are parallel"
# _posit.c's status codes 1-4, in its order
COMPILED_ERRORS = (None, _NOT_FINITE, _NO_SCALED_ROTATION, _PARALLEL, _BEHIND)


def _pixel_rows(R: list, t: list, intrinsics: CameraIntrinsics) -> tuple[list, list, list]:
    """Rows of K [R | t] (3 x 4, as lists): a model point M projects to (row0 . M~, row1 . M~) / (row2 . M~)."""
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    t0, t1, t2 = t
    return ([fx * r00 + cx * r20, fx * r01 + cx * r21, fx * r02 + cx * r22, fx * t0 + cx * t2],
            [fy * r10 + cy * r20, fy * r11 + cy * r21, fy * r12 + cy * r22, fy * t1 + cy * t2],
            [r20, r21, r22, t2])


def _reprojection_rms_floats(rows: tuple, model: list, uv: list) -> float:
    """reprojection_rms on plain lists (a few points: no numpy call overhead); `rows` from _pixel_rows."""
    (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23) = rows
    total = 0.0
    for (X, Y, Z), (u, v) in zip(model, uv):
        z = p20 * X + p21 * Y + p22 * Z + p23
        if not z > 0.0:
            raise PoseError(_BEHIND)
        du = (p00 * X + p01 * Y + p02 * Z + p03) / z - u
        dv = (p10 * X + p11 * Y + p12 * Z + p13) / z - v
        total += du * du + dv * dv
    return math.sqrt(total / len(model))


def _reprojection_rms_array(projection: np.ndarray, model_hT: np.ndarray, uv: np.ndarray, check_depth: bool = True) -> float:
    """reprojection_rms on arrays (many points: one numpy call per step, not a Python loop per point).

    `projection` (4, 4) has rows z, 1, u z, v z of [K [R | t]; 0 0 0 1] (depth row first, then
    the homogeneous one, then the pixel rows), `model_hT` (4, N) the model points in homogeneous
    coordinates, `uv` (N, 2) the image points [px]. `check_depth` False skips the depth test where
    the caller has shown every depth positive.
    """
    c = np.dot(projection, model_hT)
    if check_depth and not c[0].min() > 0.0:
        raise PoseError(_BEHIND)
    residuals = c[2:] / c[0]
    residuals -= uv.T
    return math.sqrt(float(np.vdot(residuals, residuals)) / len(uv))


def validate_image_points(image_points: np.ndarray, n_model: int) -> np.ndarray:
    """(N, 2) float array of finite image points matching the model's N points, else PoseError."""
    image_points = np.asarray(image_points, dtype=float)
    if image_points.ndim != 2 or image_points.shape[1] != 2:
        raise PoseError(f"image points must have shape (N, 2), got {image_points.shape}")
    if len(image_points) != n_model:
        raise PoseError(f"{len(image_points)} image points for a model of {n_model} points")
    if len(image_points) < 4:
        raise PoseError(f"pose needs at least 4 points, got {len(image_points)}")
    if not np.abs(image_points).max() <= MAX_PIXEL:  # NaN too
        raise PoseError(_NOT_FINITE)
    return image_points


def validate_intrinsics(intrinsics: CameraIntrinsics) -> None:
    """PoseError for focal lengths outside FOCAL_RANGE (NaN too)."""
    low, high = FOCAL_RANGE
    if not (low <= intrinsics.fx <= high and low <= intrinsics.fy <= high):
        raise PoseError(f"focal lengths must be in [{low:g}, {high:g}] px, got fx={intrinsics.fx}, fy={intrinsics.fy}")


class Posit:
    """POSIT for one model: object vectors, their pseudo-inverse and W are computed once here.

    `object_points` (N, 3) [m] in the target frame, N >= 4, not coplanar; point 0 is M0, the
    reference point of D&D (its image is taken as exact under scaled orthography).
    Per image: one product of the pixels with W gives POS's terms (`pos_terms_matrix`), the
    iteration's cost does not depend on N, and the reprojection RMS runs on plain floats below
    VECTOR_POINTS points and on numpy arrays from there on, where a Python loop over the points
    would cost more than numpy's per-call overhead.

    `compiled`: True runs `_posit.c` (PoseError if it was not built), False the Python steps,
    None (the default) the compiled ones where they were built.
    """

    VECTOR_POINTS = 16  # the two paths cost about the same from 16 to 20 points (CPU time)

    def __init__(self, object_points: np.ndarray, tolerance: float = DEFAULT_TOLERANCE,
                 max_iterations: int = DEFAULT_MAX_ITERATIONS, compiled: bool | None = None) -> None:
        if compiled and _posit is None:
            raise PoseError("compiled POSIT was not built (no C compiler at install time): use compiled=False")
        if not 1 <= max_iterations <= MAX_ITERATIONS_LIMIT:
            raise ValueError(f"max_iterations must be in [1, {MAX_ITERATIONS_LIMIT}], got {max_iterations}")
        self.compiled = _posit is not None if compiled is None else bool(compiled)
        self.object_points = np.array(object_points, dtype=float, order="C")  # C order: _posit.c reads it
        if self.object_points.ndim != 2 or self.object_points.shape[1] != 3:
            raise PoseError(f"model points must have shape (N, 3), got {self.object_points.shape}")
        if not np.all(np.isfinite(self.object_points)):
            raise PoseError("model points must be finite")
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.A = object_vectors(self.object_points)
        self.B = object_matrix(self.A)
        # no entry exactly zero: an infinite pixel then makes its terms infinite rather than
        # inf * 0 (numpy's "invalid value" warning); 1e-200 x a pixel is far below round-off
        self.W = pos_terms_matrix(self.B, self.A)
        self.W[self.W == 0.0] = 1e-200
        # |delta eps_i| <= |A_i| |delta q|: the stop test on eps needs only |delta q|
        self._radius = float(np.linalg.norm(self.A, axis=1).max())
        # every model point lies within this of the target frame's origin: a pose with t_z above
        # it (twice, for round-off) has every depth positive
        self._extent = 2.0 * float(np.linalg.norm(self.object_points, axis=1).max())
        self._shape = self.object_points.shape[:1] + (2,)
        self._M0 = self.object_points[0].tolist()
        self._model = self.object_points.tolist()
        self._vectorised = len(self.object_points) >= self.VECTOR_POINTS
        self._model_hT = np.vstack([self.object_points.T, np.ones(len(self.object_points))])

    def estimate(self, image_points: np.ndarray, intrinsics: CameraIntrinsics) -> PoseEstimate:
        """POSIT pose from image points (N, 2) [px], in the model's point order."""
        uv = np.ascontiguousarray(image_points, dtype=float)
        if uv.shape != self._shape:
            validate_image_points(uv, len(self._model))
        validate_intrinsics(intrinsics)
        if self.compiled:
            if not uv.flags.aligned:  # a view into a packed record, say: the C steps read aligned doubles
                uv = uv.copy()
            c_M_o = np.empty((4, 4))
            status, iterations, converged, rms = _posit.posit(
                self.W, uv, self.object_points, c_M_o, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
                (self.tolerance / self._radius) ** 2, self.max_iterations)
            if status:
                raise PoseError(COMPILED_ERRORS[status])
            return PoseEstimate(c_M_o, iterations, converged, rms, "posit")
        terms = self._setup(uv, intrinsics)
        result = self._iterate(terms)
        c_M_o, rms = self._finish(result, terms, uv, intrinsics)
        return PoseEstimate(c_M_o, result[5], result[6], rms, "posit")

    def _setup(self, uv: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[list, list, float, float]:
        """POS's terms in pixel units from (N, 2) pixels: G_u, G_v = [u; v] W with fx C_x, fx C_y on the left.

        G_u = (fx C_x + cx I, fx a_x, u0) (see pos_terms_matrix): subtracting cx from C's diagonal
        leaves (I', J') = fx (I, J), fy (I, J)'s J part likewise, as affine functions of q.
        Returns (G_u, G_v, 1/fx, 1/fy). PoseError for a point non-finite or beyond MAX_PIXEL.
        """
        if self._vectorised:
            within = np.abs(uv).max() <= MAX_PIXEL  # NaN too
        else:  # plain floats: cheaper than numpy's abs and max on a few points
            flat = uv.ravel().tolist()
            within = max(flat) <= MAX_PIXEL and min(flat) >= -MAX_PIXEL  # a NaN may pass: the terms' sum catches it
        if not within:
            raise PoseError(_NOT_FINITE)
        gu, gv = np.dot(uv.T, self.W).tolist()
        if not math.isfinite(sum(gu) + sum(gv)):  # a model so small that W overflows
            raise PoseError(_NOT_FINITE)
        cx, cy = intrinsics.cx, intrinsics.cy
        gu[0] -= cx
        gu[4] -= cx
        gu[8] -= cx
        gv[0] -= cy
        gv[4] -= cy
        gv[8] -= cy
        return gu, gv, 1.0 / intrinsics.fx, 1.0 / intrinsics.fy

    def _iterate(self, terms: tuple) -> tuple:
        """D&D steps 2-5: POS, then eps from the new k / Z0, until max |delta eps| < tolerance.

        I' = fx I and J' = fy J (their directions are those of I and J; |I| = |I'| / fx).
        Plain floats on purpose: 3-vectors in numpy cost ~1 us per operation in call overhead.
        Returns (I', J', |I'|, |J'|, Z0, iterations, converged).
        """
        (c00, c01, c02, c10, c11, c12, c20, c21, c22, ax, ay, az, _), \
            (d00, d01, d02, d10, d11, d12, d20, d21, d22, bx, by, bz, _), sx, sy = terms
        # eps = 0 first: plain scaled orthography, I = a_x and J = a_y
        q0 = q1 = q2 = 0.0
        I0, I1, I2, J0, J1, J2 = ax, ay, az, bx, by, bz
        limit = (self.tolerance / self._radius) ** 2
        hypot = math.hypot
        for iteration in range(1, self.max_iterations + 1):
            if iteration > 1:
                # POS: I = a_x + C_x q, J = a_y + C_y q (the least-squares I, J of the corrected points)
                I0 = ax + c00 * q0 + c01 * q1 + c02 * q2
                I1 = ay + c10 * q0 + c11 * q1 + c12 * q2
                I2 = az + c20 * q0 + c21 * q1 + c22 * q2
                J0 = bx + d00 * q0 + d01 * q1 + d02 * q2
                J1 = by + d10 * q0 + d11 * q1 + d12 * q2
                J2 = bz + d20 * q0 + d21 * q1 + d22 * q2
            mI = hypot(I0, I1, I2)
            mJ = hypot(J0, J1, J2)
            nI = mI * sx
            nJ = mJ * sy
            if nI < 1e-12 or nJ < 1e-12:
                raise PoseError(_NO_SCALED_ROTATION)
            # k = i x j (unit), Z0 = f / s with s = (|I| + |J|) / 2, then q = k / Z0 = k s
            k0 = I1 * J2 - I2 * J1
            k1 = I2 * J0 - I0 * J2
            k2 = I0 * J1 - I1 * J0
            nk = hypot(k0, k1, k2)
            if nk < 1e-9 * mI * mJ:
                raise PoseError(_PARALLEL)
            scale = 0.5 * (nI + nJ) / nk
            p0, p1, p2 = k0 * scale, k1 * scale, k2 * scale
            e0, e1, e2 = p0 - q0, p1 - q1, p2 - q2
            q0, q1, q2 = p0, p1, p2
            if e0 * e0 + e1 * e1 + e2 * e2 < limit:
                return (I0, I1, I2), (J0, J1, J2), mI, mJ, 2.0 / (nI + nJ), iteration, True
        return (I0, I1, I2), (J0, J1, J2), mI, mJ, 2.0 / (nI + nJ), self.max_iterations, False

    def _finish(self, result: tuple, terms: tuple, uv: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, float]:
        """c_M_o (4, 4) and its reprojection RMS [px] from the last POS (I', J'): D&D step 3.

        c_R_o has rows i, j, k; t puts M0 at Z0 (x0, y0, 1) with Z0 = f / s.
        """
        I, J, mI, mJ, Z0 = result[:5]
        R = _orthonormal_rows(I, J, mI, mJ)
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R
        X0, Y0, W0 = self._M0
        x0 = (terms[0][12] - intrinsics.cx) * terms[2]
        y0 = (terms[1][12] - intrinsics.cy) * terms[3]
        t = [x0 * Z0 - (a0 * X0 + a1 * Y0 + a2 * W0), y0 * Z0 - (b0 * X0 + b1 * Y0 + b2 * W0),
             Z0 - (c0 * X0 + c1 * Y0 + c2 * W0)]
        rows = _pixel_rows(R, t, intrinsics)
        if self._vectorised:
            # one array for both: c_M_o, then the rows of K [R | t]; rows 2-5 (z, 1, u z, v z) project
            matrix = np.array([a0, a1, a2, t[0], b0, b1, b2, t[1], *rows[2], 0.0, 0.0, 0.0, 1.0, *rows[0], *rows[1]]).reshape(6, 4)
            rms = _reprojection_rms_array(matrix[2:], self._model_hT, uv, check_depth=not t[2] > self._extent)
            return matrix[:4], rms
        rms = _reprojection_rms_floats(rows, self._model, uv.tolist())
        # a flat list reshaped: cheaper than numpy parsing nested lists
        return np.array([a0, a1, a2, t[0], b0, b1, b2, t[1], *rows[2], 0.0, 0.0, 0.0, 1.0]).reshape(4, 4), rms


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
                 max_iterations: int = DEFAULT_MAX_ITERATIONS, compiled: bool | None = None) -> None:
        self.posit = Posit(object_points, tolerance=tolerance, max_iterations=max_iterations, compiled=compiled)
        self.object_points = self.posit.object_points

    def estimate(self, image_points: np.ndarray, intrinsics: CameraIntrinsics, method: str = "posit") -> PoseEstimate:
        if method == "posit":
            return self.posit.estimate(image_points, intrinsics)
        image_points = validate_image_points(image_points, len(self.object_points))
        if method == "posit_lm":
            return refine_lm(self.posit.estimate(image_points, intrinsics), self.object_points, image_points, intrinsics)
        if method == "sqpnp":
            validate_intrinsics(intrinsics)
            return sqpnp(self.object_points, image_points, intrinsics)
        raise ValueError(f"unknown pose method {method!r}: choose one of {', '.join(METHODS)}")
