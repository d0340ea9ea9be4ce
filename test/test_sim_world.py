"""The PyBullet world against independent truths: pinhole projection with K, se3_exp, FK."""
import numpy as np
import pybullet
import pytest

from pbvs_ros import scenario

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics, project
from pbvs_ros.perception.target import TargetModel
from pbvs_ros.robot.kinematics import RobotModel
from pbvs_ros.sim.render import (
    WINDOW_MARGIN, Distractors, LedScene, box_filter, distractor_centres, draw_spots, expose, led_jitter, led_window, opengl_projection,
)
from pbvs_ros.sim.world import World, WorldConfig, initial_placement

PAPER = scenario.load("paper-exp")
FAR_AWAY = [[50.0, 50.0, 50.0], [51.0, 50.0, 50.0], [50.0, 51.0, 50.0]]  # out of view


def barycenter(image: np.ndarray) -> np.ndarray:
    """Intensity-weighted barycenter (u, v) of a whole image, OpenCV pixel convention."""
    grey = image.astype(float)
    v, u = np.mgrid[: grey.shape[0], : grey.shape[1]]
    return np.array([(u * grey).sum(), (v * grey).sum()]) / grey.sum()


def single_led_image(c_point, radius: float, intrinsics: CameraIntrinsics = CameraIntrinsics()) -> np.ndarray:
    """The image of one LED at c_point (camera frame; the camera sits at the world origin)."""
    model = TargetModel(np.array([c_point, *FAR_AWAY], float), np.array([radius, 0.001, 0.001, 0.001]))
    scene = LedScene(model, intrinsics)
    try:
        return expose(scene.render(np.eye(4)))
    finally:
        scene.close()


@pytest.mark.parametrize(
    "c_point",
    [
        (0.0, 0.0, 1.0),  # image centre
        (0.0013, -0.0007, 1.5),  # just off the centre: sub-pixel offsets
        (0.36, 0.26, 1.0),  # near the bottom-right corner (u ~ 607, v ~ 448)
        (-0.37, -0.27, 1.0),  # near the top-left corner
        (0.55, -0.40, 1.4),  # near the top-right corner
        (-0.52, 0.38, 1.4),  # near the bottom-left corner
    ],
)
def test_led_barycenter_is_its_pinhole_projection_within_0_1_px(c_point):
    image = single_led_image(c_point, 0.006)
    expected = project(CameraIntrinsics(), np.array(c_point))[0]
    assert np.abs(barycenter(image) - expected).max() < 0.1


def test_led_barycenter_follows_an_off_centre_principal_point():
    K = CameraIntrinsics(fx=700.0, fy=720.0, cx=300.25, cy=250.75, width=640, height=480)
    c_point = (0.2, -0.15, 1.2)
    expected = project(K, np.array(c_point))[0]
    assert np.abs(barycenter(single_led_image(c_point, 0.006, K)) - expected).max() < 0.1


def test_projection_matrix_maps_pinhole_points_to_tinyrenderer_sample_positions():
    K = CameraIntrinsics(fx=810.0, fy=790.0, cx=322.0, cy=236.0)
    c_point = np.array([0.1, -0.2, 2.0])
    clip = opengl_projection(K) @ np.array([c_point[0], -c_point[1], -c_point[2], 1.0])  # eye = optical, y, z flipped
    x_ndc, y_ndc = clip[:2] / clip[3]
    u, v = project(K, c_point)[0]
    assert np.isclose((x_ndc + 1) * K.width / 2, u)  # sampled at integer window x = u
    assert np.isclose((y_ndc + 1) * K.height / 2, K.height - 1 - v)  # rows counted from the top


def test_image_is_mono8_with_dark_background_and_white_leds():
    world = World(WorldConfig(), PAPER)
    image = world.render()
    world.close()
    assert image.dtype == np.uint8 and image.shape == (480, 640)
    assert image.max() == 255
    assert np.mean(image == 0) > 0.99


def test_largest_led_has_the_largest_blob():
    world = World(WorldConfig(), PAPER)
    image = world.render()
    c_M_o = world.c_M_o()
    world.close()
    pixels = project(world.config.intrinsics, world.config.target.points @ c_M_o[:3, :3].T + c_M_o[:3, 3])
    areas = [image[int(v) - 8 : int(v) + 9, int(u) - 8 : int(u) + 9].sum() for u, v in pixels]
    assert areas[0] > areas[1] > max(areas[2], areas[3])


def test_noise_is_seeded_and_reproducible():
    images = []
    for seed in (7, 7, 8):
        world = World(WorldConfig(noise_stddev=3.0, seed=seed), PAPER)
        images.append(world.render())
        world.close()
    assert np.array_equal(images[0], images[1])
    assert not np.array_equal(images[0], images[2])
    assert 1.0 < images[0][:100, :100].std() < 3.0  # clipped at 0: half the noise survives


@pytest.mark.parametrize("robot", ["cartesian6", "panda"])
def test_initial_placement_sees_target_at_scenario_pose(robot):
    world = World(WorldConfig(robot=robot), PAPER)
    translation, rotation = se3.pose_error(world.c_M_o(), PAPER.c_M_o)
    w_M_c = pybullet_camera_pose(world)
    world.close()
    assert translation < 1e-6 and rotation < 1e-6
    # the truth: the camera where PyBullet has put the world's robot body, not the model's FK
    translation, rotation = se3.pose_error(se3.inverse(w_M_c) @ world.w_M_o, PAPER.c_M_o)
    assert translation < 1e-6 and rotation < 1e-6


def pybullet_camera_pose(world: World) -> np.ndarray:
    """w_M_c of the world's PyBullet robot body: its flange link's state (single precision) @ f_M_c."""
    robot, client = world.robot, world.robot._client
    links = {pybullet.getJointInfo(robot._body, j, physicsClientId=client)[12].decode(): j
             for j in range(pybullet.getNumJoints(robot._body, physicsClientId=client))}
    state = pybullet.getLinkState(robot._body, links[world.model.spec.flange_link], computeForwardKinematics=1,
                                  physicsClientId=client)
    return se3.transform(se3.quaternion_to_matrix(state[5]), state[4]) @ world.model.f_M_c


def test_initial_placement_by_ik_for_a_given_target_world_pose():
    model = RobotModel("cartesian6")
    home = model.forward(model.home)
    w_M_o = se3.transform(home[:3, :3] @ se3.so3_exp([0.1, -0.2, 0.05]), [1.2, 0.4, 1.3])
    w_M_o_out, q0 = initial_placement(model, PAPER.c_M_o, w_M_o)
    translation, rotation = se3.pose_error(se3.inverse(model.forward(q0)) @ w_M_o_out, PAPER.c_M_o)
    assert translation < 1e-6 and rotation < 1e-6
    assert not np.allclose(q0, model.home)
    # the world placed that way: PyBullet's camera sees the target (kept at w_M_o) at the scenario pose
    world = World(WorldConfig(w_M_o=w_M_o), PAPER)
    w_M_c = pybullet_camera_pose(world)
    world.close()
    assert np.array_equal(world.w_M_o, w_M_o)
    translation, rotation = se3.pose_error(se3.inverse(w_M_c) @ w_M_o, PAPER.c_M_o)
    assert translation < 1e-6 and rotation < 1e-6


@pytest.mark.parametrize("robot", ["cartesian6", "panda"])
def test_constant_camera_twist_for_one_second_moves_camera_by_se3_exp(robot):
    world = World(WorldConfig(robot=robot), PAPER)
    c_T = np.array([0.1, -0.05, 0.12, 0.2, -0.3, 0.25])
    w_M_c0 = world.w_M_c()
    for _ in range(25):  # the controller re-sends every frame, as in lockstep
        world.command_twist(c_T)
        world.step_frame()
    translation, rotation = se3.pose_error(world.w_M_c(), w_M_c0 @ se3.se3_exp(c_T * 1.0))
    world.close()
    assert world.time == pytest.approx(1.0)
    # the documented accuracy, 1e-9 m and rad over a second: RK4 over 250 substeps is at rounding
    # level here, where explicit Euler would be off by 9e-5 m and 3e-4 rad
    assert translation < 1e-9 and rotation < 1e-9


def test_constant_joint_velocities_move_robot_as_forward_kinematics_says():
    world = World(WorldConfig(), PAPER)
    q0 = world.robot.q.copy()
    qdot = np.array([0.1, -0.2, 0.05, 0.3, -0.2, 0.4])
    for _ in range(25):
        world.command_joint_velocities(qdot)
        world.step_frame()
    expected = world.model.forward(q0 + qdot * 1.0)
    translation, rotation = se3.pose_error(world.w_M_c(), expected)
    world.close()
    # exact up to rounding: measured 6e-15 m, 2e-15 rad; one substep fewer per frame would be 2e-2 m
    assert translation < 1e-9 and rotation < 1e-9
    assert np.allclose(world.robot.qdot, qdot)


def test_joint_velocity_limits_clamp_each_axis():
    world = World(WorldConfig(), PAPER)
    limits = world.model.velocity_limits
    world.command_joint_velocities(np.array([10.0, 0.0, 0.0, -10.0, 0.0, 0.0]))
    world.step_frame()
    world.close()
    assert np.allclose(world.robot.qdot, [limits[0], 0, 0, -limits[3], 0, 0])


def test_joint_position_limits_stop_the_axis():
    world = World(WorldConfig(), PAPER)
    for _ in range(25):  # joint_5 from 0 at 2.5 rad/s (its velocity limit) for 1 s would reach 2.5; limit 1.4 holds
        world.command_joint_velocities(np.array([0.0, 0.0, 0.0, 0.0, 2.5, 0.0]))
        world.step_frame()
    q, qdot, upper = world.robot.q, world.robot.qdot, world.model.upper
    world.close()
    assert q[4] == upper[4] and qdot[4] == 0.0


def test_camera_twist_beyond_joint_limits_is_scaled_keeping_direction():
    world = World(WorldConfig(), PAPER)
    c_T = np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0])  # 5 m/s along the optical axis: joint_1 saturates
    w_M_c0 = world.w_M_c()
    world.command_twist(c_T)
    world.step_frame()
    moved = se3.inverse(w_M_c0) @ world.w_M_c()
    world.close()
    assert np.allclose(moved[:3, 3], [0.0, 0.0, 1.5 * world.period], atol=1e-9)


def test_bad_joint_commands_are_refused_and_robot_holds_still():
    world = World(WorldConfig(), PAPER)
    world.command_joint_velocities(np.full(6, 0.1))
    for bad in (np.zeros(5), np.array([0.1, np.nan, 0, 0, 0, 0]), np.array([np.inf, 0, 0, 0, 0, 0])):
        with pytest.raises(ValueError):
            world.command_joint_velocities(bad)
    q0 = world.robot.q.copy()
    world.step_frame()
    world.close()
    assert np.array_equal(world.robot.q, q0)


def test_command_times_out_after_command_timeout_of_sim_time():
    world = World(WorldConfig(command_timeout=0.2), PAPER)
    world.command_joint_velocities(np.array([0.1, 0, 0, 0, 0, 0]))
    q0 = world.robot.q[0]
    for _ in range(10):  # 0.4 s of sim time, the command was sent once
        world.step_frame()
    travelled = world.robot.q[0] - q0
    world.close()
    assert travelled == pytest.approx(0.1 * 0.2, abs=1e-12)
    assert world.command is None


def test_physics_rate_below_240_hz_is_refused():
    with pytest.raises(ValueError, match="240"):
        World(WorldConfig(rate_hz=25.0, substeps=5), PAPER)


def test_two_worlds_with_same_seed_and_commands_are_identical():
    runs = []
    for _ in range(2):
        world = World(WorldConfig(noise_stddev=2.0, seed=3), PAPER)
        frames = []
        for k in range(3):
            frames.append((world.render(), world.c_M_o()))
            world.command_twist(np.array([0.05, 0.0, 0.1, 0.0, 0.1, 0.0]) * (k + 1))
            world.step_frame()
        world.close()
        runs.append(frames)
    for (image_a, pose_a), (image_b, pose_b) in zip(*runs):
        assert np.array_equal(image_a, image_b) and np.array_equal(pose_a, pose_b)


SMALL_CAMERA = CameraIntrinsics(fx=400.0, fy=400.0, cx=159.5, cy=119.5, width=320, height=240)


@pytest.mark.parametrize("scale", range(1, 17))
def test_box_filter_is_the_mean_of_each_block_to_the_bit(scale):
    """Every count k of lit sub-pixels in a scale x scale block gives numpy's float32 mean k / scale^2,
    also where 1 / scale^2 is not a power of two (OpenCV's area resampling alone is off there by an ulp)."""
    counts = np.arange(scale * scale + 1)
    fine = np.zeros((scale, scale * len(counts)), np.float32)
    for j, count in enumerate(counts):
        block = np.zeros(scale * scale, np.float32)
        block[:count] = 1.0
        fine[:, j * scale:(j + 1) * scale] = block.reshape(scale, scale)
    filtered = box_filter(fine, scale)
    assert filtered.dtype == np.float32
    assert np.array_equal(filtered, fine.reshape(1, scale, len(counts), scale).mean(axis=(1, 3)))


@pytest.mark.parametrize("points, radii, supersampling", [
    ([(0.0, 0.0, 0.5), (0.05, 0.02, 0.6), (-0.04, -0.03, 0.45), (0.01, -0.05, 0.7)], [0.008, 0.006, 0.004, 0.004], 4),
    ([(0.0, 0.0, 0.06), (0.3, 0.2, 0.5), (-0.3, -0.22, 0.5), (0.39, -0.29, 1.0)], [0.02, 0.01, 0.01, 0.008], 4),  # near; corners
    ([(0.41, 0.0, 1.0), (-0.4, 0.31, 1.0), (0.0, -0.305, 1.0), (0.2, 0.1, 0.03)], [0.01, 0.01, 0.01, 0.02], 3),  # on the borders
    ([(0.0013, -0.0007, 1.5), (0.7, 0.5, 0.9), (-0.6, 0.45, 0.9), (0.0, 0.0, 0.011 + 0.01)], [0.004, 0.05, 0.05, 0.01], 5),
], ids=["default_leds", "near_and_corners", "borders", "wide_angle"])
def test_led_windows_hold_every_lit_pixel_of_the_full_supersampled_frame_and_are_tight(points, radii, supersampling):
    """The windows' render is one render of the whole frame at the same supersampling, box-filtered:
    no pixel it lights lies outside the windows, and each pixel is the same up to one sub-pixel sample
    (the rasterizer rounds the same sphere a little differently through the two projections: in
    random scenes one pixel in a few hundred scenes). A window inside the image is the sphere's
    exact image box: at most WINDOW_MARGIN + 1 pixels beyond its lit pixels on each side."""
    scene = LedScene(TargetModel(np.array(points, float), np.array(radii, float)), SMALL_CAMERA, supersampling)
    try:
        windowed, full = scene.render(np.eye(4)), scene.render_full(np.eye(4), supersampling)
        covered = np.zeros(full.shape, bool)
        for window in scene.windows(np.eye(4)):
            window.of(covered)[...] = True
        assert full.max() == 1.0 and not np.any(full[~covered])
        assert np.max(np.abs(windowed - full)) <= 1.0 / supersampling**2 + 1e-7
        for point, radius in zip(points, radii):
            alone = LedScene(TargetModel(np.array([point, *FAR_AWAY], float), np.array([radius, 1e-3, 1e-3, 1e-3])),
                             SMALL_CAMERA, supersampling)
            try:
                rows, cols = np.nonzero(alone.render_full(np.eye(4), supersampling))
            finally:
                alone.close()
            box = led_window(SMALL_CAMERA, np.array(point), radius)
            if box is None:  # out of view, or reaching the near plane (not drawn by the windows)
                assert rows.size == 0 or point[2] - radius <= 0.01
                continue
            u0, v0, u1, v1 = box
            inside = u0 > 0 and v0 > 0 and u1 < SMALL_CAMERA.width and v1 < SMALL_CAMERA.height
            if rows.size == 0:  # a sphere just beyond the image's edge
                assert not inside
                continue
            assert u0 <= cols.min() and cols.max() < u1 and v0 <= rows.min() and rows.max() < v1
            if inside and SMALL_CAMERA.fx * radius / point[2] <= 20.0:  # beyond, the mesh's facets fall short of the sphere
                slack = WINDOW_MARGIN + 1
                assert max(cols.min() - u0, rows.min() - v0, u1 - 1 - cols.max(), v1 - 1 - rows.max()) <= slack
    finally:
        scene.close()


def reference_image(world: World, rng: np.random.Generator) -> np.ndarray:
    """The straightforward render of the world's frame: every window composed into a full radiance
    image, the spots drawn into it, the whole exposed (with noise from rng, drawn as the world draws it)."""
    config, K = world.config, world.config.intrinsics
    jitter = None
    if config.point_noise_px > 0.0:
        jitter = led_jitter(config.seed, world.frame, len(config.target.points), config.point_noise_px)
    world.scene.set_target_pose(world.w_M_o)
    radiance = world.scene.render(world.w_M_c(), jitter)
    if config.distractors.count:
        centres = distractor_centres(config.distractors, config.seed, world.frame, K.width, K.height)
        draw_spots(radiance, centres, config.distractors.radius, config.supersampling)
    return expose(radiance, config.noise_stddev, rng)


@pytest.mark.parametrize("config", [
    WorldConfig(),
    WorldConfig(noise_stddev=2.0, seed=3),
    WorldConfig(point_noise_px=0.7, seed=5),
    WorldConfig(distractors=Distractors(8, "moving", 20.0, 4.0), seed=2),  # small spots, some over the LEDs
    WorldConfig(distractors=Distractors(2, "random", 1.0, 70.0), seed=7),  # large spots: rims supersampled
    WorldConfig(intrinsics=CameraIntrinsics(fx=2400.0, fy=2400.0, cx=959.5, cy=539.5, width=1920, height=1080)),
], ids=["plain", "noise", "jitter", "small_spots", "large_spots", "1920x1080"])
def test_world_render_is_byte_for_byte_the_full_image_composition(config):
    world = World(config, PAPER)
    rng = np.random.default_rng(config.seed)  # the pixel noise's generator, as the world's
    try:
        for k in range(6):  # the LEDs move between frames
            image = world.render()
            assert image.dtype == np.uint8 and np.array_equal(image, reference_image(world, rng)), k
            world.command_twist(np.array([0.3, -0.2, 0.4, 0.3, -0.2, 0.4]))
            world.step_frame()
    finally:
        world.close()


def test_bench_sim_reports_render_and_physics_figures():
    import argparse

    from pbvs_ros.bench import sim as bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    figures = bench.run(parser.parse_args(["--frames", "3", "--no-node"]))
    sizes = ["render_ms_median_640x480", "render_ms_median_1280x960", "render_ms_median_1920x1080"]
    steps = ["step_frame_twist_ms_median", "step_frame_twist_substeps_ms_median", "step_frame_twist_speedup"]
    assert {"render_ms_median", "physics_step_twist_ms_median", "physics_step_joint_ms_median", *sizes, *steps} <= set(figures)
    assert all(figures[key] > 0 for key in ("render_ms_median", "physics_step_twist_ms_median", *sizes, *steps))
    assert figures["render_ms_median"] == figures["render_ms_median_640x480"]


@pytest.mark.parametrize("robot", ["cartesian6", "panda"])
@pytest.mark.parametrize("kind,value", [("twist", 1e308), ("twist", -1e4), ("joint", 1e308), ("joint", 1001.0)])
def test_non_physical_commands_are_refused_before_any_linear_algebra(robot, kind, value):
    world = World(WorldConfig(robot=robot), scenario.load("panda-approach" if robot == "panda" else "paper-exp"))
    try:
        good = np.array([0.01, 0.0, 0.02, 0.0, 0.0, 0.01]) if kind == "twist" else np.full(world.model.dof, 0.01)
        (world.command_twist if kind == "twist" else world.command_joint_velocities)(good)
        bad = good.copy()
        bad[1] = value
        q0 = world.robot.q.copy()
        with pytest.raises(ValueError, match="beyond the bound of 1000"):
            (world.command_twist if kind == "twist" else world.command_joint_velocities)(bad)
        world.step_frame()
        assert world.command is None
        np.testing.assert_array_equal(world.robot.q, q0)  # the refused command stopped the robot
    finally:
        world.close()


@pytest.mark.parametrize("robot", ["cartesian6", "panda"])
def test_a_command_at_the_bound_is_executed_within_the_robot_limits(robot):
    world = World(WorldConfig(robot=robot), scenario.load("panda-approach" if robot == "panda" else "paper-exp"))
    try:
        c_T = np.array([1000.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        world.command_twist(c_T)
        q0 = world.robot.q.copy()
        world.step_frame()
        qdot = world.robot.qdot
        assert np.all(np.isfinite(qdot)) and np.all(np.abs(qdot) <= world.model.velocity_limits + 1e-9)
        assert np.any(world.robot.q != q0)
        # the camera moved along +x of its own frame, the commanded direction
        c_t = (se3.inverse(world.model.forward(q0)) @ world.w_M_c())[:3, 3]
        assert c_t[0] > 0.0 and abs(c_t[1]) < 0.1 * c_t[0] and abs(c_t[2]) < 0.1 * c_t[0]
    finally:
        world.close()
