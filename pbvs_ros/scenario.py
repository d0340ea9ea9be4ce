"""Scenarios (config/scenarios/*.yaml): initial and desired c_M_o of the paper's runs."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from pbvs_ros import se3


def config_dir() -> Path:
    """`config/` of the source checkout when run from one, else of the installed package (ament index)."""
    checkout = Path(__file__).resolve().parents[1] / "config"
    if (checkout / "scenarios").is_dir():
        return checkout
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("pbvs_ros")) / "config"


@dataclass(frozen=True)
class Scenario:
    """Initial pose c_M_o and desired pose cd_M_o of the target in the camera frame, as signals S."""

    name: str
    dt: float
    max_iterations: int
    initial_signal: np.ndarray
    desired_signal: np.ndarray
    theta_x_deg: tuple[float, ...] = ()

    @property
    def c_M_o(self) -> np.ndarray:
        return se3.pose_from_signal(self.initial_signal)

    @property
    def cd_M_o(self) -> np.ndarray:
        return se3.pose_from_signal(self.desired_signal)

    def with_theta_x(self, degrees: float) -> "Scenario":
        """The same scenario with the desired rotation theta_x about the camera x axis [deg]."""
        desired = self.desired_signal.copy()
        desired[3:] = [np.deg2rad(degrees), 0.0, 0.0]
        return replace(self, desired_signal=desired)


def available() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def load(name_or_path: str) -> Scenario:
    """A scenario by name (config/scenarios/NAME.yaml) or by path to a YAML file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = config_dir() / "scenarios" / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(f"unknown scenario {name_or_path!r}: choose one of {available()} or give a YAML path")
    data = yaml.safe_load(path.read_text())
    signal = lambda pose: np.array([*pose["translation"], *pose["rotation"]], dtype=float)  # noqa: E731
    return Scenario(
        name=data.get("name", path.stem),
        dt=float(data["dt"]),
        max_iterations=int(data.get("max_iterations", 200)),
        initial_signal=signal(data["initial"]),
        desired_signal=signal(data["desired"]),
        theta_x_deg=tuple(data.get("theta_x_deg", ())),
    )
