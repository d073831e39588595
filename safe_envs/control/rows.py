"""Linearized constraint rows: the data every method works on.

One row per constraint i holds the state of its integrator chain h_i, h_i', ..., h_i^(r_i - 1)
(3.6)-(3.8), the I/O-linearization h_i^(r_i) = a_i u + b_i (3.1) and the relative degree r_i.
All arrays are stacked over constraints so that methods vectorize instead of looping.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._validation import as_matrix, as_vector


class ConstraintRows:
    """Stacked I/O-linearization of ``l`` constraints for an input of dimension ``m``.

    Attributes:
        derivatives: ``(l, r_max)`` array; column k holds h^(k). Columns ``k >= r_i`` are unused
            and kept at zero.
        a: ``(l, m)`` rows a_i of (3.1).
        b: ``(l,)`` offsets b_i of (3.1), including a_i e_u for a known input error.
        relative_degree: ``(l,)`` integers r_i >= 1.
        groups: ``(l,)`` labels naming the constraint group of each row (e.g. "workspace").
    """

    __slots__ = ("a", "b", "derivatives", "groups", "relative_degree")

    def __init__(
        self,
        derivatives,
        a,
        b,
        relative_degree,
        groups: Sequence[str] | np.ndarray | None = None,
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
        self._set(derivatives, a, b, degree.astype(np.int64), _groups(groups, count))

    def _set(self, derivatives, a, b, degree, groups) -> None:
        self.derivatives = derivatives
        self.a = a
        self.b = b
        self.relative_degree = degree
        self.groups = groups

    @classmethod
    def trusted(cls, derivatives, a, b, relative_degree, groups) -> ConstraintRows:
        """Build rows from arrays already known to be consistent (the per-step fast path)."""
        rows = cls.__new__(cls)
        rows._set(derivatives, a, b, relative_degree, groups)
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

    def with_input_error(self, input_error: np.ndarray) -> ConstraintRows:
        """Rows for a known input error e_u (2.19): b_i + a_i e_u, (3.1)."""
        e_u = as_vector(input_error, "input_error", self.input_dim)
        return ConstraintRows.trusted(
            self.derivatives, self.a, self.b + self.a @ e_u, self.relative_degree, self.groups
        )

    def subset(self, mask: np.ndarray) -> ConstraintRows:
        return ConstraintRows.trusted(
            self.derivatives[mask],
            self.a[mask],
            self.b[mask],
            self.relative_degree[mask],
            self.groups[mask],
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
        derivatives = np.zeros((sum(p.count for p in parts), width))
        start = 0
        for p in parts:
            derivatives[start : start + p.count, : p.derivatives.shape[1]] = p.derivatives
            start += p.count
        return ConstraintRows.trusted(
            derivatives,
            np.concatenate([p.a for p in parts]),
            np.concatenate([p.b for p in parts]),
            np.concatenate([p.relative_degree for p in parts]),
            np.concatenate([p.groups for p in parts]),
        )

    def __repr__(self) -> str:
        return (
            f"ConstraintRows(count={self.count}, inputs={self.input_dim}, "
            f"relative_degree={self.relative_degree.tolist()})"
        )


def _groups(groups, count: int) -> np.ndarray:
    if groups is None:
        return np.full(count, "constraint", dtype=object)
    if isinstance(groups, str):
        return np.full(count, groups, dtype=object)
    arr = np.asarray(groups, dtype=object)
    if arr.shape != (count,):
        raise ValueError(f"groups must be one label or {count} labels, got shape {arr.shape}")
    return arr
