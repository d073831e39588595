"""Control-barrier-function conditions (thesis sec. 3.3), in the h <= 0 convention of the API.

The barrier uses y_B = -h (3.65). For relative degree 1 the CBF is (3.71),
B = -ln(y_B / (1 + y_B)); for relative degree 2 it is (3.72),
B = -ln(y_B / (1 + y_B)) + zeta_a zeta_b y_B'^2 / (1 + zeta_b y_B'^2). The condition (3.74),
B' = a_B u + b_B <= mu / B, is linear in u (3.70).

Outside the admissible set (y_B <= 0) a CBF is undefined. There the row falls back to the
invariance-control recovery condition h^(r) <= z_c of (3.16), which steers the state back into
the admissible set within the time T_re of :func:`.invariance.reentry_time_bound` (Theorem
3.2, with (3.28)'s coasting set split at the re-entry curve so that r = 2 rows cannot stall
outside); the report flags these rows as outside.
Rows inside but within 1e-12 of the bound use y_B = 1e-12 so that the barrier's slope
1/(y_B (1 + y_B)) stays finite.
"""

from __future__ import annotations

import math

import numpy as np

from .invariance import corrective_pseudo_input, invariance_function
from .rows import UncertaintyBounds

_Y_MIN = 1e-12


def barrier_value(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    zeta_a: np.ndarray | float,
    zeta_b: np.ndarray | float,
) -> np.ndarray:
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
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


#: pieces of the range of y_B' for the r = 2 robust CBF conditions, two conditions each
Y_RATE_PIECES = 8


def uncertain_barrier_conditions(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    bounds: UncertaintyBounds,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    gamma: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Robust / probabilistic CBF conditions (4.18) / (4.25): G u + C |u| <= g.

    ``derivatives``, ``a``, ``b`` are the nominal rows and ``bounds`` their
    :class:`~.rows.UncertaintyBounds`. The true condition B'_true <= mu / B_true must hold for
    every instance within the bounds:

    * r = 1: B' = s(y)(a u + b) with s = 1/(y (1 + y)) and mu / (B s) increasing in y = -h, so
      the worst instance has y = -(h + Delta_h^max) (B + Delta_B^max of (4.18)), and
      a u + |Delta_a|^T |u| + b + Delta_b^max <= mu / (B s) at that y: one condition.
    * r = 2: B' = -s(y) y' - kappa(y') h'' with kappa = 2 zeta_a zeta_b y'/(1 + zeta_b y'^2)^2
      (see :func:`barrier_conditions`), y in [y_min, y_max], h'' in
      [a u + b + Delta_b^min - |Delta_a|^T |u|, a u + b + Delta_b^max + |Delta_a|^T |u|]. The
      drift -s y' and the gain kappa both depend on y', so the range of y' is cut into
      pieces (:func:`_rate_pieces`); on each, sup(-s y') is taken over the corners,
      B + Delta_B^max = B(y_min, max |y'|), and -kappa h'' is linear in kappa, so its sup is
      reached at one of the two extreme values kappa_e of kappa on the piece: one condition
      -kappa_e a u + |kappa_e| |Delta_a|^T |u| <= mu / B^max - sup(-s y') + kappa_e (b +
      Delta_b^min or Delta_b^max) per extreme and piece, each of the form (4.18) with
      Delta_a_B, Delta_b_B bounded by interval arithmetic (Lemma 4.1). Cutting the range
      keeps the coupling of drift and gain: one interval for both would demand
      sup(-s y') <= mu / B even where kappa can vanish, which no input achieves.

      Known limits, both near the robust bound: (1) y, y' and h'' are bounded independently,
      although one centre offset fixes all three; (2) the barrier's y'^2 term makes B' grow
      when an instance that already moves away accelerates away, so instances with y' of
      both signs ask for opposite inputs. The conditions can then admit no input (a strict
      xfail test holds a state where u = 0 satisfies every instance); the filter reports it
      and falls back. Measured in the sec. 4.5 example, alpha = 5: 1 of 5000 steps at
      T_A = 10 ms, 74 of 20000 at 1 ms (20 s); SafePointMass-v0 with an obstacle-seeking
      policy: 1 of 3600 steps; no constraint violated. Robust invariance control has neither
      gap.

    Rows whose worst instance is outside the admissible set (h + Delta_h^max >= 0) carry the
    invariance recovery condition on the robust chain, as in :func:`barrier_conditions`.
    Returns ``(G, C, g, barrier, outside, owner)``; ``owner[j]`` is the row of condition j
    (None when there is one condition per row).
    """
    robust = derivatives + bounds.derivative_max
    C = bounds.a_abs_max.copy()
    G, g, barrier, outside = barrier_conditions(
        robust, relative_degree, a, b + bounds.b_max, mu, zeta_a, zeta_b, gamma
    )
    # Rows of relative degree 2 with an uncertainty (exact rows keep their one condition).
    uncertain = (
        (bounds.derivative_max[:, :2] != 0).any(axis=1)
        | (bounds.derivative_min[:, :2] != 0).any(axis=1)
        | (bounds.a_abs_max != 0).any(axis=1)
        | (bounds.b_min != 0)
        | (bounds.b_max != 0)
    )
    second = (relative_degree == 2) & uncertain
    if outside is not None:
        second = second & ~outside
    if not second.any():
        return G, C, g, barrier, outside, None
    i = np.flatnonzero(second)
    y_lo = np.maximum(-robust[i, 0], _Y_MIN)
    y_hi = np.maximum(-(derivatives[i, 0] + bounds.derivative_min[i, 0]), y_lo)
    dy_lo = -(derivatives[i, 1] + bounds.derivative_max[i, 1])
    dy_hi = -(derivatives[i, 1] + bounds.derivative_min[i, 1])
    G_parts, C_parts, g_parts, counts = [], [], [], []
    barrier = barrier.copy()
    for j, row in enumerate(i):  # a few rows: the uncertain spheres of relative degree 2
        lo, hi = _rate_pieces(dy_lo[j], dy_hi[j], y_lo[j], mu[row], zeta_a[row])
        za, zb = zeta_a[row], zeta_b[row]
        s_hi = 1.0 / (y_lo[j] * (1.0 + y_lo[j]))
        s_lo = 1.0 / (y_hi[j] * (1.0 + y_hi[j]))
        drift = np.maximum.reduce([-s_hi * lo, -s_hi * hi, -s_lo * lo, -s_lo * hi])
        q = np.maximum(lo * lo, hi * hi)
        b_max_value = np.log1p(1.0 / y_lo[j]) + za * zb * q / (1.0 + zb * q)

        def kappa(
            v: np.ndarray | np.floating, za: float = za, zb: float = zb
        ) -> np.ndarray | np.floating:
            return 2.0 * za * zb * v / (1.0 + zb * v * v) ** 2

        peak = 1.0 / np.sqrt(3.0 * zb)  # kappa's extremes lie at +-1/sqrt(3 zeta_b)
        values = [kappa(lo), kappa(hi)]
        values.append(np.where((lo < peak) & (peak < hi), kappa(peak), values[0]))
        values.append(np.where((lo < -peak) & (-peak < hi), kappa(-peak), values[0]))
        extremes = np.concatenate([np.min(values, axis=0), np.max(values, axis=0)])
        rest = np.tile(mu[row] / b_max_value - drift, 2)
        b_side = np.where(extremes >= 0, b[row] + bounds.b_min[row], b[row] + bounds.b_max[row])
        G_parts.append(-extremes[:, None] * a[row])
        C_parts.append(np.abs(extremes)[:, None] * C[row])
        g_parts.append(rest + extremes * b_side)
        counts.append(extremes.shape[0])
        barrier[row] = b_max_value.max()
    keep = np.ones(G.shape[0], dtype=bool)
    keep[i] = False
    rows = np.concatenate([np.flatnonzero(keep), np.repeat(i, counts)])
    order = np.argsort(rows, kind="stable")
    G_all = np.concatenate([G[keep], *G_parts])[order]
    C_all = np.concatenate([C[keep], *C_parts])[order]
    g_all = np.concatenate([g[keep], *g_parts])[order]
    return G_all, C_all, g_all, barrier, outside, rows[order]


def _rate_pieces(
    low: float, high: float, y_min: float, mu: float, zeta_a: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pieces [lo, hi] of the range [low, high] of y_B' for :func:`uncertain_barrier_conditions`.

    ``Y_RATE_PIECES`` equal pieces, and where y_B' < 0 (approaching the bound: the drift -s y'
    is positive while the gain kappa vanishes with y') pieces that shrink geometrically toward
    y' = 0 until the last starts at -eps with s(y_min) eps = mu / (2 B_bound),
    B_bound = B(y_min) + zeta_a >= B: its drift leaves half of the allowed rate mu / B. Near the
    robust bound s grows like 1 / y, so equal pieces alone would leave no input there.
    """
    points = list(np.linspace(low, high, Y_RATE_PIECES + 1))
    if low < 0.0 < high or high <= 0.0:
        s_max = 1.0 / (y_min * (1.0 + y_min))
        eps = mu / (2.0 * s_max * (np.log1p(1.0 / y_min) + zeta_a))
        start = min(high, 0.0)
        if low < start - eps:
            # from low toward start - eps: |y' - start| shrinks by a constant ratio
            span = start - low
            ratio = (eps / span) ** (1.0 / Y_RATE_PIECES)
            points += list(start - span * ratio ** np.arange(1, Y_RATE_PIECES + 1))
    edges = np.unique(points)
    if edges.shape[0] == 1:
        return edges, edges
    return edges[:-1], edges[1:]


def coasting_deceleration(
    speed: float, mu: float, zeta_a: float, zeta_b: float, start: float = 10.0
) -> float:
    """The largest deceleration [m/s^2] the CBF condition (3.74) with the barrier (3.72) asks
    of a double integrator (input y_B'') that coasts (nominal input 0) toward its bound at
    ``speed`` from ``start`` away, while it brakes to 1 % of that speed: continuous time,
    unbounded input, the condition held with equality wherever coasting would break it.
    (Below that speed the state creeps on toward the bound, where the demand grows like
    1 / (2 zeta_a zeta_b y_B) at ever smaller speeds.)

    A design check of mu, zeta_a, zeta_b against an input limit: (3.69) takes the infimum
    over every u, and the barrier's gain 2 zeta_a zeta_b y'/(1 + zeta_b y'^2)^2 vanishes at
    high approach speeds, so the braking it asks for grows roughly like mu y'^2; where it
    exceeds the limit, the safety QP is infeasible and falls back (the multi-agent envs'
    ``filter_defaults``).
    """
    values = {"speed": speed, "mu": mu, "zeta_a": zeta_a, "zeta_b": zeta_b, "start": start}
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    y, dy = float(start), -float(speed)
    peak = 0.0
    for _ in range(1_000_000):
        slope = 1.0 / (y * (1.0 + y))
        gain = zeta_a * zeta_b * dy / (1.0 + zeta_b * dy * dy)
        kappa = 2.0 * gain / (1.0 + zeta_b * dy * dy)  # dB/dy_B'
        allowed = mu / (math.log1p(1.0 / y) + gain * dy) + slope * dy  # kappa y'' <= allowed
        ddy = allowed / kappa if allowed < 0.0 else 0.0  # kappa < 0 while approaching
        peak = max(peak, ddy)
        if dy > -0.01 * speed:
            break
        # steps short against the time to the bound and to a stop
        dt = min(1e-3, 1e-3 * y / -dy, 1e-2 * -dy / max(ddy, 1e-12))
        y = max(y + dy * dt + 0.5 * ddy * dt * dt, 1e-12)
        dy += ddy * dt
    return peak
