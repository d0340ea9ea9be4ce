"""The sampled loop with d frames of delay between a pose and the motion that answers it.

Both laws make a scalar error decay by a fixed fraction per period when nothing is late: the
screw law exactly (eq. 24: the error screw E_k = M_k M_*^-1 stays a power E_0^(a_k) of the first
one, a_{k+1} = (1 - lambda) a_k), the task function for each component of e in a translation
(e_{k+1} = (1 - lambda) e_k with lambda = gain * sample_period). When the command computed from
the pose of frame k moves the camera only during period k + d (a camera's exposure and readout,
the robot's command queue), the motion at k answers the error of k - d:

    e_{k+1} = e_k - lambda e_{k-d},    e_j = 0 for j < 0 (no command before the first pose)

Its characteristic polynomial is z^(d+1) - z^d + lambda; the loop converges when every root lies
inside the unit circle (stability_bound) and decreases without overshoot when the root of largest
modulus is real and positive (monotone_bound).
"""
from __future__ import annotations

import math

import numpy as np


def characteristic_polynomial(lam: float, delay_frames: int) -> np.ndarray:
    """Coefficients (d + 2,), highest power first, of z^(d+1) - z^d + lambda (numpy.roots order)."""
    coefficients = np.zeros(delay_frames + 2)
    coefficients[0] = 1.0
    coefficients[1] -= 1.0
    coefficients[-1] += lam  # d = 0: z - 1 + lambda, the last coefficient is also z^d's
    return coefficients


def stability_bound(delay_frames: int) -> float:
    """The largest lambda of ]0, bound[ where e_{k+1} = e_k - lambda e_{k-d} converges: 2 sin(pi / (2 (2d + 1))).

    d = 0: 2, the paper's ]0, 2[ (eq. 24); d = 1: 1; d = 2: 0.6180 (1 / golden ratio); d = 3: 0.4450.

    Derivation. p(z) = z^(d+1) - z^d + lambda = z^d (z - 1) + lambda. At lambda = 0 its roots are
    1 and 0 (d times); for a small lambda > 0 the first moves to 1 - lambda and the others to
    |z| = lambda^(1/d): all inside the unit circle. The roots move continuously with lambda, so the
    loop stays stable until a root reaches the circle, z = e^(iw) (z = 1 is never a root: p(1) = lambda).
    There z^d (z - 1) = -lambda with |z^d| = 1 gives the modulus condition

        |e^(iw) - 1| = 2 |sin(w / 2)| = lambda,

    and with e^(iw) - 1 = 2i sin(w / 2) e^(iw/2) (w in ]0, 2 pi[, where sin(w / 2) > 0) the phase
    condition e^(i (d + 1/2) w) i = -1, that is (d + 1/2) w = pi/2 + 2 pi m:

        w_m = pi (4m + 1) / (2d + 1) (mod 2 pi),    lambda_m = 2 sin(w_m / 2).

    Every w_m is an odd multiple of pi / (2d + 1), none nearer 0 or 2 pi than w_0 and its conjugate
    w_d = 2 pi - w_0, so the smallest is lambda = 2 sin(pi / (2 (2d + 1))) at w = pi / (2d + 1)
    (d = 0: z = -1, the period-2 oscillation of lambda = 2; d = 1: w = pi / 3, a period of six frames).
    Each crossing goes outward: from p(z) = 0, dz/dlambda / z = (z - 1) / (lambda ((d + 1) z - d)),
    whose real part on |z| = 1 is (2d + 1)(1 - cos w) / (lambda |(d + 1) z - d|^2) > 0; so a root that
    left never comes back and every lambda above the bound is unstable. A lambda <= 0 is unstable too
    (a real root >= 1). Hence: stable iff 0 < lambda < 2 sin(pi / (2 (2d + 1))).
    """
    check_delay_frames(delay_frames)
    return 2.0 * math.sin(math.pi / (2.0 * (2 * delay_frames + 1)))


def monotone_bound(delay_frames: int) -> float:
    """The largest lambda whose loop decreases without overshoot: d^d / (d + 1)^(d + 1) (with 0^0 = 1).

    d = 0: 1 (the paper's monotone ]0, 1[: e_k = (1 - lambda)^k e_0, and lambda = 1 reaches the goal
    in one step); d = 1: 1/4; d = 2: 4/27 = 0.148; d = 3: 27/256 = 0.105.

    Derivation (d >= 1). A real root z in ]0, 1[ of p satisfies lambda = z^d (1 - z) = f(z); f rises from 0
    at z = 0 to its maximum at z = d / (d + 1), f = d^d / (d + 1)^(d + 1), and falls to 0 at z = 1.
    So p has a positive root exactly when lambda <= that maximum (two of them below it; none for
    a z >= 1, where p >= lambda > 0). The largest, z1 in [d / (d + 1), 1[, dominates: writing
    z = z1 w, p(z1 w) / z1^d = (w - 1) h(w) with h(w) = z1 w^d - (1 - z1)(w^(d-1) + ... + 1), and h
    is its leading term minus nonnegative ones, so (Cauchy's bound) all its roots have modulus at
    most its one positive root R, and R <= 1 because h(1) = z1 (d + 1) - d >= 0. Every
    other root thus has |z| <= z1. Above the maximum p has no positive root and every solution
    changes sign infinitely often (linear difference equations with constant coefficients: all
    solutions oscillate iff the characteristic polynomial has no positive root; Gyori and Ladas,
    Oscillation Theory of Delay Differential Equations, 1991).

    From rest (e_j = 0 for j < 0, e_0 > 0) and lambda at or below the bound, e_k stays positive and
    never increases: by induction e_{k+1} = e_k - lambda e_{k-d} >= e_k (1 - lambda / z1^d) = z1 e_k,
    since each of the d ratios e_{j+1} / e_j since k - d is at least z1 and z1^(d+1) - z1^d + lambda = 0.
    """
    check_delay_frames(delay_frames)
    d = delay_frames
    return 1.0 if d == 0 else d**d / (d + 1) ** (d + 1)


def delayed_error(lam: float, delay_frames: int, iterations: int, e0: float = 1.0) -> np.ndarray:
    """e_0 .. e_n (n + 1,) of e_{k+1} = e_k - lambda e_{k-d} from rest (no command before e_0)."""
    check_delay_frames(delay_frames)
    e = np.zeros(iterations + 1)
    e[0] = e0
    for k in range(iterations):
        e[k + 1] = e[k] - (lam * e[k - delay_frames] if k >= delay_frames else 0.0)
    return e


def check_delay_frames(delay_frames: int) -> None:
    """Raise ValueError unless the delay is a whole number of frames, 0 or more."""
    if isinstance(delay_frames, bool) or not isinstance(delay_frames, (int, np.integer)) or delay_frames < 0:
        raise ValueError(f"the delay must be a whole number of frames >= 0, got {delay_frames!r}")
