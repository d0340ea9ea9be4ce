"""LED detection: bright blobs of an image and their sub-pixel, intensity-weighted barycenters.

The paper's low-level processing is "a simple barycenter computation for each of the leds"
(Martinet et al., sec. 5). Here, per frame:

1. `gray_image`: mono8, rgb8 or bgr8 -> one uint8 channel (anything else: a clear ValueError).
2. `threshold_level`: fixed, or automatic = background + `auto_fraction` (peak - background),
   background being the frame mean (LEDs cover a tiny fraction of it). A frame whose peak stands
   less than `min_contrast` above its mean (all black, all white, flat) has no LEDs.
3. `cv2.findContours` on the thresholded image finds the blobs (about 40 us at 640x480, ten times
   faster than connected-component labelling of the whole frame); area limits drop salt noise and
   large bright regions; at most `max_blobs` are kept, the largest first.
4. `barycenter`: in a window around each blob, the weights are the intensity above the background,
   over the blob and a `margin`-pixel ring around it (the dim anti-aliased rim carries sub-pixel
   information that the threshold alone would cut), excluding other blobs' pixels.
5. Size: `area` is the equivalent area, the weights' sum over (peak - background), i.e. the blob's
   area in pixels as if it were uniformly at its peak. For a flat-shaded LED imaged with
   anti-aliasing it is the disc area to about 1 %, with no pixel-count quantisation (a blob of
   radius 2 px has a pixel count uncertain by ~10 %): the LED size cue of the labelling needs it.
   `pixels` is the count above threshold, which the area limits use.
6. Flags: `touches_border` (the barycenter of a cut LED is biased), `saturated` (a plateau at the
   maximum value), `merged` (the blob's second moments are elongated beyond a disc's, so probably
   two LEDs touching). A consumer should not use flagged blobs (`flagged`: touching the border or
   merged) as LED centres; `saturated` is reported, not filtered (a saturated disc's barycenter
   stays its centre, only its equivalent area is low).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

ENCODINGS = ("mono8", "rgb8", "bgr8")


@dataclass(frozen=True)
class DetectorConfig:
    """Detection parameters (pixels and 8-bit grey levels)."""

    threshold: int = 0  # grey level; 0 = automatic
    auto_fraction: float = 0.5  # automatic threshold between background (0) and peak (1)
    min_contrast: int = 40  # peak - background below this: no LED in the frame
    min_area: int = 3  # px; smaller blobs are salt noise
    max_area: int = 5000  # px; larger ones are not an LED (a lamp, a white frame)
    max_blobs: int = 8  # keep the largest ones
    margin: int = 2  # px of ring around a blob included in its barycenter
    max_elongation: float = 1.5  # sqrt of the ratio of second-moment eigenvalues; a disc is 1
    min_area_for_shape: int = 12  # px; below, pixelisation dominates the shape of a blob

    def validate(self) -> None:
        if not 0 <= self.threshold <= 255:
            raise ValueError("threshold must be in [0, 255] (0 = automatic)")
        if not 0.0 < self.auto_fraction < 1.0:
            raise ValueError("auto_fraction must be in ]0, 1[")
        if not (1 <= self.min_area <= self.max_area):
            raise ValueError("need 1 <= min_area <= max_area")
        if self.max_blobs < 1 or self.margin < 0 or self.max_elongation < 1.0:
            raise ValueError("need max_blobs >= 1, margin >= 0, max_elongation >= 1")


@dataclass(frozen=True)
class Blob:
    """One bright blob: barycenter (u, v) [px], equivalent area and pixel count [px], peak, flags."""

    u: float
    v: float
    area: float
    pixels: int
    peak: int
    touches_border: bool = False
    saturated: bool = False
    merged: bool = False

    @property
    def flagged(self) -> bool:
        """True when the barycenter should not be taken as an LED centre."""
        return self.touches_border or self.merged


def gray_image(image: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W) uint8 of a mono8 (H, W), rgb8 or bgr8 (H, W, 3) image; ValueError otherwise."""
    if encoding not in ENCODINGS:
        raise ValueError(f"unsupported image encoding {encoding!r}: use one of {', '.join(ENCODINGS)}")
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{encoding} image must be uint8, got {image.dtype}")
    if encoding == "mono8":
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim != 2:
            raise ValueError(f"mono8 image must have shape (H, W), got {image.shape}")
        return image
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{encoding} image must have shape (H, W, 3), got {image.shape}")
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY if encoding == "rgb8" else cv2.COLOR_BGR2GRAY)


def threshold_level(gray: np.ndarray, config: DetectorConfig) -> tuple[int | None, float]:
    """(threshold grey level or None if the frame has no contrast, background level)."""
    background = float(cv2.mean(gray)[0])
    peak = float(cv2.minMaxLoc(gray)[1])
    if peak - background < config.min_contrast:
        return None, background
    if config.threshold > 0:
        return config.threshold, background
    return int(background + config.auto_fraction * (peak - background)), background


def blob_contours(binary: np.ndarray, config: DetectorConfig) -> list[tuple[np.ndarray, tuple[int, int, int, int]]]:
    """Outer contours of the thresholded blobs with their bounding boxes (x, y, w, h).

    A first cheap cut on the bounding box (w h >= min_area, the area cannot exceed it) keeps salt
    noise from costing a pixel count each.
    """
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    kept = []
    for contour in contours:
        box = cv2.boundingRect(contour)
        if box[2] * box[3] >= config.min_area:
            kept.append((contour, box))
    return kept


def barycenter(weights: np.ndarray) -> tuple[float, float, tuple[float, float, float], float]:
    """Weighted centre (u, v) of a (h, w) float32 weight window, central second moments, weight sum.

    Pixel (row r, column c) has its centre at (u, v) = (c, r) (OpenCV's convention, as the
    intrinsics' cx = 319.5 for 640 px). Moments (mu20, mu11, mu02) / m00 in px^2.
    """
    if weights.shape[1] == 2:  # cv2.moments reads an (N, 2) array as N points, not an image
        weights = np.pad(weights, ((0, 0), (0, 1)))  # a zero column adds nothing to any moment
    m = cv2.moments(weights)
    total = m["m00"]
    return m["m10"] / total, m["m01"] / total, (m["mu20"] / total, m["mu11"] / total, m["mu02"] / total), total


def elongation(mu20: float, mu11: float, mu02: float) -> float:
    """sqrt(lambda_max / lambda_min) of the second moments, +1/12 px^2 each for a pixel's own extent."""
    mean = 0.5 * (mu20 + mu02) + 1.0 / 12.0
    spread = math.hypot(0.5 * (mu20 - mu02), mu11)
    return math.sqrt((mean + spread) / max(mean - spread, 1e-12))


@functools.lru_cache(maxsize=None)
def _square_kernel(margin: int) -> np.ndarray:
    """The (2 margin + 1)^2 dilation kernel of the ring, built once per margin."""
    return np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)


def measure_blob(gray: np.ndarray, binary: np.ndarray, contour: np.ndarray, box: tuple[int, int, int, int],
                 background: float, config: DetectorConfig) -> Blob | None:
    """The Blob of one contour, or None if its area is outside the limits."""
    height, width = gray.shape
    x, y, w, h = box
    m = config.margin
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, width), min(y + h + m, height)
    own = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(own, [contour], 0, 1, thickness=cv2.FILLED, offset=(-x0, -y0))
    in_blobs = binary[y0:y1, x0:x1] > 0
    own &= in_blobs  # a filled contour also fills the blob's holes
    pixels = int(np.count_nonzero(own))
    if not config.min_area <= pixels <= config.max_area:
        return None
    window = gray[y0:y1, x0:x1]
    ring = cv2.dilate(own, _square_kernel(m)) if m else own
    is_own = own > 0
    others = in_blobs & ~is_own
    weights = np.where((ring > 0) & ~others, np.maximum(window - np.float32(background), 0.0), 0.0)  # float32
    if not weights.sum() > 0.0:
        return None
    u, v, moments, total = barycenter(weights)
    own_values = window[is_own]
    peak = int(own_values.max())
    area = total / max(peak - background, 1.0)
    saturated = peak >= 255 and int(np.count_nonzero(own_values >= 255)) > 1
    merged = pixels >= config.min_area_for_shape and elongation(*moments) > config.max_elongation
    touches = x <= 0 or y <= 0 or x + w >= width or y + h >= height
    return Blob(u + x0, v + y0, area, pixels, peak, touches, saturated, merged)


def detect(gray: np.ndarray, config: DetectorConfig = DetectorConfig()) -> list[Blob]:
    """The LED blobs of a (H, W) uint8 image: largest area first (ties: pixels, then v, then u).

    Deterministic: the same image gives the same list. An image without contrast gives [].
    """
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"detect needs an (H, W) uint8 image, got {gray.shape} {gray.dtype}")
    level, background = threshold_level(gray, config)
    if level is None:
        return []
    _, binary = cv2.threshold(gray, level, 255, cv2.THRESH_BINARY)
    blobs = []
    for contour, box in blob_contours(binary, config):
        blob = measure_blob(gray, binary, contour, box, background, config)
        if blob is not None:
            blobs.append(blob)
    blobs.sort(key=lambda b: (-b.area, -b.pixels, b.v, b.u))
    return blobs[: config.max_blobs]


def detect_image(image: np.ndarray, encoding: str, config: DetectorConfig = DetectorConfig()) -> list[Blob]:
    """`detect` on a mono8/rgb8/bgr8 image array."""
    return detect(gray_image(image, encoding), config)
