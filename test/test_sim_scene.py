"""What the simulated camera sees beyond a still, exactly calibrated target (issue 12).

Against independent truths: closed forms and finite differences of the target's motion, SciPy
rotations for the circle, the pinhole projection with the true K, forward kinematics, the
detector's blobs. The DDS tests run the sim node and read what it publishes.
"""
import tracemalloc

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros import names, scenario
from pbvs_ros.control import se3
from pbvs_ros.msgconv import pose_to_matrix
from pbvs_ros.nodes import sim as sim_node
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.labelling import LabellingConfig, LedLabeller
from pbvs_ros.perception.leds import DetectorConfig, detect
from pbvs_ros.perception.target import TargetModel
from pbvs_ros.robot.kinematics import RobotModel
from pbvs_ros.sim.render import Distractors, distractor_centres, draw_spots, led_jitter
from pbvs_ros.sim.target_motion import TargetMotion, circle_frame, target_pose
from pbvs_ros.sim.world import World, WorldConfig
from rosproc import listening, running_node

PAPER = scenario.load("paper-exp")
DIRECTION = np.array([1.0, 2.0, -2.0]) / 3.0
W_M_O0 = se3.transform(se3.so3_exp(np.array([0.3, -0.2, 1.0])), np.array([1.2, 0.3, 1.1]))
TIMES = [0.0, 0.04, 0.37, 1.0, 2.5]
# blobs of the LEDs and the spots, border or merged ones left out as the led_detector node does
DETECTOR = DetectorConfig(max_blobs=128)
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def motion(**kwargs) -> TargetMotion:
    return TargetMotion.from_parameters(**{"motion": "none", "speed": 0.0, "direction": DIRECTION, "radius": 0.1,
                                           "amplitude": 0.0, "frequency": 0.0, **kwargs})


def positions(m: TargetMotion, times) -> np.ndarray:
    return np.array([target_pose(m, W_M_O0, t)[:3, 3] for t in times])


def finite_difference_speed(m: TargetMotion, t: float, h: float = 1e-6) -> float:
    return float(np.linalg.norm(positions(m, [t + h])[0] - positions(m, [t - h])[0]) / (2 * h))


def node_values(**overrides) -> dict:
    values = {p.name: p.default for p in sim_node.PARAMS}
    values.update(overrides)
    return values


def led_pixels(world: World, intrinsics: CameraIntrinsics | None = None) -> np.ndarray:
    """The true LED centres projected with `intrinsics` (the world's true ones by default), (N, 2)."""
    c_M_o = world.c_M_o()
    return project(intrinsics or world.config.intrinsics, world.config.target.points @ c_M_o[:3, :3].T + c_M_o[:3, 3])


def blob_centres(image: np.ndarray) -> np.ndarray:
    return np.array([(b.u, b.v) for b in detect(image, DETECTOR) if not b.flagged]).reshape(-1, 2)


def nearest(points: np.ndarray, to: np.ndarray) -> np.ndarray:
    """For each row of `to`, the nearest row of `points`, (len(to), 2)."""
    return points[np.argmin(np.linalg.norm(to[:, None] - points[None], axis=2), axis=1)]


# --- the target's motion ---------------------------------------------------------------------------


def test_linear_and_sinusoid_positions_are_their_closed_forms_and_orientation_is_kept():
    p0 = W_M_O0[:3, 3]
    linear = motion(motion="linear", speed=0.05)
    sinusoid = motion(motion="sinusoid", amplitude=0.03, frequency=0.7)
    for t in TIMES:
        assert np.allclose(positions(linear, [t])[0], p0 + 0.05 * t * DIRECTION, atol=1e-15)
        assert np.allclose(positions(sinusoid, [t])[0], p0 + 0.03 * np.sin(2 * np.pi * 0.7 * t) * DIRECTION, atol=1e-15)
        for m in (linear, sinusoid, motion(motion="circle", speed=0.05, radius=0.2)):
            assert np.array_equal(target_pose(m, W_M_O0, t)[:3, :3], W_M_O0[:3, :3])
    assert finite_difference_speed(linear, 0.9) == pytest.approx(0.05, rel=1e-6)
    # the sinusoid's speed peaks at 2 pi f A as it crosses p0
    assert finite_difference_speed(sinusoid, 0.0) == pytest.approx(2 * np.pi * 0.7 * 0.03, rel=1e-6)
    assert np.array_equal(positions(motion(), TIMES), np.tile(p0, (len(TIMES), 1)))


def test_circle_goes_through_p0_at_speed_with_its_radius_in_the_plane_normal_to_direction():
    radius, speed = 0.2, 0.05
    m = motion(motion="circle", speed=speed, radius=radius)
    p0 = W_M_O0[:3, 3]
    e_r, _ = circle_frame(DIRECTION)
    centre = p0 - radius * e_r
    times = np.linspace(0.0, 30.0, 37)
    p = positions(m, times)
    assert np.allclose(p[0], p0, atol=1e-15)
    assert np.allclose(np.linalg.norm(p - centre, axis=1), radius, atol=1e-12)
    assert np.allclose((p - p0) @ DIRECTION, 0.0, atol=1e-12)  # the plane through p0 normal to d
    # right-handed about d at angular rate speed / radius: SciPy's rotation of p0 - centre
    expected = centre + Rotation.from_rotvec(np.outer(times * speed / radius, DIRECTION)).apply(p0 - centre)
    assert np.allclose(p, expected, atol=1e-12)
    for t in (0.0, 3.3, 11.0):
        assert finite_difference_speed(m, t) == pytest.approx(speed, rel=1e-6)


def test_circle_start_direction_is_the_least_aligned_world_axis_in_the_plane():
    # normal z: e_r = x, so the target starts along +y with the centre radius behind along x
    m = motion(motion="circle", speed=0.1, radius=0.5, direction=[0.0, 0.0, 2.0])
    h = 1e-6
    velocity = (positions(m, [h])[0] - positions(m, [-h])[0]) / (2 * h)
    assert np.allclose(velocity, [0.0, 0.1, 0.0], atol=1e-8)
    half_turn = positions(m, [np.pi * 0.5 / 0.1])[0]
    assert np.allclose(half_turn, W_M_O0[:3, 3] - [1.0, 0.0, 0.0], atol=1e-12)  # diametrically opposite
    e_r, e_t = circle_frame(np.array([1.0, 0.0, 0.0]))  # normal x: y is the least aligned (first of y, z)
    assert np.allclose(e_r, [0.0, 1.0, 0.0]) and np.allclose(e_t, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("kwargs, why", [
    ({"direction": [0.0, 0.0, 0.0]}, "zero vector"),
    ({"direction": [1.0, float("nan"), 0.0]}, "finite"),
    ({"direction": [1.0, 0.0]}, "3 finite"),
    ({"motion": "circle", "radius": 0.0, "speed": 0.1}, "radius must be > 0"),
    ({"motion": "spiral"}, "one of"),
    ({"speed": -1.0}, ">= 0"),
])
def test_unusable_motion_parameters_are_refused_with_the_reason(kwargs, why):
    with pytest.raises(ValueError, match=why):
        motion(**kwargs)
    with pytest.raises(ValueError, match=why):  # the node's start (and pbvs launch's pre-start check)
        sim_node.world_config(node_values(**{f"target.{k}": v for k, v in kwargs.items()}))


def test_direction_is_normalised_by_the_node():
    config = sim_node.world_config(node_values(**{"target.motion": "linear", "target.direction": [0.0, 3.0, 4.0]}))
    assert np.allclose(config.target_motion.direction, [0.0, 0.6, 0.8])


@pytest.mark.parametrize("direction, unit", [
    ([1e200, 1e200, 1e200], [3 ** -0.5] * 3),  # its squared norm overflows
    ([0.0, 0.0, 1e-300], [0.0, 0.0, 1.0]),  # its squared norm underflows: not a zero vector
    ([0.0, -3e-170, 4e-170], [0.0, -0.6, 0.8]),
])
def test_direction_of_any_finite_scale_is_normalised_not_lost(direction, unit):
    assert np.allclose(motion(motion="linear", speed=0.05, direction=direction).direction, unit, rtol=1e-15)
    # the circle is the one of the unit normal: at speed, radius from its centre
    m = motion(motion="circle", speed=0.05, radius=0.1, direction=direction)
    centre = W_M_O0[:3, 3] - 0.1 * circle_frame(np.array(unit))[0]
    assert np.allclose(np.linalg.norm(positions(m, [0.0, 1.0, 2.5]) - centre, axis=1), 0.1, atol=1e-12)
    assert finite_difference_speed(m, 1.0) == pytest.approx(0.05, rel=1e-6)


def test_world_target_render_and_truth_follow_the_motion_frame_by_frame():
    m = motion(motion="circle", speed=0.05, radius=0.1, direction=[0.0, 0.0, 1.0])
    world = World(WorldConfig(target_motion=m), PAPER)
    try:
        w_M_o0 = world.w_M_o
        w_M_c = world.w_M_c()
        for k in range(0, 40):
            expected = target_pose(m, w_M_o0, k * 0.04)
            assert np.allclose(world.w_M_o, expected, atol=1e-15)
            assert np.allclose(world.c_M_o(), se3.inverse(w_M_c) @ expected, atol=1e-12)
            if k % 13 == 0:  # the image shows the LEDs where the moved target projects them
                measured = blob_centres(world.render())
                assert len(measured) == 4
                assert np.abs(nearest(measured, led_pixels(world)) - led_pixels(world)).max() < 0.15
            world.step_frame()
        assert np.linalg.norm(world.w_M_o[:3, 3] - w_M_o0[:3, 3]) > 0.05  # it did move (1.6 s on the circle)
    finally:
        world.close()


# --- calibration errors ----------------------------------------------------------------------------


def test_published_intrinsics_are_off_by_the_errors_and_the_image_keeps_the_true_ones():
    config = sim_node.world_config(node_values(**{"camera_info_error.focal": 0.05, "camera_info_error.principal_point": [4.0, -3.0]}))
    true, published = config.intrinsics, config.published_intrinsics
    assert np.allclose(published.K, [[840.0, 0.0, 323.5], [0.0, 840.0, 236.5], [0.0, 0.0, 1.0]])
    assert (published.width, published.height) == (true.width, true.height)
    assert np.array_equal(true.K, CameraIntrinsics().K)
    world = World(config, PAPER)
    try:
        measured = blob_centres(world.render())
        truth = led_pixels(world)
        assert np.abs(nearest(measured, truth) - truth).max() < 0.15  # rendered with the true K
        wrong = led_pixels(world, published)
        assert np.linalg.norm(nearest(measured, wrong) - wrong, axis=1).min() > 3.0  # not with the published one
    finally:
        world.close()


@pytest.mark.parametrize("use_default", [True, False])
def test_hand_eye_error_mounts_the_camera_at_nominal_composed_with_the_error(use_default):
    error_t, error_r = np.array([0.01, -0.005, 0.02]), np.array([0.02, -0.01, 0.03])
    overrides = {"hand_eye_error.translation": list(error_t), "hand_eye_error.rotation": list(error_r)}
    if not use_default:
        overrides.update({"hand_eye.use_default": False, "hand_eye.translation": [0.0, 0.05, 0.1],
                          "hand_eye.rotation": [0.0, 0.0, np.pi / 2]})
    values = node_values(**overrides)
    nominal = RobotModel("cartesian6", sim_node.hand_eye(values))  # what the controller is configured with
    error = se3.transform(Rotation.from_rotvec(error_r).as_matrix(), error_t)
    world = World(sim_node.world_config(values), PAPER)
    try:
        qdot = np.array([0.05, -0.02, 0.03, 0.2, -0.1, 0.3])
        for _ in range(5):
            assert np.allclose(world.w_M_c(), nominal.forward(world.robot.q) @ error, atol=1e-12)
            world.command_joint_velocities(qdot)
            world.step_frame()
        # a twist is executed in the true camera frame: the true camera moves by exp(c_T t)
        c_T = np.array([0.02, 0.01, -0.03, 0.05, 0.0, -0.04])
        w_M_c0 = world.w_M_c()
        for _ in range(5):
            world.command_twist(c_T)
            world.step_frame()
        translation, rotation = se3.pose_error(world.w_M_c(), w_M_c0 @ se3.se3_exp(c_T * 0.2))
        assert translation < 1e-9 and rotation < 1e-9
    finally:
        world.close()


@pytest.mark.parametrize("overrides, named", [
    ({"hand_eye_error.rotation": [1e300, 0.0, 0.0]}, "hand_eye_error.rotation"),
    ({"hand_eye_error.rotation": [1e200, 1e200, 0.0]}, "hand_eye_error.rotation"),
    ({"hand_eye.use_default": False, "hand_eye.rotation": [0.0, -1e300, 0.0]}, "hand_eye.rotation"),
])
def test_a_finite_rotation_vector_too_large_for_a_rotation_is_refused_at_start(overrides, named):
    # so3_exp overflows on it: the mount was NaN and the sim died in its first render with a traceback
    with pytest.raises(ValueError, match=named):
        sim_node.world_config(node_values(**overrides))


# --- clutter -----------------------------------------------------------------------------------------


def well_separated(centres: np.ndarray, others: np.ndarray, radius: float, width: int = 640, height: int = 480) -> bool:
    """Whether every spot is clear of the border, of the other spots and of the `others` points."""
    clear = 2 * radius + 4
    inside = np.all((centres >= radius + 3) & (centres <= np.array([width, height]) - radius - 4))
    pairs = np.linalg.norm(centres[:, None] - centres[None], axis=2) + np.eye(len(centres)) * 1e9
    near_others = np.linalg.norm(centres[:, None] - others[None], axis=2)
    return bool(inside and pairs.min() > clear and near_others.min() > clear + 8)


@pytest.mark.parametrize("count, seed", [(1, 3), (7, 3), (24, 30), (64, 401)])
def test_static_distractors_appear_as_that_many_blobs_at_their_centres(count, seed):
    distractors = Distractors(count, "static", radius=3.0)
    world = World(WorldConfig(distractors=distractors, seed=seed), PAPER)
    try:
        centres = distractor_centres(distractors, seed, 0, 640, 480)
        assert well_separated(centres, led_pixels(world), 3.0)  # seeds whose spots are apart: each its own blob
        blobs = [b for b in detect(world.render(), DETECTOR) if not b.flagged]
        assert len(blobs) == count + 4
        measured = np.array([(b.u, b.v) for b in blobs])
        assert np.abs(nearest(measured, centres) - centres).max() < 0.05
        spot_areas = [b.area for b in blobs if np.min(np.linalg.norm(centres - (b.u, b.v), axis=1)) < 1.0]
        assert np.allclose(spot_areas, np.pi * 3.0**2, rtol=0.03)  # full radiance discs of radius 3 px
    finally:
        world.close()


def brute_force_spot(height: int, width: int, centre, radius: float, s: int) -> np.ndarray:
    """A disc's coverage (H, W) float32: the fraction of each pixel's s x s sub-pixel centres in it, over the whole image."""
    offsets = (np.arange(s) + 0.5) / s - 0.5
    us = (np.arange(width)[:, None] + offsets).reshape(-1) - centre[0]
    vs = (np.arange(height)[:, None] + offsets).reshape(-1) - centre[1]
    inside = vs[:, None] ** 2 + us[None, :] ** 2 <= radius * radius
    return inside.reshape(height, s, width, s).mean(axis=(1, 3), dtype=np.float32)


def test_spots_are_the_brute_force_coverage_composed_by_the_maximum():
    rng = np.random.default_rng(7)
    for s in (1, 2, 4, 5):
        for radius in (0.3, 1.0, 2.5, 7.0, 40.0, 70.0):
            image = rng.uniform(0.0, 1.0, (120, 160)).astype(np.float32)
            centres = rng.uniform([-20.0, -20.0], [180.0, 140.0], (4, 2))
            expected = image.copy()
            for centre in centres:
                expected = np.maximum(expected, brute_force_spot(120, 160, centre, radius, s))
            draw_spots(image, centres, radius, s)
            assert np.array_equal(image, expected), (s, radius)
    # sub-pixel centres exactly on the rim (centre on the s = 2 sub-pixel grid, 30^2 = 18^2 + 24^2): inside
    image = np.zeros((120, 160), np.float32)
    draw_spots(image, np.array([[80.25, 60.25]]), 30.0, 2)
    assert np.array_equal(image, brute_force_spot(120, 160, (80.25, 60.25), 30.0, 2))


def test_a_spot_covering_the_image_needs_no_supersampled_copy_of_it():
    # distractor_radius 1000 px with camera.supersampling 8: the sub-pixel grid of a 640 x 480
    # window is 20 M points, 160 MB per spot in float64 (and about 38 s a frame at 1024 spots with s = 4)
    image = np.zeros((480, 640), np.float32)
    tracemalloc.start()
    try:
        draw_spots(image, np.array([[320.0, 240.0]]), 1000.0, 8)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.all(image == 1.0)
    assert peak < 16e6, f"{peak / 1e6:.0f} MB"


def render_frames(config: WorldConfig, frames: int) -> list[np.ndarray]:
    world = World(config, PAPER)
    try:
        images = []
        for _ in range(frames):
            images.append(world.render())
            world.step_frame()
        return images
    finally:
        world.close()


def test_clutter_is_reproducible_with_its_seed_and_leaves_the_pixel_noise_stream_unchanged():
    def config(seed: int, count: int) -> WorldConfig:
        return WorldConfig(noise_stddev=3.0, seed=seed, distractors=Distractors(count, "random"), point_noise_px=0.5)

    a, b, c = (render_frames(config(seed, 5), 3) for seed in (11, 11, 12))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not any(np.array_equal(x, y) for x, y in zip(a, c))
    # the noise is drawn from default_rng(seed) alone: away from the spots and LEDs, the pixels are
    # those of the same world without clutter
    clean = render_frames(WorldConfig(noise_stddev=3.0, seed=11), 3)
    for k, (cluttered, plain) in enumerate(zip(a, clean)):
        away = np.ones(plain.shape, bool)
        for u, v in distractor_centres(Distractors(5, "random"), 11, k, 640, 480):
            away[max(int(v) - 6, 0): int(v) + 7, max(int(u) - 6, 0): int(u) + 7] = False
        away[150:240, 140:240] = False  # the LEDs (jittered)
        assert np.array_equal(cluttered[away], plain[away])
        assert not np.array_equal(cluttered, plain)


def test_distractor_motions_static_random_and_moving_with_wraparound():
    seed, frames = 5, 6
    static = [distractor_centres(Distractors(8, "static"), seed, k, 640, 480) for k in range(frames)]
    assert all(np.array_equal(static[0], s) for s in static)
    random = [distractor_centres(Distractors(8, "random"), seed, k, 640, 480) for k in range(frames)]
    assert all(np.abs(random[k] - random[k + 1]).min() > 0 for k in range(frames - 1))
    moving = Distractors(8, "moving", speed=150.0)
    path = [distractor_centres(moving, seed, k, 640, 480) for k in range(frames)]
    assert np.array_equal(path[0], static[0])
    for k in range(frames - 1):
        step = np.mod(path[k + 1] - path[k] + [320.0, 240.0], [640.0, 480.0]) - [320.0, 240.0]  # unwrapped
        assert np.allclose(np.linalg.norm(step, axis=1), 150.0)
        assert np.all((path[k] >= -0.5) & (path[k] < [639.5, 479.5]))
    assert np.any(np.abs(path[-1] - path[0] - 5 * (path[1] - path[0])) > 1.0)  # some wrapped around
    # the image shows them moving: blob barycentres 150 px per frame apart
    world = World(WorldConfig(distractors=Distractors(1, "moving", speed=3.0), seed=seed), PAPER)
    try:
        measured = []
        for _ in range(3):
            spot = distractor_centres(world.config.distractors, seed, world.frame, 640, 480)
            measured.append(nearest(blob_centres(world.render()), spot)[0])
            world.step_frame()
        assert np.allclose(np.linalg.norm(np.diff(measured, axis=0), axis=1), 3.0, atol=0.05)
    finally:
        world.close()


def chi_square_band(n: int, p: float = 1e-6) -> tuple[float, float]:
    """The two-sided 1 - p interval of a chi-square variable with n degrees of freedom."""
    return float(chi2.ppf(p / 2, n)), float(chi2.isf(p / 2, n))


def test_led_jitter_moves_each_barycentre_by_a_gaussian_of_point_noise_px():
    sigma, frames, seed = 0.5, 200, 9
    world = World(WorldConfig(point_noise_px=sigma, seed=seed), PAPER)
    try:
        residuals, predicted = [], []
        for k in range(frames):
            truth = led_pixels(world)
            residual = nearest(blob_centres(world.render()), truth) - truth
            residuals.append(residual)
            predicted.append(led_jitter(seed, k, 4, sigma))
            world.step_frame()
    finally:
        world.close()
    residuals = np.array(residuals).reshape(-1)
    # sum(x^2) / sigma^2 is chi-square with n dof for N(0, sigma^2) offsets: a two-sided 1e-6 band
    # (about +-10 % of sigma for these 800; a tolerance of 20 % let a sigma 15 % too large pass)
    assert chi_square_band(len(residuals))[0] < np.sum(residuals**2) / sigma**2 < chi_square_band(len(residuals))[1]
    assert abs(residuals.mean()) < 0.05
    # the offsets themselves, over many frames: N(0, sigma^2) to within 2 % of sigma
    drawn = np.array([led_jitter(seed, k, 4, sigma) for k in range(5000)]).reshape(-1)
    low, high = chi_square_band(len(drawn))
    assert low < np.sum(drawn**2) / sigma**2 < high, np.sqrt(np.mean(drawn**2)) / sigma
    assert abs(drawn.mean()) < 5 * sigma / np.sqrt(len(drawn))
    # frame by frame, the blob moved as far as the drawn offset (up to the sphere's perspective bias)
    assert np.abs(residuals - np.array(predicted).reshape(-1)).max() < 0.1


def clutter_run(distractors: Distractors, seed: int, frames: int = 300) -> dict:
    """The pose_estimator's labeller on a slowly moving camera's images: pose errors vs truth, no-pose count."""
    world = World(WorldConfig(distractors=distractors, point_noise_px=0.5, seed=seed), PAPER)
    # as many blobs as the run shows can be labelled from the size cue (the pose_estimator's
    # labelling.max_acquire_blobs; the node's default 5 takes one reflection)
    labeller = LedLabeller(TargetModel.default(), LabellingConfig(max_acquire_blobs=4 + distractors.count))
    c_T = np.array([-0.01, -0.005, 0.03, 0.01, -0.01, 0.05])  # towards the target, turning about the optical axis
    rotation_errors, label_errors, no_pose, crossing = [], [], 0, 0
    try:
        for k in range(frames):
            blobs = [b for b in detect(world.render(), DETECTOR) if not b.flagged]
            points = np.array([(b.u, b.v) for b in blobs]).reshape(-1, 2)
            result = labeller.update(points, np.array([b.area for b in blobs]), world.time, world.config.intrinsics, "posit")
            spots = distractor_centres(distractors, seed, k, 640, 480)
            crossing += bool(np.linalg.norm(led_pixels(world)[:, None] - spots[None], axis=2).min() < 8.0)
            if result.estimate is None:
                no_pose += 1
            else:
                rotation_errors.append(se3.pose_error(result.c_M_o, world.c_M_o())[1])
                # each LED's label on the blob nearest its true image, not another LED's nor a spot's
                truth = led_pixels(world)
                labelled = points[list(result.blob_of_led)]
                wrong = np.argmin(np.linalg.norm(labelled[:, None] - truth[None], axis=2), axis=1) != np.arange(len(truth))
                label_errors.append(np.inf if wrong.any() else np.linalg.norm(labelled - truth, axis=1).max())
            world.command_twist(c_T)
            world.step_frame()
    finally:
        world.close()
    return {"rotation_errors": np.degrees(rotation_errors), "label_errors_px": np.array(label_errors), "no_pose": no_pose,
            "crossing": crossing}


@pytest.mark.parametrize("distractors, seed", [
    (Distractors(3, "static"), 0),
    (Distractors(4, "moving", speed=4.0), 7),  # this seed's spots cross LED images in ~12 frames
])
def test_labels_never_flip_with_distractors_and_half_a_pixel_of_led_noise(distractors, seed):
    run = clutter_run(distractors, seed)
    # a flipped labelling is a symmetry of the target away: >= 60 deg; 0.5 px of noise gives a few deg
    assert run["rotation_errors"].max() < 10.0
    # and the labels themselves against the truth: every LED's blob is the one at its true image,
    # within 3 px (6 sigmas of the jitter), never another LED's or a reflection near it
    assert len(run["label_errors_px"]) == len(run["rotation_errors"]) and run["label_errors_px"].max() < 3.0
    assert len(run["rotation_errors"]) + run["no_pose"] == 300
    assert run["no_pose"] <= 15  # frames lost where a spot merges with an LED (a flagged blob), never a wrong pose
    if distractors.motion == "moving":
        assert run["crossing"] > 0  # the test does see spots cross the LEDs


# --- through the sim node over DDS -------------------------------------------------------------------


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def as_array(image: Image) -> np.ndarray:
    return np.frombuffer(bytes(image.data), np.uint8).reshape(image.height, image.width)


@pytest.mark.dds
def test_sim_node_truth_follows_the_moving_target_and_camera_info_carries_the_error(tmp_path):
    params = {"lockstep": False, "max_frames": 25, "target.motion": "circle", "target.speed": 0.1,
              "target.radius": 0.15, "target.direction": [0.0, 0.0, 2.0],
              "camera_info_error.focal": -0.05, "camera_info_error.principal_point": [2.5, -1.5]}
    with listening(name="scene_listener") as listener:
        for topic, msg_type in ((names.TRUE_POSE, PoseStamped), (names.CAMERA_INFO, CameraInfo), (names.IMAGE, Image)):
            listener.subscribe(topic, msg_type, RELIABLE)
        with running_node("sim", params=params, log_path=str(tmp_path / "sim.log")) as process:
            listener.wait_for_count(names.IMAGE, 25, timeout=30.0)
            process.wait(30.0)
        truths, infos, images = (listener.received(t) for t in (names.TRUE_POSE, names.CAMERA_INFO, names.IMAGE))
    assert len(truths) == len(infos) == len(images) == 25
    # the camera holds still at the robot's home: c_M_o(t_k) = c_M_w target_pose(t_k)
    w_M_c = RobotModel("cartesian6").forward(RobotModel("cartesian6").home)
    m = TargetMotion.from_parameters("circle", 0.1, [0.0, 0.0, 1.0], 0.15, 0.0, 0.0)
    w_M_o0 = w_M_c @ PAPER.c_M_o
    for truth in truths:
        expected = se3.inverse(w_M_c) @ target_pose(m, w_M_o0, stamp_ns(truth.header.stamp) * 1e-9)
        translation, rotation = se3.pose_error(pose_to_matrix(truth.pose), expected)
        assert translation < 1e-6 and rotation < 1e-6
    K = np.reshape(infos[0].k, (3, 3))
    assert np.allclose(K, [[760.0, 0.0, 322.0], [0.0, 760.0, 238.0], [0.0, 0.0, 1.0]])
    assert np.array_equal(np.reshape(infos[0].p, (3, 4))[:, :3], K)
    model = TargetModel.default()
    for image, truth in list(zip(images, truths))[::8]:  # the LEDs where the true K puts the moving target
        c_M_o = pose_to_matrix(truth.pose)
        expected = project(CameraIntrinsics(), model.points @ c_M_o[:3, :3].T + c_M_o[:3, 3])
        assert np.abs(nearest(blob_centres(as_array(image)), expected) - expected).max() < 0.2


@pytest.mark.dds
def test_sim_node_hand_eye_error_moves_the_true_camera_the_nominal_model_mispredicts(tmp_path):
    error_t, error_r = [0.02, -0.01, 0.03], [0.03, 0.02, -0.05]
    qdot = np.array([0.05, -0.02, 0.03, 0.2, -0.15, 0.3])
    frames = 6
    params = {"lockstep": True, "lockstep_timeout": 5.0, "max_frames": frames,
              "hand_eye_error.translation": error_t, "hand_eye_error.rotation": error_r}
    with listening(name="hand_eye_commander") as listener:
        listener.subscribe(names.JOINT_STATES, JointState, RELIABLE)
        listener.subscribe(names.TRUE_POSE, PoseStamped, RELIABLE)
        listener.subscribe(names.IMAGE, Image, RELIABLE)
        publisher = listener.publisher(names.JOINT_COMMANDS, Float64MultiArray, RELIABLE)
        with running_node("sim", params=params, log_path=str(tmp_path / "sim.log")) as process:
            listener.answer_joint_frames(publisher, Float64MultiArray(data=[float(v) for v in qdot]), frames, timeout=60.0)
            listener.wait_for_count(names.TRUE_POSE, frames, timeout=10.0)
            process.wait(30.0)
        states, truths = listener.received(names.JOINT_STATES), listener.received(names.TRUE_POSE)
    assert len(states) == len(truths) == frames
    nominal = RobotModel("cartesian6")  # the controller's model: hand_eye.* only
    error = se3.transform(Rotation.from_rotvec(error_r).as_matrix(), np.array(error_t))
    q = [np.array(s.position) for s in states]
    c_M_o = [pose_to_matrix(t.pose) for t in truths]
    w_M_o = nominal.forward(q[0]) @ error @ c_M_o[0]  # the still target, seen by the true camera
    mispredicted = 0.0
    for k in range(frames):
        expected = se3.inverse(nominal.forward(q[k]) @ error) @ w_M_o
        translation, rotation = se3.pose_error(c_M_o[k], expected)
        assert translation < 1e-6 and rotation < 1e-6
        nominal_view = se3.inverse(nominal.forward(q[k])) @ nominal.forward(q[0]) @ c_M_o[0]
        mispredicted = max(mispredicted, se3.pose_error(c_M_o[k], nominal_view)[0])
    assert mispredicted > 1e-3  # the nominal mount predicts the view wrongly by more than a millimetre


@pytest.mark.dds
def test_sim_node_images_carry_the_clutter_of_its_parameters_frame_by_frame(tmp_path):
    params = {"lockstep": False, "max_frames": 12, "distractors": 6, "distractor_motion": "moving",
              "distractor_speed": 5.0, "point_noise_px": 0.5, "noise_stddev": 2.0, "seed": 4}
    with listening(name="clutter_listener") as listener:
        listener.subscribe(names.IMAGE, Image, RELIABLE)
        with running_node("sim", params=params, log_path=str(tmp_path / "sim.log")) as process:
            listener.wait_for_count(names.IMAGE, 12, timeout=30.0)
            process.wait(30.0)
        images = listener.received(names.IMAGE)
    assert len(images) == 12
    # the node's frames are those of the pure world built from the same parameter values
    expected = render_frames(sim_node.world_config(node_values(**params)), 12)
    for image, pixels in zip(images, expected):
        assert np.array_equal(as_array(image), pixels)
    assert len(blob_centres(pixels)) >= 8  # the spots are there (two may merge with others or an LED)
