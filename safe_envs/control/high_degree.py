"""Rows of relative degree r >= 3, one at a time, compiled (numba): the invariance function
(3.10)-(3.11), the largest Phi over a sampling interval (Lemma 3.6) and the adapted gamma_hat
(3.55) of sampled-time invariance control.

For r <= 2 every quantity has a closed form (:mod:`.invariance`, :mod:`.sampled`). For r >= 3
each needs the real roots of a polynomial of degree r - 1 -- dp/d(dt) of (3.11), and h'(t)
over the step -- and gamma_hat a root-finding on Phi^max, which increases with z. In numpy
one filter call on three r = 3 rows took 1-7 ms, ~15 ``np.roots`` per call and, for
gamma_hat, 80 bisection steps of them each. Here the quadratics of r = 3 (the augmented rows
of r = 2 constraints, sec. 3.2.1) are solved in closed form (with the same test for a real
root as before), higher degrees by ``np.roots``; the bisection is the same.
"""

from __future__ import annotations

from math import sqrt

import numpy as np
from numba import njit

#: |Im| / (1 + |root|) below which a root of dp/d(dt) counts as real (invariance function)
REAL_INVARIANCE = 1e-9
#: the same for the roots of h'(t) over a step (output peak)
REAL_PEAK = 1e-12
#: bisection steps of :func:`adapted_gamma_row` (as many as halve a double's range)
BISECTION_STEPS = 80


@njit(cache=True)
def _factorial(k: int) -> float:
    out = 1.0
    for j in range(2, k + 1):
        out *= j
    return out


@njit(cache=True)
def _positive_real_roots(coefficients: np.ndarray, tolerance: float, out: np.ndarray) -> int:
    """The real roots > 0 of the polynomial ``coefficients`` (highest power first), as
    ``np.roots`` finds them with |Im| <= ``tolerance`` (1 + |root|); written to ``out``,
    their number returned."""
    first = 0
    n = coefficients.shape[0]
    while first < n and coefficients[first] == 0.0:
        first += 1
    last = n - 1
    while last >= first and coefficients[last] == 0.0:
        last -= 1  # trailing zeros are roots at 0, never > 0
    degree = last - first
    count = 0
    if degree <= 0:
        return 0
    if degree == 1:
        root = -coefficients[last] / coefficients[first]
        if root > 0.0:
            out[0] = root
            count = 1
        return count
    if degree == 2:
        a, b, c = coefficients[first], coefficients[first + 1], coefficients[last]
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            q = -0.5 * (b + (sqrt(disc) if b >= 0.0 else -sqrt(disc)))
            pair = (q / a, c / q if q != 0.0 else 0.0)
            for root in pair:
                if root > 0.0:
                    out[count] = root
                    count += 1
        else:
            real = -b / (2.0 * a)
            imag = sqrt(-disc) / (2.0 * abs(a))
            if real > 0.0 and imag <= tolerance * (1.0 + sqrt(real * real + imag * imag)):
                out[0] = real
                out[1] = real
                count = 2
        return count
    roots = np.roots(coefficients[first : last + 1].astype(np.complex128))
    for root in roots:
        if abs(root.imag) <= tolerance * (1.0 + abs(root)) and root.real > 0.0:
            out[count] = root.real
            count += 1
    return count


@njit(cache=True)
def invariance_value(chain: np.ndarray, gamma: float) -> float:
    """Phi = max_{dt >= 0} p(gamma, dt), (3.10)-(3.11), of one row with states ``chain`` =
    h, ..., h^(r-1): p at dt = 0 and at the positive real roots of dp/d(dt)."""
    r = chain.shape[0]
    slope = np.empty(r)
    slope[0] = gamma / _factorial(r - 1)
    for j in range(1, r):
        k = r - j  # highest power first: h^(k) dt^(k-1)/(k-1)!
        slope[j] = chain[k] / _factorial(k - 1)
    times = np.empty(r)
    count = _positive_real_roots(slope, REAL_INVARIANCE, times)
    best = chain[0]
    for c in range(count):
        dt = times[c]
        value = gamma * dt**r / _factorial(r)
        for k in range(r):
            value += chain[k] * dt**k / _factorial(k)
        best = max(best, value)
    return best


@njit(cache=True)
def output_peak(chain: np.ndarray, z: float, dt: float) -> float:
    """max over [0, T] of h(t) = sum_k h^(k) t^k/k! + z t^r/r!, (3.8)-(3.9)."""
    r = chain.shape[0]
    slope = np.empty(r)
    slope[0] = z / _factorial(r - 1)
    for j in range(1, r):
        k = r - j
        slope[j] = chain[k] / _factorial(k - 1)
    roots = np.empty(r)
    count = _positive_real_roots(slope, REAL_PEAK, roots)
    best = -np.inf
    for c in range(-2, count):
        t = 0.0 if c == -2 else (dt if c == -1 else roots[c])
        if c >= 0 and not t < dt:
            continue
        value = chain[0]
        for k in range(1, r):
            value += chain[k] * t**k / _factorial(k)
        value += z * t**r / _factorial(r)
        best = max(best, value)
    return best


@njit(cache=True)
def propagated(chain: np.ndarray, z: float, dt: float) -> np.ndarray:
    """The chain after ``dt`` under constant z, (3.58)-(3.59)."""
    r = chain.shape[0]
    out = np.empty(r)
    for k in range(r):
        total = 0.0
        for j in range(r - k + 1):
            order = k + j
            term = chain[order] if order < r else z
            total += term * dt**j / _factorial(j)
        out[k] = total
    return out


@njit(cache=True)
def max_invariance_row(
    chain: np.ndarray, gamma: float, z: float, dt: float, phi_now: float
) -> float:
    """Phi^max over [t_k, t_k + T] under constant z (Lemma 3.6): the larger of Phi now,
    Phi after the step and the output's own peak inside it (Phi can peak inside the step
    only where it equals h, :mod:`.sampled`)."""
    phi_next = invariance_value(propagated(chain, z, dt), gamma)
    return max(max(phi_now, phi_next), output_peak(chain, z, dt))


@njit(cache=True)
def adapted_gamma_row(chain: np.ndarray, gamma: float, dt: float) -> float:
    """gamma_hat with Phi^max(gamma_hat) <= 0, (3.55), by bracketing and bisection on
    Phi^max (increasing in z)."""
    phi_now = invariance_value(chain, gamma)
    lo, hi = gamma, 0.0
    while max_invariance_row(chain, gamma, lo, dt, phi_now) > 0.0:
        lo *= 2.0
        if lo < -1e12:
            return lo
    if max_invariance_row(chain, gamma, hi, dt, phi_now) <= 0.0:
        hi_try = 1.0
        while max_invariance_row(chain, gamma, hi_try, dt, phi_now) <= 0.0 and hi_try < 1e12:
            hi, hi_try = hi_try, hi_try * 2.0
        if hi_try >= 1e12:
            return hi
        lo, hi = hi, hi_try
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if max_invariance_row(chain, gamma, mid, dt, phi_now) > 0.0:
            hi = mid
        else:
            lo = mid
    return lo


__all__ = [
    "adapted_gamma_row",
    "invariance_value",
    "max_invariance_row",
    "output_peak",
    "propagated",
]
