"""Linearized constraint rows: the data every method works on.

One row per constraint i holds the state of its integrator chain h_i, h_i', ..., h_i^(r_i - 1)
(3.6)-(3.8), the I/O-linearization h_i^(r_i) = a_i u + b_i (3.1) and the relative degree r_i.
All arrays are stacked over constraints so that methods vectorize instead of looping.

Sampled time (sec. 3.2.2): Theorem 3.5 needs the conditions for every a_i, b_i the interval
[t_k, t_k + T] passes through (Lemma 3.7's S_a, S_b, (3.57)), not only the values at t_k
(Assumption 3.6). Rows may carry ``rate_a``, ``rate_b``: the pseudo input's rate with the input
held, z_i' = rate_a,i u + rate_b,i at t_k (b_i depends on velocities, so part of b_i' acts
through the input). To first order in T, z_i moves along z_i + t z_i' over the interval, so the
conditions at t_k and at t_k + T bound it over the whole interval
(:class:`~.corrective.CorrectiveControl` with ``sampling_time`` enforces both).

Rows of constraints with uncertain parameters (ch. 4) also carry :class:`UncertaintyBounds`:
the bounds (4.13) of Lemma 4.1 (robust) or Lemma 4.2 (probabilistic) on how far the true h^(k),
a_i and b_i can lie from the nominal values in the rows. Scenario rows (sec. 4.3) need no
bounds: each scenario is a row of its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_matrix, as_vector


class UncertaintyBounds:
    """Bounds (4.13) on the uncertainties (4.4)-(4.7) of ``l`` rows for an input of dim ``m``.

    The true values lie within (for robust rows: surely, Lemma 4.1; for probabilistic rows:
    whenever the parameter lies in D_p, Lemma 4.2):

    * h^(k) + ``derivative_min[:, k]`` <= h^(k)_true <= h^(k) + ``derivative_max[:, k]``;
    * |a_true,j - a_j| <= ``a_abs_max[:, j]`` (the |Delta_a|^max of (4.17));
    * b + ``b_min`` <= b_true <= b + ``b_max``.

    Rows whose parameters are exactly known have zeros everywhere.
    """

    __slots__ = ("a_abs_max", "b_max", "b_min", "derivative_max", "derivative_min")

    def __init__(
        self,
        derivative_min: np.ndarray,
        derivative_max: np.ndarray,
        a_abs_max: np.ndarray,
        b_min: np.ndarray,
        b_max: np.ndarray,
    ) -> None:
        self.derivative_min = derivative_min
        self.derivative_max = derivative_max
        self.a_abs_max = a_abs_max
        self.b_min = b_min
        self.b_max = b_max

    @classmethod
    def zeros(cls, count: int, width: int, input_dim: int) -> UncertaintyBounds:
        """Bounds of exactly known rows."""
        chain = np.zeros((count, width))
        return cls(chain, chain, np.zeros((count, input_dim)), np.zeros(count), np.zeros(count))

    def checked(self, count: int, width: int, input_dim: int) -> UncertaintyBounds:
        """The bounds validated against the rows' shapes (ValueError naming the problem)."""
        lo = as_matrix(self.derivative_min, "derivative_min", (count, None))
        hi = as_matrix(self.derivative_max, "derivative_max", (count, None))
        if lo.shape[1] > width or hi.shape[1] > width:
            raise ValueError(f"derivative bounds have more than the rows' {width} columns")
        lo, hi = _pad_columns(lo, width).copy(), _pad_columns(hi, width).copy()
        a_abs = as_matrix(self.a_abs_max, "a_abs_max", (count, input_dim))
        b_min = as_vector(self.b_min, "b_min", count) if count else np.zeros(0)
        b_max = as_vector(self.b_max, "b_max", count) if count else np.zeros(0)
        if (lo > 0).any() or (hi < 0).any() or (b_min > 0).any() or (b_max < 0).any():
            raise ValueError(
                "uncertainty bounds must contain zero (the nominal value is one instance): "
                "derivative_min, b_min <= 0 <= derivative_max, b_max"
            )
        if (a_abs < 0).any():
            raise ValueError("a_abs_max must be non-negative")
        return UncertaintyBounds(lo, hi, a_abs, b_min, b_max)

    def uncertain(self) -> np.ndarray:
        """``(l,)`` rows with any non-zero bound."""
        return (
            (self.derivative_min != 0).any(axis=1)
            | (self.derivative_max != 0).any(axis=1)
            | (self.a_abs_max != 0).any(axis=1)
            | (self.b_min != 0)
            | (self.b_max != 0)
        )

    def subset(self, mask: np.ndarray | slice) -> UncertaintyBounds:
        return UncertaintyBounds(
            self.derivative_min[mask],
            self.derivative_max[mask],
            self.a_abs_max[mask],
            self.b_min[mask],
            self.b_max[mask],
        )

    def widened(self, width: int) -> UncertaintyBounds:
        """The same bounds with chain columns up to ``width`` (new columns zero)."""
        return UncertaintyBounds(
            _pad_columns(self.derivative_min, width),
            _pad_columns(self.derivative_max, width),
            self.a_abs_max,
            self.b_min,
            self.b_max,
        )


class ConstraintRows:
    """Stacked I/O-linearization of ``l`` constraints for an input of dimension ``m``.

    Attributes:
        derivatives: ``(l, r_max)`` array; column k holds h^(k). Columns ``k >= r_i`` are unused
            and kept at zero.
        a: ``(l, m)`` rows a_i of (3.1).
        b: ``(l,)`` offsets b_i of (3.1), including a_i e_u for a known input error.
        relative_degree: ``(l,)`` integers r_i >= 1.
        groups: ``(l,)`` labels naming the constraint group of each row (e.g. "workspace").
        uncertainty: :class:`UncertaintyBounds` of the rows, or None when every parameter
            is exactly known (or each scenario is a row of its own).
        rate_a, rate_b: ``(l, m)`` and ``(l,)`` rate of the pseudo input with the input held,
            z_i' = rate_a,i u + rate_b,i (see the module docstring), or None (both) where a
            and b are taken as constant over a sampling interval. Rows of a rated set that
            are constant have zero rates.
    """

    __slots__ = (
        "a",
        "b",
        "derivatives",
        "groups",
        "rate_a",
        "rate_b",
        "relative_degree",
        "uncertainty",
    )

    def __init__(
        self,
        derivatives: ArrayLike,
        a: ArrayLike,
        b: ArrayLike,
        relative_degree: ArrayLike,
        groups: str | Sequence[str] | np.ndarray | None = None,
        uncertainty: UncertaintyBounds | None = None,
        rate_a: ArrayLike | None = None,
        rate_b: ArrayLike | None = None,
    ) -> None:
        a = np.asarray(a, dtype=float)
        if a.ndim != 2:
            raise ValueError(f"a must be a 2-D (constraints x inputs) array, got shape {a.shape}")
        count = a.shape[0]
        a = as_matrix(a, "a", (count, None))
        b = as_vector(b, "b", count) if count else np.zeros(0)
        degree = np.asarray(relative_degree)
        if degree.size == 0:
            degree = degree.astype(np.int64).reshape(0)
        if degree.ndim == 0:
            degree = np.full(count, int(degree))
        if degree.shape != (count,) or not np.issubdtype(degree.dtype, np.integer):
            raise ValueError(
                f"relative_degree must be {count} integers, got {np.asarray(relative_degree)!r}"
            )
        if count and degree.min() < 1:
            raise ValueError(f"relative_degree must be >= 1, got {degree}")
        derivatives = np.asarray(derivatives, dtype=float)
        if derivatives.ndim == 1:
            derivatives = derivatives.reshape(count, -1)
        r_max = int(degree.max()) if count else 1
        derivatives = as_matrix(derivatives, "derivatives", (count, None))
        if derivatives.shape[1] < r_max:
            raise ValueError(
                f"derivatives needs {r_max} columns (h .. h^(r-1)) for relative degree {r_max}, "
                f"got {derivatives.shape[1]}"
            )
        derivatives = derivatives.copy()
        for k in range(1, derivatives.shape[1]):
            derivatives[degree <= k, k] = 0.0
        if uncertainty is not None:
            if not isinstance(uncertainty, UncertaintyBounds):
                raise ValueError("uncertainty must be UncertaintyBounds or None")
            uncertainty = uncertainty.checked(count, derivatives.shape[1], a.shape[1])
            for k in range(1, derivatives.shape[1]):
                unused = degree <= k
                uncertainty.derivative_min[unused, k] = 0.0
                uncertainty.derivative_max[unused, k] = 0.0
        if (rate_a is None) != (rate_b is None):
            raise ValueError("rate_a and rate_b must be given together")
        rates_a = rates_b = None
        if rate_a is not None and rate_b is not None:
            rates_a = as_matrix(rate_a, "rate_a", a.shape)
            rates_b = as_vector(rate_b, "rate_b", count) if count else np.zeros(0)
        self._set(
            derivatives,
            a,
            b,
            degree.astype(np.int64),
            _groups(groups, count),
            uncertainty,
            rates_a,
            rates_b,
        )

    def _set(
        self,
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        degree: np.ndarray,
        groups: np.ndarray,
        uncertainty: UncertaintyBounds | None = None,
        rate_a: np.ndarray | None = None,
        rate_b: np.ndarray | None = None,
    ) -> None:
        self.derivatives = derivatives
        self.a = a
        self.b = b
        self.relative_degree = degree
        self.groups = groups
        self.uncertainty = uncertainty
        self.rate_a = rate_a
        self.rate_b = rate_b

    @classmethod
    def trusted(
        cls,
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        relative_degree: np.ndarray,
        groups: np.ndarray,
        uncertainty: UncertaintyBounds | None = None,
        rate_a: np.ndarray | None = None,
        rate_b: np.ndarray | None = None,
    ) -> ConstraintRows:
        """Build rows from arrays already known to be consistent (the per-step fast path)."""
        rows = cls.__new__(cls)
        rows._set(derivatives, a, b, relative_degree, groups, uncertainty, rate_a, rate_b)
        return rows

    @property
    def h(self) -> np.ndarray:
        """Constraint values h_i (<= 0 admissible, Def. 2.1)."""
        return self.derivatives[:, 0]

    @property
    def count(self) -> int:
        return self.a.shape[0]

    @property
    def input_dim(self) -> int:
        return self.a.shape[1]

    def __len__(self) -> int:
        return self.a.shape[0]

    def rate(self, u: np.ndarray) -> np.ndarray:
        """``(l,)`` z_i' = rate_a,i u + rate_b,i (zeros for rows without rates)."""
        if self.rate_a is None:
            return np.zeros(self.count)
        return self.rate_a @ u + self.rate_b

    def with_input_error(self, input_error: np.ndarray) -> ConstraintRows:
        """Rows for a known input error e_u (2.19): b_i + a_i e_u, (3.1) (and the rate's
        rate_b,i + rate_a,i e_u: the plant holds u + e_u)."""
        e_u = as_vector(input_error, "input_error", self.input_dim)
        return ConstraintRows.trusted(
            self.derivatives,
            self.a,
            self.b + self.a @ e_u,
            self.relative_degree,
            self.groups,
            self.uncertainty,
            self.rate_a,
            None if self.rate_a is None else self.rate_b + self.rate_a @ e_u,
        )

    def subset(self, mask: np.ndarray) -> ConstraintRows:
        return ConstraintRows.trusted(
            self.derivatives[mask],
            self.a[mask],
            self.b[mask],
            self.relative_degree[mask],
            self.groups[mask],
            None if self.uncertainty is None else self.uncertainty.subset(mask),
            None if self.rate_a is None else self.rate_a[mask],
            None if self.rate_a is None or self.rate_b is None else self.rate_b[mask],
        )

    @staticmethod
    def stack(parts: Sequence[ConstraintRows]) -> ConstraintRows:
        """Concatenate rows of several constraint groups sharing one input."""
        parts = [p for p in parts if p.count] or list(parts[:1])
        if not parts:
            raise ValueError("stack needs at least one ConstraintRows")
        if len(parts) == 1:
            return parts[0]
        m = parts[0].input_dim
        if any(p.input_dim != m for p in parts):
            raise ValueError(
                f"cannot stack rows with input dimensions {[p.input_dim for p in parts]}"
            )
        width = max(p.derivatives.shape[1] for p in parts)
        derivatives = np.concatenate([_pad_columns(p.derivatives, width) for p in parts])
        rate_a, rate_b = stack_rates(
            [p.rate_a for p in parts], [p.rate_b for p in parts], [p.count for p in parts], m
        )
        return ConstraintRows.trusted(
            derivatives,
            np.concatenate([p.a for p in parts]),
            np.concatenate([p.b for p in parts]),
            np.concatenate([p.relative_degree for p in parts]),
            np.concatenate([p.groups for p in parts]),
            stack_bounds([p.uncertainty for p in parts], [p.count for p in parts], width, m),
            rate_a,
            rate_b,
        )

    def __repr__(self) -> str:
        return (
            f"ConstraintRows(count={self.count}, inputs={self.input_dim}, "
            f"relative_degree={self.relative_degree.tolist()})"
        )


def stack_bounds(
    bounds: Sequence[UncertaintyBounds | None], counts: Sequence[int], width: int, m: int
) -> UncertaintyBounds | None:
    """Concatenate the bounds of stacked rows (zeros for exactly known parts); None if none."""
    if all(item is None for item in bounds):
        return None
    filled = [
        UncertaintyBounds.zeros(n, width, m) if item is None else item.widened(width)
        for item, n in zip(bounds, counts, strict=True)
    ]
    if len(filled) == 1:
        return filled[0]
    return UncertaintyBounds(
        np.concatenate([f.derivative_min for f in filled]),
        np.concatenate([f.derivative_max for f in filled]),
        np.concatenate([f.a_abs_max for f in filled]),
        np.concatenate([f.b_min for f in filled]),
        np.concatenate([f.b_max for f in filled]),
    )


def stack_rates(
    rate_a: Sequence[np.ndarray | None],
    rate_b: Sequence[np.ndarray | None],
    counts: Sequence[int],
    m: int,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Concatenate the rates of stacked rows (zeros for parts without: constant over the
    interval); ``(None, None)`` if no part has rates."""
    if all(item is None for item in rate_a):
        return None, None
    total = sum(counts)
    out_a, out_b = np.zeros((total, m)), np.zeros(total)
    offset = 0
    for ra, rb, n in zip(rate_a, rate_b, counts, strict=True):
        if ra is not None:
            out_a[offset : offset + n] = ra
            out_b[offset : offset + n] = rb
        offset += n
    return out_a, out_b


def _pad_columns(values: np.ndarray, width: int) -> np.ndarray:
    if values.shape[1] >= width:
        return values
    out = np.zeros((values.shape[0], width))
    out[:, : values.shape[1]] = values
    return out


def _groups(groups: str | Sequence[str] | np.ndarray | None, count: int) -> np.ndarray:
    if groups is None:
        return np.full(count, "constraint", dtype=object)
    if isinstance(groups, str):
        return np.full(count, groups, dtype=object)
    arr = np.asarray(groups, dtype=object)
    if arr.shape != (count,):
        raise ValueError(f"groups must be one label or {count} labels, got shape {arr.shape}")
    return arr
