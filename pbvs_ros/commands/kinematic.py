"""`pbvs kinematic`: the paper's closed loop on a perfect (kinematic) robot, no DDS."""
from __future__ import annotations

import argparse
from dataclasses import replace

from pbvs_ros import exit_status, scenario

from pbvs_ros.commands import UsageError
from pbvs_ros.commands._arguments import finite_float, non_negative_float, non_negative_int, positive_int
from pbvs_ros.commands._report import print_summary
from pbvs_ros.control import gain_schedule, laws
from pbvs_ros.control.closed_loop import run_loop

HELP = "run a control law in the kinematic closed-loop simulator (the paper's experiment or simulation)"


def add_law_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that runs a law on a scenario."""
    parser.add_argument("--scenario", default="paper-exp", help="scenario name in config/scenarios or a YAML path")
    parser.add_argument("--theta-x", type=finite_float, help="desired rotation about the camera x axis [deg] (paper-exp: 10, -10, 15, -15, -20)")
    parser.add_argument("--gain", type=finite_float, help="task_function.gain lambda [1/s] (default 1.5), or screw.lambda (default 0.5)")
    parser.add_argument("--gain-schedule", choices=gain_schedule.SCHEDULES, default="constant",
                        help="task function: constant (--gain) or adaptive (--adaptive-gain), as task_function.gain_schedule")
    parser.add_argument("--adaptive-gain", type=finite_float, nargs=3, metavar=("LAMBDA_0", "LAMBDA_INF", "SLOPE"),
                        help="the adaptive gain's lambda(0), lambda(inf) [1/s] and slope at 0 (default "
                        f"{gain_schedule.DEFAULT_GAIN_AT_ZERO:g} {gain_schedule.DEFAULT_GAIN_AT_INFINITY:g} {gain_schedule.DEFAULT_SLOPE_AT_ZERO:g})")
    parser.add_argument("--interaction", choices=laws.INTERACTION_AT, default="desired", help="signal L is taken at")
    parser.add_argument("--interaction-model", choices=laws.INTERACTION_MODELS, default="paper", help="the paper's L or the exact one")
    parser.add_argument("--max-linear-speed", type=finite_float, default=laws.DEFAULT_MAX_LINEAR_SPEED, help="[m/s]")
    parser.add_argument("--max-angular-speed", type=finite_float, default=laws.DEFAULT_MAX_ANGULAR_SPEED, help="[rad/s]")


def law_config(args: argparse.Namespace, law: str) -> laws.LawConfig:
    """The LawConfig of the options; --gain is the gain of the law chosen (lambda [1/s] or the screw fraction)."""
    gain = {"task_function": "gain", "screw": "screw_lambda"}[law]
    config = laws.LawConfig(
        law=law,
        gain_schedule=args.gain_schedule,
        adaptive=gain_schedule.AdaptiveGain(*args.adaptive_gain) if args.adaptive_gain else gain_schedule.AdaptiveGain(),
        interaction=args.interaction,
        interaction_model=args.interaction_model,
        limits=laws.SpeedLimits(args.max_linear_speed, args.max_angular_speed),
    )
    return replace(config, **{gain: args.gain}) if args.gain is not None else config


def load_scenario(args: argparse.Namespace) -> scenario.Scenario:
    case = scenario.load(args.scenario)
    return case.with_theta_x(args.theta_x) if args.theta_x is not None else case


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--law", choices=laws.LAWS, default="task_function")
    add_law_arguments(parser)
    parser.add_argument("--noise", type=non_negative_float, default=0.0, help="sensor noise, fraction of each signal component (paper: 0.3)")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--iterations", type=positive_int, help="at most this many periods (default: the scenario's)")
    parser.add_argument("--translation-tolerance", type=non_negative_float, default=1e-4, help="converged within [m]")
    parser.add_argument("--rotation-tolerance", type=non_negative_float, default=1e-4, help="converged within [rad]")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    try:
        case = load_scenario(args)
        config = law_config(args, args.law)
        config.validate()
    except ValueError as error:
        raise UsageError(str(error)) from error
    result = run_loop(
        case.c_M_o,
        case.cd_M_o,
        config,
        case.dt,
        args.iterations if args.iterations is not None else case.max_iterations,
        noise=args.noise,
        seed=args.seed,
        translation_tolerance=args.translation_tolerance,
        rotation_tolerance=args.rotation_tolerance,
        scenario=case.name,
    )
    summary = result.summary()
    print_summary(summary, args.json)
    return exit_status.OK if summary["converged"] else exit_status.NOT_CONVERGED
