"""The robot catalogue and its URDF: which robots exist, where their URDF is, the joint chain.

A `RobotSpec` names a URDF, its controlled joints (in /joint_states order), the flange link, the
default hand-eye transform and home pose; `chain` parses the URDF's joints from the base to the
flange (origins, axes, limits) for the kinematic model in `pbvs_ros.robot.kinematics`.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pybullet_data

from pbvs_ros.control import se3


def urdf_dir() -> Path:
    """`urdf/` of the source checkout when run from one, else of the installed package."""
    checkout = Path(__file__).resolve().parents[2] / "urdf"
    if checkout.is_dir():
        return checkout
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("pbvs_ros")) / "urdf"


@dataclass(frozen=True)
class RobotSpec:
    """A robot of the catalogue: URDF, controlled joints (in /joint_states order), flange link, defaults.

    `hand_eye` is the default camera_optical_frame pose in the flange link, (translation [m],
    rotation vector [rad]); `home` the joint positions the robot starts from, (N,).
    """

    name: str
    urdf: str
    joint_names: tuple[str, ...]
    flange_link: str
    hand_eye: tuple[tuple[float, float, float], tuple[float, float, float]]
    home: tuple[float, ...]

    def urdf_path(self) -> str:
        local = urdf_dir() / self.urdf
        return str(local) if local.is_file() else str(Path(pybullet_data.getDataPath()) / self.urdf)

    @property
    def f_M_c(self) -> np.ndarray:
        translation, rotation = self.hand_eye
        return se3.transform(se3.so3_exp(np.array(rotation, float)), np.array(translation, float))


# optical z = tool x, optical x = tool -y, optical y = tool -z (urdf/cartesian6.urdf, camera_joint)
_CARTESIAN6_HAND_EYE_ROTATION = tuple(
    float(v) for v in se3.so3_log(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
)

ROBOTS: dict[str, RobotSpec] = {
    "cartesian6": RobotSpec(
        name="cartesian6",
        urdf="cartesian6.urdf",
        joint_names=("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"),
        flange_link="tool0",
        hand_eye=((0.05, 0.0, 0.0), _CARTESIAN6_HAND_EYE_ROTATION),
        # gantry 0.5 m behind the origin at 1 m height, wrist straight: the camera looks along +x
        home=(-0.5, 0.0, 1.0, 0.0, 0.0, 0.0),
    ),
    "panda": RobotSpec(
        name="panda",
        urdf="franka_panda/panda.urdf",
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        flange_link="panda_hand",
        # camera 0.1 m out along the hand's approach axis z, looking along it
        hand_eye=((0.0, 0.0, 0.1), (0.0, 0.0, 0.0)),
        # the Franka "ready" pose, well conditioned: the hand (and camera) looks straight down.
        # The paper's 0.75 m approach exceeds the panda's reach from there: use smaller scenarios.
        home=(0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
    ),
}


def robot_spec(name: str) -> RobotSpec:
    """The catalogue entry `name`; ValueError with the choices otherwise."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}: choose one of {sorted(ROBOTS)}")
    return ROBOTS[name]


@dataclass(frozen=True)
class Joint:
    """One URDF joint on the chain from the base to the flange: origin (4, 4), unit axis (3,)."""

    name: str
    kind: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float

    @cached_property
    def skew(self) -> np.ndarray:
        return se3.skew(self.axis)

    @cached_property
    def outer(self) -> np.ndarray:
        return np.outer(self.axis, self.axis)


def _origin(element: ET.Element | None) -> np.ndarray:
    """URDF <origin xyz rpy>: R = Rz(yaw) Ry(pitch) Rx(roll), (4, 4)."""
    if element is None:
        return np.eye(4)
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    roll, pitch, yaw = (float(v) for v in element.get("rpy", "0 0 0").split())
    R = se3.so3_exp([0.0, 0.0, yaw]) @ se3.so3_exp([0.0, pitch, 0.0]) @ se3.so3_exp([roll, 0.0, 0.0])
    return se3.transform(R, xyz)


def chain(urdf: str, flange_link: str) -> list[Joint]:
    """The joints from the root link to `flange_link`, root first, parsed from the URDF file."""
    root = ET.parse(urdf).getroot()
    by_child = {}
    for element in root.iter("joint"):
        limit = element.find("limit")
        axis = element.find("axis")
        a = np.array([float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()])
        by_child[element.find("child").get("link")] = (element.find("parent").get("link"), Joint(
            name=element.get("name"),
            kind=element.get("type"),
            origin=_origin(element.find("origin")),
            axis=a / np.linalg.norm(a) if np.linalg.norm(a) > 0 else a,
            lower=float(limit.get("lower", "-inf")) if limit is not None else -np.inf,
            upper=float(limit.get("upper", "inf")) if limit is not None else np.inf,
            velocity=float(limit.get("velocity", "inf")) if limit is not None else np.inf,
        ))
    if flange_link not in by_child:
        raise ValueError(f"{urdf}: no joint leads to link {flange_link!r}")
    chain, link = [], flange_link
    while link in by_child:
        link, joint = by_child[link]
        chain.append(joint)
    return chain[::-1]
