"""The simulated world: a robot with an end-effector camera, the LED target, and sim time.

Time advances only in `step_frame`: one camera period of `substeps` physics substeps (10 at
25 Hz = 250 Hz). Frame k is exposed at t_k = k / rate_hz; its image and ground truth are those of
the state at t_k. The command in force at each substep is the latest one, unless it is older than
`command_timeout` (sim time), in which case the robot stops.

The plant (issue 12): `robot_dynamics` kinematic (the perfect robot) or dynamic (PyBullet motors,
pbvs_ros.sim.robot), `max_acceleration` per joint, and `command_delay_frames` d, the look-and-move
delay: a command received while frame k is current (the one answering frame k) is queued and
comes into force at the step from t_{k+d} to t_{k+d+1}; until then the previous one holds (none
at first: the robot stands still for the first d frames). Its `command_timeout` counts from when
it comes into force, so a source that has died stops the robot command_timeout + d periods after
its last command. stop() and a refused command stop the robot at once and empty the queue.
The target moves as `target_motion` says (pbvs_ros.sim.target_motion): w_M_o is that of t_k at
frame k, in the render and the ground truth alike. `distractors` and `point_noise_px` clutter the
image (pbvs_ros.sim.render), from generators of their own keyed by `seed` and the frame number.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet

from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.perception.target import TargetModel
from pbvs_ros.robot.kinematics import RobotModel, inverse_kinematics
from pbvs_ros.scenario import Scenario
from pbvs_ros.sim.render import Distractors, LedScene, compose, distractor_centres, expose, expose_windows, led_jitter, spot_windows
from pbvs_ros.sim.robot import DYNAMICS, Command, SimulatedRobot, acceleration_limits
from pbvs_ros.sim.target_motion import TargetMotion, target_pose

# The largest command component the sim takes, in m/s and rad/s: a hundred times any catalogue
# robot's joint limits (at most 2.5), so no real command is refused, while 1e308 is refused before
# the Jacobian's SVD (which does not converge on it) or an overflow can turn it into a wrong motion.
COMMAND_BOUND = 1000.0
# the slowest physics stepping a world takes [Hz] (PyBullet's default time step, 1/240 s)
MIN_PHYSICS_RATE_HZ = 240.0


@dataclass(frozen=True)
class WorldConfig:
    """Everything the world is built from (the sim node's parameters)."""

    robot: str = "cartesian6"
    f_M_c: np.ndarray | None = None  # hand-eye transform; None: the robot's default
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    target: TargetModel = field(default_factory=TargetModel.default)
    w_M_o: np.ndarray | None = None  # target pose in the world; None: seen from the robot's home
    rate_hz: float = 25.0
    substeps: int = 10
    command_timeout: float = 0.2
    noise_stddev: float = 0.0
    seed: int = 0
    supersampling: int = 4
    # the plant (issue 12): kinematic | dynamic, per-joint acceleration limits (empty: none;
    # 0: that joint unlimited) [rad/s^2 or m/s^2], look-and-move delay [frames]
    robot_dynamics: str = "kinematic"
    max_acceleration: tuple[float, ...] = (0.0,)
    command_delay_frames: int = 0
    # what the camera sees beyond the still target (issue 12), all off by default
    target_motion: TargetMotion = field(default_factory=TargetMotion)
    distractors: Distractors = field(default_factory=Distractors)
    point_noise_px: float = 0.0  # LED image jitter [px], standard deviation per coordinate
    published_intrinsics: CameraIntrinsics | None = None  # /camera/camera_info's; None: the true ones


def initial_placement(model: RobotModel, c_M_o: np.ndarray, w_M_o: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(w_M_o, q0): the target pose in the world and joint positions that see it at c_M_o (4, 4).

    With no w_M_o the target is put where the camera at the robot's home sees it at c_M_o;
    otherwise inverse kinematics finds q0 with forward(q0) = w_M_o c_M_o^-1 (it raises ValueError
    unless its residual twist is below 1e-9, so q0 sees the target at c_M_o to ~1e-9 m and rad).
    """
    if w_M_o is None:
        return model.forward(model.home) @ c_M_o, model.home.copy()
    w_M_c = w_M_o @ se3.inverse(c_M_o)
    q0 = inverse_kinematics(model, w_M_c, model.home, tolerance=1e-12)
    return np.array(w_M_o, float), q0


def check_bound(values: np.ndarray, what: str) -> None:
    """ValueError naming the first value beyond COMMAND_BOUND in magnitude (not a physical command)."""
    beyond = np.flatnonzero(np.abs(values) > COMMAND_BOUND)
    if len(beyond):
        raise ValueError(f"{what} {beyond[0]} = {values[beyond[0]]:.6g} is beyond the bound of {COMMAND_BOUND:g} (m/s, rad/s)")


def check_physics_rate(rate_hz: float, substeps: int) -> None:
    """ValueError unless the physics steps at least MIN_PHYSICS_RATE_HZ (PyBullet's default 240 Hz)."""
    if rate_hz * substeps < MIN_PHYSICS_RATE_HZ:
        raise ValueError(f"physics at {rate_hz * substeps:g} Hz: need rate_hz * substeps >= {MIN_PHYSICS_RATE_HZ:g}")


def check_plant(config: WorldConfig, dof: int) -> None:
    """ValueError with the reason unless robot_dynamics, max_acceleration (dof values or none) and
    command_delay_frames make a plant: the node's start and `pbvs launch`'s pre-start check alike."""
    if config.robot_dynamics not in DYNAMICS:
        raise ValueError(f"robot_dynamics must be one of {DYNAMICS}, got {config.robot_dynamics!r}")
    acceleration_limits(config.max_acceleration, dof)
    if config.command_delay_frames < 0:
        raise ValueError(f"command_delay_frames must be >= 0, got {config.command_delay_frames}")


class World:
    """The robot, its camera and the target, advanced frame by frame in sim time."""

    def __init__(self, config: WorldConfig, scenario: Scenario) -> None:
        check_physics_rate(config.rate_hz, config.substeps)
        self.config = config
        self.model = RobotModel(config.robot, config.f_M_c)
        self.w_M_o0, q0 = initial_placement(self.model, scenario.c_M_o, config.w_M_o)
        check_plant(config, self.model.dof)  # before connecting: a refused world leaves no client behind
        self._client = pybullet.connect(pybullet.DIRECT)
        self.robot = SimulatedRobot(self.model, q0, self._client, config.robot_dynamics, config.max_acceleration)
        self.scene = LedScene(config.target, config.intrinsics, config.supersampling)
        self.scene.set_target_pose(self.w_M_o0)
        self.period = 1.0 / config.rate_hz
        self.frame = 0
        self.command: Command | None = None  # the command in force
        self.queued: list[tuple[int, Command]] = []  # (frame from which it is in force, command), oldest first
        self.command_timeout = config.command_timeout  # [s] of sim time; may change at run time
        self._rng = np.random.default_rng(config.seed)

    def close(self) -> None:
        self.scene.close()
        if pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)

    @property
    def time(self) -> float:
        """Sim time [s] of the current frame, t_k = k / rate_hz."""
        return self.frame * self.period

    @property
    def joint_names(self) -> list[str]:
        return self.robot.joint_names

    @property
    def w_M_o(self) -> np.ndarray:
        """The target pose in the world now, w_M_o(t_k) (4, 4): w_M_o0 moved by `target_motion`."""
        return target_pose(self.config.target_motion, self.w_M_o0, self.time)

    def w_M_c(self) -> np.ndarray:
        return self.robot.w_M_c()

    def c_M_o(self) -> np.ndarray:
        """The true target pose in camera_optical_frame now, (4, 4)."""
        return se3.inverse(self.robot.w_M_c()) @ self.w_M_o

    def render(self) -> np.ndarray:
        """The mono8 image (H, W) of the current frame (noise drawn from the seeded generator)."""
        config, K = self.config, self.config.intrinsics
        if config.target_motion.motion != "none":
            self.scene.set_target_pose(self.w_M_o)
        jitter = None
        if config.point_noise_px > 0.0:
            jitter = led_jitter(config.seed, self.frame, len(config.target.points), config.point_noise_px)
        windows = self.scene.windows(self.robot.w_M_c(), jitter)
        if config.distractors.count:
            centres = distractor_centres(config.distractors, config.seed, self.frame, K.width, K.height)
            windows += spot_windows(centres, config.distractors.radius, config.supersampling, K.width, K.height)
        if not config.noise_stddev > 0.0:  # the cost of the windows, not of the image (expose adds no noise)
            return expose_windows(windows, K.height, K.width)
        radiance = np.zeros((K.height, K.width), np.float32)
        compose(radiance, windows)
        return expose(radiance, config.noise_stddev, self._rng)

    def command_joint_velocities(self, qdot: np.ndarray) -> None:
        """Joint velocities (N,) in joint_names order; ValueError (robot stops) if invalid or beyond COMMAND_BOUND.

        In force from the step command_delay_frames from now (at once without delay).
        """
        try:
            values = self.robot.validate_joint_command(qdot)
            check_bound(values, "joint velocity")
        except ValueError:
            self.stop()
            raise
        self._queue("joint", values)

    def command_twist(self, c_T: np.ndarray) -> None:
        """Camera twist (6,) in camera_optical_frame; ValueError (robot stops) if non-finite or beyond COMMAND_BOUND.

        In force from the step command_delay_frames from now (at once without delay).
        """
        c_T = np.asarray(c_T, float).reshape(-1)
        if c_T.shape != (6,) or not np.all(np.isfinite(c_T)):
            self.stop()
            raise ValueError("a camera twist must be 6 finite numbers")
        try:
            check_bound(c_T, "twist component")
        except ValueError:
            self.stop()
            raise
        self._queue("twist", c_T)

    def stop(self) -> None:
        """Stop at once (safety): no command in force, none queued."""
        self.command = None
        self.queued.clear()

    def _queue(self, kind: str, values: np.ndarray) -> None:
        """Queue a command received now for frame + command_delay_frames (with no delay it is in force at once)."""
        delay = self.config.command_delay_frames
        self.queued.append((self.frame + delay, Command(kind, values, self.time, self.time + delay * self.period)))
        self._bring_due_into_force()

    def _bring_due_into_force(self) -> None:
        """The latest queued command due at the current frame or before is the one in force."""
        while self.queued and self.queued[0][0] <= self.frame:
            self.command = self.queued.pop(0)[1]

    def step_frame(self) -> None:
        """Advance sim time by one camera period, executing the command in force at each substep."""
        h = self.period / self.config.substeps
        self._bring_due_into_force()
        command, live = self.command, self._substeps_in_force(h)
        if live < self.config.substeps:
            self.command = None  # timed out within the frame: the rest of it holds still
        if not (live == self.config.substeps and command is not None and command.kind == "twist"
                and self.robot.hold_twist(command.values, live, h)):
            for i in range(self.config.substeps):
                self.robot.step(command if i < live else None, h)
        self.robot.mirror()  # the PyBullet body holds the state of the new frame
        self.frame += 1

    def _substeps_in_force(self, h: float) -> int:
        """How many of this frame's substeps (of h [s]) the command in force executes before its timeout."""
        command = self.command
        if command is None:
            return 0
        for i in range(self.config.substeps):
            if self.time + i * h - command.in_force_from >= self.command_timeout - 1e-12:
                return i
        return self.config.substeps
