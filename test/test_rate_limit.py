"""The direction-preserving rate limiter of the commanded twist."""
import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pbvs_ros.control import laws, se3
from pbvs_ros.control.rate_limit import AccelerationLimits, rate_limited

unit = st.floats(-2.0, 2.0, allow_nan=False)
twists = st.tuples(*[unit] * 6).map(np.array)
accelerations = st.floats(1e-3, 100.0)
DT = 0.04


@given(twists, twists, accelerations, accelerations)
def test_each_change_is_within_the_limits_and_along_the_line_to_the_target(target, previous, a_lin, a_ang):
    limits = AccelerationLimits(a_lin, a_ang)
    c_T = rate_limited(target, previous, limits, DT)
    change, wanted = c_T - previous, target - previous
    # c_T - previous loses the digits of previous's magnitude: a rounding of a few eps |previous|
    rounding = 8 * np.finfo(float).eps * (np.abs(previous).max() + np.abs(target).max())
    assert np.linalg.norm(change[:3]) <= a_lin * DT * (1 + 1e-12) + rounding
    assert np.linalg.norm(change[3:]) <= a_ang * DT * (1 + 1e-12) + rounding
    # one factor s in [0, 1] for all six components: the same direction as the change asked for
    s = float(change @ wanted / (wanted @ wanted)) if wanted @ wanted > 0 else 1.0
    assert -1e-12 <= s <= 1 + 1e-12
    np.testing.assert_allclose(change, s * wanted, atol=1e-12)
    # and the largest such s: one of the two limits binds, or the target is reached
    binding = [np.linalg.norm(change[:3]) / (a_lin * DT), np.linalg.norm(change[3:]) / (a_ang * DT)]
    assert s == 1.0 or max(binding) > 1 - 1e-9


@given(twists, twists, accelerations, accelerations)
def test_a_command_between_two_within_the_speed_limits_is_within_them(target, previous, a_lin, a_ang):
    speeds = laws.SpeedLimits()
    target, previous = laws.saturate(target, speeds), laws.saturate(previous, speeds)
    c_T = rate_limited(target, previous, AccelerationLimits(a_lin, a_ang), DT)
    assert np.linalg.norm(c_T[:3]) <= speeds.linear + 1e-12 and np.linalg.norm(c_T[3:]) <= speeds.angular + 1e-12


def test_from_rest_a_constant_target_is_reached_in_steps_of_the_binding_limit():
    target = np.array([0.6, -0.8, 0.0, 0.0, 0.3, 0.4])  # |V| = 1 m/s, |Omega| = 0.5 rad/s
    limits = AccelerationLimits(2.0, 5.0)  # steps 0.08 m/s (binding: 12.5 periods) and 0.2 rad/s (2.5)
    c_T, steps = np.zeros(6), []
    for _ in range(20):
        c_T = rate_limited(target, c_T, limits, DT)
        steps.append(c_T)
    fractions = [min(1.0, 0.08 * (k + 1)) for k in range(20)]
    np.testing.assert_allclose(steps, np.outer(fractions, target), atol=1e-12)
    assert np.array_equal(steps[-1], target) and np.array_equal(steps[13], target)


def test_without_limits_the_target_passes_unchanged():
    target = np.array([5.0, 0.0, -3.0, 1.0, 2.0, -7.0])
    assert np.array_equal(rate_limited(target, np.zeros(6), AccelerationLimits(), DT), target)
    assert AccelerationLimits().off and not AccelerationLimits(linear=1.0).off
    # one limit only: the other part is free, and the common factor still holds both
    c_T = rate_limited(target, np.zeros(6), AccelerationLimits(angular=1.0), DT)
    np.testing.assert_allclose(c_T, target * 0.04 / np.linalg.norm(target[3:]))
    assert math.isinf(AccelerationLimits().linear)


@given(twists, st.floats(0.0, 1.0))
def test_a_twist_is_invariant_under_the_adjoint_of_its_own_exponential(xi, dt):
    """Why c_T_prev needs no transport into the camera that executed it: Ad(exp(xi dt)) xi = xi."""
    M = se3.se3_exp(xi * dt)
    R, t = M[:3, :3], M[:3, 3]
    adjoint = np.block([[R, se3.skew(t) @ R], [np.zeros((3, 3)), R]])  # twists linear first
    np.testing.assert_allclose(adjoint @ xi, xi, atol=1e-9)
