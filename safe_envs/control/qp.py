"""Dense QP backends: DAQP called directly (fastest here), any qpsolvers backend otherwise.

    minimize 0.5 x^T H x + f^T x   s.t.   A x <= b,  lower <= x <= upper

Returns ``(x, status)`` with ``x = None`` when the backend reports no solution (DAQP: any exit
flag but 1, e.g. -4 "iteration limit" or -7 "time limit"; qpsolvers: None). The caller
(:mod:`.projection`) checks every returned ``x`` against the conditions and turns anything a
backend raises into a failed solve: no backend's word is trusted alone.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from .errors import SolverNotFound

_DAQP_INF = 1e30
_DAQP_STATUS = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "initial active set overdetermined",
    -7: "time limit",
}

# Tight tolerances: analytic and QP answers are compared at 1e-8 and points are verified.
_DAQP_SETTINGS = {"primal_tol": 1e-11, "dual_tol": 1e-12}
_SENSE: dict[int, np.ndarray] = {}  # all-inequality sense vectors, by length (read only)


def solve_dense_qp(
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    solver: str = "daqp",
) -> tuple[np.ndarray | None, str]:
    """Solve the QP with the named backend. Raises SolverNotFound (an ImportError) for a
    missing backend."""
    if solver == "daqp":
        return _solve_daqp(H, f, A, b, lower, upper)
    return _solve_qpsolvers(H, f, A, b, lower, upper, solver)


def _solve_daqp(
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
) -> tuple[np.ndarray | None, str]:
    import daqp

    n = H.shape[0]
    if lower is not None:
        upper = cast(np.ndarray, upper)  # the bounds come as a pair
        # DAQP reads the first n entries of the bound vectors as simple bounds on x.
        bupper = np.concatenate((np.minimum(upper, _DAQP_INF), b))
        blower = np.concatenate((np.maximum(lower, -_DAQP_INF), np.full(b.shape[0], -_DAQP_INF)))
    else:
        bupper = np.asarray(b, dtype=float)
        blower = np.full(b.shape[0], -_DAQP_INF)
    if A.shape[0] == 0 and lower is None:
        return np.linalg.solve(H, -f), "unconstrained"
    sense = _SENSE.get(bupper.shape[0])
    if sense is None:
        sense = _SENSE[bupper.shape[0]] = np.zeros(bupper.shape[0], dtype=np.int32)
    x, _, exitflag, _ = daqp.solve(
        np.ascontiguousarray(H),
        np.ascontiguousarray(f),
        np.ascontiguousarray(A) if A.shape[0] else np.zeros((0, n)),
        bupper,
        blower,
        sense,
        **_DAQP_SETTINGS,
    )
    status = _DAQP_STATUS.get(exitflag, f"exitflag {exitflag}")
    if exitflag != 1 and A.shape[0] > 1:
        # Exactly repeated rows (a robust condition's sign enumeration repeats every row
        # without a |u| term 2^k times) made DAQP return an undocumented exit flag 4 on a
        # feasible problem (--hypothesis-seed=31415926); merged, it is solved.
        merged, b_merged = distinct_rows(A, b)
        if merged is not None and merged.shape[0] < A.shape[0]:
            x, retry = _solve_daqp(H, f, merged, b_merged, lower, upper)
            return x, f"{status}; repeated rows merged: {retry}"
    if exitflag != 1:
        return None, status
    return np.asarray(x, dtype=float), status


def _solve_qpsolvers(
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    solver: str,
) -> tuple[np.ndarray | None, str]:
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise SolverNotFound(
            f"QP backend {solver!r} is not installed; available: {qpsolvers.available_solvers} "
            "(daqp and quadprog come with safe-envs; another backend installs with pip, e.g. "
            "`pip install osqp`)"
        )
    G: np.ndarray | None
    G, h = A, b
    if lower is not None:
        upper = cast(np.ndarray, upper)  # the bounds come as a pair
        n = H.shape[0]
        eye = np.eye(n)
        lo_rows = np.isfinite(lower)
        hi_rows = np.isfinite(upper)
        G = np.vstack((A, -eye[lo_rows], eye[hi_rows]))
        h = np.concatenate((b, -lower[lo_rows], upper[hi_rows]))
    G, h = distinct_rows(G, h)
    if G is None:
        return None, "infeasible (a zero row with a negative bound)"
    x = qpsolvers.solve_qp(
        H, f, G if G.shape[0] else None, h if G.shape[0] else None, solver=solver
    )
    if x is None:
        return None, "no solution"
    return np.asarray(x, dtype=float), "found"


#: rows whose unit directions and distances agree to this (relative) are one condition
SAME_ROW = 1e-9


def distinct_rows(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """The conditions ``A x <= b`` without zero rows and without repeats (``None`` for ``A``
    when a zero row has ``b < 0``: no x satisfies it).

    quadprog cycles forever on two rows that are equal up to round-off (rows one ulp apart,
    ``--hypothesis-seed=5550123``; rows 1e-12 apart are solved). A zero row with
    ``b >= 0`` says nothing about x. Rows whose unit directions agree within
    :data:`SAME_ROW` and whose distances ``b / |a|`` agree within
    ``SAME_ROW (1 + |distance|)`` are one condition; the tightest is kept. The caller
    checks the point against the original rows, so a merge never passes an input the
    original conditions refuse.
    """
    if A.shape[0] == 0:
        return A, b
    norms = np.sqrt(np.einsum("ij,ij->i", A, A))
    zero = norms == 0.0
    if (b[zero] < 0.0).any():
        return None, b
    A, b, norms = A[~zero], b[~zero], norms[~zero]
    if A.shape[0] < 2:
        return A, b
    directions = A / norms[:, None]
    distances = b / norms
    order = np.argsort(distances, kind="stable")  # the tightest of a group comes first
    directions, distances, A, b = directions[order], distances[order], A[order], b[order]
    same = (np.abs(directions[:, None, :] - directions[None, :, :]).max(axis=2) <= SAME_ROW) & (
        np.abs(distances[:, None] - distances[None, :])
        <= SAME_ROW * (1.0 + np.abs(distances))[:, None]
    )
    keep = np.ones(A.shape[0], dtype=bool)
    for i in range(A.shape[0]):
        if keep[i]:
            keep[i + 1 :] &= ~same[i, i + 1 :]
    return A[keep], b[keep]
