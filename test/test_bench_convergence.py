"""`pbvs bench convergence`: its figures of a run (the speed limits' bound and the overshoot, on paths known in closed
form), and its clean stop on a Ctrl-C."""
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rosproc import ROOT

from pbvs_ros import exit_status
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


def descendants(pid: int) -> dict[int, str]:
    """pid -> command line of every process below `pid`, from /proc."""
    parents, commands = {}, {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    parents[int(entry)] = int(stat.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline", "rb") as cmdline:
                    commands[int(entry)] = cmdline.read().replace(b"\0", b" ").decode()
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = {}, [pid]
    while frontier:
        parent = frontier.pop()
        for child, its_parent in parents.items():
            if its_parent == parent and child not in found:
                found[child] = commands.get(child, "")
                frontier.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def default_sigint() -> None:
    """In the child before exec: SIGINT's default action, so that Python turns it into KeyboardInterrupt
    even when this test runs with SIGINT ignored (a job started with & by a non-interactive shell)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.dds
def test_a_ctrl_c_stops_every_run_and_its_nodes_without_a_traceback():
    # as a terminal's Ctrl-C: SIGINT to the bench's whole process group, once its runs' graphs are up
    bench = subprocess.Popen([sys.executable, "-m", "pbvs_ros.cli", "bench", "convergence", "--json", "--theta-x", "10",
                              "--jobs", "2"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                             preexec_fn=default_sigint)
    try:
        deadline, below = time.monotonic() + 120.0, {}
        while time.monotonic() < deadline and bench.poll() is None:
            below = descendants(bench.pid)
            if sum("pbvs_ros.nodes.sim" in command for command in below.values()) == 2:
                break
            time.sleep(0.2)
        assert sum("pbvs_ros.nodes.sim" in command for command in below.values()) == 2, "the runs did not start"
        os.killpg(bench.pid, signal.SIGINT)
        _, stderr = bench.communicate(timeout=120)
    finally:
        if bench.poll() is None:
            os.killpg(bench.pid, signal.SIGKILL)
            bench.wait()
    assert bench.returncode == exit_status.SIGINT
    assert b"Traceback" not in stderr, stderr.decode()
    assert not [command for pid, command in below.items() if alive(pid)]
