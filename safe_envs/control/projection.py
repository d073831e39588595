"""Projection of the nominal input onto the admissible inputs, (3.31)-(3.38) and (3.74).

    u_safe = argmin ||W^-1 (u - u_nominal)||^2  s.t.  G u <= g,  lower <= u <= upper

The analytic solution (3.38) on a maximal linearly independent subset (3.37) of the violated
conditions is tried first and accepted only when its KKT conditions hold; otherwise a dense QP
backend solves it. Every returned point is checked against the conditions: a backend that says
"found" with a point that violates them counts as a failure, and a second backend is asked
(quadprog after DAQP when it is installed, DAQP after any other), since active-set methods
fail on different problems. When no input satisfies all conditions (or every backend fails)
the documented fallbacks apply, in this order:

1. ``"slack"`` (solved by DAQP, whose iteration limit bounds the fallback's time, whichever
   backend the projector uses): input bounds stay hard, the conditions are softened with
   non-negative slacks s weighted by ``slack_weight``
   (min ||W^-1(u - u_nominal)||^2 + slack_weight ||s||^2, G u - s <= g, rows scaled to unit
   norm so that s_i is the distance in input space by which u misses condition i). This is
   the input that violates the conditions least (in the
   weighted sense).
   Its point is checked as well: it must be finite, within the bounds, and satisfy the
   first-order optimality conditions of the slack QP (the projected gradient of
   ||W^-1(u - u_nominal)||^2 + slack_weight ||max(G u - g, 0)||^2 vanishes), so a backend
   that returns a wrong point here (the nominal input, say) is caught too.
2. ``"least_squares"``: otherwise (the slack QP raised, returned nothing or a rejected point),
   the correction d = u - u_nominal that solves the violated rows
   G_v d = g_v - G_v u_nominal in the least-squares sense within the (shifted) input bounds
   (scipy's lsq_linear with BVLS, an active-set method that ends after finitely many
   steps), starting from the clipped nominal input. No QP backend is involved.
   Should lsq_linear fail as well, the minimum-norm least-squares correction (numpy's SVD
   lstsq), and failing that the mean of the violated rows' own projections (a Cimmino step,
   plain arithmetic), is taken and clipped to the bounds: the last resort is always a
   finite input within the bounds that moves against every violated condition it can.

Either way the result is finite and within the input bounds; ``feasible`` says whether it
satisfies every condition, and ``violated`` lists the conditions it does not. A backend that
raises (any ``Exception``), returns nothing (DAQP's infeasible / cycling / iteration or time
limit exit flags, qpsolvers' None), a point of the wrong shape, NaN or inf, or a point that
violates a condition or bound is a failed solve: ``solver_status`` says what happened
(``"backend error: RuntimeError: ..."``, ``"iteration limit"``, ``"...; rejected: ..."``), and
the nominal input is never passed through because a backend failed.

Robust and probabilistic conditions (4.17), (4.18), (4.24), (4.25) add a term C |u| with
C >= 0 (``abs_gain``): G u + C |u| <= g, a convex set (Corollary 4.2.1). For a sign vector
sigma, G u + (C o sigma) u <= g is a relaxation of it (sigma_j u_j <= |u_j|); when the
minimizer of the relaxed problem (solved like any other, analytic solution included) satisfies
the true conditions, it is the exact solution. sigma is the signs of the nominal input; where
the exact enumeration below would be too large (more than 4 columns carrying a |u| term, or
more than 256 enumerated rows from many conditions), sigma then follows the first solution's
signs for a second relaxation. If that fails
(typically the minimizer lies on a kink, u_j = 0), the condition is written exactly as the
linear rows (G + C o sigma) u <= g for every sign vector sigma over the columns where C is
non-zero -- at most 2^4 rows per condition, 256 in all -- or, beyond that, lifted to (u, s)
with s >= u, s >= -u and G u + C s <= g, exact up to a cost of 1e-9 on s (moving u by that
relative amount from the exact minimizer). The usual fallbacks apply to either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv

from ._validation import as_array, boolean, bound_vector, integer, positive
from .errors import SolverNotFound
from .qp import solve_dense_qp

#: at most this many columns with a |u| term: exact sign enumeration instead of lifting
_ENUMERATED_COLUMNS = 4
#: and at most this many enumerated rows (rows x 2^columns). The slack fallback takes one
#: slack per enumerated row: 74 rows x 16 sign vectors made a dense QP of 1,188 variables that
#: DAQP was still on after 100 s; the lifted problem's has one per row and per |u| bound.
_ENUMERATED_ROWS = 256
_SIGNS: dict[int, np.ndarray] = {}
#: the backend of the slack QP (see Projector._slack_qp)
_SLACK_SOLVER = "daqp"


@dataclass(slots=True)
class Projection:
    """Outcome of one projection.

    Attributes:
        u: the input (always finite).
        path: ``"nominal"`` (nominal already admissible), ``"analytic"`` (3.38), ``"qp"``,
            or a fallback name: ``"slack"`` or ``"least_squares"``.
        feasible: whether ``u`` satisfies every condition and bound within tolerance.
        solver: the QP backend whose point was taken (or the first one asked), if any.
        solver_status: the backend's answer in words.
        violated: indices of conditions ``u`` violates (empty when feasible).
        nominal_violated: mask of the conditions the nominal input violated.
    """

    u: np.ndarray
    path: str
    feasible: bool
    solver: str | None = None
    solver_status: str = "not called"
    violated: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    nominal_violated: np.ndarray | None = None

    @property
    def fallback(self) -> str | None:
        return self.path if self.path in ("slack", "least_squares") else None


class Projector:
    """Solves the projection for a fixed input dimension, weighting and input bounds.

    Args:
        input_dim: m.
        weights: W of (3.33), an invertible ``(m, m)`` matrix (identity when omitted, (3.32)).
        lower, upper: optional input bounds (beyond the thesis, see module docstring).
        solver: ``"daqp"`` (default), ``"quadprog"`` or any other qpsolvers backend name.
        analytic: try the analytic solution (3.38) before calling the QP backend.
        tolerance: absolute slack allowed on each condition when checking a point
            (scaled by the row's magnitude), 0 < tolerance < 1: a NaN, negative or zero one
            would accept every point or none, and one of 1 or more accepts a point that
            misses a condition by the condition's own size.
        slack_weight: weight of the slack in the infeasibility fallback (positive).
    """

    def __init__(
        self,
        input_dim: int,
        weights: ArrayLike | None = None,
        lower: ArrayLike | None = None,
        upper: ArrayLike | None = None,
        solver: str = "daqp",
        analytic: bool = True,
        tolerance: float = 1e-9,
        slack_weight: float = 1e8,
    ) -> None:
        self.m = integer(input_dim, "input_dim", minimum=1)
        tolerance = positive(tolerance, "tolerance")
        if tolerance >= 1.0:
            raise ValueError(f"tolerance must be below 1 (it is relative), got {tolerance!r}")
        slack_weight = positive(slack_weight, "slack_weight")
        analytic = boolean(analytic, "analytic")
        if weights is None:
            self.w_wt = np.eye(self.m)
            self.hessian = np.eye(self.m)
            self.weighted = False
        else:
            w = as_array(weights, "weights")
            if w.shape != (self.m, self.m) or not np.isfinite(w).all():
                raise ValueError(f"weights must be a finite ({self.m}, {self.m}) matrix")
            self.w_wt = w @ w.T
            try:
                self.hessian = np.linalg.inv(self.w_wt)
            except np.linalg.LinAlgError:
                raise ValueError("weights W must be invertible, (3.33)") from None
            if np.linalg.eigvalsh(0.5 * (self.hessian + self.hessian.T)).min() <= 0:
                raise ValueError("(W W^T)^-1 must be positive definite, (3.33)")
            self.weighted = True
        self.lower, self.upper = _bounds(lower, upper, self.m)
        self.bounded = self.lower is not None
        self.solver = _check_solver(solver)
        self.second_opinion = _second_opinion(self.solver)
        self.analytic = analytic
        self.tolerance = float(tolerance)
        # where a bound counts as active (an infinite one never does); (both bounds or none)
        if self.lower is not None and self.upper is not None:
            lo, hi = np.isfinite(self.lower), np.isfinite(self.upper)
            margin = self.tolerance * (1.0 + np.abs(np.where(lo, self.lower, 0.0)))
            self._lower_active = np.where(lo, self.lower + margin, -np.inf)
            margin = self.tolerance * (1.0 + np.abs(np.where(hi, self.upper, 0.0)))
            self._upper_active = np.where(hi, self.upper - margin, np.inf)
        self.slack_weight = float(slack_weight)
        self._lifted: dict[tuple[int, ...], Projector] = {}  # by the columns |u| enters

    def within_bounds(self, u: np.ndarray) -> bool:
        if self.lower is None or self.upper is None:  # (not bounded: both None)
            return True
        return bool(
            (u >= self.lower - self.tolerance).all() and (u <= self.upper + self.tolerance).all()
        )

    def _tolerances(self, G: np.ndarray, g: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.tolerance * (1.0 + np.abs(g) + np.abs(G) @ np.abs(u))

    def violations(self, G: np.ndarray, g: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Indices of conditions G u <= g that ``u`` violates beyond tolerance."""
        return np.flatnonzero(G @ u - g > self._tolerances(G, g, u))

    def admissible(self, G: np.ndarray, g: np.ndarray, u: np.ndarray) -> bool:
        """Whether ``u`` is finite, within the bounds and satisfies G u <= g (tolerance)."""
        if not math.isfinite(u @ u) and not np.isfinite(u).all():
            return False
        return not (G @ u - g > self._tolerances(G, g, u)).any() and self.within_bounds(u)

    def project(
        self,
        u_nominal: np.ndarray,
        G: np.ndarray,
        g: np.ndarray,
        abs_gain: np.ndarray | None = None,
    ) -> Projection:
        """Solve the projection; never raises for numerical reasons and never returns NaN.

        ``abs_gain`` (C >= 0, shaped like G) adds the robust term: G u + C |u| <= g.
        """
        if abs_gain is not None and abs_gain.shape[0] and abs_gain.any():
            return self._project_robust(u_nominal, G, g, abs_gain)
        return self._project_linear(u_nominal, G, g)

    def _robust_tolerances(
        self, G: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        magnitude = np.abs(u)
        return self.tolerance * (1.0 + np.abs(g) + np.abs(G) @ magnitude + C @ magnitude)

    def _project_robust(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray, C: np.ndarray
    ) -> Projection:
        """G u + C |u| <= g by sign-fixed relaxations, then the lifted problem (module doc)."""
        residual = G @ u_nominal + C @ np.abs(u_nominal) - g
        if not math.isfinite(residual.sum()) and not (
            np.isfinite(G).all() and np.isfinite(g).all() and np.isfinite(C).all()
        ):
            raise ValueError("conditions G u <= g contain NaN or inf (check the constraint rows)")
        violated = residual > self._robust_tolerances(G, g, C, u_nominal)
        if not violated.any() and self.within_bounds(u_nominal):
            return Projection(u_nominal.copy(), "nominal", True, nominal_violated=violated)

        def holds(u: np.ndarray) -> bool:
            excess = G @ u + C @ np.abs(u) - g
            return bool(
                np.isfinite(u).all()
                and not (excess > self._robust_tolerances(G, g, C, u)).any()
                and self.within_bounds(u)
            )

        used = np.flatnonzero(C.any(axis=0))
        enumerate_signs = (
            used.size <= _ENUMERATED_COLUMNS and G.shape[0] << used.size <= _ENUMERATED_ROWS
        )
        sigma = np.where(u_nominal >= 0.0, 1.0, -1.0)
        # With few |u| columns the exact enumeration is cheaper than a second relaxation.
        for _ in range(1 if enumerate_signs else 2):
            proj = self._project_linear(u_nominal, G + C * sigma, g)
            if not proj.feasible:
                break  # the relaxation is infeasible, so is the problem itself
            if holds(proj.u):
                proj.nominal_violated = violated
                return proj
            new = np.where(proj.u > 0, 1.0, np.where(proj.u < 0, -1.0, sigma))
            if (new == sigma).all():
                break
            sigma = new
        if enumerate_signs:
            return self._project_enumerated(u_nominal, G, g, C, used, violated)
        return self._project_lifted(u_nominal, G, g, C, used, violated)

    def _project_enumerated(
        self,
        u_nominal: np.ndarray,
        G: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        used: np.ndarray,
        violated: np.ndarray,
    ) -> Projection:
        """G u + C |u| <= g as the rows (G + C o sigma) u <= g for all sigma in {-1, 1}^used."""
        signs = _SIGNS.get(used.size)
        if signs is None:  # every vector in {-1, 1}^k, one per row
            grid = np.meshgrid(*[[-1.0, 1.0]] * used.size)
            signs = _SIGNS[used.size] = np.array(grid).reshape(used.size, -1).T
        n, k = G.shape[0], signs.shape[0]
        expanded = np.repeat(G[:, None, :], k, axis=1)  # (n, k, m)
        expanded[:, :, used] += C[:, None, used] * signs[None]
        # The minimizer usually lies on a kink here, where the analytic solution (3.38) on the
        # violated rows does not apply (measured: QP in every call of the sec. 4.5 example).
        proj = self._project_linear(
            u_nominal, expanded.reshape(n * k, self.m), np.repeat(g, k), analytic=False
        )
        proj.violated = np.unique(proj.violated // k)
        proj.nominal_violated = violated
        return proj

    def _project_lifted(
        self,
        u_nominal: np.ndarray,
        G: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        used: np.ndarray,
        violated: np.ndarray,
    ) -> Projection:
        """min over (u, s) with s >= |u| on the columns C uses; exact up to the 1e-9 s cost."""
        k = used.size
        lifted = self._lifted.get(tuple(used))
        if lifted is None:
            eps = 1e-9 * float(np.trace(self.hessian)) / self.m
            weights = np.zeros((self.m + k, self.m + k))
            weights[: self.m, : self.m] = np.linalg.cholesky(self.w_wt)
            weights[self.m :, self.m :] = np.eye(k) / math.sqrt(eps)
            lower = None if self.lower is None else np.concatenate((self.lower, np.zeros(k)))
            upper = None if self.upper is None else np.concatenate((self.upper, np.full(k, np.inf)))
            lifted = Projector(
                self.m + k,
                weights=weights,
                lower=lower,
                upper=upper,
                solver=self.solver,
                analytic=self.analytic,
                tolerance=self.tolerance,
                slack_weight=self.slack_weight,
            )
            self._lifted[tuple(used)] = lifted
        n = G.shape[0]
        select = np.zeros((k, self.m))
        select[np.arange(k), used] = 1.0
        G_lift = np.zeros((n + 2 * k, self.m + k))
        G_lift[:n, : self.m] = G
        G_lift[:n, self.m :] = C[:, used]
        G_lift[n : n + k, : self.m] = select
        G_lift[n + k :, : self.m] = -select
        G_lift[n:, self.m :] = np.vstack((-np.eye(k), -np.eye(k)))
        g_lift = np.concatenate((g, np.zeros(2 * k)))
        x_nominal = np.concatenate((u_nominal, np.zeros(k)))
        proj = lifted._project_linear(x_nominal, G_lift, g_lift)
        u = proj.u[: self.m]
        excess = G @ u + C @ np.abs(u) - g
        bad = np.flatnonzero(excess > self._robust_tolerances(G, g, C, u))
        feasible = bad.size == 0 and self.within_bounds(u)
        return Projection(u, proj.path, feasible, proj.solver, proj.solver_status, bad, violated)

    def _project_linear(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray, analytic: bool = True
    ) -> Projection:
        residual = G @ u_nominal - g
        if not math.isfinite(residual.sum()) and not (
            np.isfinite(G).all() and np.isfinite(g).all()
        ):
            raise ValueError("conditions G u <= g contain NaN or inf (check the constraint rows)")
        violated = residual > self._tolerances(G, g, u_nominal)
        any_violated = bool(violated.any())
        if not any_violated and self.within_bounds(u_nominal):
            return Projection(u_nominal.copy(), "nominal", True, nominal_violated=violated)
        if self.analytic and analytic and any_violated:
            u = self._analytic(u_nominal, G, g, residual, violated)
            if u is not None:
                return Projection(u, "analytic", True, nominal_violated=violated)
        # Rows scaled to unit norm: the same set, and backends cope with badly scaled rows
        # (e.g. CBF rows with a tiny input gain) far better.
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        scale = 1.0 / np.where(norms > 0, norms, 1.0)
        Gs, gs = G * scale[:, None], g * scale
        # The backends' tolerances are absolute (DAQP: 1e-11). Where a condition keeps u
        # further than 1e8 from the origin (a CBF row of input gain ~5e-10 just inside at
        # speed needed |u| ~ 1e23) rounding alone breaks them: DAQP said "infeasible", and
        # quadprog either missed the bounds by rounding or never returned (a condition
        # u_1 <= -1.3e17, --hypothesis-seed=20261224). The projection is invariant under
        # u = s v (cost s^2 ||W^-1 (v - u_nominal / s)||^2), so after the first backend fails
        # it is solved in v, s the power of two nearest that distance (exact division),
        # before the second opinion is asked. Problems the first backend solves stay as
        # they were.
        distance = _distance_scale(gs)
        attempts = [(self.solver, 1.0)]
        if distance != 1.0:
            attempts.append((self.solver, distance))
        if self.second_opinion is not None:
            attempts.append((self.second_opinion, 1.0))
        notes: list[str] = []
        for solver, factor in attempts:
            u, status = self._qp(u_nominal, Gs, gs, solver, factor)
            if u is not None:
                reason = self._rejection(G, g, u)
                if reason is None:
                    status = "; ".join((*notes, _attempt(solver, factor, self.solver, status)))
                    return Projection(u, "qp", True, solver, status, nominal_violated=violated)
                status = f"{status}; rejected: {reason}"
            notes.append(_attempt(solver, factor, self.solver, status))
        result = self._fallback(u_nominal, G, g, "; ".join(notes))
        result.nominal_violated = violated
        return result

    def _qp(
        self, u_nominal: np.ndarray, Gs: np.ndarray, gs: np.ndarray, solver: str, scale: float = 1.0
    ) -> tuple[np.ndarray | None, str]:
        """One backend's point for the projection (None: it gave none), snapped to the bounds.

        A point within rounding of a bound (``tolerance`` relative to the bound) is clipped
        onto it: backends land there by round-off on problems with huge linear terms (a
        nominal input of 1e8 leaves quadprog 3e-9 past a bound of 957). The conditions are
        checked on the clipped point.
        """
        try:
            if scale == 1.0:
                x, status = solve_dense_qp(
                    self.hessian, -self.hessian @ u_nominal, Gs, gs, self.lower, self.upper, solver
                )
            else:  # u = scale v (see _project_linear)
                x, status = solve_dense_qp(
                    self.hessian,
                    -self.hessian @ (u_nominal / scale),
                    Gs,
                    gs / scale,
                    None if self.lower is None else self.lower / scale,
                    None if self.upper is None else self.upper / scale,
                    solver,
                )
                x = None if x is None else np.asarray(x, dtype=float) * scale
            u = None if x is None else _point(x, self.m)
        except Exception as err:  # a failing backend must not end the control loop
            return None, _backend_error(err)
        if (
            u is not None
            and self.lower is not None
            and self.upper is not None  # (bounded)
            and not self.within_bounds(u)
            and np.isfinite(u).all()
        ):
            slack = self.tolerance * (1.0 + np.abs(u))
            if ((u >= self.lower - slack) & (u <= self.upper + slack)).all():
                u = np.clip(u, self.lower, self.upper)
        return u, status

    def _analytic(
        self,
        u_nominal: np.ndarray,
        G: np.ndarray,
        g: np.ndarray,
        residual: np.ndarray,
        violated: np.ndarray,
    ) -> np.ndarray | None:
        """(3.38) on a maximal independent subset (3.37) of the violated rows, KKT-checked.

        u = u_nominal - W W^T A^T lambda with (A W W^T A^T) lambda = A u_nominal + b - z_c;
        accepted only if lambda >= 0 and u satisfies every condition (then it is the unique
        optimum of (3.31), Lemma 3.3).
        """
        index = violated.nonzero()[0]
        if index.size == 1:
            row = G[index[0]]
            wrow = self.w_wt @ row if self.weighted else row
            curvature = float(row @ wrow)
            if not curvature > 0.0:
                return None
            u = u_nominal - wrow * (residual[index[0]] / curvature)
            return u if self.admissible(G, g, u) else None
        rows = G[index]
        wgt = rows @ self.w_wt if self.weighted else rows
        gram = wgt @ rows.T
        # Cholesky solve of the Gram system; it fails exactly when the rows are dependent.
        _, multipliers, info = dposv(gram, residual[index])
        if info != 0:
            # Pivoted QR picks a maximal linearly independent subset of the rows, (3.37).
            _, r, piv = scipy.linalg.qr(rows.T, mode="economic", pivoting=True)
            diag = np.abs(np.diag(r))
            rank = int((diag > 1e-10 * max(diag[0], 1e-300)).sum())
            if rank == 0:
                return None
            keep = np.sort(piv[:rank])
            index, rows, wgt = index[keep], rows[keep], wgt[keep]
            _, multipliers, info = dposv(wgt @ rows.T, residual[index])
            if info != 0:
                return None
        smallest = multipliers.min()
        if smallest < 0 and smallest < -1e-12 * (1.0 + np.abs(multipliers).max()):
            return None
        u = u_nominal - wgt.T @ multipliers
        return u if self.admissible(G, g, u) else None

    def _rejection(self, G: np.ndarray, g: np.ndarray, u: np.ndarray) -> str | None:
        """Why a backend's point is not a solution (None: it satisfies everything)."""
        if not np.isfinite(u).all():
            return "the returned point is not finite"
        if not self.within_bounds(u):
            return "the returned point is outside the input bounds"
        if (G @ u - g > self._tolerances(G, g, u)).any():
            return "the returned point violates the conditions"
        return None

    def _fallback(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray, status: str
    ) -> Projection:
        """The slack QP, its point checked (KKT); the least-squares input otherwise.

        Both work on the rows scaled to unit norm, so a slack is the distance in input
        space by which u misses a condition's half-space, whatever the row's scale (a CBF
        row with a tiny input gain is not cheaper to violate than any other).
        """
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        scale = 1.0 / np.where(norms > 0, norms, 1.0)
        Gs, gs = G * scale[:, None], g * scale
        try:
            u, slack_status = self._slack_qp(u_nominal, Gs, gs)
            if u is None:
                status = f"{status}; slack QP: {slack_status}"
        except Exception as err:  # the fallback must not raise either
            u, status = None, f"{status}; slack QP: {_backend_error(err)}"
        if u is not None:
            if not (np.isfinite(u).all() and self.within_bounds(u)):
                status = f"{status}; slack QP rejected: not finite or outside the input bounds"
                u = None
            elif not self._slack_optimal(u_nominal, Gs, gs, u):
                status = f"{status}; slack QP rejected: its point is not the minimizer (KKT)"
                u = None
        if u is not None:
            violated = self.violations(G, g, u)
            return Projection(u, "slack", violated.size == 0, _SLACK_SOLVER, status, violated)
        u_lsq, note = self._least_squares(u_nominal, Gs, gs)
        if note:
            status = f"{status}; {note}"
        violated = self.violations(G, g, u_lsq)
        return Projection(u_lsq, "least_squares", violated.size == 0, self.solver, status, violated)

    def _slack_optimal(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray, u: np.ndarray
    ) -> bool:
        """First-order optimality of ``u`` for the slack QP with the slacks eliminated:
        J(u) = 1/2 (u - u_no)^T H (u - u_no) + slack_weight / 2 ||max(G u - g, 0)||^2 is
        convex and continuously differentiable, so u (within the bounds) is its minimizer
        exactly when the projected gradient vanishes. The tolerance (1e-3 relative) is far
        above a backend's round-off and far below the gradient at a wrong point (e.g. the
        nominal input, where it is slack_weight times the violation)."""
        pull = self.hessian @ (u - u_nominal)
        push = self.slack_weight * (G.T @ np.maximum(G @ u - g, 0.0))
        gradient = pull + push
        if self.bounded:
            at_lower = u <= self._lower_active
            at_upper = u >= self._upper_active
            gradient = np.where(at_lower, np.minimum(gradient, 0.0), gradient)
            gradient = np.where(at_upper, np.maximum(gradient, 0.0), gradient)
        size = 1.0 + float(np.linalg.norm(pull)) + float(np.linalg.norm(push))
        return float(np.linalg.norm(gradient)) <= 1e-3 * size

    def _slack_qp(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
        n = G.shape[0]
        m = self.m
        hessian = np.zeros((m + n, m + n))
        hessian[:m, :m] = self.hessian
        hessian[m:, m:] = self.slack_weight * np.eye(n)
        linear = np.concatenate((-self.hessian @ u_nominal, np.zeros(n)))
        A = np.hstack((G, -np.eye(n)))
        lower = np.concatenate(
            (np.full(m, -np.inf) if self.lower is None else self.lower, np.zeros(n))
        )
        upper = np.concatenate(
            (np.full(m, np.inf) if self.upper is None else self.upper, np.full(n, np.inf))
        )
        # DAQP whatever the chosen backend: its iteration limit bounds the fallback's time.
        # quadprog, an active-set method without one, stayed in the slack QP of a robust
        # projection (8 conditions on 2 inputs, 9e18 from the origin) for over 20 min
        # (long fuzz, --hypothesis-seed=4242001).
        x, status = solve_dense_qp(hessian, linear, A, g, lower, upper, _SLACK_SOLVER)
        return (None if x is None else _point(x, m + n)[:m]), status

    def _least_squares(
        self, u_nominal: np.ndarray, G: np.ndarray, g: np.ndarray
    ) -> tuple[np.ndarray, str]:
        """Bounded least squares on the violated rows, for the correction d = u - u_nominal.

        min ||G_v d - (g_v - G_v u_nominal)|| within the shifted bounds (scipy's lsq_linear),
        starting from the clipped nominal input; rows the correction makes violated join G_v
        and it is solved again (at most once per row). Fixed inputs (lower == upper) are
        taken out first. Last resorts, should lsq_linear fail: numpy's minimum-norm lstsq,
        then the mean of the rows' own projections (Cimmino), each clipped to the bounds.
        Returns the input and a note ("" normally).
        """
        lower = np.full(self.m, -np.inf) if self.lower is None else self.lower
        upper = np.full(self.m, np.inf) if self.upper is None else self.upper
        start = np.clip(u_nominal, lower, upper)
        working = G @ start - g > 0
        free = lower < upper
        if not working.any() or not free.any():
            return start, ""
        low, high = lower[free] - start[free], upper[free] - start[free]
        u, notes = start, []
        for _ in range(G.shape[0]):
            rows = G[working][:, free]
            target = g[working] - G[working] @ start
            d = None
            try:
                # BVLS, not the default TRF: TRF's line search never ends once its step
                # halves to 0 without a decrease by rounding (scipy issue 18908), which
                # happened on contradictory rows with right-hand sides of ~1e8.
                result = scipy.optimize.lsq_linear(rows, target, bounds=(low, high), method="bvls")
                if np.isfinite(result.x).all():
                    d = result.x
                else:
                    notes.append("lsq_linear returned non-finite values")
            except Exception as err:
                notes.append(f"lsq_linear: {_backend_error(err)}")
            if d is None:
                d, last = _last_resort(rows, target)
                notes.append(last)
            u = start.copy()
            u[free] += d
            u = np.clip(u, lower, upper)
            new = (G @ u - g > self._tolerances(G, g, u)) & ~working
            if not new.any():
                break
            working |= new
        return u, "; ".join(dict.fromkeys(notes))


#: conditions (rows of unit norm) that keep u further than this from the origin get a scaled
#: second attempt (:meth:`Projector._project_linear`)
_SCALED_DISTANCE = 1e8


def _attempt(solver: str, scale: float, first: str, status: str) -> str:
    """A backend's answer in ``solver_status``: named unless it is the first, scaled if so."""
    if scale != 1.0:
        status = f"scaled by {scale:.0e}: {status}"
    return status if solver == first and scale == 1.0 else f"{solver}: {status}"


def _distance_scale(g: np.ndarray) -> float:
    """1, or the power of two nearest the largest distance -g_i > :data:`_SCALED_DISTANCE` by
    which a condition G_i u <= g_i (unit rows) keeps u from the origin."""
    largest = -float(g.min()) if g.shape[0] else 0.0
    if not largest > _SCALED_DISTANCE or not math.isfinite(largest):
        return 1.0
    return math.ldexp(1.0, math.frexp(largest)[1])


def _last_resort(rows: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, str]:
    """Correction d toward rows d = target when lsq_linear failed: minimum-norm lstsq, or the
    mean of the projections onto each row (plain arithmetic, finite for finite rows)."""
    try:
        d = np.linalg.lstsq(rows, target, rcond=None)[0]
        if np.isfinite(d).all():
            return d, "minimum-norm least-squares correction"
    except Exception:  # the Cimmino step below needs no solver
        pass
    norms = np.einsum("ij,ij->i", rows, rows)
    usable = norms > 0
    if not usable.any():
        return np.zeros(rows.shape[1]), "no input moves the violated conditions"
    steps = rows[usable] * (target[usable] / norms[usable])[:, None]
    return steps.mean(axis=0), "averaged row projections (Cimmino step)"


def _point(x: ArrayLike, size: int) -> np.ndarray:
    """A backend's answer as a float vector of ``size`` entries (ValueError otherwise)."""
    u = np.asarray(x, dtype=float)
    if u.shape != (size,):
        raise ValueError(f"the backend returned a point of shape {u.shape}, expected ({size},)")
    return u


def _backend_error(err: BaseException) -> str:
    """``"backend error: Type: message"`` (the message cut at 200 characters)."""
    message = str(err)
    if len(message) > 200:
        message = message[:197] + "..."
    return f"backend error: {type(err).__name__}: {message}"


def _check_solver(solver: str) -> str:
    if solver == "daqp":
        return solver
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise SolverNotFound(
            f"QP backend {solver!r} is not installed; available: "
            f"{sorted({'daqp', *qpsolvers.available_solvers})} (daqp and quadprog come with "
            "safe-envs; another backend installs with pip, e.g. `pip install osqp`)"
        )
    return solver


def _second_opinion(solver: str) -> str | None:
    """The backend asked when ``solver`` fails: quadprog for DAQP (if installed), else DAQP.

    Active-set methods fail on different problems: DAQP can report "infeasible" on nearly
    parallel rows that admit inputs, quadprog can miss a tiny right-hand side by rounding
    where DAQP does not (tests/fuzz/test_fuzz_regressions.py). Asked only after a failure, it
    costs nothing on the usual path.
    """
    if solver != "daqp":
        return "daqp"
    import qpsolvers

    return "quadprog" if "quadprog" in qpsolvers.available_solvers else None


def _bounds(
    lower: ArrayLike | None, upper: ArrayLike | None, m: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    if lower is None and upper is None:
        return None, None
    lo = np.full(m, -np.inf) if lower is None else bound_vector(lower, "lower", m)
    hi = np.full(m, np.inf) if upper is None else bound_vector(upper, "upper", m)
    if not (lo <= hi).all():
        raise ValueError(f"input bounds need lower <= upper, got {lo} and {hi}")
    return lo, hi
