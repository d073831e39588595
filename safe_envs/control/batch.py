"""N filter calls at once: the rows of N envs with a leading batch axis, and their reports.

:meth:`~.corrective.CorrectiveControl.filter_batch` takes a :class:`RowBatch` -- the
:class:`~.rows.ConstraintRows` of N calls on one constraint set, stacked -- and runs every
call the compiled kernel (:mod:`.kernel`) covers in one pass; only the calls it declines (a
QP needed, binding input bounds, uncertain rows, non-finite data) leave the batch for the
general path, one by one. The result is the same as N calls of ``filter``.

A :class:`BatchReport` keeps the reports as arrays and builds a call's
:class:`~.report.FilterReport` (or its ``info["safety"]`` summary) only when asked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from .report import FilterReport
from .rows import ConstraintRows, UncertaintyBounds

_EMPTY_INT = np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class RowBatch:
    """The rows of N filter calls on one constraint set: ``l`` rows of chain width ``w`` for an
    input of dimension ``m`` in each.

    Attributes:
        derivatives: ``(N, l, w)`` chain states h^(k) of every call (3.6)-(3.8).
        a: ``(N, l, m)``; b: ``(N, l)``: h^(r) = a u + b (3.1).
        relative_degree: ``(l,)`` the same in every call.
        groups: ``(l,)`` the group of each row.
        rate_a, rate_b: ``(N, l, m)`` / ``(N, l)`` pseudo-input rates (:mod:`.rows`), or None.
        uncertainty: per call the rows' :class:`~.rows.UncertaintyBounds` or None; None for
            the whole batch when no call has any.
    """

    derivatives: np.ndarray
    a: np.ndarray
    b: np.ndarray
    relative_degree: np.ndarray
    groups: np.ndarray
    rate_a: np.ndarray | None = None
    rate_b: np.ndarray | None = None
    uncertainty: tuple[UncertaintyBounds | None, ...] | None = None

    @classmethod
    def stack(cls, rows: Sequence[ConstraintRows]) -> RowBatch:
        """The batch of the calls ``rows`` (ValueError unless they share their row count,
        chain width, input dimension, relative degrees and rates' presence)."""
        if not rows:
            raise ValueError("a RowBatch needs at least one ConstraintRows")
        first = rows[0]
        for e, part in enumerate(rows):
            if not isinstance(part, ConstraintRows):
                raise ValueError(f"rows[{e}] must be ConstraintRows, got {type(part).__name__}")
            if part.a.shape != first.a.shape or part.derivatives.shape != first.derivatives.shape:
                raise ValueError(
                    f"rows[{e}] has {part.count} rows of width {part.derivatives.shape[1]} "
                    f"for {part.input_dim} inputs, rows[0] {first.count} of width "
                    f"{first.derivatives.shape[1]} for {first.input_dim}: a batch is one "
                    "constraint set"
                )
            if not np.array_equal(part.relative_degree, first.relative_degree):
                raise ValueError(f"rows[{e}] has other relative degrees than rows[0]")
            if (part.rate_a is None) != (first.rate_a is None):
                raise ValueError(f"rows[{e}] and rows[0] differ in carrying rates")
        rated = first.rate_a is not None
        uncertain = tuple(part.uncertainty for part in rows)
        return cls(
            derivatives=np.stack([part.derivatives for part in rows]),
            a=np.stack([part.a for part in rows]),
            b=np.stack([part.b for part in rows]),
            relative_degree=first.relative_degree,
            groups=first.groups,
            rate_a=np.stack([cast(np.ndarray, part.rate_a) for part in rows]) if rated else None,
            rate_b=np.stack([cast(np.ndarray, part.rate_b) for part in rows]) if rated else None,
            uncertainty=None if all(u is None for u in uncertain) else uncertain,
        )

    @property
    def size(self) -> int:
        """N, the number of calls."""
        return self.a.shape[0]

    @property
    def count(self) -> int:
        """l, the rows per call."""
        return self.a.shape[1]

    @property
    def input_dim(self) -> int:
        return self.a.shape[2]

    @property
    def h(self) -> np.ndarray:
        """``(N, l)`` constraint values."""
        return self.derivatives[:, :, 0]

    def __len__(self) -> int:
        return self.a.shape[0]

    def __getitem__(self, e: int) -> ConstraintRows:
        """Call ``e``'s rows."""
        return ConstraintRows.trusted(
            self.derivatives[e],
            self.a[e],
            self.b[e],
            self.relative_degree,
            self.groups,
            None if self.uncertainty is None else self.uncertainty[e],
            None if self.rate_a is None else self.rate_a[e],
            None if self.rate_b is None else self.rate_b[e],
        )


@dataclass
class BatchReport:
    """The reports of N filter calls, as arrays (the fields of :class:`~.report.FilterReport`
    with a leading batch axis); :meth:`report` builds call e's report.

    ``general`` holds the full reports of the calls that ran in the general path (they may
    carry a solver, a fallback and violated conditions); the arrays hold their values too.
    """

    active: np.ndarray
    values: np.ndarray
    h: np.ndarray
    intervened: np.ndarray
    correction: np.ndarray
    feasible: np.ndarray
    path: list[str]
    iterations: np.ndarray
    outside: np.ndarray
    general: dict[int, FilterReport] = field(default_factory=dict)
    #: ``(N, l)`` sampled-time CBF limits (+inf: none needed), None without such rows
    limits: np.ndarray | None = None

    def __len__(self) -> int:
        return self.active.shape[0]

    def report(self, e: int) -> FilterReport:
        """Call ``e``'s :class:`~.report.FilterReport`."""
        general = self.general.get(e)
        if general is not None:
            return general
        return FilterReport(
            active=self.active[e],
            values=self.values[e],
            h=self.h[e],
            intervened=bool(self.intervened[e]),
            correction=float(self.correction[e]),
            feasible=True,
            path=self.path[e],
            solver=None,
            solver_status="not called",
            fallback=None,
            violated=_EMPTY_INT,
            outside=self.outside[e],
            iterations=int(self.iterations[e]),
            limits=None if self.limits is None else self.limits[e].copy(),
        )

    def as_dicts(self) -> list[dict[str, Any]]:
        """Every call's :meth:`~.report.FilterReport.as_dict` and its ``solver``
        (``info["safety"]``'s summary)."""
        out = []
        margins = self.h.max(axis=1) if self.h.shape[1] else np.full(len(self), -np.inf)
        counts = self.active.sum(axis=1)
        for e in range(len(self)):
            general = self.general.get(e)
            if general is not None:
                out.append({**general.as_dict(), "solver": general.solver})
                continue
            out.append(
                {
                    "intervened": bool(self.intervened[e]),
                    "correction_norm": float(self.correction[e]),
                    "active_count": int(counts[e]),
                    "margin": float(margins[e]),
                    "feasible": True,
                    "solver_status": "not called",
                    "path": self.path[e],
                    "fallback": None,
                    "solver": None,
                }
            )
        return out
