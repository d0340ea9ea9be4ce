"""`pbvs bench loop` over the whole graph: every measured frame's image and command reach the bench.

No speed is asserted (that is the bench's output): only that its latency covers exactly the frames
it measured, which a command publisher discovering the bench's subscription late (the first
frames' commands lost to it) or stamps counted beyond the measured frames would break.
"""
import json
import math
import os
import subprocess
import sys

import pytest

from rosproc import ROOT

pytestmark = pytest.mark.dds


def test_bench_loop_matches_the_image_and_command_of_every_measured_frame():
    frames = 40
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bench", "loop", "--json", "--frames", str(frames), "--stages"],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert figures["frames_measured"] == frames - 10, done.stderr  # frames 10 to 39, by their stamps, on any machine
    assert figures["latency_samples"] == figures["frames_measured"], done.stderr
    assert all(math.isfinite(value) for value in figures.values()), figures
    # CPU per frame times frames per second is the graph's share of the machine: at most every core
    # it may run on (CPU per frame over fewer frames than the sim wrote in its window, as in a first
    # form of the frame count, would break this under load)
    processes = ("sim", "led_detector", "pose_estimator", "controller", "monitor")
    cores_used = sum(figures[f"cpu_ms_per_frame_{name}"] for name in processes) * figures["lockstep_hz"] / 1e3
    assert 0.0 < cores_used <= 1.1 * len(os.sched_getaffinity(0)), figures
    for stage in ("image_to_points", "points_to_pose", "pose_to_command", "command_to_image"):
        assert 0.0 < figures[f"stage_{stage}_ms_p50"] <= figures[f"stage_{stage}_ms_p99"]
    # the three stages of a frame add up to its latency, so no stage's median exceeds the latency's p99
    assert max(figures[f"stage_{stage}_ms_p50"] for stage in ("image_to_points", "points_to_pose", "pose_to_command")) \
        <= figures["latency_ms_p99"]
