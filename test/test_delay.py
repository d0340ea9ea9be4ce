"""The delayed sampled loop e_{k+1} = e_k - lambda e_{k-d}: its bounds against the roots numpy finds."""
import math

import numpy as np
import pytest

from pbvs_ros.control.delay import characteristic_polynomial, delayed_error, monotone_bound, stability_bound

DELAYS = range(6)


def spectral_radius(lam: float, d: int) -> float:
    return float(np.abs(np.roots(characteristic_polynomial(lam, d))).max())


def dominant_root(lam: float, d: int) -> complex:
    roots = np.roots(characteristic_polynomial(lam, d))
    return complex(roots[np.argmax(np.abs(roots))])


def test_the_polynomial_is_the_recursions():
    # z^(d+1) - z^d + lambda, built by hand for d = 0 and 2
    np.testing.assert_array_equal(characteristic_polynomial(0.3, 0), [1.0, -0.7])
    np.testing.assert_array_equal(characteristic_polynomial(0.3, 2), [1.0, -1.0, 0.0, 0.3])
    # and a solution of the recursion is a sum of powers of its roots: e_k = sum c_i z_i^k
    lam, d = 0.4, 2
    roots = np.roots(characteristic_polynomial(lam, d))
    e = delayed_error(lam, d, 40)
    V = np.vander(roots, 41, increasing=True).T  # V[k, i] = z_i^k
    c = np.linalg.solve(V[: d + 1], e[: d + 1])  # from rest, e_j = 0 for j < 0 continues the recursion
    np.testing.assert_allclose((V @ c).real, e, atol=1e-12)


def test_stability_bound_values():
    assert stability_bound(0) == pytest.approx(2.0)  # the paper's ]0, 2[ (eq. 24)
    assert stability_bound(1) == pytest.approx(1.0)
    assert stability_bound(2) == pytest.approx((math.sqrt(5) - 1) / 2)  # 2 sin(pi / 10), 1 / golden ratio
    assert stability_bound(3) == pytest.approx(0.4450418679126288)


@pytest.mark.parametrize("d", DELAYS)
def test_stability_bound_is_where_the_spectral_radius_crosses_one(d):
    bound = stability_bound(d)
    assert spectral_radius(bound * (1 - 1e-6), d) < 1.0 < spectral_radius(bound * (1 + 1e-6), d)
    assert spectral_radius(bound, d) == pytest.approx(1.0, abs=1e-9)
    # stable over the whole of ]0, bound[ and unstable above it (and at lambda <= 0)
    inside, outside = np.linspace(1e-3, bound, 200, endpoint=False), np.linspace(bound * (1 + 1e-3), 2.0 + bound, 200)
    assert all(spectral_radius(lam, d) < 1.0 for lam in inside)
    assert all(spectral_radius(lam, d) > 1.0 for lam in outside)
    assert spectral_radius(-1e-3, d) > 1.0


@pytest.mark.parametrize("d", DELAYS)
def test_the_root_reaching_the_circle_has_the_frequency_of_the_phase_condition(d):
    # w = pi / (2d + 1): d = 0 the period-2 oscillation (z = -1), d = 1 a period of six frames
    z = dominant_root(stability_bound(d), d)
    assert abs(z) == pytest.approx(1.0, abs=1e-9)
    assert abs(np.angle(z)) == pytest.approx(math.pi / (2 * d + 1), abs=1e-6)


@pytest.mark.parametrize("d", DELAYS)
def test_the_recursion_converges_inside_and_grows_outside(d):
    bound = stability_bound(d)
    n = 3000
    assert np.abs(delayed_error(0.95 * bound, d, n)[-100:]).max() < 1e-6
    grows = np.abs(delayed_error(1.05 * bound, d, n))
    assert grows[-100:].max() > 1e3 * grows[:100].max()


def test_monotone_bound_values():
    assert [monotone_bound(d) for d in range(4)] == [1.0, 0.25, pytest.approx(4 / 27), pytest.approx(27 / 256)]


@pytest.mark.parametrize("d", DELAYS)
def test_monotone_bound_is_the_largest_lambda_with_a_positive_dominant_root(d):
    bound = monotone_bound(d)
    below, above = dominant_root(bound * (1 - 1e-6), d), dominant_root(bound * 1.01, d)
    assert abs(below.imag) < 1e-9 and below.real > 0.0
    # above it the dominant pair is complex (d = 0: the one root 1 - lambda turns negative)
    assert abs(above.imag) > 1e-3 or above.real < 0.0
    # just below, the dominant root is near the maximum of z^d (1 - z), at z = d / (d + 1)
    assert below.real == pytest.approx(d / (d + 1), abs=2e-3)


@pytest.mark.parametrize("d", DELAYS)
def test_from_rest_the_error_never_increases_up_to_the_monotone_bound_and_overshoots_above(d):
    bound = monotone_bound(d)
    for lam in (0.5 * bound, bound):
        e = delayed_error(lam, d, 400)
        assert np.all(e >= 0.0) and np.all(np.diff(e) <= 0.0), lam
    assert delayed_error(1.1 * bound, d, 400).min() < 0.0


@pytest.mark.parametrize("bad", [-1, 1.0, True, "1"])
def test_a_delay_must_be_a_whole_number_of_frames(bad):
    with pytest.raises(ValueError, match="whole number"):
        stability_bound(bad)
