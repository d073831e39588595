"""What every filter call reports next to the safe input."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class FilterReport:
    """Report of one filter call.

    Attributes:
        active: ``(l,)`` mask of the constraints that shaped the input: invariance rows in the
            active set (3.29) (sampled time: B_max of Algorithm 1); CBF rows whose condition
            (3.74) the nominal input violated, or that are outside the admissible set.
        values: ``(l,)`` invariance-function values Phi_i for invariance rows, barrier values
            B_i for CBF rows (+inf outside the admissible set); for rows with uncertainty
            bounds the robust / probabilistic invariance function (4.14) / (4.20) and the
            largest barrier value B + Delta_B^max.
        h: ``(l,)`` constraint values at the call (<= 0 admissible); for rows with
            uncertainty bounds the worst instance h + Delta_h^max (robust / probabilistic).
        intervened: whether the safe input differs from the nominal one.
        correction: ||u_safe - u_nominal||_2.
        feasible: whether every condition (and input bound) holds at u_safe.
        path: ``"nominal"``, ``"analytic"``, ``"qp"``, ``"slack"`` or ``"least_squares"``.
        solver: QP backend used, if any; solver_status: its answer.
        fallback: the fallback used (``"slack"`` / ``"least_squares"``) or None.
        violated: indices of the constraints whose condition u_safe violates (fallback only);
            -1 stands for the boundedness condition of Theorem 3.3.
        outside: ``(l,)`` mask of CBF rows outside the admissible set, which carry the
            invariance recovery condition instead of the barrier condition.
        iterations: projections solved (Algorithm 1 may need several, and so may CBF rows
            in sampled time).
        limits: ``(l,)`` CBF rows in sampled time: the limit z^*_i of the rows whose held
            pseudo input needed one (:mod:`.sampled_barrier`), +inf for the other rows; None
            without sampled-time CBF rows.
    """

    active: np.ndarray
    values: np.ndarray
    h: np.ndarray
    intervened: bool
    correction: float
    feasible: bool
    path: str
    solver: str | None
    solver_status: str
    fallback: str | None
    violated: np.ndarray
    outside: np.ndarray
    iterations: int
    limits: np.ndarray | None = None

    @property
    def active_count(self) -> int:
        return int(self.active.sum())

    @property
    def margin(self) -> float:
        """max_i h_i: the most critical constraint value (<= 0 admissible)."""
        return float(self.h.max()) if self.h.size else -np.inf

    def as_dict(self) -> dict:
        """Plain summary for ``info["safety"]``."""
        return {
            "intervened": self.intervened,
            "correction_norm": self.correction,
            "active_count": self.active_count,
            "margin": self.margin,
            "feasible": self.feasible,
            "solver_status": self.solver_status,
            "path": self.path,
            "fallback": self.fallback,
        }
