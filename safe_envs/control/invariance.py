"""Invariance functions, active set and corrective pseudo input (thesis sec. 3.1.3-3.1.5)."""

from __future__ import annotations

from math import factorial

import numpy as np

from .high_degree import invariance_value


def prediction_polynomial(derivatives: np.ndarray, gamma: float, dt: np.ndarray) -> np.ndarray:
    """p_i(gamma, dt) of (3.11) for one constraint row: the output after ``dt`` under z = gamma.

    ``derivatives`` are h, h', ..., h^(r-1) (length r); ``dt`` may be an array of times.
    """
    r = len(derivatives)
    dt = np.asarray(dt, dtype=float)
    out = gamma * dt**r / factorial(r)
    for k, value in enumerate(derivatives):
        out = out + value * dt**k / factorial(k)
    return out


def invariance_function(
    derivatives: np.ndarray, relative_degree: np.ndarray, gamma: np.ndarray
) -> np.ndarray:
    """Invariance functions Phi_i = max_{dt >= 0} p_i(gamma_i, dt), (3.10)-(3.11).

    Closed forms for r = 1 (3.12) and r = 2 (3.13); for r >= 3 the maximum is taken over the
    non-negative real roots of dp/d(dt), a polynomial of degree r - 1
    (:func:`.high_degree.invariance_value`).

    Args:
        derivatives: ``(l, r_max)`` integrator-chain states h^(k).
        relative_degree: ``(l,)`` relative degrees r_i.
        gamma: ``(l,)`` negative parameters gamma_i.
    """
    h = derivatives[:, 0]
    if derivatives.shape[1] == 1:
        return h.copy()
    # Unused chain columns are zero, so r = 1 rows (h' column = 0) fall to Phi = h here.
    dh = derivatives[:, 1]
    phi = np.where(dh > 0, h - dh * dh / (2.0 * gamma), h)
    if derivatives.shape[1] > 2:
        for i in np.flatnonzero(relative_degree >= 3):
            chain = np.ascontiguousarray(derivatives[i, : relative_degree[i]], dtype=float)
            phi[i] = invariance_value(chain, float(gamma[i]))
    return phi


def free_motion_sign(derivatives: np.ndarray, relative_degree: np.ndarray) -> np.ndarray:
    """Sign of lim_{dt -> inf} p_i(0, dt), the drift of the chain without input (3.17), (3.20).

    It is the sign of the highest-order non-zero state among h^(r_i - 1), ..., h.
    """
    if derivatives.shape[1] <= 2:  # r <= 2: unused h' entries of r = 1 rows are zero
        if derivatives.shape[1] == 1:
            return np.sign(derivatives[:, 0])
        dh = derivatives[:, 1]
        return np.sign(np.where(dh != 0, dh, derivatives[:, 0]))
    sign = np.zeros(derivatives.shape[0])
    decided = np.zeros(derivatives.shape[0], dtype=bool)
    for k in range(derivatives.shape[1] - 1, -1, -1):
        column = np.where(k < relative_degree, derivatives[:, k], 0.0)
        new = ~decided & (column != 0)
        sign[new] = np.sign(column[new])
        decided |= new
    return sign


def corrective_pseudo_input(
    phi: np.ndarray, derivatives: np.ndarray, relative_degree: np.ndarray, gamma: np.ndarray
) -> np.ndarray:
    """z_c,i of (3.16)-(3.20) for active constraints (Phi_i >= 0); +inf (no bound) elsewhere.

    r <= 2, (3.21)-(3.28): gamma_i where the chain would keep rising without input (N_a:
    Phi > 0 and lim p(0) >= 0; N_b: Phi = 0 and Phi(0) > 0), 0 where it already falls on its
    own (N_c, N_d). Beyond the thesis, r = 2 rows outside the admissible set that fall
    slower than the re-entry curve, h > 0 and h'^2 < 2 |gamma_i| h, get gamma_i instead of
    (3.28)'s 0: coasting at whatever speed is left never reaches h = 0 in bounded time (the
    gap in the proof of Theorem 3.2, see :func:`reentry_time_bound`). States with h <= 0 get
    exactly (3.16).

    r >= 3: gamma_i unless Phi = 0 and the free motion never rises above zero
    (sup_t p(0, t) <= 0, N_c). (3.20)'s N_d -- z = 0 whenever the free motion eventually
    falls -- does not keep Phi from growing for r >= 3 (e.g. h' > 0 > h'': the output still
    rises under z = 0 and crosses zero), and in floating point Phi > 0 is where a state on the
    boundary of the invariant set lands, so N_d would leave such states uncorrected.
    """
    drift = free_motion_sign(derivatives, relative_degree)
    push = ((phi > 0) & (drift >= 0)) | ((phi == 0) & (drift > 0))
    if derivatives.shape[1] >= 2:
        # N_2d split at the re-entry curve h' = -sqrt(2 |gamma| h): above it, brake on.
        # (r = 1 rows have h' = 0 and r >= 3 rows Phi >= h > 0: gamma for them already.)
        h = derivatives[:, 0]
        if h.shape[0] and h.max() > 0:
            dh = derivatives[:, 1]
            push |= (h > 0) & (dh * dh < -2.0 * gamma * h)
    if derivatives.shape[1] >= 3:
        for i in np.flatnonzero((relative_degree >= 3) & (phi >= 0)):
            push[i] = phi[i] > 0 or _free_motion_peak(derivatives[i, : relative_degree[i]]) > 0
    z_c = np.where(push, gamma, 0.0)
    return np.where(phi >= 0, z_c, np.inf)


def _free_motion_peak(chain: np.ndarray) -> float:
    """sup_{dt >= 0} p(0, dt): the largest output the chain reaches without input."""
    if free_motion_sign(chain[None, :], np.array([len(chain)]))[0] > 0 and (chain[1:] != 0).any():
        return np.inf
    r = len(chain)
    coeffs = [chain[k] / factorial(k - 1) for k in range(r - 1, 0, -1)]
    while coeffs and coeffs[0] == 0:
        coeffs = coeffs[1:]
    candidates = [0.0]
    if len(coeffs) > 1:
        candidates += [
            root.real
            for root in np.roots(coeffs)
            if abs(root.imag) <= 1e-9 * (1 + abs(root)) and root.real > 0
        ]
    return float(np.max(prediction_polynomial(chain, 0.0, np.array(candidates))))


def reentry_time_bound(
    derivatives: np.ndarray, relative_degree: np.ndarray, gamma: np.ndarray
) -> np.ndarray:
    """T_re,i: the longest the chain of row i can stay outside the admissible set (h > 0)
    under any pseudo input z_i <= z_c,i of :func:`corrective_pseudo_input` (0 where h <= 0).

    Theorem 3.2 states a finite re-entry time; its proof bounds it for r = 1 only, and for
    r = 2 its last phase S_3 (h > 0, h' < 0, z = 0 by (3.28)) lasts h/|h'|, unbounded where
    braking in S_2 has left h' ~ 0 (a double integrator pushed outward at +2 with
    gamma = -4 from h = 5 cm, h' = 0.3 m/s stalled 6 cm outside with h' = -2.5e-16 after
    10 s). The bounds below follow from one comparison: while z <= gamma on [t0, t], the
    iterated integrals (3.8) give h(t) <= p(gamma, t - t0) of (3.11).

    * r = 1, (3.21): z <= gamma while h > 0, so T_re = h0 / |gamma| (the proof's bound).
    * r >= 3: Phi >= h > 0 outside, so z <= gamma until h <= 0 and T_re is the first root
      t_gamma > 0 of p(gamma, t); it exists because p(gamma, 0) = h0 > 0 and the leading
      coefficient gamma / r! < 0.
    * r = 2, with N_2d split at the re-entry curve h' = -sqrt(2 |gamma| h) (the states that
      reach h = 0 even pushed outward at |gamma|): phase 1, above the curve, z <= gamma
      ends by t_gamma = (h0' + sqrt(h0'^2 + 2 |gamma| h0)) / |gamma| (the first root of
      p(gamma, t)), with h1 <= max_t p(gamma, t) = Phi0 of (3.13); phase 2, on or below the
      curve, z <= 0 keeps h' <= h1' <= -sqrt(2 |gamma| h1) while h falls, so the curve
      (rising as h falls) is never left, and h = 0 is reached after
      h1 / |h1'| <= sqrt(h1 / (2 |gamma|)). So T_re = h0 / |h0'| from below the curve and
      T_re = t_gamma + sqrt(Phi0 / (2 |gamma|)) from above it.

    At h = 0 the chain enters the invariant set (Phi = h = 0 with h' <= 0 for r = 2) and
    Theorem 3.1 keeps it there. The bounds hold for the I/O-linearized chain whenever the
    conditions hold (Assumption 3.1). Sampled time (sec. 3.2.2): z_c is decided at t_k and z
    held over the step (Assumption 3.6), so phase 1 may last one step into the region below
    the curve, where z <= gamma < 0 keeps it; the comparison is unchanged and the bound holds
    for the continuous trajectory (the first sample with h <= 0 comes at most T_A later).
    Robust rows (ch. 4) take z_c on the worst-instance chain h^(k) + Delta_h^(k),max: an
    instance above its own curve has the worst chain above it too (z <= gamma), one below
    it gets z <= 0 or less, so every instance re-enters within T_re of its own chain.
    CBF rows outside the admissible set carry the same recovery condition (:mod:`.barrier`).

    Args:
        derivatives: ``(l, r_max)`` integrator-chain states h^(k).
        relative_degree: ``(l,)`` relative degrees r_i.
        gamma: ``(l,)`` negative parameters gamma_i (or one for every row).
    """
    derivatives = np.asarray(derivatives, dtype=float)
    relative_degree = np.asarray(relative_degree)
    g = -np.broadcast_to(np.asarray(gamma, dtype=float), relative_degree.shape)  # |gamma|
    if not (g > 0).all():
        raise ValueError(f"gamma must be negative (gamma_i < 0), got {-g}")
    h = derivatives[:, 0]
    out = np.zeros(h.shape[0])
    outside = h > 0
    one = outside & (relative_degree == 1)
    out[one] = h[one] / g[one]
    two = outside & (relative_degree == 2)
    if two.any():
        h2, dh, g2 = h[two], derivatives[two, 1], g[two]
        below = (dh < 0) & (dh * dh >= 2.0 * g2 * h2)  # on or below the re-entry curve
        t_gamma = (dh + np.sqrt(dh * dh + 2.0 * g2 * h2)) / g2
        peak = h2 + np.maximum(dh, 0.0) ** 2 / (2.0 * g2)  # Phi of (3.13)
        with np.errstate(divide="ignore"):
            coast = np.where(below, h2 / np.abs(dh), 0.0)
        out[two] = np.where(below, coast, t_gamma + np.sqrt(peak / (2.0 * g2)))
    for i in np.flatnonzero(outside & (relative_degree >= 3)):
        chain = derivatives[i, : relative_degree[i]]
        r = len(chain)
        coeffs = [-g[i] / factorial(r)] + [chain[k] / factorial(k) for k in range(r - 1, -1, -1)]
        roots = np.roots(coeffs)
        # p changes sign on (0, inf), so a real positive root exists; a root where p only
        # touches zero (h = 0 reached, admissible) may carry round-off in its imaginary part.
        real = roots[(np.abs(roots.imag) <= 1e-6 * (1 + np.abs(roots))) & (roots.real > 0)]
        out[i] = real.real.min() if real.size else roots.real.max()
    return out
