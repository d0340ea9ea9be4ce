"""The decay of the task error |e| = |S - S*| and its fit against the laws' theory.

e is the controller's own (the `e0..e5` of /controller/status: the signal of the pose the law ran
on, minus S*), one per iteration; |e| its Euclidean norm (m and rad together, as the paper's e).
Theory, per iteration of the sampled loop (each command held for one sample period dt): the task
function's e' = -lambda e (eq. 4, lambda [1/s]) held for dt gives e_k+1 = (1 - lambda dt) e_k, the
rate -ln(1 - lambda dt) / dt [1/s] (1.547 for lambda 1.5 at 40 ms; the paper's exp(-lambda t) is
its limit dt -> 0, 3 % slower there); the screw law gives (1 - lambda)^k (eq. 24), the rate
-ln(1 - lambda) / dt.

With `gain_schedule: adaptive` the status's gain is the one each iteration used, lambda(|e|_inf):
the theory's rate is then the mean over the fit window of each iteration's -ln(1 - lambda dt) / dt
(ln|e| is no longer a line: the gain grows as |e| shrinks; the fit gives its mean slope).

Fit window, where that theory applies: the iterations of the run's last law and gain (schedule), from the
first one whose command is below both speed limits after the last saturated one (a saturated
command makes |e| fall linearly), up to (excluding) the first whose |e| is below `FLOOR` times
|e| at the window's start (past two decades the perception noise, ~1e-3 of the initial |e| in
the simulated runs, flattens it). ln|e| is fitted by least squares against time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pbvs_ros.report.series import Status, Twists, first_by_stamp

FLOOR = 1e-2
MIN_SAMPLES = 3
SATURATED = 1.0 - 1e-6  # a speed within 1e-6 of its limit is the limit


@dataclass(frozen=True)
class DecayFit:
    """The fit over status rows first..last (inclusive): ln|e| = ln(e_start) - rate (t - t_start)."""

    first: int
    last: int
    iterations: tuple[int, int]  # the controller's iteration numbers of rows first and last
    law: str
    gain: float
    sample_period: float
    rate_fitted: float  # [1/s]
    intercept: float  # ln|e| of the fitted line at the window's first time
    rate_theory: float | None  # [1/s]; None: no exponential (a factor outside ]0, 1[)
    gain_schedule: str = "constant"  # adaptive: `gain` and `rate_theory` are the window's means

    @property
    def factor_fitted(self) -> float:
        """|e_k+1| / |e_k| of the fitted line."""
        return math.exp(-self.rate_fitted * self.sample_period)

    @property
    def factor_theory(self) -> float:
        """|e_k+1| / |e_k| of the law's theory: 1 - lambda (screw), 1 - lambda dt (task function)."""
        return theory_factor(self.law, self.gain, self.sample_period)


def error_norm(status: Status) -> np.ndarray:
    """|e| per status row, (N,)."""
    return np.linalg.norm(status.e, axis=1)


def theory_factor(law: str, gain: float, sample_period: float) -> float:
    """|e_k+1| / |e_k| of the sampled loop: 1 - lambda for the screw law, 1 - lambda dt for the task function."""
    return 1.0 - gain if law == "screw" else 1.0 - gain * sample_period


def theory_rate(law: str, gain: float, sample_period: float) -> float | None:
    """[1/s] of the theoretical decay, -ln(factor) / dt; None where it is no exponential decay
    (a factor outside ]0, 1[: screw lambda >= 1, or lambda dt >= 1)."""
    factor = theory_factor(law, gain, sample_period)
    return -math.log(factor) / sample_period if 0.0 < factor < 1.0 and sample_period > 0 else None


def saturated(status: Status, commands: Twists) -> np.ndarray:
    """Per status row, whether the command answering it (same stamp) reached a speed limit."""
    out = np.zeros(len(status), bool)
    first = first_by_stamp(commands.stamp_ns)
    for row, stamp in enumerate(status.stamp_ns):
        i = first.get(int(stamp))
        if i is not None:
            c_T = commands.c_T[i]
            out[row] = (np.linalg.norm(c_T[:3]) >= SATURATED * status.max_linear_speed[row]
                        or np.linalg.norm(c_T[3:]) >= SATURATED * status.max_angular_speed[row])
    return out


def fit_decay(status: Status, commands: Twists | None) -> DecayFit | str:
    """The fit of ln|e| over the window of the module docstring, or why there is none."""
    n = len(status)
    if n == 0:
        return "no iteration in /controller/status"
    if commands is None:  # a joint_velocity run: a fit over its speed-limited start would pass for the law's rate
        return "no /cmd_twist to leave the iterations at a speed limit out of the fit window"
    law, schedule, gain = status.law[-1], gain_schedule_of(status, n - 1), float(status.gain[-1])
    adaptive = law == "task_function" and schedule == "adaptive"
    start = 0
    for i in range(n):  # an adaptive gain changes every iteration: its window is that of its schedule
        if status.law[i] != law or gain_schedule_of(status, i) != schedule or (not adaptive and status.gain[i] != gain):
            start = i + 1
    hit = np.flatnonzero(saturated(status, commands)[start:])
    if hit.size:
        start += int(hit[-1]) + 1
    norms = error_norm(status)
    if start >= n or not (np.isfinite(norms[start]) and norms[start] > 0):
        return "no iteration below the speed limits with a nonzero |e|"
    stop = start + 1
    while stop < n and np.isfinite(norms[stop]) and norms[stop] >= FLOOR * norms[start]:
        stop += 1
    if stop - start < MIN_SAMPLES:
        return f"{stop - start} iterations in the fit window (at least {MIN_SAMPLES} needed)"
    t = status.t[start:stop]
    slope, intercept = np.polyfit(t - t[0], np.log(norms[start:stop]), 1)
    dt = float(status.sample_period[-1])
    if adaptive:  # the theory's rate of each iteration, averaged over the window, and the mean gain
        rates = [theory_rate(law, float(g), dt) for g in status.gain[start:stop]]
        rate = None if None in rates else float(np.mean(rates))
        gain = float(np.mean(status.gain[start:stop]))
    else:
        rate = theory_rate(law, gain, dt)
    return DecayFit(start, stop - 1, (int(status.iteration[start]), int(status.iteration[stop - 1])), law, gain, dt, float(-slope), float(intercept), rate,
                    schedule if law == "task_function" else "constant")


def gain_schedule_of(status: Status, row: int) -> str:
    """The task function's gain schedule of a status row; constant for a controller older than the field."""
    return status.fields[row].get("gain_schedule", "constant")
