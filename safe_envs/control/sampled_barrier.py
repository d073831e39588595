"""CBF-based control in sampled time: the condition (3.74) held at the end of the interval.

The thesis derives CBF-based control in continuous time (sec. 3.3) and notes that it needs
no chattering reduction in sampled time. The condition (3.74) at t_k alone does not keep the
state inside, though: for a row of relative degree 2 at rest (y_B' = 0) the input gain of
(3.72), 2 zeta_a zeta_b y_B'/(1 + zeta_b y_B'^2)^2, vanishes, so the condition leaves the
input free, and a push held for the interval T can carry the state through the bound
(swarm_v0, a disc at rest 26 um from a wall under a full push for 10 ms: 0.22 mm through).

Here the input held over the interval is checked as Algorithm 1 checks invariance rows.
Under Assumption 3.6 (pseudo input z constant over [t_k, t_k + T]) the chain moves by
(3.58)-(3.59), and a held z is admissible for a row (:func:`admissible_held`) when

* y_B = -h stays positive over the whole interval (for r = 2 also where y_B' changes sign
  inside it), and
* (3.74) holds at t_k + T, B'(t_k + T) <= mu / B(t_k + T) with B of (3.71) / (3.72), unless
  z brakes at least as hard as the stopping input z_0 = -h'/T (then y_B' >= 0 at t_k + T,
  and the input 0 meets (3.74) there: a hard push away raises B' only through the y_B'^2
  term of (3.72)).

Then the next sampling instant has an input that meets (3.74) (z itself, or 0), inside the
input bounds when those contain it. Braking harder only lowers the state's path, so the
admissible held inputs of a row start at -inf and end at a limit z^* where pushing toward
the bound first fails (:func:`held_pseudo_input_limit`; further up a second admissible range
can follow, far out where the barrier's y_B'^2 term saturates, and is left out). Rows whose
held z is not admissible get the condition z_i <= z^*_i and the projection is repeated, as
B_max grows in Algorithm 1 (:class:`HeldBarrierRows`).
"""

from __future__ import annotations

import numpy as np

#: the search for z^* after the probes: each round splits the bracket at _SPLITS points at
#: once (one vectorized evaluation), _ROUNDS rounds shrink it by 33^3 (about 3e-5)
_SPLITS = 32
_ROUNDS = 3
#: probes between an admissible input and the held one, over 2^-40 ... 1 of their distance
_PROBES = 320
_FRACTIONS = 2.0 ** np.linspace(-40.0, 0.0, _PROBES + 1)  # ascending, ends at z itself
_SPLIT_POINTS = np.arange(1, _SPLITS + 1) / (_SPLITS + 1)
#: doublings of the braking side of the bracket before a row is taken as beyond help
_BRACKET_DOUBLINGS = 60


def held_chain(
    derivatives: np.ndarray, relative_degree: np.ndarray, z: np.ndarray, T: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, h', peak of h over the interval) at t_k + T under z held, (3.58)-(3.59).

    ``derivatives`` holds h (and h' for r = 2 rows; r = 1 rows have 0 there, their h' is z).
    """
    h = derivatives[:, 0]
    second = relative_degree == 2
    dh = derivatives[:, 1] if derivatives.shape[1] > 1 else np.zeros_like(h)
    h_end = np.where(second, h + dh * T + 0.5 * T * T * z, h + z * T)
    dh_end = np.where(second, dh + z * T, z)
    peak = np.maximum(h, h_end)
    # r = 2 rows whose approach turns inside the interval peak at h - h'^2 / (2 z).
    turns = second & (dh > 0) & (dh_end < 0)
    if turns.any():
        peak[turns] = np.maximum(peak[turns], h[turns] - dh[turns] ** 2 / (2.0 * z[turns]))
    return h_end, dh_end, peak


def end_excess(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> np.ndarray:
    """B'(t_k + T) - mu / B(t_k + T) under z held (<= 0: z is admissible for the row);
    +inf where y_B = -h reaches 0 within the interval."""
    return _excess_and_peak(derivatives, relative_degree, z, mu, zeta_a, zeta_b, T)[0]


def _excess_and_peak(
    D: np.ndarray,
    r: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`end_excess` and the peak of h over the interval, from one :func:`held_chain`."""
    h_end, dh_end, peak = held_chain(D, r, z, T)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        y = -h_end
        dy = -dh_end
        slope = 1.0 / (y * (1.0 + y))  # -dB/dy_B
        log_barrier = np.log1p(1.0 / y)
        q = zeta_b * dy * dy
        gain = np.where(r == 2, zeta_a * zeta_b * dy / (1.0 + q), 0.0)
        barrier = log_barrier + gain * dy
        kappa = 2.0 * gain / (1.0 + q)  # dB/dy_B', zero for r = 1 rows
        rate = -slope * dy - kappa * z  # B' = -s y_B' + kappa y_B'', y_B'' = -z
        excess = rate - mu / barrier
    return np.where((peak < 0) & np.isfinite(excess), excess, np.inf), peak


def stopping_pseudo_input(
    derivatives: np.ndarray, relative_degree: np.ndarray, T: float
) -> np.ndarray:
    """z_0 = -h'/T, which brings y_B' to zero at t_k + T (r = 1: z_0 = 0); B'(t_k + T) = 0
    there (the case (2) value of the adapted gamma in sampled invariance control,
    :mod:`.sampled`)."""
    if derivatives.shape[1] == 1:
        return np.zeros(derivatives.shape[0])
    return np.where(relative_degree == 2, -derivatives[:, 1] / T, 0.0)


def admissible_held(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> np.ndarray:
    """Whether each row's held ``z`` is admissible (see the module docstring)."""
    excess, peak = _excess_and_peak(derivatives, relative_degree, z, mu, zeta_a, zeta_b, T)
    return _admissible(excess, peak, z, stopping_pseudo_input(derivatives, relative_degree, T))


def _admissible(
    excess: np.ndarray, peak: np.ndarray, z: np.ndarray, stop: np.ndarray
) -> np.ndarray:
    """(3.74) at t_k + T, or braking to the stopping input with y_B positive throughout."""
    return (excess <= 0) | ((z <= stop) & (peak < 0))


def held_pseudo_input_limit(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(z_star, found)`` for rows whose held ``z`` is not admissible: the limit z^* < z
    below which every held input is admissible.

    From an admissible z_0 (the stopping input, or harder braking, doubling its distance),
    probes z_0 + (z - z_0) 2^-j, j from 40 to 0 in steps of 1/8, find the first one above
    z_0 that is not admissible, and three rounds of 32 points each between it and the probe
    below give z^* (admissible, below the boundary by at most 3e-6 of z - z_0). A range of
    inadmissible values narrower than a factor 2^(1/8) in z - z_0 could be passed over
    (:class:`HeldBarrierRows` lowers the limit when a later input falls into one). ``found``
    is False where no braking up to ~2^60 times the row's scale is admissible (not expected
    inside the admissible set)."""
    D, r = derivatives, relative_degree
    n = z.shape[0]

    def admissible(values: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return admissible_held(D[rows], r[rows], values, mu[rows], zeta_a[rows], zeta_b[rows], T)

    stop = np.minimum(stopping_pseudo_input(D, r, T), z)
    low = stop.copy()
    found = admissible(low, np.arange(n))
    scale = np.maximum(np.abs(z - stop), 1.0)
    for _ in range(_BRACKET_DOUBLINGS):
        if found.all():
            break
        left = np.flatnonzero(~found)
        low[left] = stop[left] - scale[left]
        scale[left] *= 2.0
        found[left] = admissible(low[left], left)
    z_star = _limit_between(D, r, low, _power_of_two_above(z - low), mu, zeta_a, zeta_b, T)
    # A gap of inadmissible values narrower than the probes' spacing at z can leave the
    # row's grid's first failure above z: then the probes up to z itself decide.
    beyond = z_star >= z
    if beyond.any():
        z_star[beyond] = _limit_between(
            D[beyond],
            r[beyond],
            low[beyond],
            z[beyond] - low[beyond],
            mu[beyond],
            zeta_a[beyond],
            zeta_b[beyond],
            T,
        )
    return z_star, found


def _power_of_two_above(span: np.ndarray) -> np.ndarray:
    """The least power of two >= ``span`` (0 where ``span`` is 0)."""
    positive = span > 0
    power = np.exp2(np.ceil(np.log2(np.where(positive, span, 1.0))))
    return np.where(positive, power, 0.0)


def _limit_between(
    D: np.ndarray,
    r: np.ndarray,
    low: np.ndarray,
    span: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> np.ndarray:
    """The admissible z^* below the first inadmissible probe of ``low + span 2^-j``.

    :func:`held_pseudo_input_limit` takes ``span`` as the power of two above z - z_0, so
    the probes depend on the row and z_0, not on the held z the row failed with (as long
    as z - z_0 stays between the same powers of two): the same row failing at another z,
    when the filter's output is filtered again, gets the same limit, and the output stays
    where it is (``--hypothesis-seed=777001``: with probes from z_0 to z, a second pass
    found a limit 4.7e-7 lower and moved an agent by 8.7e-8)."""
    n = low.shape[0]
    probes = low[:, None] + span[:, None] * _FRACTIONS[None, :]
    ok = _Grid(D, r, mu, zeta_a, zeta_b, T, probes.shape[1]).admissible(probes)
    ok[:, -1] = False  # the bracket ends at the top probe (z itself when span = z - z_0)
    first = np.argmin(ok, axis=1)  # the first probe that is not admissible
    rows = np.arange(n)
    high = probes[rows, first]
    low = np.where(first > 0, probes[rows, np.maximum(first - 1, 0)], low)
    # the bracket [low, high] (low admissible, high not), split _SPLITS ways per round
    steps = _SPLIT_POINTS
    grid = _Grid(D, r, mu, zeta_a, zeta_b, T, _SPLITS)
    for _ in range(_ROUNDS):
        points = low[:, None] + (high - low)[:, None] * steps[None, :]
        bad = ~grid.admissible(points)
        # new bracket: the first inadmissible point and the point below it
        first_bad = np.where(bad.any(axis=1), np.argmax(bad, axis=1), _SPLITS)
        new_low = np.where(first_bad > 0, points[rows, np.maximum(first_bad - 1, 0)], low)
        new_high = np.where(
            first_bad < _SPLITS, points[rows, np.minimum(first_bad, _SPLITS - 1)], high
        )
        low, high = new_low, new_high
    return low


class _Grid:
    """:func:`admissible_held` of n rows at k values each, the rows' data repeated once."""

    def __init__(
        self,
        D: np.ndarray,
        r: np.ndarray,
        mu: np.ndarray,
        zeta_a: np.ndarray,
        zeta_b: np.ndarray,
        T: float,
        k: int,
    ) -> None:
        flat = np.repeat(np.arange(D.shape[0]), k)
        self.D, self.r, self.mu = D[flat], r[flat], mu[flat]
        self.zeta_a, self.zeta_b, self.T = zeta_a[flat], zeta_b[flat], T
        self.stop = stopping_pseudo_input(self.D, self.r, T)

    def admissible(self, values: np.ndarray) -> np.ndarray:
        z = values.reshape(-1)
        excess, peak = _excess_and_peak(
            self.D, self.r, z, self.mu, self.zeta_a, self.zeta_b, self.T
        )
        return _admissible(excess, peak, z, self.stop).reshape(values.shape)


class HeldBarrierRows:
    """The limits z_i <= z^*_i the rows of one filter call needed so far.

    ``grow(z)`` checks every row inside the admissible set (rows outside carry the recovery
    condition) with :func:`admissible_held` at the pseudo inputs ``z`` of the latest
    projection, and gives each row that fails a limit (below its old one, if it had one:
    a gap narrower than the probes' spacing can hide below a limit); the caller adds the
    conditions and projects again until ``grow`` changes none (cf. B_max in Algorithm 1).
    Every limit is admissible and each round lowers at least one, so a row is limited once
    as a rule; after 2 l + 4 rounds ``grow`` stops and ``unsettled`` says so.
    """

    def __init__(
        self,
        derivatives: np.ndarray,
        relative_degree: np.ndarray,
        mu: np.ndarray,
        zeta_a: np.ndarray,
        zeta_b: np.ndarray,
        T: float,
        skip: np.ndarray | None = None,
    ) -> None:
        self.derivatives, self.relative_degree = derivatives, relative_degree
        self.mu, self.zeta_a, self.zeta_b, self.T = mu, zeta_a, zeta_b, float(T)
        n = derivatives.shape[0]
        self.ignored = derivatives[:, 0] >= 0  # outside: the recovery condition applies
        if skip is not None:  # rows the caller treats otherwise (uncertain rows)
            self.ignored = self.ignored | skip
        self.limited = np.zeros(n, dtype=bool)
        self.limit = np.full(n, np.inf)
        self.rounds_left = 2 * n + 4
        self.unsettled = False

    def grow(self, z: np.ndarray) -> bool:
        """Limit the rows whose held ``z`` is not admissible; True if a limit changed."""
        # A limited row at its limit (to rounding, or beyond it after a fallback) is left
        # alone; one that fails below its limit sits in a gap the probes passed over.
        skip = self.ignored
        if self.limited.any():
            limit = np.where(self.limited, self.limit, 0.0)
            skip = skip | (self.limited & (z >= limit - 1e-9 * (1.0 + np.abs(limit))))
        check = np.flatnonzero(~skip)
        if check.shape[0] == 0:
            return False
        D, r = self.derivatives[check], self.relative_degree[check]
        mu, za, zb = self.mu[check], self.zeta_a[check], self.zeta_b[check]
        bad = ~admissible_held(D, r, z[check], mu, za, zb, self.T)
        if not bad.any():
            self.unsettled = False
            return False
        if self.rounds_left == 0:
            self.unsettled = True
            return False
        self.rounds_left -= 1
        rows = check[bad]
        z_star, found = held_pseudo_input_limit(
            D[bad], r[bad], z[rows], mu[bad], za[bad], zb[bad], self.T
        )
        self.ignored[rows[~found]] = True  # no braking helps: (3.74) at t_k alone
        rows, z_star = rows[found], z_star[found]
        self.limited[rows] = True
        self.limit[rows] = np.minimum(self.limit[rows], z_star)
        return rows.shape[0] > 0
