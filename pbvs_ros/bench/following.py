"""`pbvs bench following`: the paper's "following errors", condition by condition, through the graph.

Each condition turns on one of the plant's or the controller's switches (docs/design.md: dynamics,
delay, calibration error, a moving target, clutter, acceleration limits) and runs both laws on the
paper's experiment in lockstep. Every figure is measured on the simulator's ground truth
(`sim/target_pose_true`) against the true goal: iterations to 1 mm / 0.2 deg, the final error,
the peak camera speeds and accelerations between true poses and, for a moving target, the steady
tracking error. The runs and the figures are the ones test/test_following.py checks.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pbvs_ros import graph, names, scenario as scenarios
from pbvs_ros.control import laws, se3
from pbvs_ros.robot.kinematics import RobotModel
from pbvs_ros.run import HOLD_FRAMES

HELP = "the following errors: iterations, final error, peak speed and tracking error per condition and law (ground truth)"
TOLERANCE_M, TOLERANCE_RAD = 1e-3, float(np.deg2rad(0.2))
TARGET_SPEED = 0.05  # [m/s] of the moving-target conditions
CIRCLE_RADIUS = 0.1  # [m]


@dataclass(frozen=True)
class Condition:
    """One column of switches: parameter overrides per node, the output, and how long to run."""

    name: str
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    output: str = "twist"
    frames: int = 300  # the run's length [frames]; a still target's run also ends at convergence
    tracking: bool = False  # a moving target: the figure is the steady tracking error, not convergence
    taught: bool = False  # the goal is taught first (learn_reference at the true goal), then servoed to


# four reflections drifting across the image, LED images jittered by 0.5 px, the pose filter's gate
# on with the measurement noise that jitter gives POSIT between 1.5 and 0.75 m (about 6 mm and
# 8 mrad): the detector keeps every blob (its default 8 largest could drop the small LEDs for
# spots) and the labelling acquires among all eight
CLUTTER = {
    "sim": {"distractors": 4, "distractor_motion": "moving", "distractor_speed": 4.0, "point_noise_px": 0.5, "seed": 7},
    "led_detector": {"max_blobs": 32},
    "pose_estimator": {"labelling.max_acquire_blobs": 8},
    "controller": {"pose_filter": "kalman", "pose_filter.measurement_noise.translation": 0.006,
                   "pose_filter.measurement_noise.rotation": 0.008},
}


def goal_axes(theta_x_deg: float, case: str = "paper-exp", robot: str = "cartesian6") -> tuple[np.ndarray, np.ndarray]:
    """The world directions of the camera's x and z (optical) axes at the goal: (3,), (3,).

    With the target placed from the robot's home (`target.placement: home`), the camera at the
    goal is w_M_o cd_M_o^-1, w_M_o = forward(home) c_M_o(initial): a target moving along the
    goal camera's x crosses the image, one circling about its z stays at the goal's depth.
    """
    case_ = scenarios.load(case).with_theta_x(theta_x_deg)
    model = RobotModel(robot)
    w_M_o = model.forward(model.home) @ case_.c_M_o
    w_R_cd = (w_M_o @ se3.inverse(case_.cd_M_o))[:3, :3]
    return w_R_cd[:, 0].copy(), w_R_cd[:, 2].copy()


def conditions(theta_x_deg: float) -> list[Condition]:
    """The conditions of issue 12's table, at the paper's theta_x."""
    across, optical = goal_axes(theta_x_deg)
    linear = {"target.motion": "linear", "target.speed": TARGET_SPEED, "target.direction": across.tolist()}
    circle = {"target.motion": "circle", "target.speed": TARGET_SPEED, "target.radius": CIRCLE_RADIUS,
              "target.direction": optical.tolist()}
    kalman = {"pose_filter": "kalman", "feedforward": True}
    focal = {"camera_info_error.focal": 0.05}
    hand_eye = {"hand_eye_error.translation": [0.01, -0.01, 0.02], "hand_eye_error.rotation": [0.02, -0.03, 0.01]}
    return [
        Condition("kinematic"),
        Condition("dynamic", {"sim": {"robot_dynamics": "dynamic"}}),
        Condition("delay 1 frame", {"sim": {"command_delay_frames": 1}}),  # the run tells the controller
        Condition("focal +5%", {"sim": focal}, frames=200),
        Condition("focal +5%, taught", {"sim": focal}, frames=200, taught=True),
        Condition("hand-eye error, joint output", {"sim": hand_eye}, output="joint_velocity", frames=200),
        Condition("hand-eye error, joint output, taught", {"sim": hand_eye}, output="joint_velocity", frames=200, taught=True),
        Condition("linear 0.05 m/s", {"sim": linear}, frames=250, tracking=True),
        Condition("linear 0.05 m/s, kalman + feedforward", {"sim": linear, "controller": kalman}, frames=250, tracking=True),
        Condition("circle 0.05 m/s", {"sim": circle}, frames=250, tracking=True),
        Condition("circle 0.05 m/s, kalman + feedforward", {"sim": circle, "controller": kalman}, frames=250, tracking=True),
        Condition("clutter: 4 moving reflections, 0.5 px", CLUTTER),
        Condition("acceleration limits 5 m/s^2, 10 rad/s^2",
                  {"controller": {"max_linear_acceleration": 5.0, "max_angular_acceleration": 10.0}}),
    ]


def camera_twists(history: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """The camera twist between consecutive true poses, c_M_o' = exp(-T dt) c_M_o: (N - 1, 6)."""
    return np.array([-se3.se3_log(b @ se3.inverse(a)) / (tb - ta) for (ta, a), (tb, b) in zip(history, history[1:])]).reshape(-1, 6)


def figures(history: list[tuple[float, np.ndarray]], goal: np.ndarray, tracking: bool = False) -> dict[str, Any]:
    """The run's figures on the ground truth `history` [(stamp, c_M_o)] against the true `goal` (4, 4).

    iterations: the first frame from which every frame to the end of the run is within 1 mm /
    0.2 deg of the goal (None if the last is not: an oscillation that passes the goal has not
    converged); tracking: the
    mean and largest translation error over the last quarter of the run. Accelerations are the
    changes of the camera twist between periods, the first from rest (Ad(exp(T dt)) T = T: a twist
    held over a period is the same twist in the frame it ends in, so consecutive twists compare
    without a change of frame).
    """
    errors = np.array([se3.pose_error(c_M_o, goal) for _, c_M_o in history]).reshape(-1, 2)
    outside = np.flatnonzero((errors[:, 0] > TOLERANCE_M) | (errors[:, 1] > TOLERANCE_RAD))
    iterations = None if len(outside) and outside[-1] == len(errors) - 1 else (int(outside[-1]) + 1 if len(outside) else 0)
    twists = camera_twists(history)
    dt = np.diff([stamp for stamp, _ in history])
    # from rest: the first period's twist is a change from zero too
    accelerations = np.diff(np.vstack([np.zeros(6), twists]), axis=0) / dt[:, None] if len(twists) else np.zeros((1, 6))
    result: dict[str, Any] = {
        "frames": len(history),
        "iterations": iterations,
        "final_translation_error_m": float(errors[-1, 0]),
        "final_rotation_error_rad": float(errors[-1, 1]),
        "max_linear_speed": float(np.linalg.norm(twists[:, :3], axis=1).max(initial=0.0)),
        "max_angular_speed": float(np.linalg.norm(twists[:, 3:], axis=1).max(initial=0.0)),
        "max_linear_acceleration": float(np.linalg.norm(accelerations[:, :3], axis=1).max(initial=0.0)),
        "max_angular_acceleration": float(np.linalg.norm(accelerations[:, 3:], axis=1).max(initial=0.0)),
    }
    if tracking:
        steady = errors[3 * len(errors) // 4:, 0]
        result["tracking_error_mean_m"] = float(steady.mean())
        result["tracking_error_max_m"] = float(steady.max())
    return result


def stamp_ns(seconds: float) -> int:
    """A truth history's stamp [s] as the Observer's key [ns] (stamps are whole nanoseconds)."""
    return round(seconds * 1e9)


class Observer:
    """What the monitor node hears besides the truth: the controller's status and the poses it took,
    keyed by their stamps [ns]."""

    def __init__(self) -> None:
        self.status: dict[int, dict[str, str]] = {}  # stamp [ns] -> /controller/status key/values
        self.poses: dict[int, np.ndarray] = {}  # stamp [ns] -> /target/pose c_M_o

    def subscribe(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from pbvs_ros.msgconv import pose_to_matrix

        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        stamp = lambda header: header.stamp.sec * 1_000_000_000 + header.stamp.nanosec  # noqa: E731

        def on_status(msg: DiagnosticStatus) -> None:
            values = {kv.key: kv.value for kv in msg.values}
            if "stamp" in values:  # "SEC.NANOSEC", nine digits
                sec, _, nanosec = values["stamp"].partition(".")
                self.status[int(sec) * 1_000_000_000 + int(nanosec)] = values

        node.create_subscription(DiagnosticStatus, names.CONTROLLER_STATUS, on_status, qos)
        node.create_subscription(PoseStamped, names.TARGET_POSE, lambda m: self.poses.__setitem__(stamp(m.header), pose_to_matrix(m.pose)), qos)


def spec_of(condition: Condition, law: str, theta_x_deg: float, **changes: Any) -> graph.RunSpec:
    """The run of a condition and law; `changes` update the overrides (node -> {param: value})."""
    overrides = {node: dict(values) for node, values in condition.overrides.items()}
    for node, values in changes.items():
        overrides.setdefault(node, {}).update(values)
    return graph.RunSpec(theta_x_deg=theta_x_deg, law=law, output=condition.output, overrides=overrides)


def run_frames(spec: graph.RunSpec, log_dir: Path, frames: int, goal: np.ndarray | None = None,
               until: Callable[[Any], bool] | None = None, timeout: float = 300.0) -> tuple[list, Observer]:
    """Run `spec` for `frames` frames, or until `until(run)`, or with a `goal` until the last
    HOLD_FRAMES frames were all within 1 mm / 0.2 deg of it; return the truth history and what the
    Observer heard."""
    from pbvs_ros.run import GraphRun

    observer = Observer()
    with GraphRun(spec, log_dir, on_node=observer.subscribe) as run:
        def done() -> bool:
            if run.progress.frames >= frames or (until is not None and until(run)):
                return True
            last = run.progress.history[-HOLD_FRAMES:]
            return goal is not None and len(last) == HOLD_FRAMES and all(
                e <= t for _, c_M_o in last for e, t in zip(se3.pose_error(c_M_o, goal), (TOLERANCE_M, TOLERANCE_RAD)))
        if not run.wait_until(done, timeout=timeout):
            dead = run.processes.dead()
            raise RuntimeError(f"the run stopped after {run.progress.frames} frames"
                               + (f": {', '.join(dead)} died, see {log_dir}" if dead else ""))
        history = list(run.progress.history)
    return history, observer


def teach(spec: graph.RunSpec, log_dir: Path, timeout: float = 60.0) -> dict[str, list[float]]:
    """The goal learned by teaching: the sim starts with the camera at the true goal, the controller
    disabled (`enabled: false`), and learn_reference makes the estimate seen there the goal.

    Returns the controller parameters {desired.translation, desired.rotation} it learned.
    """
    import yaml
    from rcl_interfaces.srv import GetParameters
    from std_srvs.srv import Trigger

    from pbvs_ros.run import GraphRun

    case = scenarios.load(spec.scenario)
    if spec.theta_x_deg is not None:
        case = case.with_theta_x(spec.theta_x_deg)
    at_goal = Path(log_dir) / "at-goal.yaml"
    at_goal.parent.mkdir(parents=True, exist_ok=True)
    signal = [float(v) for v in case.desired_signal]
    at_goal.write_text(yaml.safe_dump({"name": "at-goal", "dt": case.dt,
                                       "initial": {"translation": signal[:3], "rotation": signal[3:]},
                                       "desired": {"translation": signal[:3], "rotation": signal[3:]}}))
    overrides = {node: dict(values) for node, values in spec.overrides.items()}
    overrides.setdefault("controller", {})["enabled"] = False
    teaching = graph.RunSpec(scenario=str(at_goal), law=spec.law, output=spec.output, robot=spec.robot, overrides=overrides)
    with GraphRun(teaching, log_dir) as run:
        if not run.wait_until(lambda: run.progress.frames >= 5, timeout=timeout):
            raise RuntimeError(f"the teaching run did not start, see {log_dir}")
        controller = names.resolve("controller", run.namespace)
        learn = run.node.create_client(Trigger, f"{controller}/learn_reference")
        get = run.node.create_client(GetParameters, f"{controller}/get_parameters")
        answer = call(learn, Trigger.Request(), timeout)
        if not answer.success:
            raise RuntimeError(f"learn_reference refused: {answer.message}")
        values = call(get, GetParameters.Request(names=["desired.translation", "desired.rotation"]), timeout).values
    return {"desired.translation": list(values[0].double_array_value), "desired.rotation": list(values[1].double_array_value)}


def call(client, request, timeout: float):
    """A service's answer (the monitor's executor spins it); RuntimeError if none within `timeout`."""
    if not client.wait_for_service(timeout_sec=timeout):
        raise RuntimeError(f"no service {client.srv_name}")
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    if not future.done():
        raise RuntimeError(f"{client.srv_name} did not answer within {timeout:g} s")
    return future.result()


def run_condition(condition: Condition, law: str, theta_x_deg: float, log_dir: Path) -> dict[str, Any]:
    """One condition and law through the graph: its figures on the ground truth."""
    spec = spec_of(condition, law, theta_x_deg)
    goal = scenarios.load(spec.scenario).with_theta_x(theta_x_deg).cd_M_o
    if condition.taught:
        spec = spec_of(condition, law, theta_x_deg, controller=teach(spec, log_dir / "teach"))
    still = None if condition.tracking else goal
    history, observer = run_frames(spec, log_dir / "servo", condition.frames, goal=still)
    result = figures(history, goal, condition.tracking)
    gated = [stamp for stamp, values in observer.status.items() if values.get("gated") == "true"]
    result["outliers"] = len(gated)
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--theta-x", type=float, default=15.0, help="the paper's desired theta_x [deg]")
    parser.add_argument("--condition", action="append", default=None,
                        help="run only conditions whose name contains this text (repeatable)")
    parser.add_argument("--law", choices=laws.LAWS, action="append", default=None, help="only this law (repeatable)")


def run(args: argparse.Namespace) -> dict:
    import rclpy

    chosen = [c for c in conditions(args.theta_x) if not args.condition or any(text in c.name for text in args.condition)]
    if not chosen:
        raise SystemExit(f"pbvs bench following: no condition matches {args.condition}: "
                         f"choose from {[c.name for c in conditions(args.theta_x)]}")
    root = Path(tempfile.mkdtemp(prefix="pbvs-bench-following-"))
    table: dict[str, Any] = {}
    for i, condition in enumerate(chosen):
        for law in args.law or laws.LAWS:
            result = run_condition(condition, law, args.theta_x, root / f"{i:02d}-{law}")
            for key, value in result.items():
                table[f"{condition.name} | {law} | {key}"] = value
    rclpy.try_shutdown()
    return table
