"""Corrective control: from constraint rows and a nominal input to the safe input.

One object per controlled plant input. Each call builds the linear conditions G u <= g of the
chosen method for every constraint row and projects the nominal input onto them:

* invariance control (sec. 3.1): rows in the active set (3.29) get a_i u + b_i <= z_c,i with the
  corrective pseudo input (3.16); with ``sampling_time`` set, the sampled-time variant of
  sec. 3.2.2 (extended active set (3.52), adapted gamma (3.53)-(3.55), Algorithm 1);
* CBF-based control (sec. 3.3): every row gets a_B,i u + b_B,i <= mu_i / B_i (3.74);
* both at once, chosen per row (Remark 3.15), plus the optional boundedness condition of
  Theorem 3.3 and optional input bounds.

The projection (3.31)/(3.38) with cost (3.32) or (3.33) lives in :mod:`.projection`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._validation import as_vector, per_row
from .barrier import barrier_conditions
from .boundedness import BoundednessCondition, LyapunovRate
from .invariance import corrective_pseudo_input, invariance_function
from .projection import Projection, Projector
from .report import FilterReport
from .rows import ConstraintRows
from .sampled import adapted_gamma, max_invariance_over_interval

METHODS = ("invariance", "cbf")
_EMPTY_INT = np.zeros(0, dtype=np.int64)


class CorrectiveControl:
    """Safety filter core: ``u_safe, report = control.filter(u_nominal, rows)``.

    Args:
        input_dim: dimension m of the plant input u.
        method: ``"invariance"`` or ``"cbf"``, or one of them per constraint row.
        gamma: gamma_i < 0 of the invariance functions (units of h^(r)); scalar or per row.
            CBF rows use it for their recovery condition outside the admissible set.
        mu, zeta_a, zeta_b: CBF parameters of (3.72)/(3.74), scalar or per row.
        sampling_time: T_A; when given, invariance rows use the sampled-time method of
            sec. 3.2.2 instead of the continuous-time switching law of sec. 3.1.
        weights: W of the weighted cost (3.33); identity (3.32) when omitted.
        input_lower, input_upper: optional box bounds on u (not in the thesis; when they
            conflict with the constraint conditions the fallback of :mod:`.projection` applies).
        boundedness: the Theorem 3.3 condition; each call then needs a ``lyapunov`` rate.
        solver: QP backend (``"daqp"`` default, ``"quadprog"``, or another qpsolvers name).
        analytic: try the analytic solution (3.38) before the QP backend.
        tolerance: tolerance when checking a point against the conditions.
    """

    def __init__(
        self,
        input_dim: int,
        method: str | Sequence[str] = "invariance",
        gamma: float | Sequence[float] = -1.0,
        mu: float | Sequence[float] = 10.0,
        zeta_a: float | Sequence[float] = 1.0,
        zeta_b: float | Sequence[float] = 1.0,
        sampling_time: float | None = None,
        weights=None,
        input_lower=None,
        input_upper=None,
        boundedness: BoundednessCondition | None = None,
        solver: str = "daqp",
        analytic: bool = True,
        tolerance: float = 1e-9,
    ):
        if int(input_dim) < 1:
            raise ValueError(f"input_dim must be >= 1, got {input_dim}")
        self.input_dim = int(input_dim)
        if isinstance(method, str):
            if method not in METHODS:
                raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        else:
            bad = [m for m in method if m not in METHODS]
            if bad:
                raise ValueError(f"method entries must be one of {METHODS}, got {bad}")
        self.method = method
        self._gamma, self._mu, self._zeta_a, self._zeta_b = gamma, mu, zeta_a, zeta_b
        if sampling_time is not None and not (np.isfinite(sampling_time) and sampling_time > 0):
            raise ValueError(f"sampling_time must be positive, got {sampling_time}")
        self.sampling_time = None if sampling_time is None else float(sampling_time)
        if boundedness is not None and not isinstance(boundedness, BoundednessCondition):
            raise ValueError("boundedness must be a BoundednessCondition")
        self.boundedness = boundedness
        self.projector = Projector(
            self.input_dim,
            weights=weights,
            lower=input_lower,
            upper=input_upper,
            solver=solver,
            analytic=analytic,
            tolerance=tolerance,
        )
        self._cache: dict[int, tuple] = {}
        # Check signs and finiteness now; lengths are checked against the rows at the call.
        for name, value, sign in (
            ("gamma", gamma, "negative"),
            ("mu", mu, "positive"),
            ("zeta_a", zeta_a, "positive"),
            ("zeta_b", zeta_b, "positive"),
        ):
            arr = np.atleast_1d(np.asarray(value, dtype=float))
            per_row(arr, name, arr.shape[0], **{sign: True})

    def _params(self, count: int) -> tuple:
        """Per-row parameter arrays for ``count`` rows (validated once, then cached)."""
        cached = self._cache.get(count)
        if cached is not None:
            return cached
        if isinstance(self.method, str):
            barrier = np.full(count, self.method == "cbf")
        else:
            if len(self.method) != count:
                raise ValueError(
                    f"method names {len(self.method)} rows but the constraints have {count}"
                )
            barrier = np.array([m == "cbf" for m in self.method])
        params = (
            per_row(self._gamma, "gamma", count, negative=True),
            per_row(self._mu, "mu", count, positive=True),
            per_row(self._zeta_a, "zeta_a", count, positive=True),
            per_row(self._zeta_b, "zeta_b", count, positive=True),
            barrier,
            bool(barrier.any()),
            bool(barrier.all()),
        )
        self._cache[count] = params
        return params

    def filter(
        self,
        u_nominal,
        rows: ConstraintRows,
        lyapunov: LyapunovRate | None = None,
    ) -> tuple[np.ndarray, FilterReport]:
        """Return the safe input u_safe and a :class:`FilterReport`.

        Raises ValueError for bad input (NaN/inf, wrong shapes, missing Lyapunov rate); a
        problem that cannot be solved is not an error: it gets a fallback input and
        ``report.feasible = False``.
        """
        u_no = as_vector(u_nominal, "u_nominal", self.input_dim)
        if not isinstance(rows, ConstraintRows):
            raise ValueError(f"rows must be ConstraintRows, got {type(rows).__name__}")
        if rows.input_dim != self.input_dim:
            raise ValueError(
                f"rows are linearized for {rows.input_dim} inputs, the filter has {self.input_dim}"
            )
        D, r, a, b = rows.derivatives, rows.relative_degree, rows.a, rows.b
        if not np.isfinite(D.sum() + a.sum() + b.sum()):
            raise ValueError("constraint rows contain NaN or inf (check the state / kinematics)")
        gamma, mu, zeta_a, zeta_b, barrier, any_barrier, all_barrier = self._params(rows.count)
        if (self.boundedness is None) != (lyapunov is None):
            raise ValueError(
                "pass a LyapunovRate exactly when the filter has a boundedness condition"
            )

        count = rows.count
        values = np.empty(count)
        extra_G, extra_g = [], []
        outside = np.zeros(count, dtype=bool)
        barrier_G = barrier_g = None
        if any_barrier:
            sel = barrier if not all_barrier else slice(None)
            barrier_G, barrier_g, values[sel], outside[sel] = barrier_conditions(
                D[sel], r[sel], a[sel], b[sel], mu[sel], zeta_a[sel], zeta_b[sel], gamma[sel]
            )
            extra_G.append(barrier_G)
            extra_g.append(barrier_g)
        if lyapunov is not None:
            row, bound = self.boundedness.row(lyapunov, u_no)
            extra_G.append(row[None, :])
            extra_g.append(np.array([bound]))

        invariance = ~barrier if any_barrier else None
        if all_barrier:
            phi = None
        else:
            phi = invariance_function(D, r, gamma)
            if invariance is not None:
                values[invariance] = phi[invariance]
            else:
                values = phi

        if self.sampling_time is None or all_barrier:
            active = phi >= 0 if phi is not None else np.zeros(count, dtype=bool)
            if invariance is not None:
                active &= invariance
            if not active.any() and not extra_G:
                if self.projector.within_bounds(u_no):
                    return u_no, self._report(u_no, u_no, active, values, rows, outside, None, 0)
            z_c = (
                corrective_pseudo_input(phi[active], D[active], r[active], gamma[active])
                if (active.any())
                else np.zeros(0)
            )
            G, g = _stack([a[active], *extra_G], [z_c - b[active], *extra_g], self.input_dim)
            proj = self.projector.project(u_no, G, g)
            return proj.u, self._report(
                u_no, proj.u, active, values, rows, outside, proj, 1, barrier_G, barrier_g, barrier
            )

        return self._sampled(
            u_no,
            rows,
            phi,
            gamma,
            invariance,
            extra_G,
            extra_g,
            values,
            outside,
            barrier_G,
            barrier_g,
            barrier,
        )

    def _sampled(
        self,
        u_no,
        rows,
        phi,
        gamma,
        invariance,
        extra_G,
        extra_g,
        values,
        outside,
        barrier_G,
        barrier_g,
        barrier,
    ):
        """Algorithm 1: grow B_max until the extended active set (3.52) stops changing."""
        D, r, a, b = rows.derivatives, rows.relative_degree, rows.a, rows.b
        T = self.sampling_time
        m = self.input_dim
        proj: Projection | None = None
        iterations = 0
        u = u_no
        if extra_G:
            G, g = _stack(extra_G, extra_g, m)
            proj = self.projector.project(u_no, G, g)
            u, iterations = proj.u, 1
        elif not self.projector.within_bounds(u_no):
            proj = self.projector.project(u_no, np.zeros((0, m)), np.zeros(0))
            u, iterations = proj.u, 1
        b_max = np.zeros(rows.count, dtype=bool)
        z_c = None
        while True:
            phi_max = max_invariance_over_interval(D, r, gamma, a @ u + b, T, phi)
            chat = phi_max >= 0
            if invariance is not None:
                chat &= invariance
            new = chat & ~b_max
            if not new.any():
                break
            b_max |= new
            if z_c is None:
                z_c = _sampled_pseudo_input(phi, D, r, gamma, T)
            G, g = _stack([a[b_max], *extra_G], [z_c[b_max] - b[b_max], *extra_g], m)
            proj = self.projector.project(u_no, G, g)
            u = proj.u
            iterations += 1
        return u, self._report(
            u_no, u, b_max, values, rows, outside, proj, iterations, barrier_G, barrier_g, barrier
        )

    def _report(
        self,
        u_no,
        u,
        active,
        values,
        rows,
        outside,
        proj,
        iterations,
        barrier_G=None,
        barrier_g=None,
        barrier=None,
    ) -> FilterReport:
        diff = u - u_no
        correction = float(np.sqrt(diff @ diff))
        if barrier_G is not None:
            # CBF rows count as active where their condition binds at u_safe (or they are
            # outside the admissible set and carry the recovery condition).
            active = active.copy()
            slack = barrier_G @ u - barrier_g
            binding = slack >= -self.projector._tolerances(barrier_G, barrier_g, u)
            active[barrier] = binding | outside[barrier]
        if proj is None:
            return FilterReport(
                active,
                values,
                rows.h,
                False,
                0.0,
                True,
                "nominal",
                None,
                "not called",
                None,
                _EMPTY_INT,
                outside,
                iterations,
            )
        return FilterReport(
            active,
            values,
            rows.h,
            correction > 0.0,
            correction,
            proj.feasible,
            proj.path,
            proj.solver,
            proj.solver_status,
            proj.fallback,
            proj.violated,
            outside,
            iterations,
        )


def _sampled_pseudo_input(phi, D, r, gamma, T) -> np.ndarray:
    """z_c,i[k] of (3.53): (3.16) where Phi_i[k] >= 0, the adapted gamma_hat_i elsewhere.

    Rows enter B_max only once they are (or would become) active; a row in B_max with
    Phi_i[k] < 0 keeps gamma_hat_i for the rest of Algorithm 1, which keeps Phi_i^max <= 0.
    """
    z_c = corrective_pseudo_input(phi, D, r, gamma)
    below = phi < 0
    if below.any():
        z_c[below] = adapted_gamma(D[below], r[below], gamma[below], T)
    return z_c


def _stack(G_parts, g_parts, m: int):
    G_parts = [p for p in G_parts if p.shape[0]]
    g_parts = [p for p in g_parts if p.shape[0]]
    if not G_parts:
        return np.zeros((0, m)), np.zeros(0)
    if len(G_parts) == 1:
        return G_parts[0], g_parts[0]
    return np.concatenate(G_parts), np.concatenate(g_parts)
