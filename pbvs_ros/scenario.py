"""Scenarios (config/scenarios/*.yaml): initial and desired c_M_o of the paper's runs."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pbvs_ros.control import se3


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
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f"scenario {path}: not a readable YAML file ({error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"scenario {path}: expected a mapping with dt, initial and desired, got {type(data).__name__}")

    def field(key: str, default: Any = None) -> Any:
        if key not in data and default is None:
            raise ValueError(f"scenario {path}: no {key!r}")
        return data.get(key, default)

    def signal(key: str) -> np.ndarray:
        pose = field(key)
        if not isinstance(pose, dict) or "translation" not in pose or "rotation" not in pose:
            raise ValueError(f"scenario {path}: {key} must have a translation [m] and a rotation [rad]")
        return np.concatenate([finite_numbers(pose["translation"], 3, f"scenario {path}: {key}.translation"),
                               finite_numbers(pose["rotation"], 3, f"scenario {path}: {key}.rotation")])

    dt = field("dt")
    theta_x_deg = field("theta_x_deg", [])
    max_iterations = field("max_iterations", 200)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"scenario {path}: dt must be a number > 0 [s], got {dt!r}")
    if not isinstance(theta_x_deg, list):
        raise ValueError(f"scenario {path}: theta_x_deg must be a list of angles [deg], got {theta_x_deg!r}")
    if type(max_iterations) is not int or max_iterations < 1:
        raise ValueError(f"scenario {path}: max_iterations must be an integer >= 1, got {max_iterations!r}")
    return Scenario(
        name=str(data.get("name", path.stem)),
        dt=float(dt),
        max_iterations=max_iterations,
        initial_signal=signal("initial"),
        desired_signal=signal("desired"),
        theta_x_deg=tuple(float(v) for v in finite_numbers(theta_x_deg, len(theta_x_deg), f"scenario {path}: theta_x_deg")),
    )


def finite_numbers(value: Any, size: int, name: str) -> np.ndarray:
    """`value` as a (size,) float array; ValueError naming it unless it is `size` finite numbers."""
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}")
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return array
