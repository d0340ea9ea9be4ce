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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from pbvs_ros.robot.kinematics import RobotModel


@dataclass(frozen=True)
class Command:
    """What the robot executes: `kind` "joint" (values = qdot (N,)) or "twist" (values = c_T (6,)).

    `received` is the sim time [s] it arrived; the world drops it `command_timeout` seconds of sim
    time later (SimWorld.command_timeout: the command itself holds no timeout).
    """

    kind: str
    values: np.ndarray
    received: float


class SimulatedRobot:
    """Joint state (q, qdot) of one robot model, integrated under a command, mirrored in PyBullet."""

    def __init__(self, model: RobotModel, q0: np.ndarray, client: int) -> None:
        self.model = model
        self.q = model.clamp_positions(np.array(q0, float))
        self.qdot = np.zeros(model.dof)
        self._client = client
        self._body = pybullet.loadURDF(model.spec.urdf_path(), useFixedBase=True, physicsClientId=client)
        names = {
            pybullet.getJointInfo(self._body, j, physicsClientId=client)[1].decode(): j
            for j in range(pybullet.getNumJoints(self._body, physicsClientId=client))
        }
        self._indices = [names[name] for name in model.joint_names]
        self.mirror()

    @property
    def joint_names(self) -> list[str]:
        return self.model.joint_names

    def w_M_c(self) -> np.ndarray:
        """Camera pose in the world now, (4, 4)."""
        return self.model.forward(self.q)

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

    def step(self, command: Command | None, h: float) -> None:
        """Advance by one physics substep of h [s] under `command` (None: hold still).

        The PyBullet body is not updated: call `mirror` once the substeps of a frame are done.
        """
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
        """Put the PyBullet body at the current joint state (q, qdot)."""
        for index, q, qdot in zip(self._indices, self.q, self.qdot):
            pybullet.resetJointState(self._body, index, float(q), float(qdot), physicsClientId=self._client)
