"""`controller`: /target/pose -> /cmd_twist or /joint_velocity_controller/commands.

The law (task_function | screw), its gains and the output can be changed at run time with
`ros2 param set /controller ...`; a refused value keeps the old one and says why. Safety: one
source (the first publisher of /target/pose heard; another only once it has sent no pose acted on
for `pose_timeout`, pbvs_ros.control.source_follower); a pose that is not fresh (pbvs_ros.control.freshness), is
non-finite, has a quaternion far from unit norm or is behind the camera -> zero command and a
warning; no pose for `pose_timeout` -> zero command; a /joint_states with too few or non-finite
positions -> zero joint command and a warning; nothing non-finite is ever published. With sim time
the watchdog's timer stops with the clock: `clock_timeout` of wall time without the clock advancing
(a cut link to the sim's host) also commands zero.
Command shaping: acceleration limits ramp the law's twist (pbvs_ros.control.rate_limit), a stop is
not ramped; `enabled: false` answers every pose with zero; `command_delay_frames` gives the bound of
the delayed loop (pbvs_ros.control.delay), warned about and reported in the status.
With `pose_filter: kalman` the law runs on the estimate of pbvs_ros.control.pose_filter (its
prediction for a pose gated as an outlier), and `feedforward` adds the target's estimated motion.
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from pbvs_ros import names
from pbvs_ros.control import gain_schedule, laws, pose_filter, se3
from pbvs_ros.control.delay import stability_bound
from pbvs_ros.control.freshness import Freshness
from pbvs_ros.control.rate_limit import AccelerationLimits, rate_limited
from pbvs_ros.control.source_follower import SourceFollower
from pbvs_ros.robot.kinematics import HARD_STOP_SINGULARITY_THRESHOLD, LOWER_SINGULARITY_THRESHOLD, RobotModel
from pbvs_ros.nodes._first_readers import FirstReaders
from pbvs_ros.nodes._ros import (
    CAMERA_FRAME,
    GuardedNode,
    Param,
    declare,
    hand_eye,
    hand_eye_params,
    main_for,
    transform_param,
)
from pbvs_ros.msgconv import array_to_twist, pose_to_matrix, twist_to_array
from pbvs_ros.nodes._throttle import ThrottledWarnings

OUTPUTS = ("twist", "joint_velocity")
# the acceleration limits a max_*_acceleration takes besides 0 (none) [m/s^2 or rad/s^2]
ACCELERATION_RANGE = (1e-3, 1000.0)
# the camera twists recorded for the filter's prediction, at most (a run of equal ones is one)
COMMAND_HISTORY = 1000
CLOCK_CHECK_PERIOD = 0.01  # [s, wall] of the clock_timeout check
CLOCK_TIMEOUT_RANGE = (0.05, 60.0)  # [s, wall] of clock_timeout, or 0

PARAMS = [
    Param("law", "task_function", "control law: the paper's first (task_function) or second (screw) approach", choices=laws.LAWS, per_run=True),
    Param("task_function.gain", 1.5, "task-function gain lambda [1/s]: e decays as exp(-lambda t)", 1e-6, 100.0),
    Param("task_function.gain_schedule", "constant", "constant: task_function.gain throughout (the paper's); adaptive: "
          "ViSP's adaptive gain lambda(|e|_inf) = a exp(-b |e|_inf) + c from task_function.adaptive.*", choices=gain_schedule.SCHEDULES),
    Param("task_function.adaptive.gain_at_zero", gain_schedule.DEFAULT_GAIN_AT_ZERO, "adaptive: lambda(0), the gain at zero "
          "error [1/s]; at least gain_at_infinity", 1e-6, 100.0),
    Param("task_function.adaptive.gain_at_infinity", gain_schedule.DEFAULT_GAIN_AT_INFINITY, "adaptive: lambda(inf), the "
          "gain's limit for a large error [1/s]; at most gain_at_zero", 1e-6, 100.0),
    Param("task_function.adaptive.slope_at_zero", gain_schedule.DEFAULT_SLOPE_AT_ZERO, "adaptive: -lambda'(0), the gain's "
          "decrease per unit of |e|_inf at zero error [1/s per m or rad] (ViSP's slope_at_zero)", 0.0, 1e4),
    Param("task_function.interaction", "desired", "signal the interaction matrix L is taken at", choices=laws.INTERACTION_AT),
    Param("task_function.interaction_model", "paper", "paper: eq. 12-13 (orientation block -I); exact: with the SO(3) Jacobian", choices=laws.INTERACTION_MODELS),
    # open ends: eq. 24 converges for lambda in ]0, 2[ only (the paper's condition), laws.check_screw_lambda refuses 0 and 2
    Param("screw.lambda", 0.5, "fraction of the screw motion commanded per sample [-] (eq. 24: 0 stands still, 2 oscillates; "
          "]0, 1[ decreases monotonically)", 0.0, 2.0, open_low=True, open_high=True),
    Param("sample_period", 0.04, "sampling period dt [s]: the screw twist is log(C)/dt", 1e-4, 10.0, per_run=True),
    Param("output", "twist", "twist: /cmd_twist; joint_velocity: /joint_velocity_controller/commands", choices=OUTPUTS, per_run=True),
    Param("robot", "cartesian6", "robot kinematic model for the camera Jacobian (joint_velocity output)", per_run=True),
    *hand_eye_params(read_only=False),
    Param("lower_singularity_threshold", LOWER_SINGULARITY_THRESHOLD, "joint_velocity: above this condition number of the camera Jacobian, motion that raises it slows down linearly (MoveIt Servo's parameter) [-]; below hard_stop_singularity_threshold", 1.0, 1e12, open_high=True),
    Param("hard_stop_singularity_threshold", HARD_STOP_SINGULARITY_THRESHOLD, "joint_velocity: at this condition number, motion that raises it stops [-]; above lower_singularity_threshold", 1.0, 1e12, open_low=True),
    Param("desired.translation", [0.0, 0.0, 0.75], "desired target position in the camera frame, c*_t_o [m]", per_run=True),
    Param("desired.rotation", [0.2617993877991494, 0.0, 0.0], "desired target orientation in the camera frame, rotation vector [rad]", per_run=True),
    Param("max_linear_speed", laws.DEFAULT_MAX_LINEAR_SPEED, "camera linear speed limit [m/s]", 1e-6, 100.0),
    Param("max_angular_speed", laws.DEFAULT_MAX_ANGULAR_SPEED, "camera angular speed limit [rad/s] (1.99 = 114 deg/s)", 1e-6, 100.0),
    Param("pose_timeout", 0.2, "no pose for this long [s] -> zero command; the followed pose publisher silent this long -> the next one heard is followed", 1e-3, 60.0),
    Param("clock_timeout", 0.0, "the node clock (sim time) still for this long of wall time [s] while a nonzero command is "
          "in force -> zero commands (within it, at most 20 ms early): the link to the clock's host is down "
          "(`pbvs launch --realtime` sets pose_timeout); "
          "0: off, as lockstep needs (the clock waits for each command there)", *CLOCK_TIMEOUT_RANGE, off=0.0, per_run=True),
    Param("pose_max_age", 0.1, "a pose stamped more than this [s] before or after the node clock (sim time with use_sim_time) is refused: zero command", 1e-6, 3600.0),
    Param("converged.translation", 0.001, "converged when |X - X*| is below this [m]", 0.0, 10.0),
    Param("converged.rotation", 0.0034906585039886592, "converged when the rotation error is below this [rad] (0.2 deg)", 0.0, 3.2),
    Param("watchdog_rate", 25.0, "rate of the pose-timeout check and of the zero commands of both timeouts [Hz]; a change restarts "
          "the check's timer", 0.1, 1000.0),
    # command shaping (docs/design.md, Delay and Command shaping)
    Param("command_delay_frames", 0, "the plant's delay the controller is told of, as the sim's parameter of that name: the "
          "command answering frame k moves the robot from frame k + d [frames]; a lambda (screw.lambda, or "
          "task_function.gain * sample_period) at or beyond 2 sin(pi / (2 (2d + 1))) is taken with a warning", 0, 100),
    Param("max_linear_acceleration", 0.0, "limit of the change of V between commands [m/s^2], along the line to the law's "
          "twist; 0: none", *ACCELERATION_RANGE, off=0.0),
    Param("max_angular_acceleration", 0.0, "limit of the change of Omega between commands [rad/s^2], with the same common "
          "factor as the linear one; 0: none", *ACCELERATION_RANGE, off=0.0),
    Param("enabled", True, "false: zero commands answering every pose while the poses are still checked, the status "
          "published and learn_reference served (the robot taught by other means)"),
    # the pose filter and the feed-forward (pbvs_ros.control.pose_filter, laws.feedforward_twist); off by default
    Param("pose_filter", "none", "filter of the measured pose before the law: none, or kalman (constant-velocity EKF on SE(3) fed "
          "with the commanded twist, with an innovation gate); a change resets the filter", choices=pose_filter.FILTERS),
    Param("pose_filter.process_noise.linear", 0.5, "kalman: white acceleration of the target's twist, linear part [m/s^2] "
          "(it must also cover the camera's error in executing the commanded twist)", 0.0, 100.0),
    Param("pose_filter.process_noise.angular", 1.0, "kalman: white acceleration of the target's twist, angular part [rad/s^2]", 0.0, 100.0),
    Param("pose_filter.measurement_noise.translation", 0.002, "kalman: standard deviation of the measured position [m]", 1e-9, 10.0),
    Param("pose_filter.measurement_noise.rotation", 0.01, "kalman: standard deviation of the measured orientation [rad]", 1e-9, 3.2),
    Param("pose_filter.gate", 5.0, "kalman: a pose farther than this from the prediction [sigmas: Mahalanobis distance of the "
          "6-dof innovation] is an outlier, not fused: the law runs on the prediction", 0.5, 1e6),
    Param("pose_filter.max_rejections", 5, "kalman: after this many consecutive outliers [poses] the next pose beyond the gate "
          "re-initialises the filter, as it does pose_timeout after the last pose fused (a real jump is not refused forever)", 0, 1_000_000),
    Param("feedforward", False, "with pose_filter kalman only: add the twist Ad(c_M_o) xi that follows the target's estimated "
          "motion to the law's, before the speed limits (tracking without the lag v / lambda)"),
]


class Controller(GuardedNode):
    def __init__(self) -> None:
        super().__init__("controller")
        self.values = declare(self, PARAMS)
        self._apply(self._build(self.values))
        self.target_filter = pose_filter.PoseFilter(self._filter_config(self.values))
        self.commanded_twist = np.zeros(6)  # the camera twist last commanded
        # (start [ns], camera twist) of the commands answering poses, in force from the pose's stamp
        # plus command_delay_frames periods: the camera's motion the filter's prediction holds
        self.commands: deque[tuple[int, np.ndarray]] = deque(maxlen=COMMAND_HISTORY)
        self.gated = False  # the last pose acted on was gated by the filter
        self._pending: tuple | None = None  # the set of parameters validated, to apply after the set
        self.q: np.ndarray | None = None
        self.last_pose_time = None
        self.stale = True
        self.iteration = 0
        self.warnings = ThrottledWarnings(self.get_logger())
        self.freshness = Freshness(float(self.values["pose_max_age"]), CAMERA_FRAME)
        self.source = SourceFollower(float(self.values["pose_timeout"]))

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # the first commands wait for their readers (the sim's, a recorder's): frame 0's is not lost
        # (held commands further than pose_max_age from their pose's stamp are dropped, never a stop: see on_commands_dropped)
        self.twist_out = FirstReaders(self, TwistStamped, names.CMD_TWIST, reliable, max_age=lambda: float(self.values["pose_max_age"]),
                                      always=lambda msg: not np.any(twist_to_array(msg.twist)), on_drop=self.on_commands_dropped)
        self.joint_out = FirstReaders(self, Float64MultiArray, names.JOINT_COMMANDS, reliable, max_age=lambda: float(self.values["pose_max_age"]),
                                      always=lambda msg: not any(msg.data), on_drop=self.on_commands_dropped)
        self.status_pub = self.create_publisher(DiagnosticStatus, names.CONTROLLER_STATUS, 10)
        self.error_pub = self.create_publisher(Float64MultiArray, names.TASK_ERROR, 10)
        # best effort accepts both reliable and best-effort pose publishers
        # attributed: on_pose is told each pose's publisher, to follow one source only
        self.pose_sub = self.create_attributed_subscription(
            PoseStamped, names.TARGET_POSE, self.on_pose, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        )
        self.create_subscription(JointState, names.JOINT_STATES, self.on_joint_state, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_service(Trigger, names.LEARN_REFERENCE, self.on_learn_reference)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(self.after_set_parameters)
        self.watchdog = self.create_timer(1.0 / self.values["watchdog_rate"], self.on_watchdog)
        self.clock_seen = (self.get_clock().now().nanoseconds, time.monotonic())  # (clock [ns], when it was last seen to change [s, wall])
        self.clock_stopped = False  # zero is commanded because the clock stands still
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)  # the clock_timeout check's: a timer of sim time stops with it
        self.clock_check = self._clock_check_timer()
        self.last_clock_zero = 0.0  # [s, wall] when the clock check last commanded zero
        self.last_c_M_o: np.ndarray | None = None
        self.last_c_T = np.zeros(6)  # the last camera twist commanded; a stop resets it to zero
        self._delay_warned: tuple | None = None
        self._apply_command_shaping()
        self.get_logger().info(f"law {self.config.law}, output {self.values['output']}")

    # --- parameters ---------------------------------------------------------------------------

    @staticmethod
    def _build(values: dict) -> tuple[laws.LawConfig, np.ndarray, RobotModel | None]:
        """(law config, cd_M_o, robot model) from parameter values; ValueError with the reason.

        Static: `pbvs launch` checks a run's values with it before starting the node."""
        config = laws.LawConfig(
            law=values["law"],
            gain=float(values["task_function.gain"]),
            gain_schedule=values["task_function.gain_schedule"],
            adaptive=gain_schedule.AdaptiveGain(
                float(values["task_function.adaptive.gain_at_zero"]),
                float(values["task_function.adaptive.gain_at_infinity"]),
                float(values["task_function.adaptive.slope_at_zero"]),
            ),
            interaction=values["task_function.interaction"],
            interaction_model=values["task_function.interaction_model"],
            screw_lambda=float(values["screw.lambda"]),
            limits=laws.SpeedLimits(float(values["max_linear_speed"]), float(values["max_angular_speed"])),
        )
        config.validate()
        if values["output"] not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {values['output']!r}")
        cd_M_o = transform_param(values, "desired")
        if cd_M_o[2, 3] <= 0.0:
            raise ValueError("desired.translation must put the target in front of the camera (z > 0)")
        Controller._filter_config(values)  # checked with the rest, applied by after_set_parameters
        if not values["lower_singularity_threshold"] < values["hard_stop_singularity_threshold"]:
            raise ValueError("lower_singularity_threshold must be below hard_stop_singularity_threshold")
        robot = None
        if values["output"] == "joint_velocity":
            robot = RobotModel(values["robot"], hand_eye(values))
        acceleration_limits(values)
        off_or_within(values, "clock_timeout", *CLOCK_TIMEOUT_RANGE, "off")
        return config, cd_M_o, robot

    @staticmethod
    def _filter_config(values: dict) -> pose_filter.FilterConfig:
        """The pose filter's configuration from parameter values; ValueError with the reason."""
        if values["pose_filter"] not in pose_filter.FILTERS:
            raise ValueError(f"pose_filter must be one of {pose_filter.FILTERS}, got {values['pose_filter']!r}")
        if values["feedforward"] and values["pose_filter"] != "kalman":
            raise ValueError("feedforward true needs pose_filter kalman (the target's motion is the filter's estimate): "
                             "set pose_filter to kalman first, and feedforward to false before pose_filter to none")
        config = pose_filter.FilterConfig(
            process_linear=float(values["pose_filter.process_noise.linear"]),
            process_angular=float(values["pose_filter.process_noise.angular"]),
            translation=float(values["pose_filter.measurement_noise.translation"]),
            rotation=float(values["pose_filter.measurement_noise.rotation"]),
            gate=float(values["pose_filter.gate"]),
            max_rejections=int(values["pose_filter.max_rejections"]),
            max_gap=float(values["pose_timeout"]),
        )
        config.validate()
        return config

    def _apply(self, built: tuple[laws.LawConfig, np.ndarray, RobotModel | None]) -> None:
        """Take a _build result, with the goal's signal S* (it changes only with the goal)."""
        self.config, self.cd_M_o, self.robot = built
        self.S_desired = se3.signal_from_pose(self.cd_M_o)

    def on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        candidate.update({p.name: p.value for p in parameters})
        try:
            self._pending = self._build(candidate)
        except (ValueError, KeyError, FileNotFoundError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def after_set_parameters(self, parameters: list[Parameter]) -> None:
        changed = [p.name for p in parameters if self.values.get(p.name) != p.value]
        self.values.update({p.name: p.value for p in parameters})
        previous = self.robot
        self._apply(self._pending)  # built from exactly these values by on_set_parameters
        if self.robot is None or previous is None or self.robot.joint_names != previous.joint_names:
            self.q = None  # another robot's positions, or from before a twist spell: wait for this robot's
        self.freshness.max_age_ns = round(float(self.values["pose_max_age"]) * 1e9)
        self.source.timeout = float(self.values["pose_timeout"])
        self.target_filter.config = self._filter_config(self.values)
        if any(p.name == "pose_filter" for p in parameters):
            self.target_filter.reset()
        if any(p.name == "watchdog_rate" for p in parameters):
            self.destroy_timer(self.watchdog)
            self.watchdog = self.create_timer(1.0 / self.values["watchdog_rate"], self.on_watchdog)
        if any(p.name == "clock_timeout" for p in parameters) and (self.values["clock_timeout"] > 0.0) != (self.clock_check is not None):
            if self.clock_check is not None:  # turned off
                self.destroy_timer(self.clock_check)
            # turned on: the clock was not watched while off, so its stillness counts from now
            self.clock_seen, self.clock_stopped = (self.get_clock().now().nanoseconds, time.monotonic()), False
            self.clock_check = self._clock_check_timer()
        self._apply_command_shaping()
        self.get_logger().info("set " + ", ".join(f"{p.name}={p.value}" for p in parameters))
        if changed:  # held commands were computed with the values before: a stop, stamped as the newest, answers instead
            self.twist_out.replace_held(lambda msg: TwistStamped(header=msg.header), "parameters changed: " + ", ".join(changed))
            self.joint_out.replace_held(lambda msg: Float64MultiArray(data=[0.0] * len(msg.data)), "parameters changed: " + ", ".join(changed))
            if self.twist_out.held or self.joint_out.held:
                self.on_commands_dropped()

    def on_commands_dropped(self) -> None:
        """The first commands, held for their readers, were dropped or replaced by a stop: if no
        command has left yet (by either output), the robot is at rest, which the rate limiter and
        the pose filter's prediction then start from."""
        if not (self.twist_out.sent or self.joint_out.sent):
            self.last_c_T, self.commanded_twist = np.zeros(6), np.zeros(6)
            self.commands.clear()

    def _apply_command_shaping(self) -> None:
        """The acceleration limits, and the delayed loop's bound: a warning when the law's lambda
        reaches it, once per change of the law, its lambda or the delay (the set is taken all the same)."""
        self.acceleration_limits = acceleration_limits(self.values)
        delay = int(self.values["command_delay_frames"])
        self.delay_bound = stability_bound(delay)
        if self.config.law == "screw":
            lam = self.config.screw_lambda
            source = f"screw.lambda = {lam:g}"
        else:
            dt = float(self.values["sample_period"])
            lam = self.config.largest_gain * dt
            gain = "task_function.gain" if self.config.gain_schedule == "constant" else "task_function.adaptive.gain_at_zero"
            source = f"{gain} * sample_period = {self.config.largest_gain:g} * {dt:g} = {lam:g}"
        beyond = lam >= self.delay_bound
        if beyond and self._delay_warned != (self.config.law, lam, delay):
            self.get_logger().warning(
                f"{source} is at or beyond {self.delay_bound:.6g}, the stability bound 2 sin(pi / (2 (2d + 1))) of the "
                f"loop with command_delay_frames = {delay}: it will oscillate without converging"
            )
        self._delay_warned = (self.config.law, lam, delay) if beyond else None

    def on_learn_reference(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """The current pose becomes S* (the paper learns the reference by teaching): the one the
        law runs on, with pose_filter kalman the filter's estimate."""
        if self.last_c_M_o is None or self.stale:
            response.success, response.message = False, "no fresh pose to learn"
            return response
        S = se3.signal_from_pose(self.last_c_M_o)
        result = self.set_parameters(
            [Parameter("desired.translation", value=S[:3].tolist()), Parameter("desired.rotation", value=S[3:].tolist())]
        )[0]
        response.success, response.message = result.successful, result.reason or f"S* = {np.round(S, 6).tolist()}"
        return response

    # --- the loop -----------------------------------------------------------------------------

    def on_joint_state(self, msg: JointState) -> None:
        if self.robot is None:
            return
        missing = [name for name in self.robot.joint_names if name not in msg.name]
        if missing:
            # another publisher's joints (a gripper's, say) may share the topic: keep the last q
            self.warnings.warn("joint_states name", f"{self.topic(names.JOINT_STATES)} ignored (name: no {', '.join(missing)})")
            return
        try:
            self.q = joint_positions(msg, self.robot.joint_names)
        except ValueError as error:
            self.q = None  # no joint command from an unknown configuration
            self.warnings.warn(f"joint_states {error}", f"{self.topic(names.JOINT_STATES)} refused ({error}): joint commands are zero until a good one")

    def on_pose(self, msg: PoseStamped, publisher: bytes, arrival_ns: int) -> None:
        now = self.get_clock().now()
        followed = self.source.followed
        if not self.source.admit(publisher, now.nanoseconds, arrival_ns):
            self.warnings.warn(
                f"ignored {publisher.hex()}",
                lambda: f"{self.topic(names.TARGET_POSE)} from {self.pose_sub.publisher_name(publisher)} ignored: following "
                f"{self.pose_sub.publisher_name(followed)} (one source, heard within pose_timeout)",
            )
            return
        if publisher != followed:
            # throttled per publisher: publishers none of whose poses are acted on take turns, message by message
            self.warnings.info(f"following {publisher.hex()}", lambda: f"{self.topic(names.TARGET_POSE)}: following {self.pose_sub.publisher_name(publisher)}")
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        refusal = self.freshness.refusal(stamp_ns, msg.header.frame_id, now.nanoseconds)
        if refusal is None:
            try:
                c_M_o = pose_to_matrix(msg.pose)
            except ValueError as error:
                refusal = str(error)
            else:
                if not np.all(np.isfinite(c_M_o)):
                    refusal = "non-finite: a position or orientation value is not finite"
                elif c_M_o[2, 3] <= 0.0:
                    refusal = f"behind the camera: z = {c_M_o[2, 3]:.3f} m"
        if refusal is not None:
            rule = refusal.split(":")[0]  # every refusal reads "RULE: details"
            self.warnings.warn(rule, f"{self.topic(names.TARGET_POSE)} refused, {refusal}: commanding zero")
            self.publish_command(np.zeros(6), msg.header.stamp, stop=True)
            if self.freshness.refusal(stamp_ns, CAMERA_FRAME, now.nanoseconds) is None:
                self.record_command(stamp_ns)  # a frame's stamp: that zero answers the frame
            return
        # only poses acted on keep the source followed: not stale ones, nor fresh-stamped garbage
        self.source.hear(now.nanoseconds, arrival_ns)
        self.freshness.acted_on(stamp_ns)
        self.last_pose_time = now
        self.stale = False
        self.iteration += 1
        law_M, c_T_ff = self.filtered(c_M_o, stamp_ns)
        self.last_c_M_o = law_M  # what learn_reference teaches: the pose the law servos to S*, not a gated outlier
        c_T = laws.camera_twist(law_M, self.cd_M_o, self.config, float(self.values["sample_period"]), self.S_desired, c_T_ff)
        self.publish_command(c_T, msg.header.stamp)
        self.record_command(stamp_ns)
        while len(self.commands) > 1 and self.commands[1][0] <= stamp_ns:
            self.commands.popleft()  # ended before this pose: no prediction from it will need it
        self.publish_status(law_M, msg.header.stamp)

    def record_command(self, stamp_ns: int) -> None:
        """Record the twist just commanded answering the pose stamped stamp_ns: in force from
        command_delay_frames periods later (the plant's delay), superseding any recorded to start after it."""
        start = stamp_ns + round(int(self.values["command_delay_frames"]) * float(self.values["sample_period"]) * 1e9)
        while self.commands and self.commands[-1][0] > start:
            self.commands.pop()  # a later-stamped refused pose's, or from before the clock went back
        if not (self.commands and np.array_equal(self.commands[-1][1], self.commanded_twist)):
            self.commands.append((start, self.commanded_twist.copy()))

    def filtered(self, c_M_o: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(the pose the law runs on, the feed-forward twist or None) for a measured pose acted on:
        the pose itself without the filter; with it, the filter's estimate (its prediction when gated)."""
        self.gated = False
        if self.values["pose_filter"] == "none":
            return c_M_o, None
        target = self.target_filter
        if target.time_ns is not None and stamp_ns < target.time_ns:
            target.reset()  # admitted by freshness, so the clock went back: a new run
        try:
            c_T = np.zeros(6) if target.time_ns is None else pose_filter.held_twist(list(self.commands), target.time_ns, stamp_ns)
            estimate = target.step(c_M_o, stamp_ns, c_T)
            if not (np.all(np.isfinite(estimate.c_M_o)) and np.all(np.isfinite(estimate.o_xi))):
                raise ValueError("non-finite estimate")
        except (ValueError, np.linalg.LinAlgError) as error:
            target.reset()
            self.warnings.warn("pose_filter", f"pose_filter failed ({error}): reset, the law runs on the measured pose")
            return c_M_o, None
        self.gated = estimate.gated
        if estimate.gated:
            self.warnings.warn("gated", f"{self.topic(names.TARGET_POSE)} gated as an outlier, {estimate.distance:.1f} sigmas from "
                               f"the prediction (pose_filter.gate {target.config.gate:g}): the law runs on the prediction "
                               f"({target.outliers} outliers since start)")
        elif estimate.event is not None and estimate.distance is not None:
            self.get_logger().warn(f"pose_filter {estimate.event}")
        elif estimate.event not in (None, "initialised"):
            self.get_logger().info(f"pose_filter {estimate.event}")
        c_T_ff = laws.feedforward_twist(estimate.c_M_o, estimate.o_xi) if self.values["feedforward"] else None
        return estimate.c_M_o, c_T_ff

    def on_watchdog(self) -> None:
        if self.last_pose_time is None:
            return
        age = (self.get_clock().now() - self.last_pose_time).nanoseconds * 1e-9
        # a negative age: the clock went back (a restarted sim): the last pose is of another run
        if age > self.values["pose_timeout"] or age < 0.0:
            if not self.stale:
                why = f"no pose for {age:.2f} s" if age >= 0.0 else f"the clock went back {-age:.2f} s before the last pose"
                self.get_logger().warn(f"{why}: commanding zero")
            self.stale = True
            self.publish_command(np.zeros(6), self.get_clock().now().to_msg(), stop=True)
            self.commands.clear()  # the camera was told to stop: no command is in force any more

    def _clock_check_timer(self):
        """The clock_timeout check's timer on wall time, or None while it is off (lockstep: no wake-ups at 100 Hz)."""
        if self.values["clock_timeout"] <= 0.0:
            return None
        return self.create_timer(CLOCK_CHECK_PERIOD, self.on_clock_check, clock=self.steady)

    def on_clock_check(self) -> None:
        """The node clock stood still for `clock_timeout` of wall time with a command in force: zero,
        then zero again at `watchdog_rate` while it stands still, as the pose watchdog does while no
        pose comes. Seen every CLOCK_CHECK_PERIOD, a change is known late by at most one period,
        and the zero comes at a check: so the zero is due two periods early, within clock_timeout
        of the clock's last change and never more than two periods before."""
        now, steady = self.get_clock().now().nanoseconds, time.monotonic()
        if now != self.clock_seen[0]:
            if self.clock_stopped:
                self.get_logger().info("the clock moves again: commanding from the next fresh pose")
            self.clock_seen, self.clock_stopped = (now, steady), False
            return
        timeout, still = self.values["clock_timeout"], steady - self.clock_seen[1]
        if still < timeout - 2 * CLOCK_CHECK_PERIOD:  # the check runs only while clock_timeout > 0
            return
        if self.clock_stopped:
            if steady - self.last_clock_zero < 1.0 / self.values["watchdog_rate"]:
                return
        elif not np.any(self.last_c_T):
            return  # the robot was told to stop already
        else:
            self.get_logger().warn(f"the clock has not advanced for {still:.2f} s of wall time (no sim time from the sim's "
                                   "host: a link down?): commanding zero")
        self.clock_stopped = self.stale = True
        self.last_clock_zero = steady
        self.publish_command(np.zeros(6), self.get_clock().now().to_msg(), stop=True)
        self.commands.clear()

    def publish_command(self, c_T: np.ndarray, stamp, stop: bool = False) -> None:
        """Publish the law's twist c_T, rate limited from the last command; `stop`: zero at once.

        A stop (a refused pose, the watchdog) and a disabled controller command zero without a
        ramp and reset the last command to zero, from which the limiter ramps up again. With joint
        output the last command is the camera twist of the joint speeds sent, J(q) qdot."""
        if not np.all(np.isfinite(c_T)):
            self.get_logger().error("law produced a non-finite twist: commanding zero")
            stop = True
        if stop or not self.values["enabled"]:
            c_T = np.zeros(6)
        elif not self.acceleration_limits.off:
            c_T = rate_limited(c_T, self.last_c_T, self.acceleration_limits, float(self.values["sample_period"]))
        self.last_c_T = c_T
        stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec  # the pose's: a held command's age counts from it
        if self.values["output"] == "twist":
            msg = TwistStamped()
            msg.header.stamp, msg.header.frame_id = stamp, CAMERA_FRAME
            msg.twist = array_to_twist(c_T)
            self.twist_out.publish(msg, stamp_ns)
            self.commanded_twist = twist_to_array(msg.twist)
            return
        if self.q is None:
            self.warnings.warn("no joint_states", f"no good {self.topic(names.JOINT_STATES)} yet: cannot resolve joint velocities, commanding zero")
            qdot = np.zeros(self.robot.dof)
        else:
            try:
                qdot, singularity, limits = self.robot.servo_joint_velocities(
                    self.q, c_T, float(self.values["sample_period"]),
                    float(self.values["lower_singularity_threshold"]), float(self.values["hard_stop_singularity_threshold"]),
                )
                if singularity < 1.0:
                    self.warnings.warn("singularity", f"near a singularity: joint speed scaled by {singularity:.3f}")
                if limits < 1.0:
                    self.warnings.warn("position limit", f"a joint would cross its position limit within sample_period: joint speed scaled by {limits:.3f}")
            except np.linalg.LinAlgError as error:
                self.warnings.warn("linalg", f"joint velocities not resolved ({error}): commanding zero")
                qdot = np.zeros(self.robot.dof)
        if not np.all(np.isfinite(qdot)):
            qdot = np.zeros(self.robot.dof)
        self.joint_out.publish(Float64MultiArray(data=[float(v) for v in qdot]), stamp_ns)
        self.commanded_twist = self.robot.jacobian(self.q) @ qdot if self.q is not None and np.any(qdot) else np.zeros(6)
        # the camera twist the joints were given (scaled near a singularity or a position limit,
        # zero without a joint state): the next ramp goes on from it, not from the law's twist
        self.last_c_T = self.commanded_twist

    def destroy_node(self) -> None:
        self.pose_sub.destroy()
        super().destroy_node()

    def publish_status(self, c_M_o: np.ndarray, stamp) -> None:
        """The task error and the status of a pose acted on, each built only when a reader is matched:
        their messages cost more than the law (about half of a pose's callback), and an unmatched
        reader would not get them anyway (volatile)."""
        status_read, error_read = self.status_pub.get_subscription_count() > 0, self.error_pub.get_subscription_count() > 0
        if not (status_read or error_read):
            return
        e = laws.task_error(se3.signal_from_pose(c_M_o), self.S_desired)
        if error_read:
            self.error_pub.publish(Float64MultiArray(data=[float(v) for v in e]))
        if not status_read:
            return
        translation, rotation = se3.pose_error(c_M_o, self.cd_M_o)
        converged = translation <= self.values["converged.translation"] and rotation <= self.values["converged.rotation"]
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name="pbvs controller",
            message=f"{self.config.law}: {'converged' if converged else 'servoing'}",
            hardware_id=self.get_fully_qualified_name(),
        )
        fields = {
            "law": self.config.law,
            "output": self.values["output"],
            "converged": str(converged).lower(),
            "iteration": str(self.iteration),
            "stamp": f"{stamp.sec}.{stamp.nanosec:09d}",
            "translation_error_m": repr(translation),
            "rotation_error_rad": repr(rotation),
            "enabled": str(bool(self.values["enabled"])).lower(),
            "delay_bound": repr(self.delay_bound),
            # what a report needs to draw the law's theory and limits from a bag alone
            # the gain this iteration used: with gain_schedule adaptive, lambda(|e|_inf) of this e
            "gain": repr(self.gain_used(e)),
            "gain_schedule": self.config.gain_schedule,
            "sample_period": repr(float(self.values["sample_period"])),
            "max_linear_speed": repr(float(self.config.limits.linear)),
            "max_angular_speed": repr(float(self.config.limits.angular)),
            "desired_signal": " ".join(repr(float(v)) for v in self.S_desired),
        }
        fields.update({f"e{i}": repr(float(v)) for i, v in enumerate(e)})
        fields.update(self.filter_status())
        status.values = [KeyValue(key=k, value=v) for k, v in fields.items()]
        self.status_pub.publish(status)

    def gain_used(self, e: np.ndarray) -> float:
        """The law's gain for the task error e (6,): screw.lambda, or the task function's scheduled gain [1/s]."""
        if self.config.law == "screw":
            return float(self.config.screw_lambda)
        return float(gain_schedule.scheduled_gain(self.config.gain_schedule, self.config.gain, self.config.adaptive, e))

    def filter_status(self) -> dict[str, str]:
        """The status fields of the pose filter: target_velocity is c_R_o v [m/s], empty without the filter."""
        kalman = self.values["pose_filter"] == "kalman"
        velocity = self.target_filter.target_velocity()
        return {
            "pose_filter": self.values["pose_filter"],
            "feedforward": str(bool(self.values["feedforward"])).lower(),
            "outliers": str(self.target_filter.outliers),
            "gated": str(self.gated).lower(),
            "target_velocity": " ".join(repr(float(v)) for v in velocity) if kalman else "",
        }


def joint_positions(msg: JointState, joint_names: list[str]) -> np.ndarray:
    """The positions (N,) of `joint_names`, all in `msg.name`; ValueError naming the field if a position is missing or not finite."""
    order = {name: i for i, name in enumerate(msg.name)}
    if len(msg.position) < len(msg.name):
        raise ValueError(f"position: {len(msg.position)} values for {len(msg.name)} names")
    q = np.array([msg.position[order[name]] for name in joint_names], float)
    bad = [name for name, value in zip(joint_names, q) if not np.isfinite(value)]
    if bad:
        raise ValueError(f"position: non-finite value of {', '.join(bad)}")
    return q


def off_or_within(values: dict, name: str, low: float, high: float, off: str) -> float:
    """values[name], which is 0 (`off` says what that means) or within [low, high]; ValueError otherwise."""
    value = float(values[name])
    if value != 0.0 and not low <= value <= high:
        raise ValueError(f"{name} must be 0 ({off}) or within [{low:g}, {high:g}], got {value}")
    return value


def acceleration_limits(values: dict) -> AccelerationLimits:
    """The max_*_acceleration parameters (0: none); ValueError unless each is 0 or within ACCELERATION_RANGE."""
    limits = [off_or_within(values, name, *ACCELERATION_RANGE, "no limit")
              for name in ("max_linear_acceleration", "max_angular_acceleration")]
    return AccelerationLimits(*(value if value else math.inf for value in limits))


main = main_for(Controller)

if __name__ == "__main__":
    sys.exit(main())
