"""leds.detect traces only candidate regions: its blobs are those of the whole thresholded frame, to the bit.

The reference below is the full-frame detector as it was before the regions (threshold the whole
image, trace every outer contour, measure each blob against the whole binary image), kept here as
the straightforward expectation; its pixel counts are checked against OpenCV's own connected
components.
"""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_ros.bench.perception import DETECT_SIZES, led_frame, random_visible_pose, scaled_camera
from pbvs_ros.perception import leds
from pbvs_ros.perception.leds import Blob, DetectorConfig, candidate_regions, detect, detect_image
from pbvs_ros.perception.target import TargetModel


def reference_measure(gray, binary, contour, box, background, config):
    """The Blob of one contour measured on the full-frame binary image (the detector before regions)."""
    height, width = gray.shape
    x, y, w, h = box
    m = config.margin
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, width), min(y + h + m, height)
    own = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(own, [contour], 0, 1, thickness=cv2.FILLED, offset=(-x0, -y0))
    in_blobs = binary[y0:y1, x0:x1] > 0
    own &= in_blobs
    pixels = int(np.count_nonzero(own))
    if not config.min_area <= pixels <= config.max_area:
        return None
    window = gray[y0:y1, x0:x1]
    ring = cv2.dilate(own, np.ones((2 * m + 1, 2 * m + 1), np.uint8)) if m else own
    is_own = own > 0
    others = in_blobs & ~is_own
    weights = np.where((ring > 0) & ~others, np.maximum(window - np.float32(background), 0.0), 0.0)
    if not weights.sum() > 0.0:
        return None
    u, v, moments, total = leds.barycenter(weights)
    own_values = window[is_own]
    peak = int(own_values.max())
    area = total / max(peak - background, 1.0)
    saturated = peak >= 255 and int(np.count_nonzero(own_values >= 255)) > 1
    merged = pixels >= config.min_area_for_shape and leds.elongation(*moments) > config.max_elongation
    touches = x <= 0 or y <= 0 or x + w >= width or y + h >= height
    return Blob(u + x0, v + y0, area, pixels, peak, touches, saturated, merged)


def reference_detect(gray, config=DetectorConfig()):
    """Threshold and trace the whole frame, then measure every contour (the detector before regions)."""
    background = float(cv2.mean(gray)[0])
    peak = float(cv2.minMaxLoc(gray)[1])
    if peak - background < config.min_contrast:
        return []
    level = config.threshold if config.threshold > 0 else int(background + config.auto_fraction * (peak - background))
    _, binary = cv2.threshold(gray, level, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    blobs = []
    for contour in contours:
        box = cv2.boundingRect(contour)
        if box[2] * box[3] >= config.min_area:
            blob = reference_measure(gray, binary, contour, box, background, config)
            if blob is not None:
                blobs.append(blob)
    blobs.sort(key=lambda b: (-b.area, -b.pixels, b.v, b.u))
    return blobs[: config.max_blobs]


def assert_same_blobs(found, expected):
    """Equal to the bit: the same pixels, weights and moments, so the same floats."""
    assert found == expected


def random_frame(rng, shape, blobs, tiny, noise_sigma):
    """Dark noisy frame with `blobs` anti-aliased discs (some cut by the border) and `tiny` 1-2 px dots."""
    height, width = shape
    frame = np.zeros(shape, np.uint8)
    for _ in range(blobs):
        u, v = rng.uniform(-5, width + 5), rng.uniform(-5, height + 5)
        r = rng.uniform(1.0, 12.0)
        cv2.circle(frame, (int(u * 16), int(v * 16)), int(r * 16), int(rng.integers(120, 256)), -1, cv2.LINE_AA, shift=4)
    for _ in range(tiny):
        r, c = int(rng.integers(0, height)), int(rng.integers(0, width))
        frame[r, c] = int(rng.integers(150, 256))
        if rng.random() < 0.5:  # a 2-px dot, sideways or diagonal
            dr, dc = [(0, 1), (1, 0), (1, 1), (1, -1)][int(rng.integers(4))]
            frame[min(r + dr, height - 1), min(max(c + dc, 0), width - 1)] = 200
    noise = rng.normal(8.0, noise_sigma, shape)
    return np.clip(frame + noise, 0, 255).astype(np.uint8)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), shape=st.sampled_from([(48, 64), (120, 160), (480, 640), (37, 5), (1, 9)]),
       blobs=st.integers(0, 12), tiny=st.integers(0, 40), noise=st.sampled_from([0.0, 2.0, 30.0]),
       min_area=st.sampled_from([1, 2, 3, 12]), margin=st.integers(0, 3))
def test_region_detection_equals_the_full_frame_detector_on_random_frames(seed, shape, blobs, tiny, noise, min_area, margin):
    rng = np.random.default_rng(seed)
    frame = random_frame(rng, shape, blobs, tiny, noise)
    config = DetectorConfig(min_area=min_area, margin=margin, max_blobs=1000)
    assert_same_blobs(detect(frame, config), reference_detect(frame, config))


@pytest.mark.parametrize("size", DETECT_SIZES)
def test_region_detection_equals_the_full_frame_detector_on_the_bench_frames(size):
    rng = np.random.default_rng(1)
    model, camera = TargetModel.default(), scaled_camera(*size)
    for _ in range(5):
        frame = led_frame(random_visible_pose(rng, model, camera), model, camera, rng)
        found = detect_image(frame, "mono8")
        assert len(found) == 4
        assert_same_blobs(found, reference_detect(frame))


@pytest.mark.parametrize("min_area", [1, 2])
def test_single_and_two_pixel_blobs_are_found_anywhere_even_at_the_corners(min_area):
    frame = np.full((1080, 1920), 5, np.uint8)
    dots = [(0, 0), (0, 1919), (1079, 0), (1079, 1919), (540, 960), (3, 700), (1000, 3)]
    for r, c in dots:
        frame[r, c] = 250
    frame[200, 300] = frame[201, 301] = 250  # a diagonal pair is one 8-connected blob
    found = detect(frame, DetectorConfig(min_area=min_area, max_blobs=100))
    assert_same_blobs(found, reference_detect(frame, DetectorConfig(min_area=min_area, max_blobs=100)))
    singles = {(b.v, b.u) for b in found if b.pixels == 1}
    assert (len(singles), len(found)) == ((len(dots), len(dots) + 1) if min_area == 1 else (0, 1))
    if min_area == 1:
        assert singles == {(float(r), float(c)) for r, c in dots}


def test_pixel_counts_are_those_of_opencv_connected_components():
    rng = np.random.default_rng(7)
    frame = random_frame(rng, (480, 640), 15, 30, 2.0)
    config = DetectorConfig(min_area=1, max_blobs=1000, max_area=10**6)
    found = detect(frame, config)
    level = leds.threshold_level(frame, config)[0]
    count, labels, stats, _ = cv2.connectedComponentsWithStats((frame > level).astype(np.uint8), connectivity=8)
    # no blob here has a hole, so each outer contour is one 8-connected component
    assert sorted(b.pixels for b in found) == sorted(stats[1:, cv2.CC_STAT_AREA].tolist())


def test_candidate_regions_cover_every_pixel_above_the_threshold_with_a_dark_rim():
    rng = np.random.default_rng(9)
    frame = random_frame(rng, (960, 1280), 10, 25, 2.0)
    level = 100
    regions = candidate_regions(frame, level, DetectorConfig(min_area=1))
    covered = np.zeros(frame.shape, bool)
    for x0, y0, x1, y1 in regions:
        assert not covered[y0:y1, x0:x1].any()  # disjoint
        covered[y0:y1, x0:x1] = True
        rim = np.zeros(frame.shape, bool)
        rim[max(y0 - 1, 0):y1 + 1, max(x0 - 1, 0):x1 + 1] = True
        rim[y0:y1, x0:x1] = False
        assert not (frame[rim] > level).any()
    assert covered[frame > level].all()
    assert len(regions) > 10  # the frame was cut, not traced whole


def test_salt_noise_falls_back_to_tracing_a_whole_box_with_the_same_blobs():
    rng = np.random.default_rng(3)
    frame = random_frame(rng, (480, 640), 6, 0, 2.0)
    frame.flat[rng.integers(0, frame.size, 3000)] = 255
    config = DetectorConfig(max_blobs=100)
    regions = candidate_regions(frame, 128, config)
    assert len(regions) <= 2 and sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in regions) > 0.9 * frame.size
    assert_same_blobs(detect(frame, config), reference_detect(frame, config))


class CountedReads(np.ndarray):
    """A uint8 image that counts the pixels its (and its views') max() reads: the cuts' cost, without a clock."""

    read = 0

    def max(self, *args, **kwargs):
        CountedReads.read += self.size
        return np.asarray(self).max(*args, **kwargs)


def staircase_frame(height, width):
    """Isolated bright pixels (2k + 1, 2k) and (2k, 2k + 3): every cut of a box [2k, W) x [2k, H) peels
    off one row or column and leaves the rest one run, so each cut reads nearly the whole frame again."""
    frame = np.zeros((height, width), np.uint8)
    for k in range(max(height, width)):
        for x, y in ((2 * k + 1, 2 * k), (2 * k, 2 * k + 3)):
            if x < width and y < height:
                frame[y, x] = 255
    for u, v in [(300, 800), (900, 200), (1500, 900), (1700, 300)]:  # four LEDs among them
        cv2.circle(frame, (u, v), 6, 255, -1)
    return frame


def test_cuts_of_a_frame_built_to_defeat_them_read_it_at_most_once_more():
    frame = staircase_frame(1080, 1920)
    CountedReads.read = 0
    regions = candidate_regions(frame.view(CountedReads), 127, DetectorConfig(), frame.max(axis=1))
    assert CountedReads.read <= frame.size  # without a budget: several hundred frames' worth
    covered = np.zeros(frame.shape, bool)
    for x0, y0, x1, y1 in regions:
        covered[y0:y1, x0:x1] = True
    assert covered[frame > 127].all()
    assert_same_blobs(detect(frame), reference_detect(frame))
    assert len(detect(frame)) == 4


def test_a_blob_inside_a_ring_is_part_of_the_ring_as_in_the_full_frame_trace():
    frame = np.zeros((100, 100), np.uint8)
    cv2.circle(frame, (50, 50), 20, 220, 3)
    frame[50, 50] = 220
    found = detect(frame, DetectorConfig(max_elongation=100.0))
    assert_same_blobs(found, reference_detect(frame, DetectorConfig(max_elongation=100.0)))
    assert len(found) == 1


def test_strided_and_colour_images_and_their_validation_are_unchanged():
    from pbvs_ros.nodes.led_detector import image_array
    from sensor_msgs.msg import Image

    rng = np.random.default_rng(5)
    mono = random_frame(rng, (120, 160), 5, 5, 2.0)
    padded = np.zeros((120, 170), np.uint8)
    padded[:, :160] = mono
    msg = Image(height=120, width=160, encoding="mono8", step=170, data=padded.tobytes())
    assert_same_blobs(detect_image(image_array(msg, 10**6), "mono8"), reference_detect(mono))
    with pytest.raises(ValueError, match="above max_pixels"):
        image_array(msg, 160 * 120 - 1)
    colour = np.dstack([mono, mono, mono])
    assert_same_blobs(detect_image(colour, "bgr8"), reference_detect(mono))
    with pytest.raises(ValueError, match="unsupported image encoding"):
        detect_image(mono, "mono16")
    with pytest.raises(ValueError, match="uint8"):
        detect_image(mono.astype(np.uint16), "mono8")


@pytest.mark.parametrize("shape", [(0, 5), (5, 0)])
def test_an_empty_image_is_a_clear_error(shape):
    # (OpenCV's minMaxLoc of the full-frame path died of SIGFPE on these)
    with pytest.raises(ValueError, match="non-empty"):
        detect_image(np.zeros(shape, np.uint8), "mono8")
