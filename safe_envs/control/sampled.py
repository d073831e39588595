"""Sampled-time invariance control with chattering reduction (thesis sec. 3.2.2).

Under Assumption 3.6 the pseudo input z_i = a_i u + b_i is constant over a sampling interval
of length T, so the integrator chain moves exactly by (3.58)-(3.59). From that follow

* the largest invariance function value over the interval, Phi_i^max(z_i) (Lemma 3.6),
  which defines the extended active set B_act,chat (3.52);
* the adapted parameter gamma_hat_i with Phi_i^max(gamma_hat_i) <= 0 (3.55), used for
  constraints that are not yet active but would become active during the interval (3.54).

Where z_i is not constant (a sphere with a moving centre: Theorem 3.5 needs the conditions for
every a_i, b_i of the interval, Lemma 3.7's S_a, S_b, (3.57)), rows carry its rate under the
held input; the filters then evaluate Phi_i^max with the larger of z_i at t_k and at t_k + T
(Phi^max increases with z) and hold the condition at both ends.

For r = 2 gamma_hat follows the refined rule stated before Table 3.2, which names two cases:
(1) gamma_hat with Phi_i[k] = 0 when evaluated with gamma_hat, i.e. the braking parabola that
just touches y = 0, gamma_hat = y'^2 / (2 y); it exists only while y' > 0; (2) gamma_hat that
brings y' to zero within the step, -y'/T, so that z = 0 suffices from the next step on.
Here case (1) is used while y' > 0 and case (2) while y' <= 0. The text's "minimal value of
both" taken literally brakes with -y'/T far from the bound (an input jump of ~10^3 in the
double-integrator test, and stop-and-go chattering), and the larger of the two violates the
bound whenever the parabola's peak lies inside the step (y' T >= 2|y| gives
y[k+1] = y + T y'/2 >= 0); the rule used here is never worse than either and keeps y <= 0
exactly under Assumption 3.6.

For r = 1, Phi = h is linear over the interval and gamma_hat = -h/T. For r >= 3 the chain is
propagated with (3.59); Phi^max = max(Phi[k], Phi[k+1], max of h over the step), which is exact
because Phi can only peak inside the step where it equals h (its rate is
(z - gamma) s*^(r-1)/(r-1)! > 0 while the maximizing horizon s* > 0); gamma_hat is found by
bisection on Phi^max, which increases monotonically with z (both row by row, compiled:
:mod:`.high_degree`).

The adapted value satisfies Phi^max(gamma_hat) <= 0 (3.55 with equality for the parabola and
for r = 1 and r >= 3; the -y'/T case for y' <= 0 brakes less than needed for equality, and is
>= 0, unlike (3.55)'s gamma_hat < 0: there the output already falls and may keep falling).

Rows outside the admissible set (Phi_i[k] >= h_i > 0) get z_c,i of (3.16) with the re-entry
split of :func:`.invariance.corrective_pseudo_input`; held over the step it keeps the
re-entry bound of :func:`.invariance.reentry_time_bound` (a step of gamma that crosses the
re-entry curve leaves the state below it).
"""

from __future__ import annotations

from math import factorial

import numpy as np

from .high_degree import adapted_gamma_row, max_invariance_row
from .invariance import invariance_function


def propagate_chain(
    derivatives: np.ndarray, relative_degree: np.ndarray, z: np.ndarray, dt: float
) -> np.ndarray:
    """Chain states at t + T under constant pseudo input z, (3.58)-(3.59)."""
    out = np.zeros_like(derivatives)
    width = derivatives.shape[1]
    for k in range(width):
        total = np.zeros(derivatives.shape[0])
        for j in range(width - k + 1):
            order = k + j
            term = np.where(
                order < relative_degree,
                derivatives[:, min(order, width - 1)],
                np.where(order == relative_degree, z, 0.0),
            )
            total = total + term * dt**j / factorial(j)
        out[:, k] = np.where(k < relative_degree, total, 0.0)
    return out


def max_invariance_over_interval(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    gamma: np.ndarray,
    z: np.ndarray,
    dt: float,
    phi_now: np.ndarray,
) -> np.ndarray:
    """Phi_i^max: the largest Phi_i over [t_k, t_k + T] under constant z (Lemma 3.6).

    r = 1: max(h, h + T z). r = 2: Phi is monotone on each arc of constant sign of h', so the
    maximum lies at t_k, at t_k + T or where h' falls through zero (value h - h'^2/(2 z)).
    r >= 3: row by row, :func:`.high_degree.max_invariance_row`.
    """
    h = derivatives[:, 0]
    if derivatives.shape[1] == 1:  # every row has r = 1
        return np.maximum(phi_now, h + dt * z)
    if derivatives.shape[1] > 2 and relative_degree.min() >= 3:
        return np.array(
            [
                max_invariance_row(
                    np.ascontiguousarray(derivatives[i, :r], dtype=float),
                    float(gamma[i]),
                    float(z[i]),
                    dt,
                    float(phi_now[i]),
                )
                for i, r in enumerate(relative_degree)
            ]
        )
    if derivatives.shape[1] > 2:
        chain = propagate_chain(derivatives, relative_degree, z, dt)
        dh_next = chain[:, 1]
        phi_next = invariance_function(chain, relative_degree, gamma)
    else:
        # (3.60)-(3.62) for r = 2 rows; r = 1 rows have h' = 0 in the table and move by T z.
        dh = derivatives[:, 1]
        if relative_degree.min() == 2:
            h_next = h + dt * dh + (0.5 * dt * dt) * z
            dh_next = dh + dt * z
        else:
            two = relative_degree == 2
            h_next = h + dt * dh + np.where(two, 0.5 * dt * dt, dt) * z
            dh_next = np.where(two, dh + dt * z, 0.0)
        phi_next = np.where(dh_next > 0, h_next - dh_next * dh_next / (2.0 * gamma), h_next)
    phi_max = np.maximum(phi_now, phi_next)
    if derivatives.shape[1] > 2:
        # By the envelope theorem Phi can peak inside the step only where Phi = h, so the
        # output's own maximum over the step completes the bound for every r.
        for i in np.flatnonzero(relative_degree >= 3):
            chain = np.ascontiguousarray(derivatives[i, : relative_degree[i]], dtype=float)
            phi_max[i] = max_invariance_row(
                chain, float(gamma[i]), float(z[i]), dt, float(phi_now[i])
            )
    # h' falling through zero inside the step, for r = 2 rows (r = 1 rows have h' = 0 in the
    # table; r >= 3 rows are covered by their output peak above).
    dh = derivatives[:, 1]
    crossing = (dh > 0) & (dh_next < 0)
    if derivatives.shape[1] > 2:
        crossing &= relative_degree == 2
    if crossing.any():
        peak = h[crossing] - dh[crossing] ** 2 / (2.0 * z[crossing])
        phi_max[crossing] = np.maximum(phi_max[crossing], peak)
    return phi_max


def adapted_gamma(
    derivatives: np.ndarray, relative_degree: np.ndarray, gamma: np.ndarray, dt: float
) -> np.ndarray:
    """gamma_hat_i with Phi_i^max(gamma_hat_i) <= 0, (3.55), for rows with Phi_i[k] < 0."""
    h = derivatives[:, 0]
    if derivatives.shape[1] == 1:  # every row has r = 1
        return -h / dt
    dh = derivatives[:, 1]
    hh = np.minimum(h, -1e-300)  # Phi[k] < 0 implies h < 0
    out = np.where(dh > 0, dh * dh / (2.0 * hh), -dh / dt)
    if relative_degree.min() == 1:
        out = np.where(relative_degree == 1, -h / dt, out)
    if derivatives.shape[1] > 2:
        for i in np.flatnonzero(relative_degree >= 3):
            chain = np.ascontiguousarray(derivatives[i, : relative_degree[i]], dtype=float)
            out[i] = adapted_gamma_row(chain, float(gamma[i]), dt)
    return out
