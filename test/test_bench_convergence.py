"""`pbvs bench convergence`'s figures of a run: the speed limits' bound and the overshoot, on paths known in closed form."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pbvs_ros.bench.convergence import overshoot_m, speed_limit_bound
from pbvs_ros.control import laws


def pose(rotvec, translation) -> np.ndarray:
    """c_M_o (4, 4) from SciPy's rotation of a rotation vector."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), translation
    return M


def test_the_bound_is_the_longer_of_the_travel_and_the_turn_at_the_limits():
    goal = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.75])
    # a translation of 0.8 m at 1 m/s: 20 periods of 40 ms
    assert speed_limit_bound(pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.55]), goal, laws.SpeedLimits(), 0.04) == 20
    # a turn of 90 deg about the target's origin, at 1.99 rad/s: ceil(pi/2 / 0.0796) = 20, while the
    # camera's origin travels 0.75 sqrt(2) m = 1.06 m, 27 periods at 1 m/s
    turned = pose([0.0, np.pi / 2, 0.0], [0.0, 0.0, 0.75])
    assert speed_limit_bound(turned, goal, laws.SpeedLimits(linear=100.0), 0.04) == math.ceil((np.pi / 2) / (1.99 * 0.04))
    assert speed_limit_bound(turned, goal, laws.SpeedLimits(), 0.04) == math.ceil(0.75 * math.sqrt(2) / 0.04)


@pytest.mark.parametrize("past", [0.0, 0.002, 0.03])
def test_the_overshoot_is_how_far_the_optical_centre_passes_the_goal_along_its_approach(past):
    # the camera comes in along its optical axis from z = 1.5 to z = 0.75 - past, then back to 0.75;
    # a sideways excursion of 5 mm on the way does not count
    goal = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.75])
    depths = [1.5, 1.2, 0.9, 0.75 - past, 0.75]
    path = [pose([0.0, 0.0, 0.0], [0.005 if i == 2 else 0.0, 0.0, z]) for i, z in enumerate(depths)]
    assert overshoot_m(path, goal) == pytest.approx(past, abs=1e-15)
