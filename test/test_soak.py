"""`pbvs bench soak`: its RSS reading against the kernel's page count, its growth and lost-frame
accounting on hand-made stamps, and a short soak of the whole graph with its recorder."""
import csv
import json
import os
import select
import subprocess
import sys

import pytest

from pbvs_ros.bench import soak

from rosproc import ROOT


def statm_resident_bytes(pid: int) -> int:
    """A process's resident set from /proc/PID/statm (pages), a second account of VmRSS."""
    return int(open(f"/proc/{pid}/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


# a process of its own, as the soak reads the nodes': in a pytest worker an earlier GraphRun has
# set keep_freed_memory's thresholds (no trimming), and the image-sized blocks its tests freed
# stay on the heap, which then serves the 64 MiB without a page fault (RSS +0, seen in a fresh
# clone); each line on stdin touches 64 MiB more
TOUCHER = """
import sys
import numpy as np
blocks = []
print("ready", flush=True)
for _ in sys.stdin:
    blocks.append(np.ones(64 * 2**20, np.uint8))
    print("touched", flush=True)
"""


def line_of(child: subprocess.Popen, timeout: float = 30.0) -> str:
    """The child's next line on stdout, or "" if none comes within `timeout` [s]."""
    ready, _, _ = select.select([child.stdout], [], [], timeout)
    return child.stdout.readline() if ready else ""


def test_vm_rss_is_the_resident_set_and_follows_touched_memory():
    child = subprocess.Popen([sys.executable, "-c", TOUCHER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert line_of(child) == "ready\n"
        before = soak.vm_rss_bytes(child.pid)
        assert abs(before - statm_resident_bytes(child.pid)) < 2**20
        child.stdin.write("touch\n")
        child.stdin.flush()
        assert line_of(child) == "touched\n"
        grown = soak.vm_rss_bytes(child.pid) - before
        assert 63 * 2**20 < grown < 70 * 2**20
        assert abs(soak.vm_rss_bytes(child.pid) - statm_resident_bytes(child.pid)) < 2**20
    finally:
        child.kill()
        child.wait()


def test_rss_growth_is_end_minus_baseline_per_node_in_mb():
    growth = soak.rss_growth_mb({"sim": 100_000_000, "controller": 50_000_000, "gone": 1},
                                {"sim": 103_500_000, "controller": 49_000_000})
    assert growth == {"sim": 3.5, "controller": -1.0}


def test_rss_slope_is_the_least_squares_line_in_mb_per_1000_frames():
    frames = [1000, 2000, 3000, 4000]
    # a leak of 2.5 MB per 1,000 frames on a noisy reading: the fit's slope, not the end points'
    rss = [50_000_000 + 2_500 * (f - 1000) + e for f, e in zip(frames, (100_000, -100_000, -100_000, 100_000))]
    assert abs(soak.rss_slope_mb_per_1000_frames(frames, rss) - 2.5) < 1e-9
    # a pool that grew once, early, then stayed: the closed form sum (x - mx)(y - my) / sum (x - mx)^2
    frames = list(range(0, 40_000, 1000))
    step = [50_000_000] + [56_000_000] * 39
    mx, my = sum(frames) / 40, sum(step) / 40
    closed = sum((x - mx) * (y - my) for x, y in zip(frames, step)) / sum((x - mx) ** 2 for x in frames)
    assert abs(soak.rss_slope_mb_per_1000_frames(frames, step) - closed * 1000 / 1e6) < 1e-9
    with pytest.raises(ValueError):
        soak.rss_slope_mb_per_1000_frames([1000, 1000], [1, 2])


def test_rss_csv_has_a_frame_column_and_one_column_per_node(tmp_path):
    soak.write_rss_csv(tmp_path / "rss.csv", [(1000, {"sim": 5, "controller": 7}), (2000, {"sim": 6, "controller": 7})])
    with (tmp_path / "rss.csv").open() as stream:
        assert list(csv.reader(stream)) == [["frame", "controller", "sim"], ["1000", "7", "5"], ["2000", "7", "6"]]


def test_a_frame_is_lost_unless_its_command_came_before_the_next_image():
    period = 40_000_000
    images = {k * period: 1_000 + 10 * k for k in range(6)}  # published at 1000, 1010, ...
    commands = {0: 1_005, period: 1_015, 3 * period: 1_035}
    commands[2 * period] = 1_031  # after image 3 (1030): the sim stepped without it
    # frame 4 has no command at all; frames 0..4 are counted, image 5 bounds frame 4
    assert soak.frames_lost(images, commands, 5) == 2
    commands[4 * period] = 1_045
    commands[2 * period] = 1_025
    assert soak.frames_lost(images, commands, 5) == 0
    # the image bounding the last frame was not seen: that frame cannot be shown answered
    assert soak.frames_lost(images, commands, 6) == 1
    del images[2 * period]  # a frame the monitor never saw is lost, and so is the one before it
    assert soak.frames_lost(images, commands, 4) == 2


def test_a_short_soak_runs_every_node_with_a_recorder_and_loses_no_frame():
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    result = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bench", "soak", "--json", "--frames", "60",
                             "--baseline-frames", "30"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert figures["nodes"] == ["controller", "led_detector", "pose_estimator", "recorder", "sim"]
    assert figures["frames"] == 60 and figures["frames_lost"] == 0 and figures["monitor_images_seen"] > 60
    growth = {key[len("rss_growth_mb_"):]: value for key, value in figures.items()
              if key.startswith("rss_growth_mb_") and key != "rss_growth_mb_max"}
    assert set(growth) == set(figures["nodes"]) and figures["rss_growth_mb_max"] == max(growth.values())
    assert all(40 < figures[f"rss_mb_end_{node}"] < 2000 for node in figures["nodes"])  # a Python rclpy process
    # the readings between baseline and end: every node's RSS in rss.csv, and their slopes
    with open(os.path.join(figures["log_dir"], "rss.csv")) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ["frame", *figures["nodes"]] and len(rows) - 1 == figures["rss_samples"] and 2 <= figures["rss_samples"] <= soak.RSS_SAMPLES
    frames = [int(row[0]) for row in rows[1:]]
    assert frames == sorted(frames) and frames[0] >= 30 and frames[-1] >= 60
    for k, node in enumerate(figures["nodes"], start=1):
        rss = [int(row[k]) for row in rows[1:]]
        assert int(rows[-1][k]) / 1e6 == figures[f"rss_mb_end_{node}"]
        assert abs(figures[f"rss_slope_mb_per_1000_frames_{node}"] - soak.rss_slope_mb_per_1000_frames(frames, rss)) < 1e-12
