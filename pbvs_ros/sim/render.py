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
instead of one full one. Windows cover the LED's whole bounding box, so the frame equals a full
render of the same scene; where windows overlap they hold the same pixels (same grid), and the
maximum composes them.
"""
from __future__ import annotations

import numpy as np
import pybullet

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.target import TargetModel

NEAR = 0.01  # clipping planes [m]
FAR = 100.0
WINDOW_MARGIN = 2  # pixels around each LED's projected bounding box
# optical frame -> OpenGL eye frame: pi about x
GL_M_C = np.diag([1.0, -1.0, -1.0, 1.0])
# the 8 corners of the cube [-1, 1]^3, (8, 3): scaled by an LED's radius, they bound its sphere
UNIT_CUBE_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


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


def led_window(intrinsics: CameraIntrinsics, c_centre: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
    """Pixel box (u0, v0, u1, v1), end exclusive, holding the image of a sphere; None if not in view.

    The sphere lies inside its bounding cube; the cube's 8 corners project around the image of the
    sphere whenever the cube is in front of the near plane.
    """
    corners = c_centre + radius * UNIT_CUBE_CORNERS
    if np.any(corners[:, 2] <= NEAR):
        return None
    u, v = project(intrinsics, corners).T
    u0 = max(int(np.floor(u.min())) - WINDOW_MARGIN, 0)
    v0 = max(int(np.floor(v.min())) - WINDOW_MARGIN, 0)
    u1 = min(int(np.ceil(u.max())) + WINDOW_MARGIN + 1, intrinsics.width)
    v1 = min(int(np.ceil(v.max())) + WINDOW_MARGIN + 1, intrinsics.height)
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

    def render_full(self, w_M_c: np.ndarray) -> np.ndarray:
        """Radiance (H, W) in [0, 1] of one point-sampled full-frame render (no anti-aliasing)."""
        return self._render(self.intrinsics, column_major(opengl_view(w_M_c)))

    def render(self, w_M_c: np.ndarray) -> np.ndarray:
        """Radiance (H, W) in [0, 1] seen by the camera at w_M_c (4, 4): LED windows, anti-aliased."""
        K, s = self.intrinsics, self.supersampling
        image = np.zeros((K.height, K.width), np.float32)
        c_M_o = se3.inverse(w_M_c) @ self.w_M_o
        c_points = self.model.points @ c_M_o[:3, :3].T + c_M_o[:3, 3]
        view = column_major(opengl_view(w_M_c))  # once per frame, not per LED window
        for c_p, radius in zip(c_points, self.model.led_radii):
            box = led_window(K, c_p, float(radius))
            if box is None:
                continue
            u0, v0, u1, v1 = box
            fine = self._render(window_intrinsics(K, u0, v0, u1 - u0, v1 - v0, s), view)
            coarse = fine.reshape(v1 - v0, s, u1 - u0, s).mean(axis=(1, 3))
            np.maximum(image[v0:v1, u0:u1], coarse, out=image[v0:v1, u0:u1])
        return image


def expose(radiance: np.ndarray, noise_stddev: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """The mono8 image (H, W) uint8 of a radiance in [0, 1]: 255 * radiance + Gaussian noise [grey levels]."""
    grey = np.asarray(radiance, np.float32) * np.float32(255.0)
    if noise_stddev > 0.0:
        noise = (rng or np.random.default_rng()).standard_normal(grey.shape, dtype=np.float32)
        grey += np.float32(noise_stddev) * noise
    np.clip(grey, 0.0, 255.0, out=grey)
    return np.rint(grey, out=grey).astype(np.uint8)
