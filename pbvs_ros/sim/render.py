"""The camera image of the LED target: PyBullet's TinyRenderer through an exact pinhole camera.

Conventions matched here (measured on PyBullet 3.2.7's ER_TINY_RENDERER and checked by
test/test_sim_world.py against the pinhole projection with K):
- OpenCV pixels: the centre of column u = 0 is at u = 0; optical frame z forward, x right, y down.
- OpenGL eye frame: x right, y up, looking along -z, i.e. the optical frame turned by pi about x.
- TinyRenderer samples each pixel at integer window coordinates (no +0.5), and row 0 of the image
  it returns is the top one, at window y = height - 1.

The scene holds only the LEDs (lean: nothing else is bright, and nothing else is drawn). Flat
shading (ambient 1, diffuse 0, specular 0, no shadow) makes every LED pixel the same value, so the
blob barycenter is the projection of the sphere centre up to the perspective bias of a sphere's
image, f * tan(alpha) * (r / z)^2 (< 0.05 px for the default LEDs beyond 0.75 m). TinyRenderer
clears to white and has no background setting: the LEDs are drawn black and the image inverted.

A real sensor integrates light over each pixel; TinyRenderer point-samples. So each LED is
rendered in a small window around it, `supersampling` times finer, and box-filtered back to the
pixel grid: the image is anti-aliased like a camera's, and a frame costs a few small renders
instead of one full one. Each window covers its LED's whole image (`led_window`), so the frame is
a full render of the same scene: nothing lit outside the windows, each pixel within one sub-pixel
sample of it (the rasterizer rounds the sphere's edge a little differently through the two
projections, in one pixel of a few hundred frames); where windows overlap they hold the same
pixels (same grid), and the maximum composes them.

Clutter, off by default (the sim's `distractors`, `point_noise_px`):
- Distractors: bright spots (reflections) drawn into the radiance after the LEDs, composed by the
  maximum like them: discs of `radius` px at full radiance, anti-aliased by the same supersampling.
  Their centres (`distractor_centres`) come from generators of their own, keyed by the seed and
  DISTRACTOR_STREAM, never from the pixel noise's (`numpy.random.default_rng(seed)`), so the noise
  of a frame is the same with or without them.
- LED jitter (`led_jitter`, `jittered_centres`): each LED sphere is moved laterally in the camera
  frame by (sigma z / fx, sigma z / fy) times a standard normal pair before the render, so its
  blob's barycenter moves by about N(0, sigma^2) px per coordinate: a real detector's image noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.target import TargetModel

NEAR = 0.01  # clipping planes [m]
FAR = 100.0
WINDOW_MARGIN = 1  # pixels around each LED's exact image box (led_window)
# optical frame -> OpenGL eye frame: pi about x
GL_M_C = np.diag([1.0, -1.0, -1.0, 1.0])
DISTRACTOR_MOTIONS = ("static", "random", "moving")
# keys of the clutter's generators, numpy.random.default_rng([seed, STREAM, ...]): streams independent
# of the pixel noise's default_rng(seed) and of each other
DISTRACTOR_STREAM = 1
JITTER_STREAM = 2
# a spot of at most this many sub-pixel samples is supersampled whole (draw_spots), a larger one at its rim only
SMALL_SPOT_SAMPLES = 8192


def opengl_projection(intrinsics: CameraIntrinsics, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """The (4, 4) OpenGL projection matrix that TinyRenderer turns into exactly the pinhole camera K.

    Window x = (x_ndc + 1) W / 2 is sampled at the integer u, so x_ndc = 2 u / W - 1 with
    u = fx X / Z + cx; window y = (y_ndc + 1) H / 2 is sampled at integer y = H - 1 - v.
    """
    W, H = intrinsics.width, intrinsics.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intrinsics.fx / W
    P[0, 2] = 1.0 - 2.0 * intrinsics.cx / W
    P[1, 1] = 2.0 * intrinsics.fy / H
    P[1, 2] = 2.0 * (intrinsics.cy + 1.0) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def opengl_view(w_M_c: np.ndarray) -> np.ndarray:
    """The (4, 4) OpenGL view matrix (world -> eye) of camera_optical_frame at w_M_c."""
    return GL_M_C @ se3.inverse(w_M_c)


def column_major(M: np.ndarray) -> list[float]:
    """A (4, 4) matrix as the 16 floats PyBullet expects (OpenGL column-major order)."""
    return [float(v) for v in M.T.reshape(-1)]


def window_intrinsics(intrinsics: CameraIntrinsics, u0: int, v0: int, width: int, height: int, scale: int) -> CameraIntrinsics:
    """The camera of the sub-image covering pixels [u0, u0+width) x [v0, v0+height), `scale` x finer.

    Sub-pixel i' (OpenCV centre convention) covers original u in u0 - 1/2 + [i', i'+1] / scale, so
    u' = (u - u0 + 1/2) scale - 1/2: fx' = scale fx and cx' = (cx - u0 + 1/2) scale - 1/2.
    """
    return CameraIntrinsics(
        fx=intrinsics.fx * scale,
        fy=intrinsics.fy * scale,
        cx=(intrinsics.cx - u0 + 0.5) * scale - 0.5,
        cy=(intrinsics.cy - v0 + 0.5) * scale - 0.5,
        width=width * scale,
        height=height * scale,
    )


def tangent_range(a: float, z: float, radius: float) -> tuple[float, float]:
    """tan of the two planes through the camera's other image axis tangent to a sphere: (lo, hi).

    In the plane of that axis' normal, the sphere is a circle of `radius` at (a, z), at distance
    d from the camera, seen at the angle phi (tan phi = a / z); a tangent plane is at phi -+ alpha,
    sin alpha = radius / d. With z > radius both lie within (-pi/2, pi/2): the tangents are finite.
    """
    t = a / z
    s = radius / math.sqrt(a * a + z * z - radius * radius)  # tan alpha
    return (t - s) / (1.0 + t * s), (t + s) / (1.0 - t * s)


def led_window(intrinsics: CameraIntrinsics, c_centre: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
    """Pixel box (u0, v0, u1, v1), end exclusive, holding the image of a sphere; None if not in view.

    The sphere's image spans exactly u = fx tan + cx over `tangent_range` of (x, z), v likewise
    over (y, z) (the planes u = const contain the camera's y axis); every pixel one of whose
    sub-pixel samples can fall in that span is in the box, with WINDOW_MARGIN pixels more for the
    rasterizer's rounding. None when the sphere reaches the near plane (z - radius <= NEAR).
    """
    x, y, z = (float(v) for v in c_centre)
    if z - radius <= NEAR:
        return None
    u_lo, u_hi = tangent_range(x, z, radius)
    v_lo, v_hi = tangent_range(y, z, radius)
    # pixel u holds samples strictly within (u - 1/2, u + 1/2)
    u0 = max(math.floor(intrinsics.fx * u_lo + intrinsics.cx + 0.5) - WINDOW_MARGIN, 0)
    v0 = max(math.floor(intrinsics.fy * v_lo + intrinsics.cy + 0.5) - WINDOW_MARGIN, 0)
    u1 = min(math.floor(intrinsics.fx * u_hi + intrinsics.cx + 0.5) + WINDOW_MARGIN + 1, intrinsics.width)
    v1 = min(math.floor(intrinsics.fy * v_hi + intrinsics.cy + 0.5) + WINDOW_MARGIN + 1, intrinsics.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, v0, u1, v1


class LedScene:
    """The LED target as white spheres in a PyBullet DIRECT client of its own, and its camera images."""

    def __init__(self, model: TargetModel, intrinsics: CameraIntrinsics, supersampling: int = 4) -> None:
        if supersampling < 1:
            raise ValueError("supersampling must be >= 1")
        self.model = model
        self.intrinsics = intrinsics
        self.supersampling = supersampling
        self.w_M_o = np.eye(4)
        self._client = pybullet.connect(pybullet.DIRECT)
        # drawn black on TinyRenderer's white: see the module docstring
        self._leds = [
            pybullet.createMultiBody(
                baseVisualShapeIndex=pybullet.createVisualShape(
                    pybullet.GEOM_SPHERE, radius=float(r), rgbaColor=[0, 0, 0, 1], physicsClientId=self._client
                ),
                basePosition=[float(v) for v in p],
                physicsClientId=self._client,
            )
            for p, r in zip(model.points, model.led_radii)
        ]

    def close(self) -> None:
        if self._client is not None and pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
        self._client = None

    def set_target_pose(self, w_M_o: np.ndarray) -> None:
        """Place the target frame at w_M_o (4, 4) in the world."""
        self.w_M_o = np.array(w_M_o, float)
        for led, o_p in zip(self._leds, self.model.points):
            w_p = self.w_M_o[:3, :3] @ o_p + self.w_M_o[:3, 3]
            pybullet.resetBasePositionAndOrientation(
                led, [float(v) for v in w_p], [0.0, 0.0, 0.0, 1.0], physicsClientId=self._client
            )

    def _render(self, intrinsics: CameraIntrinsics, view: list[float]) -> np.ndarray:
        """Radiance (H, W) in [0, 1] of the whole scene through `intrinsics`, point-sampled.

        `view` is column_major(opengl_view(w_M_c)): the same for every window of one frame.
        """
        _, _, rgba, _, _ = pybullet.getCameraImage(
            intrinsics.width,
            intrinsics.height,
            viewMatrix=view,
            projectionMatrix=column_major(opengl_projection(intrinsics)),
            renderer=pybullet.ER_TINY_RENDERER,
            lightAmbientCoeff=1.0,
            lightDiffuseCoeff=0.0,
            lightSpecularCoeff=0.0,
            shadow=0,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._client,
        )
        red = np.asarray(rgba, np.uint8).reshape(intrinsics.height, intrinsics.width, 4)[..., 0]
        return 1.0 - red.astype(np.float32) / 255.0

    def render_full(self, w_M_c: np.ndarray, supersampling: int = 1) -> np.ndarray:
        """Radiance (H, W) in [0, 1] of one full-frame render, `supersampling` times finer and
        box-filtered (1: point-sampled, no anti-aliasing); with the scene's supersampling it is
        what `render` gives from the LEDs' windows, at the cost of the whole frame."""
        K = self.intrinsics
        fine = self._render(window_intrinsics(K, 0, 0, K.width, K.height, supersampling), column_major(opengl_view(w_M_c)))
        return box_filter(fine, supersampling)

    def render(self, w_M_c: np.ndarray, image_offsets: np.ndarray | None = None) -> np.ndarray:
        """Radiance (H, W) in [0, 1] seen by the camera at w_M_c (4, 4): LED windows, anti-aliased.

        `image_offsets` (N, 2) [px]: each LED's image moved by about that much (`jittered_centres`).
        """
        image = np.zeros((self.intrinsics.height, self.intrinsics.width), np.float32)
        compose(image, self.windows(w_M_c, image_offsets))
        return image

    def windows(self, w_M_c: np.ndarray, image_offsets: np.ndarray | None = None) -> list[Window]:
        """The LEDs' anti-aliased radiance windows seen by the camera at w_M_c (4, 4), as `render`
        composes them: zero radiance elsewhere. `image_offsets` as in `render`."""
        K, s = self.intrinsics, self.supersampling
        c_M_o = se3.inverse(w_M_c) @ self.w_M_o
        c_points = self.model.points @ c_M_o[:3, :3].T + c_M_o[:3, 3]
        if image_offsets is not None:
            c_points = jittered_centres(K, c_points, image_offsets)
            for led, c_p in zip(self._leds, c_points):
                pybullet.resetBasePositionAndOrientation(
                    led, [float(v) for v in w_M_c[:3, :3] @ c_p + w_M_c[:3, 3]], [0.0, 0.0, 0.0, 1.0],
                    physicsClientId=self._client,
                )
        view = column_major(opengl_view(w_M_c))  # once per frame, not per LED window
        windows = []
        for c_p, radius in zip(c_points, self.model.led_radii):
            box = led_window(K, c_p, float(radius))
            if box is None:
                continue
            u0, v0, u1, v1 = box
            fine = self._render(window_intrinsics(K, u0, v0, u1 - u0, v1 - v0, s), view)
            windows.append(Window(u0, v0, box_filter(fine, s)))
        if image_offsets is not None:
            self.set_target_pose(self.w_M_o)  # the LEDs back where the target holds them
        return windows


def box_filter(fine: np.ndarray, scale: int) -> np.ndarray:
    """(H, W) float32: the mean of each `scale` x `scale` block of the flat-shaded radiance `fine`
    (H scale, W scale), whose sub-pixels are 0 or 1.

    OpenCV's area resampling, which at an integer factor is this box, but multiplies the block's
    sum by a rounded 1 / scale^2: its result times scale^2, rounded, is the block's count of lit
    sub-pixels exactly, and that count / scale^2 in float32 is the mean numpy gives (the sum of
    0s and 1s is exact in any order).
    """
    if scale == 1:
        return fine
    height, width = fine.shape[0] // scale, fine.shape[1] // scale
    area = np.float32(scale * scale)
    counts = np.rint(cv2.resize(fine, (width, height), interpolation=cv2.INTER_AREA) * area)
    return counts / area


@dataclass(frozen=True)
class Window:
    """Radiance (h, w) float32 in [0, 1] of the pixels [u0, u0 + w) x [v0, v0 + h) of an image."""

    u0: int
    v0: int
    radiance: np.ndarray

    def of(self, image: np.ndarray) -> np.ndarray:
        """The view of `image` (H, W) this window covers."""
        height, width = self.radiance.shape
        return image[self.v0:self.v0 + height, self.u0:self.u0 + width]


def compose(image: np.ndarray, windows: list[Window]) -> None:
    """Compose the windows into the radiance `image` (H, W) by the maximum, in place."""
    for window in windows:
        view = window.of(image)
        np.maximum(view, window.radiance, out=view)


def expose_windows(windows: list[Window], height: int, width: int) -> np.ndarray:
    """The noise-free mono8 image (H, W) of a radiance that is zero outside the windows:
    expose(compose(zeros, windows)), at the cost of the windows' area (plus one zeroed image).

    expose is elementwise and non-decreasing, so exposing each window and composing by the maximum
    gives the same bytes as exposing the composition.
    """
    image = np.zeros((height, width), np.uint8)
    for window in windows:
        view = window.of(image)
        np.maximum(view, expose(window.radiance), out=view)
    return image


def jittered_centres(intrinsics: CameraIntrinsics, c_points: np.ndarray, image_offsets: np.ndarray) -> np.ndarray:
    """LED centres (N, 3) in the camera frame moved laterally so that they project (du, dv) px farther.

    A point at depth z moved by (du z / fx, dv z / fy, 0) projects exactly (du, dv) further.
    """
    c_points = np.array(c_points, float)
    offsets = np.asarray(image_offsets, float).reshape(-1, 2)
    c_points[:, 0] += offsets[:, 0] * c_points[:, 2] / intrinsics.fx
    c_points[:, 1] += offsets[:, 1] * c_points[:, 2] / intrinsics.fy
    return c_points


def led_jitter(seed: int, frame: int, count: int, sigma_px: float) -> np.ndarray:
    """The image offsets (count, 2) [px] of frame `frame`'s LEDs, N(0, sigma_px^2) each.

    Drawn from default_rng([seed, JITTER_STREAM, frame]): a pure function of the seed and frame.
    """
    return sigma_px * np.random.default_rng([seed, JITTER_STREAM, frame]).standard_normal((count, 2))


@dataclass(frozen=True)
class Distractors:
    """Bright spots in the image (the sim's distractors, distractor_motion, _speed, _radius)."""

    count: int = 0
    motion: str = "static"  # one of DISTRACTOR_MOTIONS
    speed: float = 1.0  # [px/frame], moving
    radius: float = 3.0  # [px]

    def validate(self) -> None:
        if self.count < 0:
            raise ValueError("distractors must be >= 0")
        if self.motion not in DISTRACTOR_MOTIONS:
            raise ValueError(f"distractor_motion must be one of {', '.join(DISTRACTOR_MOTIONS)}, got {self.motion!r}")
        if not (np.isfinite(self.speed) and self.speed >= 0.0):
            raise ValueError("distractor_speed must be finite and >= 0")
        if not (np.isfinite(self.radius) and self.radius > 0.0):
            raise ValueError("distractor_radius must be finite and > 0")


def wrap_pixels(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (N, 2) wrapped into the image, [-1/2, W - 1/2) x [-1/2, H - 1/2)."""
    size = np.array([width, height], float)
    return np.mod(np.asarray(uv, float) + 0.5, size) - 0.5


def distractor_centres(distractors: Distractors, seed: int, frame: int, width: int, height: int) -> np.ndarray:
    """The spot centres (N, 2) [px] of frame `frame`, a pure function of (seed, frame).

    static: uniform over the image, drawn once from default_rng([seed, DISTRACTOR_STREAM]);
    random: the same drawing from default_rng([seed, DISTRACTOR_STREAM, frame]), anew every frame;
    moving: the static ones at frame 0, each then drifting `speed` px per frame along an angle
    drawn uniformly in [0, 2 pi) from the same generator after the positions, wrapping around.
    """
    key = [seed, DISTRACTOR_STREAM, frame] if distractors.motion == "random" else [seed, DISTRACTOR_STREAM]
    rng = np.random.default_rng(key)
    size = np.array([width, height], float)
    start = rng.uniform(0.0, 1.0, (distractors.count, 2)) * size - 0.5
    if distractors.motion != "moving":
        return start
    angle = rng.uniform(0.0, 2.0 * np.pi, distractors.count)
    drift = distractors.speed * frame * np.column_stack([np.cos(angle), np.sin(angle)])
    return wrap_pixels(start + drift, width, height)


def draw_spots(image: np.ndarray, centres: np.ndarray, radius: float, supersampling: int) -> None:
    """Compose discs of full radiance, `radius` px, at `centres` (N, 2) into `image` (H, W) by the maximum."""
    compose(image, spot_windows(centres, radius, supersampling, image.shape[1], image.shape[0]))


def spot_windows(centres: np.ndarray, radius: float, supersampling: int, width: int, height: int) -> list[Window]:
    """The radiance windows of discs of full radiance, `radius` px, at `centres` (N, 2) in a (height, width) image.

    Each pixel takes the fraction of its `supersampling`^2 sub-pixel centres inside the disc
    (the box filter of the LED windows), so a spot's barycenter is its centre. Only the pixels
    the rim crosses are supersampled: one whose farthest sub-pixel centre is inside is covered
    (1), one whose nearest bound is outside is left 0, so a frame's cost and memory grow with
    the rims, not with radius^2 supersampling^2 (a 1000 px spot at 16 would take 0.6 GB).
    """
    offsets = (np.arange(supersampling) + 0.5) / supersampling - 0.5
    half = offsets[-1]  # the farthest sub-pixel centre from its pixel's centre, per axis [px]
    r2 = radius * radius
    windows = []
    for u, v in np.asarray(centres, float).reshape(-1, 2):
        u0, v0 = max(int(np.floor(u - radius)) - 1, 0), max(int(np.floor(v - radius)) - 1, 0)
        u1, v1 = min(int(np.ceil(u + radius)) + 2, width), min(int(np.ceil(v + radius)) + 2, height)
        if u0 >= u1 or v0 >= v1:
            continue
        pu, pv = np.arange(u0, u1), np.arange(v0, v1)
        if pu.size * pv.size * supersampling**2 <= SMALL_SPOT_SAMPLES:  # few samples: all at once is quicker
            us = (pu[:, None] + offsets).reshape(-1) - u
            vs = (pv[:, None] + offsets).reshape(-1) - v
            inside = vs[:, None] ** 2 + us[None, :] ** 2 <= r2
            coverage = inside.reshape(v1 - v0, supersampling, u1 - u0, supersampling).mean(axis=(1, 3), dtype=np.float32)
            windows.append(Window(u0, v0, coverage))
            continue
        du, dv = np.abs(pu - u), np.abs(pv - v)
        # margins of 1e-9 r^2 keep a pixel at the rim (rounding) among the supersampled ones
        covered = (dv[:, None] + half) ** 2 + (du[None, :] + half) ** 2 < r2 * (1.0 - 1e-9)
        reached = np.maximum(dv - half, 0.0)[:, None] ** 2 + np.maximum(du - half, 0.0)[None, :] ** 2 <= r2 * (1.0 + 1e-9)
        coverage = np.zeros((v1 - v0, u1 - u0), np.float32)
        coverage[covered] = np.float32(1.0)
        rows, cols = np.nonzero(reached & ~covered)
        if rows.size:
            us = (pu[cols][:, None] + offsets) - u  # (M, s): the rim pixels' sub-pixel centres
            vs = (pv[rows][:, None] + offsets) - v
            inside = vs[:, :, None] ** 2 + us[:, None, :] ** 2 <= r2
            coverage[rows, cols] = inside.mean(axis=(1, 2), dtype=np.float32)
        windows.append(Window(u0, v0, coverage))
    return windows


def expose(radiance: np.ndarray, noise_stddev: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """The mono8 image (H, W) uint8 of a radiance in [0, 1]: 255 * radiance + Gaussian noise [grey levels]."""
    grey = np.asarray(radiance, np.float32) * np.float32(255.0)
    if noise_stddev > 0.0:
        noise = (rng or np.random.default_rng()).standard_normal(grey.shape, dtype=np.float32)
        grey += np.float32(noise_stddev) * noise
    np.clip(grey, 0.0, 255.0, out=grey)
    return np.rint(grey, out=grey).astype(np.uint8)
