"""Invariance functions, active set and corrective pseudo input (thesis sec. 3.1.3-3.1.5)."""

from __future__ import annotations

from math import factorial

import numpy as np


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
    non-negative real roots of dp/d(dt), a polynomial of degree r - 1.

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
            phi[i] = _invariance_function_general(
                derivatives[i, : relative_degree[i]], float(gamma[i])
            )
    return phi


def _invariance_function_general(chain: np.ndarray, gamma: float) -> float:
    r = len(chain)
    # dp/d(dt) = gamma dt^(r-1)/(r-1)! + sum_{k>=1} h^(k) dt^(k-1)/(k-1)!  (highest power first)
    coeffs = [gamma / factorial(r - 1)] + [chain[k] / factorial(k - 1) for k in range(r - 1, 0, -1)]
    roots = np.roots(coeffs)
    candidates = [0.0] + [
        root.real for root in roots if abs(root.imag) <= 1e-9 * (1 + abs(root)) and root.real > 0
    ]
    return float(np.max(prediction_polynomial(chain, gamma, np.array(candidates))))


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
    own (N_c, N_d).

    r >= 3: gamma_i unless Phi = 0 and the free motion never rises above zero
    (sup_t p(0, t) <= 0, N_c). (3.20)'s N_d -- z = 0 whenever the free motion eventually
    falls -- does not keep Phi from growing for r >= 3 (e.g. h' > 0 > h'': the output still
    rises under z = 0 and crosses zero), and in floating point Phi > 0 is where a state on the
    boundary of the invariant set lands, so N_d would leave such states uncorrected.
    """
    drift = free_motion_sign(derivatives, relative_degree)
    push = ((phi > 0) & (drift >= 0)) | ((phi == 0) & (drift > 0))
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
