"""LED detection: bright blobs of an image and their sub-pixel, intensity-weighted barycenters.

The paper's low-level processing is "a simple barycenter computation for each of the leds"
(Martinet et al., sec. 5). Here, per frame:

1. `gray_image`: mono8, rgb8 or bgr8 -> one uint8 channel (anything else: a clear ValueError).
2. `threshold_level`: fixed, or automatic = background + `auto_fraction` (peak - background),
   background being the frame mean (LEDs cover a tiny fraction of it). A frame whose peak stands
   less than `min_contrast` above its mean (all black, all white, flat) has no LEDs.
3. `candidate_regions`: the frame is cut into boxes that hold every pixel above the threshold,
   each with none above it on its outside rim (recursive cuts along rows and columns whose maximum
   is at or below the threshold: a blob never crosses such a row or column, so each blob lies
   whole in one box). Only the boxes are thresholded and traced, so the cost of a frame beyond
   its mean and row maxima does not grow with its pixel count; a single bright pixel still makes
   a box, so nothing a full-frame pass finds is missed, and the blobs are the same.
   `cv2.findContours` in each box finds the blobs (ten times faster than connected-component
   labelling); area limits drop salt noise and large bright regions; at most `max_blobs` are
   kept, the largest first.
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


def threshold_level(gray: np.ndarray, config: DetectorConfig, peak: float | None = None) -> tuple[int | None, float]:
    """(threshold grey level or None if the frame has no contrast, background level).

    `peak`: the frame's maximum if the caller has it already (else it is computed here).
    """
    background = float(cv2.mean(gray)[0])
    if peak is None:
        peak = float(cv2.minMaxLoc(gray)[1])
    if peak - background < config.min_contrast:
        return None, background
    if config.threshold > 0:
        return config.threshold, background
    return int(background + config.auto_fraction * (peak - background)), background


# A box of at most PIXELS_PER_RUN pixels is traced as it is, and a cut into more runs than a box's
# pixels / PIXELS_PER_RUN (salt noise, a textured scene) keeps the box whole: each cut or run costs
# about 10 us of Python and numpy calls, about what thresholding and tracing 16k pixels costs.
PIXELS_PER_RUN = 16384

Box = tuple[int, int, int, int]  # x0, y0, x1, y1: columns [x0, x1), rows [y0, y1)


def _runs(above: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in a 1-D bool array."""
    edges = (np.flatnonzero(above[1:] != above[:-1]) + 1).tolist()
    if above[0]:
        edges.insert(0, 0)
    if above[-1]:
        edges.append(len(above))
    return list(zip(edges[::2], edges[1::2]))


def candidate_regions(gray: np.ndarray, level: int, config: DetectorConfig,
                      row_peaks: np.ndarray | None = None) -> list[Box]:
    """Boxes holding every pixel of `gray` above `level`, none above it just outside any box.

    Cuts alternate between rows and columns: a box's rows (columns) whose maximum is at most
    `level` split it into runs, each of which is cut along the other axis in turn, until a box is
    one run both ways. Every pixel 8-connected to a box's pixel above `level` is then in the box,
    so each blob (an 8-connected set of such pixels, as findContours traces them) lies whole in
    one box. Boxes smaller than `min_area` pixels are dropped (no blob in them can be kept);
    boxes of at most PIXELS_PER_RUN pixels are not cut further, and a cut into more runs than
    the box's pixels / PIXELS_PER_RUN keeps the box whole. The cuts read at most the frame's
    pixels once more: a box whose maxima would exceed that budget is kept whole (a frame built to
    peel off a thin strip per cut would otherwise be read hundreds of times over). `row_peaks`:
    gray.max(axis=1) if the caller has it.
    """
    boxes: list[Box] = []
    height, width = gray.shape
    budget = height * width  # pixels the cuts' maxima may still read
    if row_peaks is None:
        row_peaks = gray.max(axis=1)
    # (box, axis of its next cut (0: rows, 1: columns), the box's maxima along that axis or None,
    # True when the previous cut along the other axis left it whole)
    stack: list[tuple[Box, int, np.ndarray | None, bool]] = [((0, 0, width, height), 0, row_peaks, False)]
    while stack:
        box, axis, peaks, settled = stack.pop()
        x0, y0, x1, y1 = box
        if peaks is None:
            budget -= (x1 - x0) * (y1 - y0)
            if budget < 0:
                boxes.append(box)  # its rim is below the threshold all the same: its blobs are whole in it
                continue
            peaks = gray[y0:y1, x0:x1].max(axis=1 - axis)
        runs = _runs(peaks > level)
        extent = len(peaks)
        if len(runs) == 1 and runs[0] == (0, extent):
            if settled:
                boxes.append(box)
            else:
                stack.append((box, 1 - axis, None, True))
            continue
        if len(runs) > (x1 - x0) * (y1 - y0) // PIXELS_PER_RUN:
            boxes.append(box)
            continue
        for start, stop in runs:
            part = (x0, y0 + start, x1, y0 + stop) if axis == 0 else (x0 + start, y0, x0 + stop, y1)
            pixels = (part[2] - part[0]) * (part[3] - part[1])
            if pixels > PIXELS_PER_RUN:
                stack.append((part, 1 - axis, None, False))
            elif pixels >= config.min_area:
                boxes.append(part)
    return boxes


def region_contours(gray: np.ndarray, level: int, box: Box) -> tuple[np.ndarray, ...]:
    """Outer contours (image coordinates) of the blobs of `gray` above `level` in `box`.

    The box is traced with a one-pixel rim (below the threshold by construction, or the image's
    own border), so each contour is the one a trace of the whole thresholded frame finds.
    """
    height, width = gray.shape
    x0, y0, x1, y1 = box
    x0, y0, x1, y1 = max(x0 - 1, 0), max(y0 - 1, 0), min(x1 + 1, width), min(y1 + 1, height)
    _, binary = cv2.threshold(gray[y0:y1, x0:x1], level, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x0, y0))
    return contours


def blob_contours(contours, config: DetectorConfig) -> list[tuple[np.ndarray, tuple[int, int, int, int]]]:
    """The contours worth measuring with their bounding boxes (x, y, w, h).

    A first cheap cut on the bounding box (w h >= min_area, the area cannot exceed it) keeps salt
    noise from costing a pixel count each.
    """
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


def measure_blob(gray: np.ndarray, level: int, contour: np.ndarray, box: tuple[int, int, int, int],
                 background: float, config: DetectorConfig) -> Blob | None:
    """The Blob of one contour (of the pixels of `gray` above `level`), or None if its area is outside the limits."""
    height, width = gray.shape
    x, y, w, h = box
    m = config.margin
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, width), min(y + h + m, height)
    own = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(own, [contour], 0, 1, thickness=cv2.FILLED, offset=(-x0, -y0))
    window = gray[y0:y1, x0:x1]
    in_blobs = window > level  # the thresholded image, here only
    own &= in_blobs  # a filled contour also fills the blob's holes
    pixels = cv2.countNonZero(own)
    if not config.min_area <= pixels <= config.max_area:
        return None
    ring = cv2.dilate(own, _square_kernel(m)) if m else own
    # weighted: the ring without other blobs' pixels, i.e. own where thresholded, the ring elsewhere
    weights = np.maximum(window - np.float32(background), np.float32(0.0))  # float32, >= 0
    weights *= np.where(in_blobs, own, ring)  # x 1 or x 0: exact
    if not cv2.countNonZero(weights):
        return None
    u, v, moments, total = barycenter(weights)
    peak = int(cv2.minMaxLoc(window, own)[1])
    area = total / max(peak - background, 1.0)
    saturated = peak >= 255 and int(np.count_nonzero(window[own.view(bool)] >= 255)) > 1
    merged = pixels >= config.min_area_for_shape and elongation(*moments) > config.max_elongation
    touches = x <= 0 or y <= 0 or x + w >= width or y + h >= height
    return Blob(u + x0, v + y0, area, pixels, peak, touches, saturated, merged)


def detect(gray: np.ndarray, config: DetectorConfig = DetectorConfig()) -> list[Blob]:
    """The LED blobs of a (H, W) uint8 image: largest area first (ties: pixels, then v, then u).

    Deterministic: the same image gives the same list. An image without contrast gives [].
    The blobs are those of thresholding and tracing the whole frame; only their regions are traced.
    """
    if gray.ndim != 2 or gray.dtype != np.uint8 or gray.size == 0:
        raise ValueError(f"detect needs a non-empty (H, W) uint8 image, got {gray.shape} {gray.dtype}")
    row_peaks = gray.max(axis=1)
    level, background = threshold_level(gray, config, float(row_peaks.max()))
    if level is None:
        return []
    blobs = []
    for region in candidate_regions(gray, level, config, row_peaks):
        for contour, box in blob_contours(region_contours(gray, level, region), config):
            blob = measure_blob(gray, level, contour, box, background, config)
            if blob is not None:
                blobs.append(blob)
    blobs.sort(key=lambda b: (-b.area, -b.pixels, b.v, b.u))
    return blobs[: config.max_blobs]


def detect_image(image: np.ndarray, encoding: str, config: DetectorConfig = DetectorConfig()) -> list[Blob]:
    """`detect` on a mono8/rgb8/bgr8 image array."""
    return detect(gray_image(image, encoding), config)
