"""The simulated robot: a kinematic ("perfect") robot that executes velocity commands exactly.

The paper's convergence proofs assume a perfect robot; so does this one. Joint positions are
integrated kinematically at each physics substep with the commanded velocity after the URDF
limits (no motor dynamics), and mirrored into a PyBullet body (resetJointState) once per frame
(`mirror`, called by World.step_frame), so that the PyBullet world holds the robot where it is
at every frame. Nothing reads the body between substeps: rendering and ground truth use the
model's FK of q, and the LEDs live in the renderer's own PyBullet client. Commands:

- joint velocities (N,) in `joint_names` order: each axis saturates at its velocity limit, as
  a drive does; a joint at a position limit stops there.
- a camera twist c_T (6,) in camera_optical_frame: resolved at every substep with the camera
  Jacobian (damped least squares near singularities, then scaled down uniformly to the velocity
  limits so the direction of motion is kept), integrated with a Runge-Kutta 4 step, like a robot
  controller's Cartesian velocity interface. Away from limits and singularities the camera then
  moves by w_M_c @ se3_exp(c_T * t) within 1e-9 m and 1e-9 rad over a second (test_sim_world).
  That is a known rigid motion: where the robot has closed-form inverse kinematics (cartesian6)
  and the motion provably meets no limit nor damping on the way (kinematics.held_twist_path),
  `hold_twist` sets q to that of the pose the twist reaches, in one go for all the substeps of a
  frame (10 RK4 steps of 4 Jacobian solves each cost ~7 ms per frame); elsewhere (the
  panda, limits, near the wrist singularity) the substeps integrate as above, unchanged.

`dynamics="dynamic"` (the sim's `robot_dynamics`) replaces the perfect robot by PyBullet's:
the body is stepped with stepSimulation under gravity (GRAVITY), the links' masses and inertias
from the URDF (URDF_USE_INERTIA_FROM_FILE), no link or joint damping, and each joint driven by
a velocity motor (VELOCITY_CONTROL) whose force is at most the URDF's effort limit. The commanded
joint velocity is the motor's target, so the joints follow it with the lag and saturation of
that force; (q, qdot) are read back from PyBullet after each substep (getJointStates) and are
what the sim reports and renders. A twist is resolved to joint velocities at every substep at
the measured q (RobotModel.joint_velocities), as a Cartesian velocity interface does.

`max_acceleration` (N,), 0 = unlimited: the commanded joint velocity is rate limited per substep
(`rate_limited`): the motor target ramps (dynamic), or qdot does (kinematic, where a twist is
then integrated with explicit Euler on the ramped velocity instead of RK4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from pbvs_ros.robot.kinematics import RobotModel, held_twist_path

DYNAMICS = ("kinematic", "dynamic")
GRAVITY = (0.0, 0.0, -9.81)  # [m/s^2] in the world frame, z up


@dataclass(frozen=True)
class Command:
    """What the robot executes: `kind` "joint" (values = qdot (N,)) or "twist" (values = c_T (6,)).

    `received` is the sim time [s] it arrived, `applies` the sim time from which it is in force
    (received + command_delay_frames periods; None: at once); the world drops it
    `command_timeout` seconds of sim time after `applies` (World.command_timeout: the command
    itself holds no timeout).
    """

    kind: str
    values: np.ndarray
    received: float
    applies: float | None = None

    @property
    def in_force_from(self) -> float:
        """The sim time [s] the command takes effect."""
        return self.received if self.applies is None else self.applies


def rate_limited(previous: np.ndarray, target: np.ndarray, max_change: np.ndarray) -> np.ndarray:
    """target (N,) moved from previous (N,) by at most max_change (N,) per joint (inf: unlimited)."""
    return previous + np.clip(target - previous, -max_change, max_change)


def acceleration_limits(max_acceleration, dof: int) -> np.ndarray:
    """The per-joint limits (N,) [rad/s^2 or m/s^2], inf where 0 (unlimited); ValueError with the reason.

    An empty sequence is no limit on any joint, one value is every joint's.
    """
    values = np.asarray(list(max_acceleration), float).reshape(-1)
    if values.size == 0:
        return np.full(dof, np.inf)
    if values.size == 1:
        values = np.full(dof, values[0])
    if values.size != dof:
        raise ValueError(f"max_acceleration: expected {dof} values (one per joint, 0 = unlimited), one (every joint's) "
                         f"or none, got {values.size}")
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError("max_acceleration: every value must be finite and >= 0 (0 = unlimited)")
    return np.where(values > 0, values, np.inf)


class SimulatedRobot:
    """Joint state (q, qdot) of one robot model, integrated under a command, mirrored in PyBullet."""

    def __init__(
        self, model: RobotModel, q0: np.ndarray, client: int,
        dynamics: str = "kinematic", max_acceleration=(),
    ) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"robot_dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        self.model = model
        self.dynamics = dynamics
        self.max_acceleration = acceleration_limits(max_acceleration, model.dof)
        self.q = model.clamp_positions(np.array(q0, float))
        self.qdot = np.zeros(model.dof)
        self.target = np.zeros(model.dof)  # the last commanded joint velocity, after the acceleration limit
        self._client = client
        self._pose_key, self._pose = b"", np.eye(4)  # w_M_c's cache: q's bytes, its forward kinematics
        self.closed_form = True  # False: a held twist is always integrated substep by substep (benches, tests)
        self._time_step: float | None = None
        self._body = pybullet.loadURDF(
            model.spec.urdf_path(), useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client,
        )
        infos = [pybullet.getJointInfo(self._body, j, physicsClientId=client)
                 for j in range(pybullet.getNumJoints(self._body, physicsClientId=client))]
        names = {info[1].decode(): info[0] for info in infos}
        self._indices = [names[name] for name in model.joint_names]
        # movable joints outside the model (the panda's fingers): held still by their motors
        self._others = [info[0] for info in infos
                        if info[2] in (pybullet.JOINT_REVOLUTE, pybullet.JOINT_PRISMATIC) and info[0] not in self._indices]
        self.efforts = np.array([infos[j][10] for j in self._indices])  # URDF <limit effort>, [N m] or [N]
        self._other_efforts = [infos[j][10] for j in self._others]
        if dynamics == "dynamic":
            pybullet.setGravity(*GRAVITY, physicsClientId=client)
            for link in range(-1, len(infos)):  # PyBullet's default damping (0.04) is no part of the URDF
                pybullet.changeDynamics(self._body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        self._reset_body()

    @property
    def joint_names(self) -> list[str]:
        return self.model.joint_names

    def w_M_c(self) -> np.ndarray:
        """Camera pose in the world now, (4, 4): forward kinematics once per joint state (the frame's
        step, render and truth all ask for it)."""
        key = self.q.tobytes()
        if key != self._pose_key:
            self._pose_key, self._pose = key, self.model.forward(self.q)
        return self._pose.copy()

    def validate_joint_command(self, qdot: np.ndarray) -> np.ndarray:
        """qdot as an (N,) float array; ValueError (with the reason) for a wrong length or non-finite value."""
        qdot = np.asarray(qdot, float).reshape(-1)
        if qdot.shape != (self.model.dof,):
            raise ValueError(f"expected {self.model.dof} joint velocities {self.joint_names}, got {qdot.size}")
        if not np.all(np.isfinite(qdot)):
            raise ValueError("joint velocities must be finite")
        return qdot

    def joint_rates(self, command: Command | None, q: np.ndarray) -> np.ndarray:
        """The joint velocities (N,) the command asks for at q, within the velocity limits."""
        if command is None:
            return np.zeros(self.model.dof)
        if command.kind == "joint":
            return np.clip(command.values, -self.model.velocity_limits, self.model.velocity_limits)
        return self.model.joint_velocities(q, command.values)

    @property
    def accelerations_limited(self) -> bool:
        return bool(np.any(np.isfinite(self.max_acceleration)))

    def step(self, command: Command | None, h: float) -> None:
        """Advance by one physics substep of h [s] under `command` (None: hold still).

        Kinematic: the PyBullet body is not updated, call `mirror` once the substeps of a frame
        are done. Dynamic: PyBullet steps the body and the state is read back from it.
        """
        if self.dynamics == "dynamic":
            self._step_dynamic(command, h)
        elif self.accelerations_limited:
            self._step_ramped(command, h)
        else:
            self._step_exact(command, h)

    def hold_twist(self, c_T: np.ndarray, substeps: int, h: float) -> bool:
        """Advance by `substeps` substeps of h [s] under twist c_T (6,) in closed form; False (nothing done)
        where it does not apply, and the caller then steps them one by one.

        Applies to the kinematic robot without acceleration limits when held_twist_path has an
        answer: q is then that of the pose reached, and qdot that of the last substep, (q(t) - q(t - h)) / h,
        as `step` leaves it.
        """
        if not self.closed_form or self.dynamics != "kinematic" or self.accelerations_limited or substeps < 1:
            return False
        path = held_twist_path(self.model, self.q, c_T, [(substeps - 1) * h, substeps * h], self.w_M_c())
        if path is None:
            return False
        q_before, q_end = path
        self.qdot = (q_end - q_before) / h
        self.q = q_end
        return True

    def _step_dynamic(self, command: Command | None, h: float) -> None:
        """The motors' targets from the command at the measured q, one stepSimulation, the state read back."""
        if h != self._time_step:
            pybullet.setTimeStep(h, physicsClientId=self._client)
            self._time_step = h
        self.target = rate_limited(self.target, self.joint_rates(command, self.q), self.max_acceleration * h)
        pybullet.setJointMotorControlArray(
            self._body, self._indices, pybullet.VELOCITY_CONTROL,
            targetVelocities=[float(v) for v in self.target], forces=[float(f) for f in self.efforts],
            physicsClientId=self._client,
        )
        if self._others:
            pybullet.setJointMotorControlArray(
                self._body, self._others, pybullet.VELOCITY_CONTROL,
                targetVelocities=[0.0] * len(self._others), forces=self._other_efforts, physicsClientId=self._client,
            )
        pybullet.stepSimulation(physicsClientId=self._client)
        states = pybullet.getJointStates(self._body, self._indices, physicsClientId=self._client)
        self.q = np.array([state[0] for state in states])
        self.qdot = np.array([state[1] for state in states])

    def _step_ramped(self, command: Command | None, h: float) -> None:
        """Kinematic with acceleration limits: qdot ramps towards the command's rates at q, explicit Euler."""
        qdot = rate_limited(self.qdot, self.joint_rates(command, self.q), self.max_acceleration * h)
        q_new = self.model.clamp_positions(self.q + h * qdot)
        self.qdot = (q_new - self.q) / h
        self.target = qdot
        self.q = q_new

    def _step_exact(self, command: Command | None, h: float) -> None:
        """The perfect robot: the command's rates integrated exactly (RK4 for a twist)."""
        if command is None or command.kind == "joint":
            q_new = self.q + h * self.joint_rates(command, self.q)
        else:
            k1 = self.joint_rates(command, self.q)
            k2 = self.joint_rates(command, self.q + 0.5 * h * k1)
            k3 = self.joint_rates(command, self.q + 0.5 * h * k2)
            k4 = self.joint_rates(command, self.q + h * k3)
            q_new = self.q + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        q_new = self.model.clamp_positions(q_new)
        self.qdot = (q_new - self.q) / h
        self.q = q_new

    def mirror(self) -> None:
        """Put the PyBullet body at the current joint state (q, qdot); dynamic: the body is the state already."""
        if self.dynamics != "dynamic":
            self._reset_body()

    def _reset_body(self) -> None:
        for index, q, qdot in zip(self._indices, self.q, self.qdot):
            pybullet.resetJointState(self._body, index, float(q), float(qdot), physicsClientId=self._client)
