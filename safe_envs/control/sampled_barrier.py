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

from . import held_barrier


def _rows(
    derivatives: np.ndarray, relative_degree: np.ndarray, *per_row: np.ndarray
) -> tuple[np.ndarray, ...]:
    """h, h' (0 for r = 1 rows and chains of width 1), r and the per-row arrays, as the
    contiguous arrays :mod:`.held_barrier` takes."""
    h = np.ascontiguousarray(derivatives[:, 0], dtype=float)
    if derivatives.shape[1] > 1:
        dh = np.ascontiguousarray(derivatives[:, 1], dtype=float)
    else:
        dh = np.zeros_like(h)
    degree = np.ascontiguousarray(relative_degree, dtype=np.int64)
    rest = tuple(
        value
        if isinstance(value, np.ndarray)
        and value.shape == h.shape
        and value.dtype == np.float64
        and value.flags.c_contiguous
        else np.ascontiguousarray(np.broadcast_to(value, h.shape), dtype=float)
        for value in per_row
    )
    return (h, dh, degree, *rest)


def _held(
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    z: np.ndarray,
    mu: np.ndarray,
    zeta_a: np.ndarray,
    zeta_b: np.ndarray,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(excess, admissible) of every row, :func:`.held_barrier.held_rows`."""
    args = _rows(derivatives, relative_degree, z, mu, zeta_a, zeta_b)
    excess, admissible = np.empty(args[0].shape[0]), np.empty(args[0].shape[0], dtype=bool)
    held_barrier.held_rows(*args, float(T), excess, admissible)
    return excess, admissible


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
    +inf where y_B = -h reaches 0 within the interval (:func:`.held_barrier.
    excess_and_peak` per row)."""
    return _held(derivatives, relative_degree, z, mu, zeta_a, zeta_b, T)[0]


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
    """Whether each row's held ``z`` is admissible (see the module docstring;
    :func:`.held_barrier.held_admissible` per row)."""
    return _held(derivatives, relative_degree, z, mu, zeta_a, zeta_b, T)[1]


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
    args = _rows(derivatives, relative_degree, z, mu, zeta_a, zeta_b)
    n = args[0].shape[0]
    z_star, found = np.empty(n), np.empty(n, dtype=bool)
    held_barrier.held_limits(
        *args,
        float(T),
        held_barrier.FRACTIONS,
        held_barrier.SPLIT_POINTS,
        z_star,
        found,
    )
    return z_star, found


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
