"""`pbvs bench convergence`: iterations of both laws to 1 mm / 0.1 deg on the paper's experiment.

Every run is the whole graph in lockstep (`GraphRun`, as `pbvs launch` runs it) on the scenario
paper-exp, for each desired theta_x of the paper's table, with the paper's speed limits (1 m/s,
114 deg/s: the defaults), each law once with its TUNED settings and once with the paper's
constant gains (config/pbvs.yaml: task_function.gain 1.5 1/s, screw.lambda 0.5). Converged: the
ground truth within 1 mm and 0.1 deg five frames in a row (`Progress`), the iterations counted to
the first of them. Speeds are the camera's between true frames (`Progress`).

Overshoot (max_overshoot_m): how far the camera's optical centre goes past the desired one along
the direction it started from, u0 = (p0 - p*) / |p0 - p*| with p the optical centre in the target
frame (true poses): max(0, -min_k (p_k - p*) . u0) over the run's frames. (A screw motion is a
helix: its optical centre crosses the goal's value on one axis on the way in, by about 5 mm here,
without passing the goal; that is not counted.)

speed_limit_bound_iterations: the fewest periods the speed limits allow, over the five starts:
the camera's displacement |c_t_cd| over max_linear_speed * dt, and its rotation angle over
max_angular_speed * dt, the larger, rounded up.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import numpy as np

from pbvs_ros import exit_status, graph, scenario

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import finite_float, positive_float, positive_int
from pbvs_ros.control import laws, se3

HELP = ("iterations of both laws to 1 mm / 0.1 deg on the paper's experiment, all five theta_x, whole graph in lockstep "
        "(tuned settings and the paper's gains), speeds and overshoot")
SCENARIO = "paper-exp"
TRANSLATION_TOLERANCE_M = 1e-3
ROTATION_TOLERANCE_DEG = 0.1
# the tuned settings: controller parameters on top of config/pbvs.yaml (docs/design.md, The two
# control laws); `pbvs launch -p controller.NAME:=VALUE` or `ros2 param set /controller NAME VALUE`
TUNED = {
    "task_function": {"task_function.gain_schedule": "adaptive"},  # task_function.adaptive.*: their defaults
    "screw": {"screw.lambda": 0.6},
}
SETTINGS = ("tuned", "paper_gain")
LOCKSTEP_TIMEOUT = 10.0  # [s, wall] as pbvs study: a loaded machine must not make the sim go on without a command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--theta-x", type=finite_float, action="append", metavar="DEG",
                        help="desired theta_x [deg], repeatable (default: the paper's 10, -10, 15, -15, -20)")
    parser.add_argument("--max-iterations", type=positive_int, default=200, help="a run stops after this many frames")
    parser.add_argument("--timeout", type=positive_float, default=120.0, help="wall-time limit of one run [s]")
    parser.add_argument("--jobs", type=positive_int, default=2,
                        help="graph runs at once, each in a ROS_DOMAIN_ID of its own as pbvs study takes them (default 2)")


def optical_centres(c_M_os: list[np.ndarray]) -> np.ndarray:
    """The camera's optical centre in the target frame, o_t_c (N, 3), for poses c_M_o (4, 4)."""
    return np.array([se3.inverse(c_M_o)[:3, 3] for c_M_o in c_M_os])


def overshoot_m(c_M_os: list[np.ndarray], cd_M_o: np.ndarray) -> float:
    """How far [m] the optical centre passes the desired one along the direction it started from (module docstring)."""
    p, p_desired = optical_centres(c_M_os), se3.inverse(cd_M_o)[:3, 3]
    start = p[0] - p_desired
    if not np.linalg.norm(start) > 0.0:
        return 0.0
    along = (p - p_desired) @ (start / np.linalg.norm(start))
    return max(0.0, float(-along.min()))


def speed_limit_bound(c_M_o: np.ndarray, cd_M_o: np.ndarray, limits: laws.SpeedLimits, dt: float) -> int:
    """The fewest periods dt in which the camera can move from c_M_o to cd_M_o within the speed limits."""
    c_M_cd = c_M_o @ se3.inverse(cd_M_o)
    translation = float(np.linalg.norm(c_M_cd[:3, 3]))
    rotation = se3.rotation_angle(c_M_cd[:3, :3])
    return math.ceil(max(translation / (limits.linear * dt), rotation / (limits.angular * dt)))


def graph_run(law: str, setting: str, theta_x: float, max_iterations: int, timeout: float) -> dict:
    """One run of the graph in this process's ROS_DOMAIN_ID: its outcome, with the overshoot and the setting."""
    from pbvs_ros.run import GraphRun

    overrides = {"sim": {"lockstep_timeout": LOCKSTEP_TIMEOUT},
                 "controller": dict(TUNED[law]) if setting == "tuned" else {}}
    spec = graph.RunSpec(SCENARIO, theta_x, law, overrides=overrides)
    log_dir = Path(tempfile.mkdtemp(prefix=f"pbvs-bench-convergence-{law}-{setting}-"))
    with GraphRun(spec, log_dir, translation_tolerance=TRANSLATION_TOLERANCE_M,
                  rotation_tolerance=np.deg2rad(ROTATION_TOLERANCE_DEG)) as run:
        run.wait(max_iterations, timeout)
    progress = run.progress
    outcome = progress.outcome()
    poses = [c_M_o for _, c_M_o in progress.history[:progress.counted]]
    return {
        "law": law,
        "setting": setting,
        "theta_x_deg": theta_x,
        **{key: outcome[key] for key in ("iterations", "converged", "final_translation_error_m", "final_rotation_error_rad",
                                          "max_linear_speed", "max_angular_speed")},
        "overshoot_m": overshoot_m(poses, progress.cd_M_o) if poses else None,
        "controller": overrides["controller"],
        "log_dir": str(log_dir),
    }


def run_all(cases: list[tuple[str, str, float]], args: argparse.Namespace) -> list[dict]:
    """graph_run of every (law, setting, theta_x), up to --jobs at once: each a process of this module
    in a ROS_DOMAIN_ID of its own, chosen and locked as pbvs study's runs (study.runner.free_domain)."""
    from pbvs_ros.study.runner import free_domain

    pending = deque(enumerate(cases))
    going: dict[int, tuple[subprocess.Popen, int]] = {}  # case index -> (process, domain)
    results: dict[int, dict] = {}
    try:
        while pending or going:
            while pending and len(going) < args.jobs:
                chosen = free_domain({domain for _, domain in going.values()}, start=os.getpid() + len(going))
                if chosen is None:
                    if going:
                        break
                    raise SystemExit("pbvs bench convergence: no ROS_DOMAIN_ID is free")
                domain, lock = chosen
                index, (law, setting, theta_x) = pending.popleft()
                argv = [sys.executable, "-m", __name__, law, setting, repr(theta_x), str(args.max_iterations), repr(args.timeout)]
                # the process holds the domain's lock for as long as it lives; a session of its own, as
                # pbvs study's runs: a Ctrl-C reaches it once, from the finally below, not also from the
                # terminal (a second KeyboardInterrupt would cut short GraphRun's stopping of the nodes)
                try:
                    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, pass_fds=(lock,),
                                               env={**os.environ, "ROS_DOMAIN_ID": str(domain)}, start_new_session=True)
                finally:
                    os.close(lock)
                going[index] = (process, domain)
            for index, (process, _) in list(going.items()):
                if process.poll() is not None:
                    out = process.stdout.read()
                    del going[index]
                    if process.returncode != 0:
                        raise SystemExit(f"pbvs bench convergence: the run {cases[index]} failed with {process.returncode}")
                    results[index] = json.loads(out.decode().strip().splitlines()[-1])
            time.sleep(0.1)
    finally:
        for process, _ in going.values():
            process.send_signal(signal.SIGINT)  # a KeyboardInterrupt: GraphRun stops the run's nodes on the way out
            process.wait()
    return [results[index] for index in range(len(cases))]


def worst(runs: list[dict], law: str, setting: str) -> int | None:
    """The most iterations among the runs of one law and setting; None if one did not converge."""
    chosen = [r for r in runs if r["law"] == law and r["setting"] == setting]
    if not all(r["converged"] for r in chosen):
        return None
    return max(r["iterations"] for r in chosen)


def run(args: argparse.Namespace) -> dict:
    from pbvs_ros.nodes._ros import executor_choice

    try:  # each run's process would refuse it with a traceback of its own
        executor_choice()
    except ValueError as error:
        raise UsageError(str(error)) from None
    case = scenario.load(SCENARIO)
    thetas = args.theta_x or list(case.theta_x_deg)
    limits = laws.SpeedLimits()
    bounds = {theta: speed_limit_bound(case.with_theta_x(theta).c_M_o, case.with_theta_x(theta).cd_M_o, limits, case.dt)
              for theta in thetas}
    runs = run_all([(law, setting, theta) for law in laws.LAWS for setting in SETTINGS for theta in thetas], args)
    tuned = [r for r in runs if r["setting"] == "tuned"]
    return {
        "max_iterations_task_function": worst(runs, "task_function", "tuned"),
        "max_iterations_screw": worst(runs, "screw", "tuned"),
        "max_iterations_task_function_paper_gain": worst(runs, "task_function", "paper_gain"),
        "max_iterations_screw_paper_gain": worst(runs, "screw", "paper_gain"),
        "speed_limit_bound_iterations": max(bounds.values()),
        "max_overshoot_m": max(r["overshoot_m"] or 0.0 for r in tuned),
        "max_linear_speed": max(r["max_linear_speed"] for r in tuned),
        "max_angular_speed": max(r["max_angular_speed"] for r in tuned),
        # within float round-off of the limits: a saturated twist is measured back at 1 + 1e-14 of it
        "speeds_within_limits": all(r["max_linear_speed"] <= limits.linear * (1 + 1e-9)
                                    and r["max_angular_speed"] <= limits.angular * (1 + 1e-9) for r in runs),
        "speed_limits": {"linear": limits.linear, "angular": limits.angular},
        "tolerances": {"translation_m": TRANSLATION_TOLERANCE_M, "rotation_deg": ROTATION_TOLERANCE_DEG},
        "tuned_settings": TUNED,
        "speed_limit_bound_iterations_per_theta_x": {str(theta): bound for theta, bound in bounds.items()},
        "runs": runs,
    }


if __name__ == "__main__":  # one graph run of run_all, in the ROS_DOMAIN_ID it was given: its result on stdout
    law, setting, theta_x, max_iterations, timeout = sys.argv[1:]
    try:
        result = graph_run(law, setting, float(theta_x), int(max_iterations), float(timeout))
    except KeyboardInterrupt:  # the bench's SIGINT: GraphRun has stopped the run's nodes
        sys.exit(exit_status.SIGINT)
    finally:
        import rclpy

        rclpy.try_shutdown()
    print(json.dumps(result), flush=True)
