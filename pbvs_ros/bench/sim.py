"""`pbvs bench sim`: render time per frame, physics step time, images per second of the free-running node.

Render figures: the paper's scene from its start, noise-free unless named, at 640x480 (the default
camera) and, with the same field of view (fx = fy = 800 width / 640, principal point at the
centre), at 1280x960 and 1920x1080: the LEDs' images, and so their windows, grow with the focal
length. Frame-step figures: World.step_frame under a twist held over the frame, in closed form
(cartesian6; the panda has none) and, for comparison in the same run, with the closed form
disabled (the 10 RK4 substeps it replaces), timed alternately on two worlds. `--clock cpu` times
every figure but the free run's with this thread's CPU time instead of wall time, for figures
that other processes' load does not inflate.

Supersampling (`camera.supersampling`, 4 by default) against what it buys: for each level of
SUPERSAMPLING_LEVELS, the noise-free render of the LED windows at 640x480
(`render_ms_median_supersampling_N`) and the distance from each LED's detected barycenter
(leds.detect) to the pinhole projection of its sphere's centre, the truth
(`barycenter_error_px_p95_supersampling_N`, `barycenter_error_px_max_supersampling_N`), over
`--frames` views: half about the paper's initial pose, half about its goal (1.5 and 0.75 m), each
moved by a few millimetres and degrees, rendered at every level in turn. At the goal views, where
the convergence criterion (1 mm, 0.1 deg on the truth) applies, POSIT's pose from those
barycenters against the true pose: `goal_pose_error_mm_max_supersampling_N`,
`goal_pose_error_deg_max_supersampling_N`.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from pbvs_ros import names
from pbvs_ros.commands._arguments import positive_float, positive_int
from pbvs_ros.robot.urdf import ROBOTS
from pbvs_ros.stopping import child_environment

CLOCKS = {"wall": time.perf_counter, "cpu": time.thread_time}
# the extra render sizes (width, height) of the scaling figures
RENDER_SIZES = ((1280, 960), (1920, 1080))
SUPERSAMPLING_LEVELS = (1, 2, 3, 4, 6)

HELP = "simulator speed: render time per frame at 640x480 to 1920x1080, physics and frame step times, free-run images/s"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=positive_int, default=100, help="frames rendered for the render figures")
    parser.add_argument("--robot", choices=sorted(ROBOTS), default="cartesian6", help="robot model (cartesian6, panda)")
    parser.add_argument("--seconds", type=positive_float, default=3.0, help="free-run measurement time per rate [s]")
    parser.add_argument("--no-node", action="store_true", help="skip the free-run node measurement")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="time the render and step figures in wall time (default) or this thread's CPU time")


def _median_ms(times: list[float]) -> float:
    return float(np.median(times) * 1e3)


def _intrinsics(width: int, height: int):
    """The default camera's field of view at width x height."""
    from pbvs_ros.perception.camera import CameraIntrinsics

    focal = 800.0 * width / 640.0
    return CameraIntrinsics(fx=focal, fy=focal, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)


def _render_ms_median(robot: str, width: int, height: int, frames: int, clock) -> float:
    from pbvs_ros import scenario
    from pbvs_ros.sim.world import World, WorldConfig

    world = World(WorldConfig(robot=robot, intrinsics=_intrinsics(width, height)), scenario.load("paper-exp"))
    try:
        world.render()
        times = []
        for _ in range(frames):
            start = clock()
            world.render()
            times.append(clock() - start)
        return _median_ms(times)
    finally:
        world.close()


def _frame_step_figures(robot: str, frames: int, clock) -> dict:
    """step_frame under a held twist, closed form and substeps alternately, on two worlds of the same start."""
    from pbvs_ros import scenario
    from pbvs_ros.sim.world import World, WorldConfig

    worlds = [World(WorldConfig(robot=robot), scenario.load("paper-exp")) for _ in range(2)]
    worlds[1].robot.closed_form = False
    twist = np.array([0.02, -0.01, 0.05, 0.01, 0.02, -0.01])
    times: list[list[float]] = [[], []]
    try:
        for _ in range(frames):
            for world, samples in zip(worlds, times):
                world.command_twist(twist)
                start = clock()
                world.step_frame()
                samples.append(clock() - start)
        closed, substeps = _median_ms(times[0]), _median_ms(times[1])
        return {
            "step_frame_twist_ms_median": closed,
            "step_frame_twist_substeps_ms_median": substeps,
            "step_frame_twist_speedup": substeps / closed,
        }
    finally:
        for world in worlds:
            world.close()


def _supersampling_figures(frames: int, clock) -> dict:
    """Render time and barycenter error against the truth at each supersampling (module docstring)."""
    from pbvs_ros import scenario
    from pbvs_ros.control import se3
    from pbvs_ros.perception.camera import CameraIntrinsics, project
    from pbvs_ros.perception.leds import detect
    from pbvs_ros.perception.posit import Posit
    from pbvs_ros.perception.target import TargetModel
    from pbvs_ros.sim.render import LedScene, expose_windows

    camera, model, paper = CameraIntrinsics(), TargetModel.default(), scenario.load("paper-exp")
    rng = np.random.default_rng(0)
    views = []
    for k in range(frames):
        moved = rng.normal(0.0, [0.005, 0.005, 0.01, 0.02, 0.02, 0.02])
        views.append((paper.c_M_o if k % 2 else paper.cd_M_o) @ se3.transform(se3.so3_exp(moved[3:]), moved[:3]))
    scenes = {level: LedScene(model, camera, level) for level in SUPERSAMPLING_LEVELS}
    posit = Posit(model.points)
    times: dict[int, list[float]] = {level: [] for level in SUPERSAMPLING_LEVELS}
    errors: dict[int, list[float]] = {level: [] for level in SUPERSAMPLING_LEVELS}
    pose_errors: dict[int, list[tuple[float, float]]] = {level: [] for level in SUPERSAMPLING_LEVELS}
    try:
        for k, c_M_o in enumerate(views):
            truth = project(camera, model.points @ c_M_o[:3, :3].T + c_M_o[:3, 3])
            w_M_c = se3.inverse(c_M_o)  # the target frame is the world's
            for level, scene in scenes.items():
                start = clock()
                image = expose_windows(scene.windows(w_M_c), camera.height, camera.width)
                times[level].append(clock() - start)
                found = np.array([[blob.u, blob.v] for blob in detect(image)]).reshape(-1, 2)
                nearest = [np.linalg.norm(found - p, axis=1) for p in truth]
                errors[level] += [float(d.min(initial=np.inf)) for d in nearest]
                if k % 2 == 0 and all(len(d) for d in nearest):  # at the goal: POSIT on the LEDs' blobs
                    estimate = posit.estimate(found[[int(d.argmin()) for d in nearest]], camera)
                    pose_errors[level].append(se3.pose_error(c_M_o, estimate.c_M_o))
    finally:
        for scene in scenes.values():
            scene.close()
    figures = {}
    for level in SUPERSAMPLING_LEVELS:
        translation, rotation = np.array(pose_errors[level] or [(np.nan, np.nan)]).T
        figures[f"render_ms_median_supersampling_{level}"] = _median_ms(times[level])
        figures[f"barycenter_error_px_p95_supersampling_{level}"] = float(np.percentile(errors[level], 95))
        figures[f"barycenter_error_px_max_supersampling_{level}"] = float(np.max(errors[level]))
        figures[f"goal_pose_error_mm_max_supersampling_{level}"] = 1e3 * float(translation.max())
        figures[f"goal_pose_error_deg_max_supersampling_{level}"] = float(np.degrees(rotation.max()))
    return figures


def _world_figures(args: argparse.Namespace) -> dict:
    from pbvs_ros import scenario
    from pbvs_ros.sim.world import World, WorldConfig

    clock = CLOCKS[args.clock]
    world = World(WorldConfig(robot=args.robot), scenario.load("paper-exp"))
    noisy = World(WorldConfig(robot=args.robot, noise_stddev=2.0), scenario.load("paper-exp"))
    try:
        world.render()  # first render builds the sphere meshes
        render, noisy_render, full, step_twist, step_joint = [], [], [], [], []
        h = world.period / world.config.substeps
        twist = np.array([0.02, -0.01, 0.05, 0.01, 0.02, -0.01])
        for _ in range(args.frames):  # alone: a full-frame render in between would cost the next window render its buffers
            start = clock()
            world.render()
            render.append(clock() - start)
        for _ in range(args.frames):
            start = clock()
            noisy.render()
            noisy_render.append(clock() - start)
            start = clock()
            world.scene.render_full(world.w_M_c())
            full.append(clock() - start)
            world.command_twist(twist)
            start = clock()
            world.robot.step(world.command, h)
            step_twist.append(clock() - start)
            world.command_joint_velocities(np.zeros(world.model.dof))
            start = clock()
            world.robot.step(world.command, h)
            step_joint.append(clock() - start)
        width, height = world.config.intrinsics.width, world.config.intrinsics.height
        figures = {
            "render_ms_median": _median_ms(render),
            f"render_ms_median_{width}x{height}": _median_ms(render),
            "render_ms_p95": float(np.percentile(render, 95) * 1e3),
            "render_with_noise_ms_median": _median_ms(noisy_render),
            "render_full_frame_point_sampled_ms_median": _median_ms(full),
            "physics_step_twist_ms_median": _median_ms(step_twist),
            "physics_step_joint_ms_median": _median_ms(step_joint),
            "physics_rate_hz": world.config.rate_hz * world.config.substeps,
            "image_size": f"{width}x{height}",
            "clock": args.clock,
        }
    finally:
        world.close()
        noisy.close()
    for size in RENDER_SIZES:
        figures[f"render_ms_median_{size[0]}x{size[1]}"] = _render_ms_median(args.robot, *size, args.frames, clock)
    figures.update(_frame_step_figures(args.robot, args.frames, clock))
    figures.update(_supersampling_figures(args.frames, clock))
    return figures


def _free_run_images_per_s(rate_hz: float, seconds: float, robot: str) -> float:
    """Images/s received from a free-running sim node (own process) over `seconds` of wall time."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    received: list[float] = []
    node = Node(f"bench_sim_{int(rate_hz)}")
    node.create_subscription(Image, names.IMAGE, lambda _: received.append(time.monotonic()),
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    argv = [sys.executable, "-m", "pbvs_ros.nodes.sim", "--ros-args", "-p", f"rate_hz:={rate_hz}",
            "-p", f"robot:={robot}", "-p", "lockstep:=false"]
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_environment())
    try:
        deadline = time.monotonic() + 30.0
        while len(received) < 5 and time.monotonic() < deadline and process.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.05)
        start, count = time.monotonic(), len(received)
        while time.monotonic() < start + seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
        return (len(received) - count) / (time.monotonic() - start)
    finally:
        process.terminate()
        process.wait(10.0)
        node.destroy_node()


def run(args: argparse.Namespace) -> dict:
    figures = _world_figures(args)
    if not args.no_node:
        # a DDS domain of its own, on this host, so no other graph is counted
        os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        import rclpy

        rclpy.init()
        try:
            figures["free_run_images_per_s_at_25hz"] = _free_run_images_per_s(25.0, args.seconds, args.robot)
            figures["free_run_images_per_s_max"] = _free_run_images_per_s(1000.0, args.seconds, args.robot)
        finally:
            rclpy.try_shutdown()
    return figures
