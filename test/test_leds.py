"""LED detection (pbvs_ros/perception/leds.py) against synthetic images whose sub-pixel centres are known."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_ros.perception.leds import DetectorConfig, detect, detect_image, gray_image

SHAPE = (480, 640)


def render_discs(centres, radii, shape=SHAPE, peak=255.0, supersample=16) -> np.ndarray:
    """uint8 image of discs by area coverage (supersampled), pixel (r, c) centred at (u, v) = (c, r)."""
    image = np.zeros(shape, float)
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    for (cu, cv), r in zip(centres, radii):
        x0, x1 = max(int(np.floor(cu - r - 1)), 0), min(int(np.ceil(cu + r + 2)), shape[1])
        y0, y1 = max(int(np.floor(cv - r - 1)), 0), min(int(np.ceil(cv + r + 2)), shape[0])
        ys, xs = np.mgrid[y0:y1, x0:x1]
        sx = xs[..., None, None] + offsets[None, None, None, :]
        sy = ys[..., None, None] + offsets[None, None, :, None]
        coverage = ((sx - cu) ** 2 + (sy - cv) ** 2 <= r * r).mean(axis=(2, 3))
        image[y0:y1, x0:x1] = np.maximum(image[y0:y1, x0:x1], coverage * peak)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def render_gaussians(centres, radii, shape=SHAPE, peak=250.0) -> np.ndarray:
    """uint8 image of Gaussian spots of standard deviation radius / 2 (analytic pixel integrals)."""
    from scipy.special import erf

    image = np.zeros(shape, float)
    for (cu, cv), r in zip(centres, radii):
        sigma = r / 2.0
        edges_u = (np.arange(shape[1] + 1) - 0.5 - cu) / (np.sqrt(2) * sigma)
        edges_v = (np.arange(shape[0] + 1) - 0.5 - cv) / (np.sqrt(2) * sigma)
        pu, pv = np.diff(erf(edges_u)) / 2, np.diff(erf(edges_v)) / 2
        spot = np.outer(pv, pu)
        image = np.maximum(image, spot / spot.max() * peak)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _centres(rng, n, margin=30):
    return rng.uniform([margin, margin], [SHAPE[1] - margin, SHAPE[0] - margin], size=(n, 2))


def _rms_error(blobs, centre):
    return float(np.hypot(blobs[0].u - centre[0], blobs[0].v - centre[1]))


@pytest.mark.parametrize("radius", [3.0, 4.5, 6.0, 10.0])
def test_noise_free_disc_barycenter_within_0_05_px_rms(radius):
    rng = np.random.default_rng(int(radius * 10))
    errors = []
    for centre in _centres(rng, 40):
        blobs = detect(render_discs([centre], [radius]))
        assert len(blobs) == 1
        errors.append(_rms_error(blobs, centre))
    assert np.sqrt(np.mean(np.square(errors))) < 0.05


def test_small_disc_of_radius_2_barycenter_within_0_05_px_rms():
    rng = np.random.default_rng(2)
    errors = [_rms_error(detect(render_discs([c], [2.0])), c) for c in _centres(rng, 40)]
    assert np.sqrt(np.mean(np.square(errors))) < 0.05


@pytest.mark.parametrize("radius", [2.0, 5.0, 10.0])
def test_gaussian_spot_barycenter_within_0_1_px_rms(radius):
    rng = np.random.default_rng(int(radius))
    errors = [_rms_error(detect(render_gaussians([c], [radius])), c) for c in _centres(rng, 20)]
    # the tails beyond the 2 px ring are cut: ~0.05 px for sigma = 5 px, unlike flat LED discs
    assert np.sqrt(np.mean(np.square(errors))) < 0.1


@pytest.mark.parametrize("radius", [3.0, 6.0, 10.0])
def test_noisy_disc_barycenter_within_0_15_px_rms(radius):
    rng = np.random.default_rng(7)
    errors = []
    for centre in _centres(rng, 30):
        image = render_discs([centre], [radius]).astype(float) * 0.8 + 20.0
        noisy = np.clip(image + rng.normal(0.0, 5.0, SHAPE), 0, 255).astype(np.uint8)
        blobs = detect(noisy)
        assert len(blobs) == 1
        errors.append(_rms_error(blobs, centre))
    assert np.sqrt(np.mean(np.square(errors))) < 0.15


@settings(max_examples=40, deadline=None)
@given(u=st.floats(20, 620), v=st.floats(20, 460), radius=st.floats(3.0, 10.0))
def test_disc_barycenter_is_within_0_1_px_anywhere(u, v, radius):
    blobs = detect(render_discs([(u, v)], [radius]))
    assert len(blobs) == 1
    assert np.hypot(blobs[0].u - u, blobs[0].v - v) < 0.1
    assert abs(blobs[0].pixels - np.pi * radius**2) < 2 * np.pi * radius + 2


@pytest.mark.parametrize("radius", [1.6, 2.0, 3.0, 5.0, 10.0])
def test_equivalent_area_is_the_disc_area_within_1_percent(radius):
    rng = np.random.default_rng(int(radius * 10))
    for centre in _centres(rng, 20):
        blob = detect(render_discs([centre], [radius]))[0]
        assert blob.area == pytest.approx(np.pi * radius**2, rel=0.01)


def test_four_leds_are_found_largest_first_with_areas():
    centres = [(100.3, 100.7), (300.1, 150.2), (200.5, 300.5), (500.2, 400.9)]
    blobs = detect(render_discs(centres, [10.0, 7.0, 5.0, 4.0]))
    assert [b.area for b in blobs] == sorted((b.area for b in blobs), reverse=True)
    found = np.array([(b.u, b.v) for b in blobs])
    assert np.allclose(found, centres, atol=0.05)
    assert not any(b.flagged for b in blobs)


@pytest.mark.parametrize("margin", [0, 1, 2])
@pytest.mark.parametrize("width", [1, 2, 3])
def test_thin_blob_barycenter_is_its_centre_for_every_margin(width, margin):
    # a window of exactly two columns is what cv2.moments would read as a list of points
    image = np.zeros(SHAPE, np.uint8)
    image[200:206, 300:300 + width] = 200
    blobs = detect(image, DetectorConfig(margin=margin))
    assert len(blobs) == 1
    assert (blobs[0].u, blobs[0].v) == pytest.approx((300 + (width - 1) / 2, 202.5), abs=1e-9)
    assert blobs[0].pixels == 6 * width


def test_blob_of_a_two_pixel_wide_image_has_the_weighted_centre_of_its_pixels():
    # the whole image is the blob's window: two columns, which cv2.moments would read as points
    image = np.array([[0, 0], [200, 100], [250, 150], [0, 0], [0, 0], [0, 0]], np.uint8)
    blobs = detect(image, DetectorConfig(min_area=1, margin=1))
    background = image.mean()
    weights = np.maximum(image - background, 0.0)  # the blob (200, 250) and its 1-px ring: the whole image
    rows, cols = np.mgrid[: image.shape[0], : image.shape[1]]
    assert len(blobs) == 1
    assert (blobs[0].u, blobs[0].v) == pytest.approx(((weights * cols).sum() / weights.sum(), (weights * rows).sum() / weights.sum()))


@st.composite
def tiny_images(draw) -> np.ndarray:
    """uint8 images of 1-4 px sides, one or three channels, any grey levels."""
    shape = (draw(st.integers(1, 4)), draw(st.integers(1, 4))) + draw(st.sampled_from([(), (3,)]))
    values = draw(st.lists(st.integers(0, 255), min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    return np.array(values, np.uint8).reshape(shape)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(tiny_images(), st.sampled_from(["mono8", "rgb8", "bgr8"]), st.integers(0, 2), st.integers(1, 3))
def test_tiny_images_of_every_encoding_never_raise(image, encoding, margin, min_area):
    if (image.ndim == 3) != (encoding != "mono8"):
        with pytest.raises(ValueError, match="shape"):
            detect_image(image, encoding)
        return
    for blob in detect_image(image, encoding, DetectorConfig(margin=margin, min_area=min_area)):
        assert 0 <= blob.u <= image.shape[1] - 1 and 0 <= blob.v <= image.shape[0] - 1
        assert blob.pixels >= min_area and blob.area > 0


def test_salt_noise_pixels_are_not_blobs():
    rng = np.random.default_rng(3)
    centres = _centres(rng, 4, margin=60)
    image = render_discs(centres, [8.0, 6.0, 4.0, 4.0])
    salt = rng.integers(0, image.size, 300)
    image.flat[salt] = 255
    blobs = detect(image, DetectorConfig(max_blobs=8))
    assert len(blobs) == 4
    found = np.array(sorted((b.u, b.v) for b in blobs))
    assert np.allclose(found, np.array(sorted(map(tuple, centres))), atol=0.6)


def test_led_partly_outside_image_is_flagged_touching_border():
    blobs = detect(render_discs([(2.0, 200.0), (300.0, 200.0)], [6.0, 6.0]))
    cut = [b for b in blobs if b.u < 50]
    whole = [b for b in blobs if b.u > 50]
    assert len(cut) == 1 and cut[0].touches_border and cut[0].flagged
    assert len(whole) == 1 and not whole[0].flagged


def test_two_touching_leds_are_one_blob_flagged_merged():
    blobs = detect(render_discs([(300.0, 200.0), (314.0, 200.0)], [7.0, 7.0]))
    assert len(blobs) == 1
    assert blobs[0].merged and blobs[0].flagged


def test_touching_leds_of_different_sizes_are_flagged_merged():
    blobs = detect(render_discs([(300.0, 200.0), (312.0, 200.0)], [8.0, 4.0]))
    assert len(blobs) == 1 and blobs[0].merged


def test_saturated_plateau_is_flagged():
    blobs = detect(render_discs([(300.0, 200.0)], [6.0], peak=400.0))
    assert blobs[0].saturated and not blobs[0].merged


def test_all_black_and_all_white_frames_give_no_blobs():
    assert detect(np.zeros(SHAPE, np.uint8)) == []
    assert detect(np.full(SHAPE, 255, np.uint8)) == []
    assert detect(np.full(SHAPE, 128, np.uint8)) == []


def test_large_bright_region_is_not_an_led():
    image = np.zeros(SHAPE, np.uint8)
    image[100:300, 100:400] = 255
    assert detect(image) == []


def test_wrong_encoding_raises_clear_error():
    with pytest.raises(ValueError, match="unsupported image encoding"):
        gray_image(np.zeros(SHAPE, np.uint8), "mono16")
    with pytest.raises(ValueError, match="uint8"):
        gray_image(np.zeros(SHAPE, np.uint16), "mono8")
    with pytest.raises(ValueError, match="shape"):
        gray_image(np.zeros(SHAPE, np.uint8), "rgb8")
    with pytest.raises(ValueError, match="shape"):
        gray_image(np.zeros((*SHAPE, 3), np.uint8), "mono8")


def test_rgb_and_bgr_images_give_the_mono_result():
    mono = render_discs([(100.2, 100.4), (400.7, 300.1)], [6.0, 4.0])
    colour = np.repeat(mono[:, :, None], 3, axis=2)
    assert detect_image(colour, "rgb8") == detect_image(colour, "bgr8") == detect(mono)


def test_colour_images_are_converted_with_their_own_channel_order():
    # channels differ, so an RGB/BGR swap changes the result: red LEDs (grey 76 as rgb8) and a
    # larger blue disc (grey 29, below the LEDs' threshold; grey 76 if the channels were swapped)
    import cv2

    red = render_discs([(100.2, 100.4), (400.7, 300.1)], [6.0, 4.0])
    blue = render_discs([(250.3, 400.6)], [9.0])
    rgb = np.dstack([red, np.zeros_like(red), blue])
    truth = detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    assert [(round(b.u), round(b.v)) for b in truth] == [(100, 100), (401, 300)]
    assert detect_image(rgb, "rgb8") == truth
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    assert detect_image(bgr, "bgr8") == truth
    assert detect_image(rgb, "bgr8") != truth  # the swapped conversion is told apart


def test_max_blobs_keeps_the_largest():
    centres = [(100.0, 100.0), (200.0, 100.0), (300.0, 100.0), (400.0, 100.0)]
    blobs = detect(render_discs(centres, [9.0, 3.0, 7.0, 5.0]), DetectorConfig(max_blobs=2))
    assert [round(b.u) for b in blobs] == [100, 300]


def test_detection_is_deterministic():
    rng = np.random.default_rng(5)
    image = np.clip(render_discs(_centres(rng, 4), [8, 6, 4, 4]) + rng.normal(10, 4, SHAPE), 0, 255).astype(np.uint8)
    assert detect(image) == detect(image.copy())


def test_fixed_threshold_is_used_when_given():
    image = render_discs([(300.0, 200.0)], [6.0], peak=100.0)
    assert len(detect(image, DetectorConfig(threshold=50))) == 1
    assert detect(image, DetectorConfig(threshold=120)) == []


def test_invalid_config_is_refused():
    with pytest.raises(ValueError):
        DetectorConfig(auto_fraction=1.5).validate()
    with pytest.raises(ValueError):
        DetectorConfig(min_area=10, max_area=5).validate()
