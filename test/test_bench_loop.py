"""`pbvs bench loop` over the whole graph: every measured frame's image and command reach the bench.

No speed is asserted (that is the bench's output): only that its latency covers exactly the frames
it measured, which a command publisher discovering the bench's subscription late (the first
frames' commands lost to it) or stamps counted beyond the measured frames would break, and so does
the floor's (test_bench_floor checks its endpoints, QoS and message sizes against the graph's); and that
a node dying mid-run ends the bench with a message naming it, not a wait or a traceback.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time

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
    for stage in ("image_to_points", "points_to_pose", "pose_to_command", "command_to_image"):
        assert 0.0 < figures[f"stage_{stage}_ms_p50"] <= figures[f"stage_{stage}_ms_p99"]
    # the three stages of a frame add up to its latency, so no stage's median exceeds the latency's p99
    assert max(figures[f"stage_{stage}_ms_p50"] for stage in ("image_to_points", "points_to_pose", "pose_to_command")) \
        <= figures["latency_ms_p99"]
    # the floor (the graph without its work) is measured over the same frames, each answered
    assert figures["floor_frames_measured"] == figures["floor_latency_samples"] == frames - 10, done.stderr
    for name in ("sim", "led_detector", "pose_estimator", "controller", "monitor"):
        assert figures[f"floor_cpu_ms_per_frame_{name}"] > 0.0
    assert figures["lockstep_over_floor"] == pytest.approx(figures["lockstep_hz"] / figures["floor_lockstep_hz"])
    assert figures["latency_over_floor"] == pytest.approx(figures["latency_ms_p50"] / figures["floor_latency_ms_p50"])


def test_bench_loop_names_a_node_that_dies_mid_run():
    bench = subprocess.Popen([sys.executable, "-m", "pbvs_ros.cli", "bench", "loop", "--json", "--frames", "1000000"],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def child(module: str) -> int | None:
            found = subprocess.run(["pgrep", "-P", str(bench.pid), "-f", module], capture_output=True, text=True).stdout.split()
            return int(found[0]) if found else None

        deadline = time.monotonic() + 120
        while child("pbvs_ros.nodes.sim") is None and bench.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # the sim started last: the run is under way
        controller = child("pbvs_ros.nodes.controller")
        assert controller is not None, "no controller process under the bench"
        os.kill(controller, signal.SIGKILL)
        out, err = bench.communicate(timeout=60)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
    assert bench.returncode == 1, err[-2000:]
    assert f"pbvs bench loop: node controller exited with {-signal.SIGKILL}; see " in err and "controller.log" in err, err[-2000:]
    assert "Traceback" not in err and not out


def test_bench_loop_composed_measures_the_one_process_against_its_composed_floor():
    frames = 11  # one frame measured: the floor's frame FRAMES too may come before its first CPU reading
    done = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "bench", "loop", "--json", "--frames", str(frames), "--composed"],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert figures["frames_measured"] == figures["latency_samples"] == frames - 10, done.stderr
    assert figures["floor_frames_measured"] == figures["floor_latency_samples"] == frames - 10, done.stderr
    # one process, CPU per frame of it, the graph's and the floor's; no per-node figure to mislead
    assert figures["cpu_ms_per_frame_composed"] > 0.0 and figures["floor_cpu_ms_per_frame_composed"] > 0.0
    assert not any(key.endswith(("_sim", "_controller", "_pipeline")) for key in figures), sorted(figures)
