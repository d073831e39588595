"""Control-barrier-function conditions (thesis sec. 3.3), in the h <= 0 convention of the API.

The barrier uses y_B = -h (3.65). For relative degree 1 the CBF is (3.71),
B = -ln(y_B / (1 + y_B)); for relative degree 2 it is (3.72),
B = -ln(y_B / (1 + y_B)) + zeta_a zeta_b y_B'^2 / (1 + zeta_b y_B'^2). The condition (3.74),
B' = a_B u + b_B <= mu / B, is linear in u (3.70).

Outside the admissible set (y_B <= 0) a CBF is undefined. There the row falls back to the
invariance-control recovery condition h^(r) <= z_c of (3.16), which steers the state back into
the admissible set in finite time (Theorem 3.2); the report flags these rows as outside.
Rows inside but within 1e-12 of the bound use y_B = 1e-12 so that the barrier's slope
1/(y_B (1 + y_B)) stays finite.
"""

from __future__ import annotations

import numpy as np

from .invariance import corrective_pseudo_input, invariance_function

_Y_MIN = 1e-12


def barrier_value(derivatives, relative_degree, zeta_a, zeta_b) -> np.ndarray:
    """B_i of (3.71) (r = 1) or (3.72) (r = 2); +inf outside the admissible set."""
    h = derivatives[:, 0]
    y = np.maximum(-h, _Y_MIN)
    value = np.log1p(1.0 / y)  # -ln(y / (1 + y))
    if derivatives.shape[1] > 1:  # the y' term vanishes for r = 1 rows (h' entry is zero)
        dy2 = derivatives[:, 1] ** 2
        value = value + zeta_a * zeta_b * dy2 / (1.0 + zeta_b * dy2)
    return np.where(h < 0, value, np.inf)


def barrier_conditions(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    gamma: np.ndarray,
):
    """Linear conditions G u <= g from (3.74) for every row.

    Returns ``(G, g, barrier, outside)``; ``outside`` marks rows outside the admissible set,
    which carry the invariance recovery condition instead (None when there are none).
    """
    if derivatives.shape[1] > 2 and (relative_degree > 2).any():
        raise ValueError(
            "CBF conditions are defined for relative degree 1 (3.71) and 2 (3.72); "
            "use invariance control for higher relative degrees (Remark 3.11)"
        )
    h = derivatives[:, 0]
    any_outside = h.max() >= 0
    y = np.maximum(-h, _Y_MIN)
    # The log-barrier's slope -dB/dy_B = 1 / (y (1 + y)) > 0 and the allowed rate mu / B.
    inverse = 1.0 / y
    slope = inverse / (1.0 + y)
    log_barrier = np.log1p(inverse)
    if derivatives.shape[1] == 1:
        # r = 1: B' = slope (a u + b), multiplied by 1/slope > 0 to keep the row well scaled.
        barrier = log_barrier
        G = a.copy()
        g = mu / (barrier * slope) - b
    else:
        # r = 2: B' = -slope y' + kappa y'' with kappa = 2 zeta_a zeta_b y'/(1 + zeta_b y'^2)^2,
        # y' = -h', y'' = -(a u + b). Rows with r = 1 have h' = 0, so kappa = 0 for them.
        dy = -derivatives[:, 1]
        gain = zeta_a * zeta_b * dy / (1.0 + zeta_b * dy * dy)  # zeta_a zeta_b y'/(1 + ...)
        barrier = log_barrier + gain * dy
        kappa = 2.0 * gain / (1.0 + zeta_b * dy * dy)
        rate = mu / barrier
        if relative_degree.min() == 2:
            G = (-kappa)[:, None] * a
            g = rate + slope * dy + kappa * b
        else:
            one = relative_degree == 1
            G = np.where(one, 1.0, -kappa)[:, None] * a
            g = np.where(one, rate / slope - b, rate + slope * dy + kappa * b)
    if not any_outside:
        return G, g, barrier, None
    outside = h >= 0
    phi = invariance_function(derivatives[outside], relative_degree[outside], gamma[outside])
    z_c = corrective_pseudo_input(
        np.maximum(phi, 0.0), derivatives[outside], relative_degree[outside], gamma[outside]
    )
    G[outside] = a[outside]
    g[outside] = z_c - b[outside]
    return G, g, np.where(outside, np.inf, barrier), outside
