"""The report's decay fit of an adaptive-gain run: the window of the schedule, the theory of each iteration's gain."""
import math

import numpy as np

from pbvs_ros.report.decay import fit_decay
from pbvs_ros.report.series import Status, Twists

DT = 0.04


def visp_gain(e: np.ndarray, gain_at_zero: float = 15.0, gain_at_infinity: float = 1.5, slope_at_zero: float = 30.0) -> float:
    a = gain_at_zero - gain_at_infinity
    return a * math.exp(-slope_at_zero / a * np.max(np.abs(e))) + gain_at_infinity


def sampled_run(schedule: str, iterations: int = 30):
    """The sampled task-function loop e_k+1 = (1 - lambda_k dt) e_k from e0 (the commands below are far below the speed limits),
    as the controller's status would carry it: e, the gain each iteration used, the schedule."""
    e = np.array([0.3, -0.2, 0.1, 0.1, -0.05, 0.02])
    rows, gains = [], []
    for _ in range(iterations):
        gain = visp_gain(e) if schedule == "adaptive" else 1.5
        rows.append(e.copy())
        gains.append(gain)
        e = (1.0 - gain * DT) * e
    n = len(rows)
    stamps = np.arange(n, dtype=np.int64) * int(DT * 1e9)
    status = Status(stamps, np.arange(n, dtype=np.int64), ["task_function"] * n, np.array(rows), np.array(gains),
                    np.full(n, DT), np.full(n, 1.0), np.full(n, 1.99), np.zeros((n, 6)),
                    [{"gain_schedule": schedule} for _ in range(n)])
    commands = Twists(stamps, np.array(rows) * 0.01)  # far below both limits
    return status, commands, np.array(gains)


def test_an_adaptive_run_is_fitted_over_its_schedule_with_each_iterations_theory():
    status, commands, gains = sampled_run("adaptive")
    assert np.ptp(gains) > 5.0  # the gain changes every iteration
    fit = fit_decay(status, commands)
    assert not isinstance(fit, str), fit
    assert fit.first == 0 and fit.gain_schedule == "adaptive"
    window = gains[fit.first:fit.last + 1]
    assert fit.rate_theory == np.mean(-np.log(1.0 - window * DT) / DT)
    assert fit.gain == np.mean(window)
    # the sampled loop follows exactly that theory: the fitted mean slope lies within its gains' rates
    rates = -np.log(1.0 - window * DT) / DT
    assert rates.min() <= fit.rate_fitted <= rates.max()


def test_a_constant_gain_run_keeps_the_paper_theory():
    status, commands, _ = sampled_run("constant", iterations=120)
    fit = fit_decay(status, commands)
    assert not isinstance(fit, str), fit
    assert fit.gain_schedule == "constant" and fit.gain == 1.5
    assert math.isclose(fit.rate_theory, -math.log(1.0 - 1.5 * DT) / DT)
    assert math.isclose(fit.rate_fitted, fit.rate_theory, rel_tol=1e-9)
