"""The filter's compiled fast path: one call of :class:`~.corrective.CorrectiveControl`, or a
batch of N calls, for the common rows, in one numba kernel.

What it covers (``supported``): exact rows (no uncertainty bounds) of relative degree 1 or 2,
every row invariance or every row CBF, no boundedness condition; continuous-time invariance
control (sec. 3.1), sampled-time invariance control with Algorithm 1 and rows with rates
(sec. 3.2.2), and CBF control (sec. 3.3) -- in sampled time where the projected input, held
over the interval, keeps every row's (3.74) at t_k + T (:mod:`.sampled_barrier`; a row that
needs a limit z_i <= z^*_i sends the env to the general path) -- with identity or weighted
cost and optional input bounds. Per env it computes what the general path computes -- Phi_i
(3.13), the active set (3.29) or Algorithm 1's B_max (3.52), z_c of (3.16) / (3.53), the CBF
conditions (3.74) -- and projects with the analytic solution (3.38), accepted under the same
KKT check as :class:`~.projection.Projector`. An env whose projection needs a QP backend (a
KKT check failed, dependent rows, the input bounds bind) or whose data are not finite leaves
the batch with status ``NEEDS_GENERAL``: :class:`~.corrective.CorrectiveControl` then runs it
through the general path, which has the QP backends, the fallbacks and the error messages.
The arithmetic is written in the same order as the general path's numpy code, so both give
the same input for the same rows (to rounding of the matrix products).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .held_barrier import held_admissible
from .held_barrier import nan_maximum as _maximum

#: per-env status: solved in the kernel, or handed to the general path
DONE, NEEDS_GENERAL = 0, 1
#: per-env projection path of a solved env
NOMINAL, ANALYTIC = 0, 1
#: modes
CONTINUOUS_INVARIANCE, SAMPLED_INVARIANCE, CONTINUOUS_BARRIER, SAMPLED_BARRIER = 0, 1, 2, 3
#: y_B floor of the barrier (as :mod:`.barrier`)
_Y_MIN = 1e-12
#: smallest squared sine between a violated row and the span of the others (in the W norm)
#: that the kernel's Cholesky solve takes: rounding grows by at most ~1 / _INDEPENDENT
_INDEPENDENT = 1e-3

_jit = numba.njit(cache=True, nogil=True)


@_jit
def invariance_value(h: float, dh: float, gamma: float) -> float:
    """Phi of (3.12) / (3.13): h - h'^2 / (2 gamma) while h' > 0, else h (r = 1: h' = 0)."""
    if dh > 0:
        return h - dh * dh / (2.0 * gamma)
    return h


@_jit
def corrective_value(phi: float, h: float, dh: float, gamma: float) -> float:
    """z_c of (3.16)-(3.28) for r <= 2 with the re-entry split of
    :func:`.invariance.corrective_pseudo_input`; +inf where Phi < 0."""
    if not phi >= 0:
        return math.inf
    drift = dh if dh != 0 else h  # (3.17), (3.20): the sign of the free motion
    sign = 1.0 if drift > 0 else (-1.0 if drift < 0 else 0.0)
    push = (phi > 0 and sign >= 0) or (phi == 0 and sign > 0)
    if h > 0 and dh * dh < -2.0 * gamma * h:
        push = True
    return gamma if push else 0.0


@_jit
def adapted_value(h: float, dh: float, degree: int, dt: float, width: int) -> float:
    """gamma_hat of (3.55) for a row with Phi[k] < 0 (:func:`.sampled.adapted_gamma`)."""
    if width == 1 or degree == 1:
        return -h / dt
    if dh > 0:
        return dh * dh / (2.0 * min(h, -1e-300))
    return -dh / dt


@_jit
def interval_peak(
    h: float, dh: float, degree: int, gamma: float, z: float, dt: float, phi: float, width: int
) -> float:
    """Phi^max over [t_k, t_k + T] under constant z (Lemma 3.6, (3.60)-(3.62))."""
    if width == 1:
        return _maximum(phi, h + dt * z)
    if degree == 2:
        h_next = h + dt * dh + (0.5 * dt * dt) * z
        dh_next = dh + dt * z
    else:
        h_next = h + dt * dh + dt * z
        dh_next = 0.0
    if dh_next > 0:
        phi_next = h_next - dh_next * dh_next / (2.0 * gamma)
    else:
        phi_next = h_next
    peak = _maximum(phi, phi_next)
    if dh > 0 and dh_next < 0:
        peak = _maximum(peak, h - dh * dh / (2.0 * z))
    return peak


@_jit
def _tolerance(G: np.ndarray, g: np.ndarray, k: int, u: np.ndarray, tol: float) -> float:
    """tolerance (1 + |g| + |G| |u|) of condition k (:meth:`.projection.Projector._tolerances`)."""
    total = 0.0
    for j in range(u.shape[0]):
        total += abs(G[k, j]) * abs(u[j])
    return tol * (1.0 + abs(g[k]) + total)


@_jit
def _residual(G: np.ndarray, g: np.ndarray, k: int, u: np.ndarray) -> float:
    total = 0.0
    for j in range(u.shape[0]):
        total += G[k, j] * u[j]
    return total - g[k]


@_jit
def _within_bounds(u: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float) -> bool:
    for j in range(lower.shape[0]):
        if not (u[j] >= lower[j] - tol and u[j] <= upper[j] + tol):
            return False
    return True


@_jit
def _admissible(
    G: np.ndarray,
    g: np.ndarray,
    count: int,
    u: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
) -> bool:
    for j in range(u.shape[0]):
        if not math.isfinite(u[j]):
            return False
    for k in range(count):
        if _residual(G, g, k, u) > _tolerance(G, g, k, u, tol):
            return False
    return _within_bounds(u, lower, upper, tol)


@_jit
def project(
    u_no: np.ndarray,
    G: np.ndarray,
    g: np.ndarray,
    count: int,
    w_wt: np.ndarray,
    weighted: bool,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
    analytic: bool,
    u: np.ndarray,
    violated: np.ndarray,
    work: np.ndarray,
) -> int:
    """The projection of ``u_no`` onto the first ``count`` conditions G u <= g: NOMINAL
    (no condition violated, within bounds), ANALYTIC ((3.38) on the violated rows, KKT
    checked as :meth:`.projection.Projector._analytic`), or -1 (the general path's QP is
    needed, or the data are not finite). ``u`` receives the input, ``violated`` the mask of
    the conditions ``u_no`` violates; ``work`` is scratch of shape (>= m + 3, >= m).
    """
    m = u_no.shape[0]
    n_violated = 0
    for k in range(count):
        residual = _residual(G, g, k, u_no)
        if not math.isfinite(residual):
            return -1
        violated[k] = residual > _tolerance(G, g, k, u_no, tol)
        if violated[k]:
            n_violated += 1
    if n_violated == 0:
        if not _within_bounds(u_no, lower, upper, tol):
            return -1
        for j in range(m):
            u[j] = u_no[j]
        return NOMINAL
    if not analytic or n_violated > m:
        return -1
    # rows of the violated conditions: index in work[m + 2], W W^T rows in work[:n]
    index = work[m + 2]
    n = 0
    for k in range(count):
        if violated[k]:
            index[n] = k
            n += 1
    wrows = work[:n]
    for p in range(n):
        k = int(index[p])
        for i in range(m):
            if weighted:
                total = 0.0
                for j in range(m):
                    total += w_wt[i, j] * G[k, j]
                wrows[p, i] = total
            else:
                wrows[p, i] = G[k, i]
    if n == 1:
        k = int(index[0])
        curvature = 0.0
        for j in range(m):
            curvature += G[k, j] * wrows[0, j]
        if not curvature > 0.0:
            return -1
        step = _residual(G, g, k, u_no) / curvature
        for j in range(m):
            u[j] = u_no[j] - wrows[0, j] * step
    else:
        # Cholesky solve of the Gram system (A W W^T A^T) lambda = A u_no - g_A. Rows nearly
        # in the span of the others (a pivot below _INDEPENDENT of its row's own W-norm) go
        # to the general path and its pivoted QR: there the rounding of the solve grows with
        # the Gram's condition, and two orders of the same sums need not agree.
        gram = np.empty((n, n))
        rhs = np.empty(n)
        for p in range(n):
            kp = int(index[p])
            rhs[p] = _residual(G, g, kp, u_no)
            for q in range(n):
                kq = int(index[q])
                total = 0.0
                for j in range(m):
                    total += wrows[p, j] * G[kq, j]
                gram[p, q] = total
        for p in range(n):
            diagonal = gram[p, p]
            for s in range(p):
                diagonal -= gram[p, s] * gram[p, s]
            if not diagonal > _INDEPENDENT * gram[p, p]:
                return -1
            gram[p, p] = math.sqrt(diagonal)
            for q in range(p + 1, n):
                total = gram[q, p]
                for s in range(p):
                    total -= gram[q, s] * gram[p, s]
                gram[q, p] = total / gram[p, p]
        for p in range(n):  # L y = rhs
            total = rhs[p]
            for s in range(p):
                total -= gram[p, s] * rhs[s]
            rhs[p] = total / gram[p, p]
        for p in range(n - 1, -1, -1):  # L^T lambda = y
            total = rhs[p]
            for s in range(p + 1, n):
                total -= gram[s, p] * rhs[s]
            rhs[p] = total / gram[p, p]
        smallest, largest = rhs[0], abs(rhs[0])
        for p in range(1, n):
            smallest = min(smallest, rhs[p])
            largest = max(largest, abs(rhs[p]))
        if smallest < 0 and smallest < -1e-12 * (1.0 + largest):
            return -1
        for j in range(m):
            total = 0.0
            for p in range(n):
                total += wrows[p, j] * rhs[p]
            u[j] = u_no[j] - total
    if not _admissible(G, g, count, u, lower, upper, tol):
        return -1
    return ANALYTIC


@_jit
def _pseudo_input(
    a: np.ndarray,
    b: np.ndarray,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
    has_rates: bool,
    u: np.ndarray,
    i: int,
    T: float,
) -> float:
    """z_i = a_i u + b_i of row i under u; for a row with a rate, the larger of z at t_k
    and at t_k + T (Phi^max and (3.74) grow with z)."""
    m = u.shape[0]
    z = 0.0
    for j in range(m):
        z += a[i, j] * u[j]
    z += b[i]
    if has_rates:
        moving = rate_b[i] != 0
        rate = 0.0
        for j in range(m):
            rate += rate_a[i, j] * u[j]
            moving = moving or rate_a[i, j] != 0
        if moving:
            z = _maximum(z, z + T * (rate + rate_b[i]))
    return z


@_jit
def _filter_one(
    mode: int,
    u_no: np.ndarray,
    d: np.ndarray,
    degree: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
    has_rates: bool,
    gamma: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
    w_wt: np.ndarray,
    weighted: bool,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
    analytic: bool,
    u: np.ndarray,
    active: np.ndarray,
    values: np.ndarray,
    outside: np.ndarray,
    G: np.ndarray,
    g: np.ndarray,
    violated: np.ndarray,
    work: np.ndarray,
    z_c: np.ndarray,
) -> tuple[int, int, int]:
    """One env: ``(status, path, projections)``; fills u, active, values, outside.

    Continuous-time invariance control: z_i <= z_c,i (3.16) for the rows of the active set
    (3.29); sampled time: Algorithm 1, B_max grown by the extended active set (3.52) with
    z_c,i of (3.53) (both ends of the interval for rows with rates); CBF control: (3.74) for
    every row, the recovery condition (3.16) for rows outside. ``G``, ``g``, ``violated``,
    ``work`` and ``z_c`` are scratch.
    """
    count, width = d.shape[0], d.shape[1]
    m = u_no.shape[0]
    for j in range(m):
        if not math.isfinite(u_no[j]):
            return NEEDS_GENERAL, NOMINAL, 0
    peak = -math.inf
    for i in range(count):
        outside[i] = False
        active[i] = False
    if mode == CONTINUOUS_BARRIER or mode == SAMPLED_BARRIER:
        for i in range(count):
            h = d[i, 0]
            if not math.isfinite(h):
                return NEEDS_GENERAL, NOMINAL, 0
            y = max(-h, _Y_MIN)
            inverse = 1.0 / y
            slope = inverse / (1.0 + y)
            log_barrier = math.log1p(inverse)
            if h >= 0:  # outside: the invariance recovery condition (3.16)
                dh = d[i, 1] if width > 1 else 0.0
                phi = invariance_value(h, dh, gamma[i]) if width > 1 else h
                zc = corrective_value(max(phi, 0.0), h, dh, gamma[i])
                for j in range(m):
                    G[i, j] = a[i, j]
                g[i] = zc - b[i]
                values[i] = math.inf
                outside[i] = True
            elif width == 1:
                for j in range(m):
                    G[i, j] = a[i, j]
                g[i] = mu[i] / (log_barrier * slope) - b[i]
                values[i] = log_barrier
            else:
                dy = -d[i, 1]
                gain = zeta_a[i] * zeta_b[i] * dy / (1.0 + zeta_b[i] * dy * dy)
                barrier = log_barrier + gain * dy
                rate = mu[i] / barrier
                if degree[i] == 1:
                    for j in range(m):
                        G[i, j] = a[i, j]
                    g[i] = rate / slope - b[i]
                else:
                    kappa = 2.0 * gain / (1.0 + zeta_b[i] * dy * dy)
                    for j in range(m):
                        G[i, j] = -kappa * a[i, j]
                    g[i] = rate + slope * dy + kappa * b[i]
                values[i] = barrier
        path = project(
            u_no, G, g, count, w_wt, weighted, lower, upper, tol, analytic, u, violated, work
        )
        if path < 0:
            return NEEDS_GENERAL, NOMINAL, 0
        for i in range(count):
            active[i] = violated[i] or outside[i]
        if mode == SAMPLED_BARRIER:
            # (3.74) held at t_k + T (sec. sampled_barrier): where a row's held input is
            # not admissible, the general path limits it and projects again.
            for i in range(count):
                if outside[i]:
                    continue
                z = _pseudo_input(a, b, rate_a, rate_b, has_rates, u, i, T)
                dh = d[i, 1] if width > 1 else 0.0
                if not held_admissible(d[i, 0], dh, degree[i], z, mu[i], zeta_a[i], zeta_b[i], T):
                    return NEEDS_GENERAL, NOMINAL, 0
        return DONE, path, 1
    # invariance rows: Phi_i (3.12) / (3.13)
    for i in range(count):
        dh = d[i, 1] if width > 1 else 0.0
        phi = invariance_value(d[i, 0], dh, gamma[i]) if width > 1 else d[i, 0]
        if not (math.isfinite(phi) or phi == -math.inf):
            return NEEDS_GENERAL, NOMINAL, 0
        values[i] = phi
        peak = max(peak, phi)
    if mode == CONTINUOUS_INVARIANCE:
        if peak < 0 and _within_bounds(u_no, lower, upper, tol):
            for j in range(m):
                u[j] = u_no[j]
            return DONE, NOMINAL, 0
        n = 0
        for i in range(count):
            if values[i] >= 0:
                active[i] = True
                dh = d[i, 1] if width > 1 else 0.0
                zc = corrective_value(values[i], d[i, 0], dh, gamma[i])
                for j in range(m):
                    G[n, j] = a[i, j]
                g[n] = zc - b[i]
                n += 1
        path = project(
            u_no, G, g, n, w_wt, weighted, lower, upper, tol, analytic, u, violated, work
        )
        if path < 0:
            return NEEDS_GENERAL, NOMINAL, 0
        return DONE, path, 1
    # Algorithm 1 (sec. 3.2.2): grow B_max until the extended active set (3.52) lies in it
    if not _within_bounds(u_no, lower, upper, tol):
        return NEEDS_GENERAL, NOMINAL, 0
    for j in range(m):
        u[j] = u_no[j]
    path, projections = NOMINAL, 0
    while True:
        top = -math.inf
        grew = False
        for i in range(count):
            if active[i]:
                continue
            z = _pseudo_input(a, b, rate_a, rate_b, has_rates, u, i, T)
            dh = d[i, 1] if width > 1 else 0.0
            peak_i = interval_peak(d[i, 0], dh, degree[i], gamma[i], z, T, values[i], width)
            if not (peak_i < math.inf):  # NaN or +inf: the general path names the cause
                return NEEDS_GENERAL, NOMINAL, 0
            top = max(top, peak_i)
            if peak_i >= 0:
                active[i] = True
                grew = True
                if values[i] < 0:
                    z_c[i] = adapted_value(d[i, 0], dh, degree[i], T, width)
                else:
                    z_c[i] = corrective_value(values[i], d[i, 0], dh, gamma[i])
        if not grew:
            return DONE, path, projections
        # (3.57): z_i <= z_c,i for i in B_max, at t_k and (rows with rates) at t_k + T
        n = 0
        for i in range(count):
            if active[i]:
                for j in range(m):
                    G[n, j] = a[i, j]
                g[n] = z_c[i] - b[i]
                n += 1
        if has_rates:
            for i in range(count):
                if not active[i]:
                    continue
                moving = rate_b[i] != 0
                for j in range(m):
                    moving = moving or rate_a[i, j] != 0
                if moving:
                    for j in range(m):
                        G[n, j] = a[i, j] + T * rate_a[i, j]
                    g[n] = z_c[i] - b[i] - T * rate_b[i]
                    n += 1
        path = project(
            u_no, G, g, n, w_wt, weighted, lower, upper, tol, analytic, u, violated, work
        )
        if path < 0:
            return NEEDS_GENERAL, NOMINAL, 0
        projections += 1


@_jit
def filter_rows(
    mode: int,
    u_no: np.ndarray,
    d: np.ndarray,
    degree: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
    has_rates: bool,
    gamma: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
    w_wt: np.ndarray,
    weighted: bool,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
    analytic: bool,
    u: np.ndarray,
    active: np.ndarray,
    values: np.ndarray,
    outside: np.ndarray,
    correction: np.ndarray,
    status: np.ndarray,
    path: np.ndarray,
    projections: np.ndarray,
) -> None:
    """N filter calls: ``u_no`` (N, m), ``d`` (N, l, w), ``a`` (N, l, m), ``b`` (N, l),
    ``rate_a`` / ``rate_b`` (N, l, m) / (N, l) when ``has_rates``; the per-row parameters
    ``degree``, ``gamma``, ``mu``, ``zeta_a``, ``zeta_b`` (l,) are shared by the batch. The
    outputs ``u`` (N, m), ``active``, ``values``, ``outside`` (N, l), ``status``, ``path``,
    ``projections`` (N,) and ``correction`` (N,), ||u_safe - u_nominal|| (0 where the
    nominal input stands), are filled per env."""
    N, count = d.shape[0], d.shape[1]
    m = u_no.shape[1]
    rows = 2 * count + 1
    G = np.empty((rows, m))
    g = np.empty(rows)
    violated = np.empty(rows, dtype=np.bool_)
    work = np.empty((m + 3, max(m, rows)))
    z_c = np.empty(max(count, 1))
    for e in range(N):
        s, p, k = _filter_one(
            mode,
            u_no[e],
            d[e],
            degree,
            a[e],
            b[e],
            rate_a[e] if has_rates else rate_a[0],
            rate_b[e] if has_rates else rate_b[0],
            has_rates,
            gamma,
            mu,
            zeta_a,
            zeta_b,
            T,
            w_wt,
            weighted,
            lower,
            upper,
            tol,
            analytic,
            u[e],
            active[e],
            values[e],
            outside[e],
            G,
            g,
            violated,
            work,
            z_c,
        )
        status[e], path[e], projections[e] = s, p, k
        total = 0.0
        if s == DONE and p != NOMINAL:
            for j in range(m):
                diff = u[e, j] - u_no[e, j]
                total += diff * diff
        correction[e] = math.sqrt(total)
