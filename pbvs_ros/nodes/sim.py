"""`sim`: the PyBullet robot + camera simulator on DDS (topics of docs/design.md), owning sim time.

Publishes, per frame k (stamp t_k = k / rate_hz of sim time, starting at 0), in this order:
/clock, /joint_states, /camera/camera_info, /sim/target_pose_true (the true c_M_o,
camera_optical_frame), then the rendered /camera/image_raw (mono8, camera_optical_frame) last:
the other topics' readers are done with them, during the render, by the time the pipeline works on
the image. All publishers are RELIABLE and VOLATILE, so best-effort subscribers (sensor-data QoS)
still match; the image KEEP_LAST 10, the other topics KEEP_LAST 100 (SMALL_TOPIC_DEPTH): a reliable
writer drops its oldest sample once that many newer ones are out, so a recorder that falls behind
in lockstep loses nothing until it is 10 frames behind on images, 100 on the rest (the truth a
report is drawn from). The command subscriptions are RELIABLE, depth 10: publish commands
with the default (reliable) QoS.

Calibration errors (docs/design.md, "What the simulated camera sees"): /camera/camera_info
publishes the intrinsics off by `camera_info_error.*` while the image is rendered with the true
`camera.*`; with `hand_eye_error.*` the camera is truly mounted at hand_eye @ pose(error), and the
images, the truth and /cmd_twist's camera_optical_frame are those of that true camera.

Executes /cmd_twist (camera twist in camera_optical_frame) and /joint_velocity_controller/commands
(joint velocities in /joint_states order); a bad command (a wrong length or frame, a non-finite
value, or one beyond sim.world.COMMAND_BOUND) is refused with a warning and the robot holds still;
no command for `command_timeout` of sim time stops the robot. The plant (`robot_dynamics`,
`max_acceleration`, `command_delay_frames`) is pbvs_ros.sim.world's. One source per command topic
(pbvs_ros.control.source_follower): the first publisher heard is followed, and commands from any other are
ignored (with a warning naming it) until the followed one has been silent for `command_timeout`
of sim time and of arrival time; in lockstep a twist that answers no frame is not heard.

`lockstep: true`: after publishing frame k, wait (wall time, at most `lockstep_timeout`; frame 0,
with a command publisher matched, max(lockstep_timeout, startup_timeout)) for its answer - a
/cmd_twist whose header stamp equals t_k, or any joint command received after frame k was
published - then execute the command for one period and render frame k + 1. Twists stamped
otherwise do not answer and are ignored in lockstep (so runs are reproducible). `lockstep: false`:
frames at `rate_hz` of wall time, every command applied as it arrives. Before frame 0, both wait
(at most `startup_timeout`) for an image subscriber - in lockstep also a command publisher - and
`startup_readers`, then for discovery to settle, so that no reader misses frame 0. The rules are
pbvs_ros.sim.schedule's; this node only wires them to DDS.
"""
from __future__ import annotations

import array
import sys
import time
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import Executor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray

from pbvs_ros import names, scenario as scenarios
from pbvs_ros.control import se3
from pbvs_ros.perception.camera import CameraIntrinsics
from pbvs_ros.robot.kinematics import RobotModel
from pbvs_ros.robot.urdf import ROBOTS
from pbvs_ros.nodes._ros import (
    CAMERA_FRAME,
    GuardedNode,
    Param,
    declare,
    finite_vector,
    hand_eye,
    hand_eye_params,
    main_for,
    make_executor,
    running,
)
from pbvs_ros.control.source_follower import SourceFollower
from pbvs_ros.msgconv import matrix_to_pose, twist_to_array
from pbvs_ros.nodes._attributed import AttributedSubscription
from pbvs_ros.nodes._throttle import ThrottledWarnings
from pbvs_ros.perception.target import DEFAULT_LED_RADII, TargetModel, regular_tetrahedron
from pbvs_ros.sim import schedule
from pbvs_ros.sim.robot import DYNAMICS
from pbvs_ros.sim.miscalibration import published_intrinsics, true_hand_eye
from pbvs_ros.sim.render import DISTRACTOR_MOTIONS, Distractors
from pbvs_ros.sim.target_motion import MOTIONS, TargetMotion
from pbvs_ros.sim.world import World, WorldConfig, check_physics_rate, check_plant

PLACEMENTS = ("home", "world_pose")
# after the last frame (max_frames), keep spinning this long [s] so reliable messages get out
DRAIN_SECONDS = 0.5
SMALL_TOPIC_DEPTH = 100  # clock, joint states, camera info, truth: ~100 B to 1 kB each

PARAMS = [
    Param("robot", "cartesian6", "robot model", choices=tuple(sorted(ROBOTS)), read_only=True, per_run=True),
    Param("scenario", "paper-exp", "scenario name (config/scenarios) or YAML path: the initial c_M_o", read_only=True, per_run=True),
    Param("rate_hz", 25.0, "camera frame rate [Hz]; one frame = one command period", 0.1, 1000.0, read_only=True, per_run=True),
    Param("physics_substeps", 10, "physics substeps per frame [-]; rate_hz * physics_substeps >= 240 Hz", 1, 2400, read_only=True),
    Param("lockstep", False, "true: wait for the command answering each frame; false: free-run at rate_hz", read_only=True, per_run=True),
    Param("lockstep_timeout", 1.0, "lockstep: longest wait for a frame's command [s, wall time] (frame 0's: up to startup_timeout if longer)", 0.0, 3600.0),
    Param("command_timeout", 0.2, "no command for this long [s, sim time] -> the robot stops", 1e-3, 3600.0),
    Param("startup_readers", [""], "before frame 0, also wait for these readers: TOPIC@NODE (a subscription of node NODE), TOPIC (one subscriber) or TOPIC=N (N subscribers), relative names in the sim's namespace, e.g. sim/target_pose_true@pbvs_launch_monitor", read_only=True, per_run=True),
    Param("startup_timeout", 10.0, "before frame 0, wait this long [s, wall time] for an image subscriber (and, in lockstep, a command publisher, then for frame 0's command); 0 = no wait", 0.0, 3600.0, read_only=True),
    Param("max_frames", 0, "stop after this many frames [frames]; 0 = unlimited", 0, 2**31 - 1, read_only=True),
    Param("camera.fx", 800.0, "focal length fx [px]", 1.0, 1e5, read_only=True),
    Param("camera.fy", 800.0, "focal length fy [px]", 1.0, 1e5, read_only=True),
    Param("camera.cx", 319.5, "principal point cx [px] (centre of column 0 at u = 0)", -1e5, 1e5, read_only=True),
    Param("camera.cy", 239.5, "principal point cy [px] (centre of row 0 at v = 0)", -1e5, 1e5, read_only=True),
    Param("camera.width", 640, "image width [px]", 1, 10000, read_only=True),
    Param("camera.height", 480, "image height [px]", 1, 10000, read_only=True),
    Param("camera.supersampling", 4, "anti-aliasing: sub-pixels per pixel side [-]", 1, 16, read_only=True),
    Param("noise_stddev", 0.0, "Gaussian pixel noise standard deviation [grey levels]", 0.0, 255.0, read_only=True),
    Param("seed", 0, "seed of the pixel noise, the distractors and the LED jitter (streams of their own) [-]", 0, 2**31 - 1, read_only=True),
    Param("target.points", [float(v) for v in regular_tetrahedron().reshape(-1)], "LED centres in the target frame, x y z per LED [m]", read_only=True),
    Param("target.led_radii", [float(v) for v in DEFAULT_LED_RADII], "LED sphere radii [m], one per point", read_only=True),
    Param("target.placement", "home", "home: target where the camera at the robot's home sees it at the scenario's initial pose; world_pose: at target.world_pose (IK places the robot)", choices=PLACEMENTS, read_only=True),
    Param("target.world_pose", [1.2, 0.3, 1.2, -1.2091995761561452, 1.2091995761561452, -1.2091995761561452], "target pose in the world: x y z [m], rotation vector [rad] (target.placement world_pose)", read_only=True),
    *hand_eye_params(read_only=True),
    # the plant (issue 12): dynamics, acceleration limits, look-and-move delay; off by default
    Param("robot_dynamics", "kinematic", "kinematic: a perfect robot, every command executed exactly; dynamic: PyBullet velocity "
          "motors with the URDF's efforts, masses and inertias under gravity, so the joints follow the command with lag and "
          "saturation and /joint_states reports what they did", choices=DYNAMICS, read_only=True),
    # [0.0], not []: an empty list in a params file is a parameter of no type to rcl's YAML parser
    Param("max_acceleration", [0.0], "limit on the change of the commanded joint velocity [rad/s^2 or m/s^2]: one value per "
          "joint in /joint_states order, or one for every joint; 0 = unlimited", read_only=True),
    Param("command_delay_frames", 0, "look-and-move delay d [frames]: the command answering frame k is applied from frame k + d "
          "on; the robot stops command_timeout after a command came into force", 0, 100, read_only=True),
    # what the camera sees beyond a still target and an exact camera model (issue 12): all off by default
    Param("target.motion", "none", "the target's motion in the world frame from its initial pose (translation only; circle: docs/design.md)", choices=MOTIONS, read_only=True),
    Param("target.speed", 0.0, "target speed, linear and circle [m/s]", 0.0, 100.0, read_only=True),
    Param("target.direction", [1.0, 0.0, 0.0], "direction of the motion, world frame, normalised (circle: the normal of its plane); not zero [-]", read_only=True),
    Param("target.radius", 0.1, "circle radius [m]", 0.0, 100.0, open_low=True, read_only=True),
    Param("target.amplitude", 0.0, "sinusoid amplitude [m]", 0.0, 100.0, read_only=True),
    Param("target.frequency", 0.0, "sinusoid frequency [Hz]", 0.0, 1000.0, read_only=True),
    Param("camera_info_error.focal", 0.0, "published fx, fy = true * (1 + focal); the image uses the true ones [-]", -0.5, 0.5, read_only=True),
    Param("camera_info_error.principal_point", [0.0, 0.0], "added to the published cx, cy: du dv [px]", read_only=True),
    Param("hand_eye_error.translation", [0.0, 0.0, 0.0], "true camera mount = hand_eye @ pose(error): translation [m]", read_only=True),
    Param("hand_eye_error.rotation", [0.0, 0.0, 0.0], "true camera mount = hand_eye @ pose(error): rotation vector [rad]", read_only=True),
    Param("distractors", 0, "bright spots (reflections) in the image [-]", 0, 1024, read_only=True),
    Param("distractor_motion", "static", "static: drawn once; random: drawn anew every frame; moving: drifting, wrapping around", choices=DISTRACTOR_MOTIONS, read_only=True),
    Param("distractor_speed", 1.0, "drift of a moving distractor [px/frame]", 0.0, 10000.0, read_only=True),
    Param("distractor_radius", 3.0, "radius of a distractor spot [px]", 0.0, 1000.0, open_low=True, read_only=True),
    Param("point_noise_px", 0.0, "each LED image moved by a Gaussian of this standard deviation per coordinate, every frame [px]", 0.0, 100.0, read_only=True),
]


def check_rotation(f_M_c: np.ndarray | None, name: str) -> None:
    """ValueError naming `name` unless the mount f_M_c is finite: a finite rotation vector of a norm
    beyond ~1e154 rad overflows the exponential into NaN (which the sim would render)."""
    if f_M_c is not None and not np.all(np.isfinite(f_M_c)):
        raise ValueError(f"{name}: a rotation vector too large to make a rotation (give its angle within [0, pi])")


def world_config(values: dict[str, Any]) -> WorldConfig:
    """The WorldConfig of the node's parameter values; ValueError with the reason."""
    check_physics_rate(float(values["rate_hz"]), int(values["physics_substeps"]))
    intrinsics = CameraIntrinsics(
        fx=values["camera.fx"], fy=values["camera.fy"], cx=values["camera.cx"], cy=values["camera.cy"],
        width=values["camera.width"], height=values["camera.height"],
    )
    w_M_o = None
    if values["target.placement"] == "world_pose":
        pose = finite_vector(values["target.world_pose"], 6, "target.world_pose")
        w_M_o = se3.pose_from_signal(pose)  # x y z, rotation vector: the signal's layout
    elif values["target.placement"] != "home":
        raise ValueError(f"target.placement must be one of {PLACEMENTS}")
    f_M_c = hand_eye(values)  # a rotation vector too large for so3_exp is refused there
    error_t = finite_vector(values["hand_eye_error.translation"], 3, "hand_eye_error.translation")
    error_r = finite_vector(values["hand_eye_error.rotation"], 3, "hand_eye_error.rotation")
    model = RobotModel(values["robot"])
    if np.any(error_t) or np.any(error_r):  # the true mount; the controller keeps the nominal hand_eye.*
        nominal = f_M_c if f_M_c is not None else model.f_M_c
        with np.errstate(over="ignore", invalid="ignore"):
            f_M_c = true_hand_eye(nominal, error_t, error_r)
        check_rotation(f_M_c, "hand_eye_error.rotation")
    distractors = Distractors(int(values["distractors"]), values["distractor_motion"],
                              float(values["distractor_speed"]), float(values["distractor_radius"]))
    distractors.validate()
    point_noise_px = float(values["point_noise_px"])
    if not (np.isfinite(point_noise_px) and point_noise_px >= 0.0):
        raise ValueError("point_noise_px must be finite and >= 0")
    focal = float(values["camera_info_error.focal"])
    if not (np.isfinite(focal) and focal > -1.0):
        raise ValueError(f"camera_info_error.focal must be > -1 (a positive published focal length), got {focal}")
    principal_point = finite_vector(values["camera_info_error.principal_point"], 2, "camera_info_error.principal_point")
    config = WorldConfig(
        robot=values["robot"],
        f_M_c=f_M_c,
        intrinsics=intrinsics,
        target=TargetModel.from_parameters(values["target.points"], values["target.led_radii"]),
        w_M_o=w_M_o,
        rate_hz=float(values["rate_hz"]),
        substeps=int(values["physics_substeps"]),
        command_timeout=float(values["command_timeout"]),
        noise_stddev=float(values["noise_stddev"]),
        seed=int(values["seed"]),
        supersampling=int(values["camera.supersampling"]),
        robot_dynamics=values["robot_dynamics"],
        max_acceleration=tuple(float(v) for v in values["max_acceleration"]),
        command_delay_frames=int(values["command_delay_frames"]),
        target_motion=TargetMotion.from_parameters(
            values["target.motion"], values["target.speed"], values["target.direction"], values["target.radius"],
            values["target.amplitude"], values["target.frequency"],
        ),
        distractors=distractors,
        point_noise_px=point_noise_px,
        published_intrinsics=published_intrinsics(intrinsics, focal, principal_point),
    )
    check_plant(config, model.dof)  # as World does: pbvs launch's pre-start check too
    return config


def stamp_of(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def camera_info(intrinsics: CameraIntrinsics, stamp: Time) -> CameraInfo:
    """plumb_bob, zero distortion, k = p[:3, :3], r = I."""
    msg = CameraInfo()
    msg.header.stamp, msg.header.frame_id = stamp, CAMERA_FRAME
    msg.height, msg.width = intrinsics.height, intrinsics.width
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    K = intrinsics.K
    msg.k = [float(v) for v in K.reshape(-1)]
    msg.r = [float(v) for v in np.eye(3).reshape(-1)]
    msg.p = [float(v) for v in np.hstack([K, np.zeros((3, 1))]).reshape(-1)]
    return msg


class SimNode(GuardedNode):
    """Parameters, publishers and command subscriptions around a pbvs_ros.sim.world.World."""

    def __init__(self) -> None:
        super().__init__("sim")
        self.values = declare(self, PARAMS)
        self.scenario = scenarios.load(self.values["scenario"])
        self.world = World(world_config(self.values), self.scenario)
        self.period_ns = round(1e9 / self.values["rate_hz"])
        self.lockstep = bool(self.values["lockstep"])
        # the intrinsics are read-only: the message is built once, its stamp set per frame; it
        # tells the published intrinsics (camera_info_error.*), the image has the true ones
        self.info = camera_info(self.world.config.published_intrinsics or self.world.config.intrinsics, stamp_of(0))
        self.schedule = schedule.Lockstep(self.lockstep)
        # relative names in the node's namespace, as its topics; a bad entry is refused at start
        self.readers = schedule.parse_readers(self.values["startup_readers"], self.get_namespace())
        self.process_publishers: list = []  # the other nodes' of its process (composed): frame 0 waits for their readers too

        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10,
            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
        )
        # the small topics keep SMALL_TOPIC_DEPTH frames for a reader that lags (a recorder under load):
        # a reliable writer drops its oldest sample, acknowledged or not, once `depth` newer ones are out
        small = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=SMALL_TOPIC_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
        )
        self.clock_pub = self.create_publisher(Clock, names.CLOCK, small)
        self.joint_pub = self.create_publisher(JointState, names.JOINT_STATES, small)
        self.info_pub = self.create_publisher(CameraInfo, names.CAMERA_INFO, small)
        self.image_pub = self.create_publisher(Image, names.IMAGE, qos)
        self.truth_pub = self.create_publisher(PoseStamped, names.TRUE_POSE, small)
        # attributed: each command's publisher is known, to follow one source per topic
        self.command_subs = [
            self.create_attributed_subscription(TwistStamped, names.CMD_TWIST, self.on_twist, qos),
            self.create_attributed_subscription(Float64MultiArray, names.JOINT_COMMANDS, self.on_joint_command, qos),
        ]
        self.sources = {sub.topic: SourceFollower(self.world.command_timeout) for sub in self.command_subs}
        self.warnings = ThrottledWarnings(self.get_logger())
        self.add_post_set_parameters_callback(self.after_set_parameters)
        self.get_logger().info(
            f"{self.values['robot']} joints {self.world.joint_names}, scenario {self.scenario.name}, "
            f"{'lockstep' if self.lockstep else 'free-run'} at {self.values['rate_hz']:g} Hz"
        )

    def after_set_parameters(self, parameters: list) -> None:
        """The two run-time parameters (the others are read-only); ranges are checked by their descriptors."""
        for parameter in parameters:
            if parameter.name == "command_timeout":
                self.world.command_timeout = float(parameter.value)
                for source in self.sources.values():
                    source.timeout = float(parameter.value)
            self.get_logger().info(f"set {parameter.name} = {parameter.value}")

    # --- commands ----------------------------------------------------------------------------

    def followed(self, subscription: AttributedSubscription, publisher: bytes, arrival_ns: int) -> bool:
        """Whether a command from `publisher` is from the source followed on its topic (else warned and ignored).

        The caller then says whether the command counts (`heard`), so that a publisher whose
        commands are all ignored does not keep the others out.
        """
        source = self.sources[subscription.topic]
        previous = source.followed
        if not source.admit(publisher, self.world.frame * self.period_ns, arrival_ns):
            self.warnings.warn(
                f"ignored {subscription.topic} {publisher.hex()}",
                lambda: f"{subscription.topic} from {subscription.publisher_name(publisher)} ignored: following "
                f"{subscription.publisher_name(previous)} (one source, heard within command_timeout)",
            )
            return False
        if publisher != previous:
            # throttled per publisher: publishers none of whose commands count take turns, message by message
            self.warnings.info(f"following {subscription.topic} {publisher.hex()}",
                               lambda: f"{subscription.topic}: following {subscription.publisher_name(publisher)}")
        return True

    def heard(self, subscription: AttributedSubscription, arrival_ns: int) -> None:
        """The followed publisher's command counts: it keeps the source followed for command_timeout."""
        self.sources[subscription.topic].hear(self.world.frame * self.period_ns, arrival_ns)

    def on_twist(self, msg: TwistStamped, publisher: bytes, arrival_ns: int) -> None:
        if not self.followed(self.command_subs[0], publisher, arrival_ns):
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if not self.schedule.twist_heard(stamp_ns):
            # not heard: a looping bag player's twists, answering no frame, would keep the controller out
            self.warnings.warn("answers no frame", lambda: f"lockstep: {self.topic(names.CMD_TWIST)} stamped {msg.header.stamp.sec}."
                               f"{msg.header.stamp.nanosec:09d} answers no pending frame: ignored")
            return
        self.heard(self.command_subs[0], arrival_ns)
        if msg.header.frame_id not in ("", CAMERA_FRAME):
            self.warnings.warn(f"twist frame {msg.header.frame_id!r}", f"{self.topic(names.CMD_TWIST)} in frame {msg.header.frame_id!r}, not {CAMERA_FRAME}: refused, robot stops")
            self.world.stop()
        else:
            try:
                self.world.command_twist(twist_to_array(msg.twist))
            except ValueError as error:
                self.warnings.warn(f"twist {error}", f"{self.topic(names.CMD_TWIST)} refused ({error}): robot holds still")
        self.schedule.twist_executed(stamp_ns)

    def on_joint_command(self, msg: Float64MultiArray, publisher: bytes, arrival_ns: int) -> None:
        if not self.followed(self.command_subs[1], publisher, arrival_ns):
            return
        self.heard(self.command_subs[1], arrival_ns)
        try:
            self.world.command_joint_velocities(np.asarray(msg.data, float))
        except ValueError as error:
            self.warnings.warn(f"joint command {error}", f"joint command refused ({error}): robot holds still")
        self.schedule.joint_command_executed()

    # --- frames ------------------------------------------------------------------------------

    def publish_frame(self) -> None:
        """Publish the frame's clock, joint states, camera info and truth, then render and publish its image."""
        stamp_ns = self.world.frame * self.period_ns
        stamp = stamp_of(stamp_ns)
        self.clock_pub.publish(Clock(clock=stamp))
        joints = JointState()
        joints.header.stamp = stamp
        joints.name = self.world.joint_names
        joints.position = [float(v) for v in self.world.robot.q]
        joints.velocity = [float(v) for v in self.world.robot.qdot]
        self.joint_pub.publish(joints)
        self.info.header.stamp = stamp
        self.info_pub.publish(self.info)
        truth = PoseStamped()
        truth.header.stamp, truth.header.frame_id = stamp, CAMERA_FRAME
        truth.pose = matrix_to_pose(self.world.c_M_o())
        self.truth_pub.publish(truth)
        pixels = self.world.render()
        image = Image()
        image.header.stamp, image.header.frame_id = stamp, CAMERA_FRAME
        image.height, image.width = pixels.shape
        image.encoding, image.is_bigendian, image.step = "mono8", 0, pixels.shape[1]
        data = array.array("B")
        data.frombytes(pixels)  # one copy out of the numpy buffer (tobytes() and the setter's array.array made two)
        image.data = data  # an array.array is taken as it is
        self.schedule.published(stamp_ns)
        self.image_pub.publish(image)

    def publishers_of_frame0(self) -> list:
        """The publishers whose readers frame 0 waits for: the sim's, and those of the other nodes of
        its process (`process_publishers`, set by pbvs_ros.nodes.composed)."""
        return [self.clock_pub, self.joint_pub, self.info_pub, self.image_pub, self.truth_pub, *self.process_publishers]

    def matched(self) -> tuple[int, ...]:
        """Matched subscriptions of every publisher and matched publishers of every command topic."""
        return tuple(p.get_subscription_count() for p in self.publishers_of_frame0()) + tuple(s.get_publisher_count() for s in self.command_subs)

    def unmatched_writers(self) -> list[str]:
        """Startup readers' topics whose publisher here has matched fewer readers than are named.

        The graph can show a subscription before the publisher has matched it (discovery has two
        sides): its reader would miss frame 0's message (3 of 117 separate runs lost frame 0 so).
        """
        expected: dict[str, int] = {}
        for reader in self.readers:
            expected[reader.topic] = expected.get(reader.topic, 0) + reader.count
        return [f"{p.topic_name} (matched by {p.get_subscription_count()} of {expected[p.topic_name]} readers)"
                for p in self.publishers_of_frame0() if p.get_subscription_count() < expected.get(p.topic_name, 0)]

    def wait_for_readers(self, executor: Executor, deadline: float) -> None:
        """Until `deadline`: wait to be connected, then for the matches to stay unchanged a while.

        Frame 0 is then not lost to DDS discovery, by the pipeline nor by a recorder or monitor
        whose participant is discovered a little later than the first reader's.
        """
        self.spin_until(executor, deadline, self.connected)
        if not self.connected():
            self.get_logger().warn(f"startup: starting without {', '.join(self.missing_readers())} "
                                   f"after {self.values['startup_timeout']:g} s (startup_timeout); their readers may miss frame 0")
            return
        settling = schedule.Settling(self.matched(), time.monotonic())
        while running(self) and time.monotonic() < min(deadline, settling.deadline):
            executor.spin_once(timeout_sec=0.02)
            settling.observe(self.matched(), time.monotonic())

    def connected(self) -> bool:
        """An image subscriber is matched, in lockstep a command publisher too, and every `startup_readers` entry."""
        return not self.missing_readers()

    def endpoints(self) -> schedule.Endpoints:
        """The graph as frame 0's rule reads it: image subscribers, command publishers, the readers' subscriptions."""
        return schedule.Endpoints(
            image_subscribers=self.image_pub.get_subscription_count(),
            command_publishers=sum(sub.get_publisher_count() for sub in self.command_subs),
            subscribers={
                topic: [schedule.node_name(info.node_namespace, info.node_name) for info in self.get_subscriptions_info_by_topic(topic)]
                for topic in {reader.topic for reader in self.readers}
            },
        )

    def missing_readers(self) -> list[str]:
        """What `connected` still waits for (pbvs_ros.sim.schedule.missing_before_frame0), then
        the publishers' own matches of those readers (`unmatched_writers`)."""
        return schedule.missing_before_frame0(self.endpoints(), self.readers, self.lockstep) or self.unmatched_writers()

    def spin_until(self, executor: Executor, deadline: float, done=lambda: False) -> None:
        """Take callbacks until `done()` or the wall-clock `deadline` (time.monotonic)."""
        executor.spin_once(timeout_sec=0.0)  # at least once: commands are taken even when running late
        while running(self) and not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=max(0.0, min(0.05, deadline - time.monotonic())))

    def run(self, executor: Executor) -> None:
        """Frame loop: publish, wait (lockstep: the answer; free-run: the next wall deadline), step."""
        max_frames, rate_hz = int(self.values["max_frames"]), float(self.values["rate_hz"])
        # frame 0 is not lost to DDS discovery: it waits for its readers (bounded)
        self.wait_for_readers(executor, time.monotonic() + float(self.values["startup_timeout"]))
        start = time.monotonic()
        while running(self) and (max_frames == 0 or self.world.frame < max_frames):
            self.publish_frame()
            if self.lockstep:
                # the command publishers count for frame 0's wait only: not asked of rmw every frame
                publishers = sum(sub.get_publisher_count() for sub in self.command_subs) if self.world.frame == 0 else 0
                timeout = schedule.answer_timeout(self.world.frame, float(self.get_parameter("lockstep_timeout").value),
                                                  float(self.values["startup_timeout"]), publishers)
                self.spin_until(executor, time.monotonic() + timeout, lambda: self.schedule.answered)
                if not self.schedule.answered and running(self):
                    self.get_logger().warn(
                        f"lockstep: no command answered frame {self.world.frame} within {timeout:g} s",
                        throttle_duration_sec=5.0,
                    )
            else:
                start, due = schedule.free_run_deadline(start, self.world.frame, rate_hz, time.monotonic())
                self.spin_until(executor, due)
            if not running(self):
                break  # stopped: no frame follows, and the one out stays awaited (the composed graph answers it)
            self.schedule.stepped()
            commanded = self.world.command is not None
            self.world.step_frame()
            if commanded and self.world.command is None and not self.world.queued:
                self.get_logger().warn(f"no command for command_timeout ({self.world.command_timeout:g} s of sim time): "
                                       "the robot holds still until the next one", throttle_duration_sec=5.0)
        self.spin_until(executor, time.monotonic() + DRAIN_SECONDS)

    def destroy_node(self) -> None:
        for subscription in self.command_subs:
            subscription.destroy()
        self.world.close()
        super().destroy_node()


def run_frames(node: SimNode) -> None:
    """The frame loop on an executor of its own, until SIGINT / SIGTERM (main_for's stop_signals) or max_frames."""
    executor = make_executor()
    executor.add_node(node)
    node.run(executor)


main = main_for(SimNode, run=run_frames)


if __name__ == "__main__":
    sys.exit(main())
