"""`pbvs bench sim`: render time per frame, physics step time, images per second of the free-running node."""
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

HELP = "simulator speed: render time per 640x480 frame, physics step time, free-run images/s"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=positive_int, default=100, help="frames rendered for the render figures")
    parser.add_argument("--robot", choices=sorted(ROBOTS), default="cartesian6", help="robot model (cartesian6, panda)")
    parser.add_argument("--seconds", type=positive_float, default=3.0, help="free-run measurement time per rate [s]")
    parser.add_argument("--no-node", action="store_true", help="skip the free-run node measurement")


def _median_ms(times: list[float]) -> float:
    return float(np.median(times) * 1e3)


def _world_figures(args: argparse.Namespace) -> dict:
    from pbvs_ros import scenario
    from pbvs_ros.sim.world import World, WorldConfig

    world = World(WorldConfig(robot=args.robot), scenario.load("paper-exp"))
    noisy = World(WorldConfig(robot=args.robot, noise_stddev=2.0), scenario.load("paper-exp"))
    try:
        world.render()  # first render builds the sphere meshes
        render, noisy_render, full, step_twist, step_joint = [], [], [], [], []
        h = world.period / world.config.substeps
        twist = np.array([0.02, -0.01, 0.05, 0.01, 0.02, -0.01])
        for _ in range(args.frames):
            start = time.perf_counter()
            world.render()
            render.append(time.perf_counter() - start)
            start = time.perf_counter()
            noisy.render()
            noisy_render.append(time.perf_counter() - start)
            start = time.perf_counter()
            world.scene.render_full(world.w_M_c())
            full.append(time.perf_counter() - start)
            world.command_twist(twist)
            start = time.perf_counter()
            world.robot.step(world.command, h)
            step_twist.append(time.perf_counter() - start)
            world.command_joint_velocities(np.zeros(world.model.dof))
            start = time.perf_counter()
            world.robot.step(world.command, h)
            step_joint.append(time.perf_counter() - start)
        return {
            "render_ms_median": _median_ms(render),
            "render_ms_p95": float(np.percentile(render, 95) * 1e3),
            "render_with_noise_ms_median": _median_ms(noisy_render),
            "render_full_frame_point_sampled_ms_median": _median_ms(full),
            "physics_step_twist_ms_median": _median_ms(step_twist),
            "physics_step_joint_ms_median": _median_ms(step_joint),
            "physics_rate_hz": world.config.rate_hz * world.config.substeps,
            "image_size": f"{world.config.intrinsics.width}x{world.config.intrinsics.height}",
        }
    finally:
        world.close()
        noisy.close()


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
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
