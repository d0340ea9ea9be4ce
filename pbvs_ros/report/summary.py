"""A report's summary: the law and its parameters, the outcome, detection and pose rates.

The outcome is computed as `pbvs launch` computes it: the ground truth (/sim/target_pose_true,
stamp and pose) fed into pbvs_ros.run.Progress with cd_M_o from the status's `desired_signal`, so
its keys and values are those of `pbvs launch --json` for the same run and tolerances. Without the
truth, the same is measured on the estimate (/target/pose); `measured_on` says which.
"""
from __future__ import annotations

import math

import numpy as np

from pbvs_ros import names
from pbvs_ros.control import se3
from pbvs_ros.report.decay import DecayFit
from pbvs_ros.report.series import LED_COUNT, Series
from pbvs_ros.run import Progress

PARAMETERS = ("gain", "sample_period", "max_linear_speed", "max_angular_speed", "pose_filter", "feedforward",
              "enabled", "delay_bound")


def json_value(value: object) -> object:
    """`value` with every non-finite float as None: NaN and Infinity are not JSON, and a strict
    reader (jq, JavaScript) refuses the whole summary of a run stopped before its first frame."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(item) for item in value]
    return value


def _number(text: str) -> object:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text, text)


def outcome(series: Series, translation_tolerance: float, rotation_tolerance: float, max_iterations: int) -> tuple[dict, str | None]:
    """(Progress.outcome() of the run, "truth" | "estimate"), or ({}, None) without a goal or a pose."""
    poses = series.truth if series.truth is not None else series.estimate
    if series.status is None or poses is None:
        return {}, None
    cd_M_o = se3.pose_from_signal(series.status.desired_signal[0])
    progress = Progress(cd_M_o, translation_tolerance, rotation_tolerance, max_iterations=max_iterations)
    for t, c_M_o in zip(poses.t, poses.c_M_o):
        progress.add(float(t), c_M_o)
    return progress.outcome(), "truth" if poses is series.truth else "estimate"


def detection_rate(series: Series) -> float | None:
    """Share of the frames (images, else /leds/points messages) with exactly four LED points."""
    if series.points is None:
        return None
    frames = series.counts.get(names.IMAGE) or len(series.points.counts)
    return float(np.count_nonzero(series.points.counts == LED_COUNT) / frames) if frames else None


def pose_rate(series: Series) -> float | None:
    """Poses per second of stamp time on /target/pose."""
    if series.estimate is None or len(series.estimate) < 2:
        return None
    span = float(series.estimate.t[-1] - series.estimate.t[0])
    return (len(series.estimate) - 1) / span if span > 0 else None


def decay_summary(fit: DecayFit | str) -> dict:
    if isinstance(fit, str):
        return {"omitted": fit}
    return {
        "quantity": "|e| = |S - S*| of /controller/status",
        "window_iterations": list(fit.iterations),
        "rate_fitted_per_s": fit.rate_fitted,
        "rate_theory_per_s": fit.rate_theory,
        "factor_fitted_per_iteration": fit.factor_fitted,
        "factor_theory_per_iteration": fit.factor_theory,
    }


def summary(series: Series, fit: DecayFit | str, translation_tolerance: float, rotation_tolerance: float,
            max_iterations: int) -> dict:
    """The summary table, as summary.json holds it."""
    result: dict = {"bag": series.path, "namespace": series.namespace}
    status = series.status
    if status is not None:  # the law and output the run started with, as `pbvs launch --json` names them
        first = status.fields[0]
        result["law"] = first["law"]
        result["output"] = first.get("output", "")
    numbers, measured_on = outcome(series, translation_tolerance, rotation_tolerance, max_iterations)
    result.update(numbers)
    result["measured_on"] = measured_on
    result.update({"translation_tolerance_m": translation_tolerance, "rotation_tolerance_rad": rotation_tolerance,
                   "max_iterations": max_iterations})
    if status is not None:
        last = status.fields[-1]
        parameters = {key: _number(last[key]) for key in PARAMETERS if key in last}
        parameters["desired_signal"] = [float(v) for v in status.desired_signal[-1]]
        parameters["laws_in_run"] = list(dict.fromkeys(status.law))  # in the order the run took them
        result["parameters"] = parameters
    result["detection_rate"] = detection_rate(series)
    result["pose_rate_hz"] = pose_rate(series)
    result["decay"] = decay_summary(fit)
    result["message_counts"] = {series.topic(relative): n for relative, n in series.counts.items()}
    if series.dropped:
        result["dropped_messages"] = {series.topic(relative): n for relative, n in series.dropped.items()}
    result["duration_s"] = series.duration_s
    return result
