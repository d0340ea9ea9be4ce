"""`pbvs bench laws`: time per law evaluation, per screw power and per pose-filter step (median of many calls)."""
from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from pbvs_ros import scenario

from pbvs_ros.commands._arguments import positive_int
from pbvs_ros.control import laws, pose_filter, se3
from pbvs_ros.control.screw import screw_power

HELP = "time per control-law evaluation, per screw power and per pose-filter step (median over many calls)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--calls", type=positive_int, default=5000, help="calls per figure")


def median_us(function: Callable[[], object], calls: int) -> float:
    """Median wall time of one call [us], over `calls` calls timed one by one."""
    function()
    samples = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        function()
        samples[i] = time.perf_counter() - start
    return float(np.median(samples) * 1e6)


def run(args: argparse.Namespace) -> dict:
    case = scenario.load("paper-exp")
    c_M_o, cd_M_o = case.c_M_o, case.cd_M_o
    configs = {
        "task_function_paper_us_median": laws.LawConfig(),
        "task_function_exact_current_us_median": laws.LawConfig(interaction="current", interaction_model="exact"),
        "screw_us_median": laws.LawConfig(law="screw"),
    }
    figures = {key: median_us(lambda c=config: laws.camera_twist(c_M_o, cd_M_o, c, case.dt), args.calls) for key, config in configs.items()}
    C = c_M_o @ se3.inverse(cd_M_o)
    figures["screw_power_us_median"] = median_us(lambda: screw_power(C, 0.5), args.calls)
    # baseline in the same run: the same power as exp(lambda log M) through SE(3) exp/log
    figures["se3_exp_log_power_us_median"] = median_us(lambda: se3.se3_exp(0.5 * se3.se3_log(C)), args.calls)
    # the pose filter (pose_filter: kalman): one step, a prediction with the camera's twist and an update
    target, stamp = pose_filter.PoseFilter(pose_filter.FilterConfig()), [0]
    twist = laws.camera_twist(c_M_o, cd_M_o, configs["task_function_paper_us_median"], case.dt)

    def filter_step() -> None:
        stamp[0] += round(case.dt * 1e9)
        target.step(c_M_o, stamp[0], twist)

    figures["pose_filter_step_us_median"] = median_us(filter_step, args.calls)
    figures["pose_filter_over_task_function"] = figures["pose_filter_step_us_median"] / figures["task_function_paper_us_median"]
    figures["calls"] = args.calls
    return figures
