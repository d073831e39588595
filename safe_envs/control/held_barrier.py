"""The sampled-time CBF condition of :mod:`.sampled_barrier`, row by row, compiled (numba):
(3.74) at t_k + T under a held pseudo input, and the search for the limit z^* below which
every held input is admissible.

One CBF row (relative degree 1 or 2, chain h, h' -- h' = 0 for r = 1) and a held z: the chain
at t_k + T by (3.58)-(3.59), the peak of h over the interval, B' - mu / B at t_k + T with B of
(3.71) / (3.72), and the stopping input z_0 = -h'/T. The filter evaluates these for every
CBF row at every projection (:class:`.sampled_barrier.HeldBarrierRows`) and, for a row whose
held input fails, at 321 probes and 3 x 32 split points (:func:`held_limits`); in numpy that
took ~1 ms per failing row, most of it array overhead on a few numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

_jit: Any = numba.njit(cache=True, nogil=True)  # (compiled functions are untyped to mypy)

#: the search for z^* after the probes: each round splits the bracket at SPLITS points,
#: ROUNDS rounds shrink it by 33^3 (about 3e-5)
SPLITS = 32
ROUNDS = 3
#: probes between an admissible input and the held one, over 2^-40 ... 1 of their distance
PROBES = 320
FRACTIONS = 2.0 ** np.linspace(-40.0, 0.0, PROBES + 1)  # ascending, ends at z itself
SPLIT_POINTS = np.arange(1, SPLITS + 1) / (SPLITS + 1)
#: doublings of the braking side of the bracket before a row is taken as beyond help
BRACKET_DOUBLINGS = 60


@_jit
def nan_maximum(x: float, y: float) -> float:
    """np.maximum for two floats (NaN propagates)."""
    if x != x or y != y:
        return math.nan
    return x if x >= y else y


@_jit
def excess_and_peak(
    h: float,
    dh: float,
    degree: int,
    z: float,
    mu: float,
    zeta_a: float,
    zeta_b: float,
    T: float,
) -> tuple[float, float]:
    """``(B'(t_k + T) - mu / B(t_k + T), peak of h over the interval)`` under z held; the
    excess is +inf where y_B = -h reaches 0 within the interval (or is not finite)."""
    second = degree == 2
    # (3.58)-(3.59): the chain at t_k + T (r = 1 rows: h' is z itself)
    h_end = h + dh * T + 0.5 * T * T * z if second else h + z * T
    dh_end = dh + z * T if second else z
    peak = nan_maximum(h, h_end)
    if second and dh > 0 and dh_end < 0:  # the approach turns inside the interval
        peak = nan_maximum(peak, h - dh**2 / (2.0 * z))
    if not peak < 0:
        return math.inf, peak
    y = -h_end  # > 0: h_end <= peak < 0
    dy = -dh_end
    if y * (1.0 + y) == 0.0:  # (underflow) B' is not finite
        return math.inf, peak
    slope = 1.0 / (y * (1.0 + y))  # -dB/dy_B
    log_barrier = math.log1p(1.0 / y)
    q = zeta_b * dy * dy
    gain = zeta_a * zeta_b * dy / (1.0 + q) if second else 0.0
    barrier = log_barrier + gain * dy
    kappa = 2.0 * gain / (1.0 + q)  # dB/dy_B', zero for r = 1 rows
    rate = -slope * dy - kappa * z  # B' = -s y_B' + kappa y_B'', y_B'' = -z
    excess = rate - mu / barrier if barrier != 0.0 else -math.inf
    if not math.isfinite(excess):
        return math.inf, peak
    return excess, peak


@_jit
def stopping_input(dh: float, degree: int, T: float) -> float:
    """z_0 = -h'/T (r = 2), which stops the approach at t_k + T; 0 for r = 1."""
    return -dh / T if degree == 2 else 0.0


@_jit
def held_admissible(
    h: float,
    dh: float,
    degree: int,
    z: float,
    mu: float,
    zeta_a: float,
    zeta_b: float,
    T: float,
) -> bool:
    """(3.74) at t_k + T under z held, or braking at least to the stopping input with y_B
    positive throughout (see :mod:`.sampled_barrier`)."""
    excess, peak = excess_and_peak(h, dh, degree, z, mu, zeta_a, zeta_b, T)
    return excess <= 0 or (z <= stopping_input(dh, degree, T) and peak < 0)


@_jit
def held_rows(
    h: np.ndarray,
    dh: np.ndarray,
    degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
    excess: np.ndarray,
    admissible: np.ndarray,
) -> None:
    """The excess of :func:`excess_and_peak` and :func:`held_admissible` of every row."""
    for i in range(h.shape[0]):
        e, peak = excess_and_peak(h[i], dh[i], degree[i], z[i], mu[i], zeta_a[i], zeta_b[i], T)
        excess[i] = e
        admissible[i] = e <= 0 or (z[i] <= stopping_input(dh[i], degree[i], T) and peak < 0)


@_jit
def _power_of_two_above(span: float) -> float:
    """The least power of two >= ``span`` (0 where ``span`` is 0)."""
    if not span > 0:
        return 0.0
    return 2.0 ** math.ceil(math.log2(span))


@_jit
def _limit_between(
    h: float,
    dh: float,
    degree: int,
    mu: float,
    zeta_a: float,
    zeta_b: float,
    T: float,
    low: float,
    span: float,
    fractions: np.ndarray,
    splits: np.ndarray,
) -> float:
    """The admissible z^* below the first inadmissible probe of ``low + span 2^-j``, then
    ROUNDS rounds of SPLITS points each between it and the probe below (see
    :func:`.sampled_barrier.held_pseudo_input_limit`)."""
    n = fractions.shape[0]
    first = n - 1  # the bracket ends at the top probe (z itself when span = z - z_0)
    for j in range(n - 1):
        if not held_admissible(h, dh, degree, low + span * fractions[j], mu, zeta_a, zeta_b, T):
            first = j
            break
    high = low + span * fractions[first]
    if first > 0:
        low = low + span * fractions[first - 1]
    k = splits.shape[0]
    for _ in range(ROUNDS):
        width = high - low
        first_bad = k
        for j in range(k):
            point = low + width * splits[j]
            if not held_admissible(h, dh, degree, point, mu, zeta_a, zeta_b, T):
                first_bad = j
                break
        new_low = low + width * splits[first_bad - 1] if first_bad > 0 else low
        new_high = low + width * splits[first_bad] if first_bad < k else high
        low, high = new_low, new_high
    return low


@_jit
def held_limits(
    h: np.ndarray,
    dh: np.ndarray,
    degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
    fractions: np.ndarray,
    splits: np.ndarray,
    z_star: np.ndarray,
    found: np.ndarray,
) -> None:
    """z^* and ``found`` of every row (:func:`.sampled_barrier.held_pseudo_input_limit`)."""
    for i in range(h.shape[0]):
        args = (h[i], dh[i], degree[i])
        params = (mu[i], zeta_a[i], zeta_b[i], T)
        stop = min(stopping_input(dh[i], degree[i], T), z[i])
        low = stop
        ok = held_admissible(*args, low, *params)
        scale = max(abs(z[i] - stop), 1.0)
        for _ in range(BRACKET_DOUBLINGS):
            if ok:
                break
            low = stop - scale
            scale *= 2.0
            ok = held_admissible(*args, low, *params)
        limit = _limit_between(
            *args, *params, low, _power_of_two_above(z[i] - low), fractions, splits
        )
        # A gap of inadmissible values narrower than the probes' spacing at z can leave the
        # row's grid's first failure above z: then the probes up to z itself decide.
        if limit >= z[i]:
            limit = _limit_between(*args, *params, low, z[i] - low, fractions, splits)
        z_star[i] = limit
        found[i] = ok


__all__ = [
    "excess_and_peak",
    "held_admissible",
    "held_limits",
    "held_rows",
    "nan_maximum",
    "stopping_input",
]
