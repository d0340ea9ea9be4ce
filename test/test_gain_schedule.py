"""The task function's gain schedule against ViSP's adaptive gain, and the tuned laws on the paper's experiment."""
import math

import numpy as np
import pytest

from pbvs_ros import scenario

from pbvs_ros.bench.convergence import TUNED, overshoot_m, speed_limit_bound
from pbvs_ros.control import laws, se3
from pbvs_ros.control.closed_loop import run_loop
from pbvs_ros.control.gain_schedule import AdaptiveGain, error_size

PAPER_EXP = scenario.load("paper-exp")
TOLERANCES = (1e-3, np.deg2rad(0.1))  # the 1 mm / 0.1 deg
HOLD = 5  # frames in a row within tolerance, as pbvs launch (pbvs_ros.run.Progress)


def visp_gain(x: float, gain_at_zero: float, gain_at_infinity: float, slope_at_zero: float) -> float:
    """vpAdaptiveGain.h's formula, written out: (l0 - linf) exp(-l'0 / (l0 - linf) x) + linf."""
    return (gain_at_zero - gain_at_infinity) * np.exp(-slope_at_zero / (gain_at_zero - gain_at_infinity) * x) + gain_at_infinity


# ViSP's own examples: its defaults (1.666, 0.1666, 1.666) and vpAdaptiveGain lambda(4, 0.4, 30) of its
# documentation; then the tuned schedule of this package
@pytest.mark.parametrize("values", [(1.666, 0.1666, 1.666), (4.0, 0.4, 30.0), (15.0, 1.5, 30.0)])
@pytest.mark.parametrize("x", [0.0, 1e-4, 0.01, 0.1, 0.5, 1.0, 10.0])
def test_adaptive_gain_is_visps_formula(values, x):
    assert AdaptiveGain(*values)(x) == pytest.approx(visp_gain(x, *values), rel=1e-14)


@pytest.mark.parametrize("values", [(1.666, 0.1666, 1.666), (4.0, 0.4, 30.0), (15.0, 1.5, 30.0), (2.0, 2.0 - 1e-3, 50.0)])
def test_adaptive_gain_has_its_three_defining_values(values):
    gain_at_zero, gain_at_infinity, slope_at_zero = values
    schedule = AdaptiveGain(*values)
    assert schedule(0.0) == pytest.approx(gain_at_zero, rel=1e-15)
    assert schedule(1e6) == pytest.approx(gain_at_infinity, rel=1e-15)
    # ViSP's slope at zero is the gain's decrease there: lambda'(0) = -slope_at_zero, by central differences
    # of the formula continued to x < 0, with a step small beside the schedule's length (l0 - linf) / l'0
    h = 1e-4 * (gain_at_zero - gain_at_infinity) / slope_at_zero
    assert (schedule(h) - schedule(-h)) / (2 * h) == pytest.approx(-slope_at_zero, rel=1e-6)
    xs = np.linspace(0.0, 5.0, 501)
    assert np.all(np.diff([schedule(x) for x in xs]) <= 0.0)  # never grows with the error


def test_equal_gains_make_a_constant_gain_as_visp_does():
    schedule = AdaptiveGain(3.0, 3.0, 10.0)
    assert [schedule(x) for x in (0.0, 0.3, 100.0)] == [3.0, 3.0, 3.0]


def test_the_error_size_is_the_infinity_norm():
    assert error_size(np.array([0.1, -0.7, 0.2, 0.0, -0.3, 0.05])) == 0.7


@pytest.mark.parametrize("values,reason", [
    ((1.0, 2.0, 5.0), "gain_at_zero (1.0) must be at least gain_at_infinity (2.0)"),
    ((1.0, 0.0, 5.0), "gain_at_infinity must be positive"),
    ((1.0, -1.0, 5.0), "gain_at_infinity must be positive"),
    ((4.0, 1.0, -0.1), "slope_at_zero must be >= 0"),
    ((math.nan, 1.0, 5.0), "gain_at_zero must be finite"),
    ((4.0, 1.0, math.inf), "slope_at_zero must be finite"),
])
def test_a_bad_schedule_is_refused_with_its_reason(values, reason):
    with pytest.raises(ValueError, match="task_function.adaptive") as raised:
        laws.LawConfig(gain_schedule="adaptive", adaptive=AdaptiveGain(*values)).validate()
    assert reason in str(raised.value)


def test_an_unknown_schedule_is_refused():
    with pytest.raises(ValueError, match=r"task_function.gain_schedule must be one of \('constant', 'adaptive'\)"):
        laws.LawConfig(gain_schedule="linear").validate()


def test_the_adaptive_law_is_eq_4_with_the_gain_at_the_error_size():
    c_M_o = se3.transform(se3.so3_exp([0.28, 0.01, -0.02]), [0.012, -0.008, 0.765])  # near the goal: not saturated
    cd_M_o = PAPER_EXP.cd_M_o
    S, S_desired = se3.signal_from_pose(c_M_o), se3.signal_from_pose(cd_M_o)
    e = S - S_desired
    gain = visp_gain(np.max(np.abs(e)), 15.0, 1.5, 30.0)
    expected = laws.task_function_twist(S, S_desired, gain)
    config = laws.LawConfig(gain_schedule="adaptive", adaptive=AdaptiveGain(15.0, 1.5, 30.0))
    np.testing.assert_allclose(laws.camera_twist(c_M_o, cd_M_o, config, 0.04), expected, rtol=1e-13)
    assert np.linalg.norm(expected[:3]) < 1.0  # within the limits: the gain shows in the command
    # the constant schedule is the paper's law with task_function.gain, whatever the adaptive values
    constant = laws.LawConfig(adaptive=AdaptiveGain(15.0, 1.5, 30.0))
    assert np.array_equal(laws.camera_twist(c_M_o, cd_M_o, constant, 0.04), laws.task_function_twist(S, S_desired, 1.5))


# --- the tuned settings on the paper's experiment, kinematic closed loop -----------------------

def tuned_config(law: str) -> laws.LawConfig:
    """The LawConfig of `pbvs bench convergence`'s TUNED controller parameters (the rest at their defaults)."""
    names = {"task_function.gain_schedule": "gain_schedule", "screw.lambda": "screw_lambda"}
    return laws.LawConfig(law=law, **{names[name]: value for name, value in TUNED[law].items()})


def iterations_to_tolerance(c_M_os: list[np.ndarray], cd_M_o: np.ndarray) -> int | None:
    """The first frame of HOLD in a row within 1 mm / 0.1 deg of the goal, as Progress counts; None if none."""
    within = [t <= TOLERANCES[0] and r <= TOLERANCES[1] for t, r in (se3.pose_error(M, cd_M_o) for M in c_M_os)]
    return next((k for k in range(len(within) - HOLD + 1) if all(within[k:k + HOLD])), None)


def servo(config: laws.LawConfig, theta_x: float):
    case = PAPER_EXP.with_theta_x(theta_x)
    result = run_loop(case.c_M_o, case.cd_M_o, config, case.dt, 300, stop_at_convergence=False)
    return case, result, iterations_to_tolerance(result.poses, case.cd_M_o)


@pytest.mark.parametrize("law", laws.LAWS)
@pytest.mark.parametrize("theta_x", PAPER_EXP.theta_x_deg)
def test_tuned_laws_converge_within_30_iterations_at_the_speed_limits_without_overshoot(law, theta_x):
    case, result, iterations = servo(tuned_config(law), theta_x)
    assert iterations is not None and iterations <= 30
    # not faster than the limits allow: the camera's own motion, from the true poses
    bound = speed_limit_bound(case.c_M_o, case.cd_M_o, laws.SpeedLimits(), case.dt)
    assert iterations >= bound
    # c_M_o' = exp(-T dt) c_M_o: T dt = -log(c_M_o' c_M_o^-1), as Progress measures the graph's runs
    motions = [-se3.se3_log(b @ se3.inverse(a)) for a, b in zip(result.poses, result.poses[1:])]
    speeds = np.array([[np.linalg.norm(m[:3]), np.linalg.norm(m[3:])] for m in motions]) / case.dt
    assert speeds[:, 0].max() <= laws.DEFAULT_MAX_LINEAR_SPEED * (1 + 1e-12)
    assert speeds[:, 1].max() <= laws.DEFAULT_MAX_ANGULAR_SPEED * (1 + 1e-12)
    assert overshoot_m(result.poses, case.cd_M_o) <= 1e-3


@pytest.mark.parametrize("theta_x", PAPER_EXP.theta_x_deg)
def test_the_papers_constant_gain_needs_several_times_more(theta_x):
    _, _, paper = servo(laws.LawConfig(), theta_x)
    _, _, tuned = servo(tuned_config("task_function"), theta_x)
    assert paper is not None and paper > 3 * 30 and tuned <= 30


def test_pbvs_kinematic_and_a_kinematic_study_run_the_adaptive_gain(tmp_path):
    """`pbvs kinematic --gain-schedule adaptive --adaptive-gain ...` and a kinematic study's controller.task_function.* keys are the controller's schedule."""
    import json

    from rosproc import pbvs_here

    gains = (12.0, 1.5, 20.0)
    case = scenario.load("paper-exp")
    config = laws.LawConfig(gain_schedule="adaptive", adaptive=AdaptiveGain(*gains))
    expected = run_loop(case.c_M_o, case.cd_M_o, config, case.dt, case.max_iterations).summary()
    done = pbvs_here("kinematic", "--gain-schedule", "adaptive", "--adaptive-gain", *map(str, gains), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["iterations"] == expected["iterations"] < 60
    spec = tmp_path / "adaptive.yaml"
    spec.write_text("""
base: {law: task_function, controller.task_function.gain_schedule: adaptive,
       controller.task_function.adaptive.gain_at_zero: 12.0, controller.task_function.adaptive.slope_at_zero: 20.0}
grid: {theta_x: [15]}
""")
    done = pbvs_here("study", str(spec), "--kinematic", "-o", str(tmp_path / "study"), "--json")
    assert done.returncode == 0, done.stderr
    import csv

    rows = list(csv.DictReader(open(json.loads(done.stdout)["csv"], newline="")))
    assert [int(row["iterations"]) for row in rows] == [expected["iterations"]]
    refused = pbvs_here("kinematic", "--gain-schedule", "adaptive", "--adaptive-gain", "1", "2", "3")
    assert refused.returncode == 2 and "must be at least gain_at_infinity" in refused.stderr
