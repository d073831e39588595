"""Corrective control: from constraint rows and a nominal input to the safe input.

One object per controlled plant input. Each call builds the linear conditions G u <= g of the
chosen method for every constraint row and projects the nominal input onto them:

* invariance control (sec. 3.1): rows in the active set (3.29) get a_i u + b_i <= z_c,i with the
  corrective pseudo input (3.16); with ``sampling_time`` set, the sampled-time variant of
  sec. 3.2.2 (extended active set (3.52), adapted gamma (3.53)-(3.55), Algorithm 1), with
  each condition held at both ends of the interval for rows that carry the pseudo input's
  rate (Theorem 3.5 over Lemma 3.7's S_a, S_b, (3.57); see :meth:`CorrectiveControl._sampled`);
* CBF-based control (sec. 3.3): every row gets a_B,i u + b_B,i <= mu_i / B_i (3.74);
* both at once, chosen per row (Remark 3.15), plus the optional boundedness condition of
  Theorem 3.3 and optional input bounds.

Rows with :class:`~.rows.UncertaintyBounds` (robust or probabilistic satisfaction, ch. 4) use
the robust invariance function (4.14)-(4.15) -- the invariance function of the chain
h^(k) + Delta_h^(k),max -- for the active set (Def. 4.3 / 4.5) and z_c, and the conditions
a u + |Delta_a|^max^T |u| + b + Delta_b^max <= z_c (4.17) / (4.24), or the CBF conditions
(4.18) / (4.25) of :func:`.barrier.uncertain_barrier_conditions`. Scenario rows (4.26) /
(4.27) are ordinary rows, one per scenario; any mix shares one projection (Theorem 4.10).

The projection (3.31)/(3.38) with cost (3.32) or (3.33) lives in :mod:`.projection`.

Calls on exact rows of relative degree <= 2 with one method for every row (and no boundedness
condition) run in the compiled kernel of :mod:`.kernel` first; a call it declines (a QP
needed, binding input bounds, non-finite data) runs in the general path here, which covers
everything and has the QP backends, the fallbacks and the error messages.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
from numpy.typing import ArrayLike

from . import kernel
from ._validation import as_vector, bound_vector, integer, per_row
from ._validation import sampling_time as check_sampling_time
from .algorithm1 import grow_maximum_active_set
from .barrier import barrier_conditions, uncertain_barrier_conditions
from .batch import BatchReport, RowBatch
from .boundedness import BoundednessCondition, LyapunovRate
from .invariance import corrective_pseudo_input, invariance_function
from .projection import Projection, Projector
from .report import FilterReport
from .rows import ConstraintRows, UncertaintyBounds
from .sampled_barrier import HeldBarrierRows

#: the two methods: invariance control (sec. 3.1, 3.2) and CBF control (sec. 3.3)
Method = Literal["invariance", "cbf"]
METHODS: tuple[Method, ...] = ("invariance", "cbf")
#: a parameter given once for every row or per row
PerRow = float | Sequence[float] | np.ndarray
_EMPTY_INT = np.zeros(0, dtype=np.int64)
_NO_RATE_A, _NO_RATE_B = np.zeros((1, 1, 1)), np.zeros((1, 1))
_NO_BOUND = np.zeros(0)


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
        method: Method | Sequence[Method] = "invariance",
        gamma: PerRow = -1.0,
        mu: PerRow = 10.0,
        zeta_a: PerRow = 1.0,
        zeta_b: PerRow = 1.0,
        sampling_time: float | None = None,
        weights: ArrayLike | None = None,
        input_lower: ArrayLike | None = None,
        input_upper: ArrayLike | None = None,
        boundedness: BoundednessCondition | None = None,
        solver: str = "daqp",
        analytic: bool = True,
        tolerance: float = 1e-9,
    ) -> None:
        self.input_dim = integer(input_dim, "input_dim", minimum=1)
        if isinstance(method, str):
            if method not in METHODS:
                raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        else:
            bad = [m for m in method if m not in METHODS]
            if bad:
                raise ValueError(f"method entries must be one of {METHODS}, got {bad}")
        self.method = method
        self._gamma, self._mu, self._zeta_a, self._zeta_b = gamma, mu, zeta_a, zeta_b
        self.sampling_time = check_sampling_time(sampling_time)
        if boundedness is not None and not isinstance(boundedness, BoundednessCondition):
            raise ValueError("boundedness must be a BoundednessCondition")
        self.boundedness = boundedness
        m = self.input_dim
        self.projector = Projector(
            m,
            weights=weights,
            lower=None if input_lower is None else bound_vector(input_lower, "input_lower", m),
            upper=None if input_upper is None else bound_vector(input_upper, "input_upper", m),
            solver=solver,
            analytic=analytic,
            tolerance=tolerance,
        )
        self._cache: dict[int, _RowParameters] = {}
        lower, upper = self.projector.lower, self.projector.upper
        bounded = lower is not None and upper is not None  # (given together)
        self._kernel_lower: np.ndarray = _NO_BOUND if lower is None else lower
        self._kernel_upper: np.ndarray = _NO_BOUND if upper is None else upper
        if not bounded:
            self._kernel_lower = self._kernel_upper = _NO_BOUND
        # Check signs and finiteness now; lengths are checked against the rows at the call.
        for name, value, sign in (
            ("gamma", gamma, "negative"),
            ("mu", mu, "positive"),
            ("zeta_a", zeta_a, "positive"),
            ("zeta_b", zeta_b, "positive"),
        ):
            count = np.shape(value)[0] if np.ndim(value) == 1 else 1
            per_row(value, name, count, **{sign: True})

    def _params(self, count: int) -> _RowParameters:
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
            barrier = np.array([m == "cbf" for m in self.method], dtype=bool)
        params = _RowParameters(
            gamma=per_row(self._gamma, "gamma", count, negative=True),
            mu=per_row(self._mu, "mu", count, positive=True),
            zeta_a=per_row(self._zeta_a, "zeta_a", count, positive=True),
            zeta_b=per_row(self._zeta_b, "zeta_b", count, positive=True),
            barrier=barrier,
            any_barrier=bool(barrier.any()),
            barrier_count=int(barrier.sum()),
            all_barrier=bool(barrier.all()) and count > 0,
            none=np.zeros(count, dtype=bool),
            kernel_mode=self._kernel_mode(barrier, count),
        )
        params.none.flags.writeable = False
        self._cache[count] = params
        return params

    def _kernel_mode(self, barrier: np.ndarray, count: int) -> int | None:
        """The mode of :mod:`.kernel` for these rows' methods, None where it has none
        (mixed methods, a boundedness condition, no rows)."""
        if self.boundedness is not None or count == 0:
            return None
        if not barrier.any():
            if self.sampling_time is None:
                return kernel.CONTINUOUS_INVARIANCE
            return kernel.SAMPLED_INVARIANCE
        if barrier.all():
            if self.sampling_time is None:
                return kernel.CONTINUOUS_BARRIER
            return kernel.SAMPLED_BARRIER
        return None

    def filter(
        self,
        u_nominal: ArrayLike,
        rows: ConstraintRows,
        lyapunov: LyapunovRate | None = None,
    ) -> tuple[np.ndarray, FilterReport]:
        """Return the safe input u_safe and a :class:`FilterReport`.

        The steps: the rows' worst instance (robust and probabilistic rows, (4.15), (4.17)),
        the conditions that hold whatever the active set (CBF rows (3.74) / (4.18) / (4.25)
        and Theorem 3.3's (3.39)), the invariance functions, then the invariance conditions
        of the active set (3.29) (continuous time) or of Algorithm 1's B_max (sampled time),
        and the projection (3.31) onto all of them. The common calls run these steps in the
        compiled kernel (:mod:`.kernel`), with the same result.

        Raises ValueError for bad input (NaN/inf, wrong shapes, missing Lyapunov rate); a
        problem that cannot be solved is not an error: it gets a fallback input and
        ``report.feasible = False``.
        """
        u_no = self._checked_call(u_nominal, rows, lyapunov)
        params = self._params(rows.a.shape[0])
        if (
            params.kernel_mode is not None
            and rows.uncertainty is None
            and rows.derivatives.shape[1] <= 2
        ):
            solved = self._kernel_call(u_no, rows, params, params.kernel_mode)
            if solved is not None:
                return solved
        return self._general(u_no, rows, params, lyapunov)

    def _general(
        self,
        u_no: np.ndarray,
        rows: ConstraintRows,
        params: _RowParameters,
        lyapunov: LyapunovRate | None,
    ) -> tuple[np.ndarray, FilterReport]:
        """The filter without the compiled kernel: every kind of row, the QP backends and the
        fallbacks."""
        worst, abs_gain = _worst_instance(rows)
        fixed, barrier_owner, outside, barrier_values = self._fixed_conditions(
            u_no, rows, worst, params, lyapunov
        )
        phi, values, peak = _invariance_values(worst, params, barrier_values)
        if self._nominal_stands(u_no, phi, peak, params, abs_gain, lyapunov):
            # Most steps: nothing active, the nominal input passes unchanged (cheapest path).
            return u_no.copy(), _nominal_report(params, values, worst.h)
        call = _Call(
            u_no=u_no,
            rows=worst,
            abs_gain=abs_gain,
            params=params,
            fixed=fixed,
            barrier_owner=barrier_owner,
            outside=outside,
            values=values,
            phi=phi,
            ends=self._held_barrier_rows(worst, params, rows.uncertainty),
        )
        if self.sampling_time is not None and phi is not None:
            u, report = self._sampled(call, self.sampling_time, phi)
        else:
            u, report = self._continuous(call)
        return u, _with_limits(report, params, call.ends)

    def _kernel_call(
        self, u_no: np.ndarray, rows: ConstraintRows, params: _RowParameters, mode: int
    ) -> tuple[np.ndarray, FilterReport] | None:
        """The call in the compiled kernel (:mod:`.kernel`); None when it needs the general
        path (a QP, the bounds, non-finite data)."""
        rate_a, rate_b = rows.rate_a, rows.rate_b
        out = self._run_kernel(
            mode,
            params,
            u_no[None],
            rows.derivatives[None],
            _int64(rows.relative_degree),
            rows.a[None],
            rows.b[None],
            None if rate_a is None or rate_b is None else (rate_a[None], rate_b[None]),
        )
        if out.status[0] != kernel.DONE:
            return None
        u_safe = out.u[0]
        nominal = out.path[0] == kernel.NOMINAL
        correction = float(out.correction[0])
        return u_safe, FilterReport(
            active=out.active[0],
            values=out.values[0],
            h=rows.h,
            intervened=correction > 0.0,
            correction=correction,
            feasible=True,
            path="nominal" if nominal else "analytic",
            solver=None,
            solver_status="not called",
            fallback=None,
            violated=_EMPTY_INT,
            outside=out.outside[0],
            iterations=int(out.projections[0]),
            limits=np.full(rows.count, np.inf) if mode == kernel.SAMPLED_BARRIER else None,
        )

    def _run_kernel(
        self,
        mode: int,
        params: _RowParameters,
        u_no: np.ndarray,
        derivatives: np.ndarray,
        degree: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: tuple[np.ndarray, np.ndarray] | None,
    ) -> _KernelOutput:
        """:func:`.kernel.filter_rows` on N calls' arrays (leading axis N)."""
        N, count = a.shape[0], a.shape[1]
        out = _KernelOutput(
            u=np.empty((N, self.input_dim)),
            active=np.empty((N, count), dtype=bool),
            values=np.empty((N, count)),
            outside=np.empty((N, count), dtype=bool),
            status=np.empty(N, dtype=np.int64),
            path=np.empty(N, dtype=np.int64),
            projections=np.empty(N, dtype=np.int64),
            correction=np.empty(N),
        )
        projector = self.projector
        kernel.filter_rows(
            mode,
            u_no,
            derivatives,
            degree,
            a,
            b,
            _NO_RATE_A if rates is None else rates[0],
            _NO_RATE_B if rates is None else rates[1],
            rates is not None,
            params.gamma,
            params.mu,
            params.zeta_a,
            params.zeta_b,
            0.0 if self.sampling_time is None else self.sampling_time,
            projector.w_wt,
            projector.weighted,
            self._kernel_lower,
            self._kernel_upper,
            projector.tolerance,
            projector.analytic,
            out.u,
            out.active,
            out.values,
            out.outside,
            out.correction,
            out.status,
            out.path,
            out.projections,
        )
        return out

    def filter_batch(self, u_nominal: ArrayLike, rows: RowBatch) -> tuple[np.ndarray, BatchReport]:
        """N calls of :meth:`filter` at once: ``u_nominal`` ``(N, m)`` and the calls' rows as a
        :class:`~.batch.RowBatch`; returns ``(N, m)`` safe inputs and a
        :class:`~.batch.BatchReport`.

        The result is that of ``filter(u_nominal[e], rows[e])`` for every e: the calls the
        compiled kernel covers run in one pass over the batch, the others (a QP needed,
        input bounds binding, uncertain rows) leave it for the general path one by one.
        Without a boundedness condition (its Lyapunov rate is per call: use :meth:`filter`).
        """
        if not isinstance(rows, RowBatch):
            raise ValueError(f"rows must be a RowBatch, got {type(rows).__name__}")
        if self.boundedness is not None:
            raise ValueError(
                "filter_batch has no Lyapunov rate per call: filter with a boundedness "
                "condition call by call"
            )
        N, count, m = rows.a.shape
        if m != self.input_dim:
            raise ValueError(f"rows are linearized for {m} inputs, the filter has {self.input_dim}")
        u_no = np.asarray(u_nominal, dtype=float)
        if u_no.shape != (N, m):
            raise ValueError(f"u_nominal must have shape ({N}, {m}), got {u_no.shape}")
        bad = ~np.isfinite(u_no).all(axis=1)
        if bad.any():
            e = int(np.flatnonzero(bad)[0])
            raise ValueError(f"u_nominal[{e}] must be finite, got {u_no[e]}")
        params = self._params(count)
        mode = params.kernel_mode
        if mode is not None and rows.uncertainty is None and rows.derivatives.shape[2] <= 2:
            rate_a, rate_b = rows.rate_a, rows.rate_b
            out = self._run_kernel(
                mode,
                params,
                np.ascontiguousarray(u_no),
                rows.derivatives,
                _int64(rows.relative_degree),
                rows.a,
                rows.b,
                None if rate_a is None or rate_b is None else (rate_a, rate_b),
            )
        else:
            out = _KernelOutput(
                u=np.empty((N, m)),
                active=np.zeros((N, count), dtype=bool),
                values=np.empty((N, count)),
                outside=np.zeros((N, count), dtype=bool),
                status=np.full(N, kernel.NEEDS_GENERAL, dtype=np.int64),
                path=np.zeros(N, dtype=np.int64),
                projections=np.zeros(N, dtype=np.int64),
                correction=np.zeros(N),
            )
        correction = out.correction
        paths = ["nominal" if p == kernel.NOMINAL else "analytic" for p in out.path]
        report = BatchReport(
            active=out.active,
            values=out.values,
            h=rows.h,
            intervened=correction > 0.0,
            correction=correction,
            feasible=np.ones(N, dtype=bool),
            path=paths,
            iterations=out.projections,
            outside=out.outside,
            limits=np.full((N, count), np.inf) if mode == kernel.SAMPLED_BARRIER else None,
        )
        for index in np.flatnonzero(out.status != kernel.DONE):
            e = int(index)
            u_e, general = self._general(u_no[e], rows[e], params, None)
            out.u[e] = u_e
            report.active[e] = general.active
            report.values[e] = general.values
            report.outside[e] = general.outside
            report.intervened[e] = general.intervened
            report.correction[e] = general.correction
            report.feasible[e] = general.feasible
            report.iterations[e] = general.iterations
            report.path[e] = general.path
            report.general[e] = general
        return out.u, report

    def _checked_call(
        self, u_nominal: ArrayLike, rows: ConstraintRows, lyapunov: LyapunovRate | None
    ) -> np.ndarray:
        """The nominal input as a vector, after checking the call's arguments."""
        u_no = as_vector(u_nominal, "u_nominal", self.input_dim)
        if not isinstance(rows, ConstraintRows):
            raise ValueError(f"rows must be ConstraintRows, got {type(rows).__name__}")
        if rows.a.shape[1] != self.input_dim:
            raise ValueError(
                f"rows are linearized for {rows.a.shape[1]} inputs, the filter has {self.input_dim}"
            )
        if (self.boundedness is None) != (lyapunov is None):
            raise ValueError(
                "pass a LyapunovRate exactly when the filter has a boundedness condition"
            )
        return u_no

    def _fixed_conditions(
        self,
        u_no: np.ndarray,
        rows: ConstraintRows,
        worst: ConstraintRows,
        params: _RowParameters,
        lyapunov: LyapunovRate | None,
    ) -> tuple[list[Conditions], np.ndarray | None, np.ndarray, np.ndarray | None]:
        """The conditions that hold regardless of the invariance active set: the CBF rows'
        (3.74) (uncertain rows: (4.18) / (4.25)) first, then the boundedness condition (3.39).

        Returns ``(conditions, barrier_owner, outside, barrier_values)``: the row among the
        CBF rows of each CBF condition (None: one each), the mask of CBF rows outside the
        admissible set, and their barrier values (None without CBF rows).
        """
        fixed: list[Conditions] = []
        barrier_owner, outside, barrier_values = None, params.none, None
        if params.any_barrier:
            sel = slice(None) if params.all_barrier else params.barrier
            parameters = (params.mu[sel], params.zeta_a[sel], params.zeta_b[sel])
            bounds = rows.uncertainty
            if bounds is None:
                G, g, barrier_values, out = barrier_conditions(
                    rows.derivatives[sel],
                    rows.relative_degree[sel],
                    rows.a[sel],
                    rows.b[sel],
                    *parameters,
                    params.gamma[sel],
                )
                G_abs = None
            else:  # the nominal chain and its bounds; a keeps its nominal value
                G, G_abs, g, barrier_values, out, barrier_owner = uncertain_barrier_conditions(
                    rows.derivatives[sel],
                    rows.relative_degree[sel],
                    rows.a[sel],
                    rows.b[sel],
                    bounds.subset(sel),
                    *parameters,
                    params.gamma[sel],
                )
            if out is not None:
                outside = out if params.all_barrier else _scatter(params.none, params.barrier, out)
            fixed.append(Conditions(G, g, G_abs))
        if lyapunov is not None and self.boundedness is not None:  # given together
            row, bound = self.boundedness.row(lyapunov, u_no)
            fixed.append(Conditions(row[None, :], np.array([bound])))
        return fixed, barrier_owner, outside, barrier_values

    def _nominal_stands(
        self,
        u_no: np.ndarray,
        phi: np.ndarray | None,
        peak: float,
        params: _RowParameters,
        abs_gain: np.ndarray | None,
        lyapunov: LyapunovRate | None,
    ) -> bool:
        """Whether the nominal input is the answer without a projection: continuous time,
        exact invariance rows only, none active (every Phi_i < 0), no boundedness condition,
        and the input within its bounds."""
        if (
            phi is None
            or params.any_barrier
            or abs_gain is not None
            or self.sampling_time is not None
            or lyapunov is not None
        ):
            return False
        return bool(peak < 0) and self.projector.within_bounds(u_no)

    def _held_barrier_rows(
        self, worst: ConstraintRows, params: _RowParameters, bounds: UncertaintyBounds | None
    ) -> HeldBarrierRows | None:
        """In sampled time, the CBF rows that hold (3.74) at t_k + T too (:mod:`.sampled_barrier`):
        the exact ones; robust / probabilistic rows keep (4.18) / (4.25) at t_k (their worst
        instances are not one chain to propagate). None without CBF rows or in continuous
        time."""
        if self.sampling_time is None or not params.any_barrier:
            return None
        sel = slice(None) if params.all_barrier else params.barrier
        skip = None if bounds is None else bounds.uncertain()[sel]
        return HeldBarrierRows(
            worst.derivatives[sel],
            worst.relative_degree[sel],
            params.mu[sel],
            params.zeta_a[sel],
            params.zeta_b[sel],
            self.sampling_time,
            skip,
        )

    def _continuous(self, call: _Call) -> tuple[np.ndarray, FilterReport]:
        """Continuous-time invariance control (sec. 3.1): z_i <= z_c,i (3.16) for the rows of
        the active set (3.29), Phi_i >= 0."""
        rows, params, phi = call.rows, call.params, call.phi
        if phi is None:
            active = params.none
        else:
            active = phi >= 0
            if params.any_barrier:
                active &= ~params.barrier
        own = []
        if phi is not None and active.any():  # (phi None: nothing active)
            z_c = corrective_pseudo_input(
                phi[active],
                rows.derivatives[active],
                rows.relative_degree[active],
                params.gamma[active],
            )
            gain = None if call.abs_gain is None else call.abs_gain[active]
            own.append(Conditions(rows.a[active], z_c - rows.b[active], gain))
        proj, barrier_owner, projections = self._project(call, own)
        return proj.u, self._report(call, proj, active, projections, barrier_owner)

    def _project(
        self, call: _Call, own: list[Conditions]
    ) -> tuple[Projection, np.ndarray | None, int]:
        """Project onto the invariance conditions ``own`` and the fixed ones.

        With held CBF rows (sampled time, ``call.ends``) the projection is repeated while the
        held input of a CBF row breaks (3.74) at t_k + T, each time with the new limits
        z_i <= z^*_i after that row's own conditions. Returns ``(projection, barrier_owner,
        projections)``.
        """
        ends, fixed = call.ends, call.fixed
        projections = 0
        owner: np.ndarray | None
        while True:
            if ends is not None and ends.limited.any():
                limits, limit_owner = self._limit_conditions(call, ends)
                parts = [*own, fixed[0], limits, *fixed[1:]]
                base = (
                    np.arange(call.params.barrier_count)
                    if call.barrier_owner is None
                    else call.barrier_owner
                )
                owner = np.concatenate((base, limit_owner))
            else:
                parts, owner = [*own, *fixed], call.barrier_owner
            G, g, G_abs = _stack(parts, self.input_dim)
            proj = self.projector.project(call.u_no, G, g, G_abs)
            projections += 1
            if ends is None or not ends.grow(self._held_pseudo_input(call, ends, proj.u)):
                return proj, owner, projections

    def _held_pseudo_input(self, call: _Call, ends: HeldBarrierRows, u: np.ndarray) -> np.ndarray:
        """z of the CBF rows under u, the larger of t_k and t_k + T for rows with rates."""
        rows, params = call.rows, call.params
        sel = slice(None) if params.all_barrier else params.barrier
        z = rows.a[sel] @ u + rows.b[sel]
        if rows.rate_a is not None and rows.rate_b is not None:  # (given together)
            z = np.maximum(z, z + ends.T * (rows.rate_a[sel] @ u + rows.rate_b[sel]))
        return z

    def _limit_conditions(
        self, call: _Call, ends: HeldBarrierRows
    ) -> tuple[Conditions, np.ndarray]:
        """z_i <= z^*_i for the limited CBF rows (``ends``: ``call.ends``), at t_k and (rows
        with rates) t_k + T; with the row among the CBF rows of each condition."""
        rows, params = call.rows, call.params
        sel = slice(None) if params.all_barrier else params.barrier
        index = np.flatnonzero(ends.limited)
        a, b, limit = rows.a[sel][index], rows.b[sel][index], ends.limit[index]
        if rows.rate_a is None or rows.rate_b is None:  # (given together)
            return Conditions(a, limit - b), index
        T = ends.T
        rate_a, rate_b = rows.rate_a[sel][index], rows.rate_b[sel][index]
        moving = (rate_a != 0).any(axis=1) | (rate_b != 0)
        G = np.concatenate((a, a[moving] + T * rate_a[moving]))
        g = np.concatenate((limit - b, limit[moving] - b[moving] - T * rate_b[moving]))
        return Conditions(G, g), np.concatenate((index, index[moving]))

    def _sampled(self, call: _Call, T: float, phi: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        """Sampled-time invariance control (sec. 3.2.2): Algorithm 1 (:mod:`.algorithm1`)
        grows B_max until the extended active set (3.52) stops changing.

        With uncertainty bounds the chain is the worst instance and z its worst pseudo input
        a u + |Delta_a|^max^T |u| + b + Delta_b^max; Phi^max is monotone in both, so the
        interval bound of every instance is below the one computed here.

        Rows with rates (``rows.rate_a``, ``rows.rate_b``, see :mod:`.rows`) hold their
        condition at both ends of the interval, z_i <= z_c,i at t_k and
        z_i + T z_i' <= z_c,i at t_k + T, and their Phi_i^max is taken with the larger of the
        two: to first order in T, z_i is linear over the interval, so that is (3.57) over
        Lemma 3.7's S_a, S_b, which Theorem 3.5 needs, instead of the values at t_k alone
        (Assumption 3.6). Phi^max grows with z, so the larger end bounds the chain of the
        moving z. Without the rates a point sliding around a moving sphere gains
        Phi_i ~ h' z' T^2/(2 |gamma|) per step while z_c,i holds it, and the gains add up
        (SafeReach-v0 under a saturated policy: the hand sphere entered by 1.44 mm, above its
        1 mm tolerance, with every step feasible). Rows without rates (or with zero rates)
        get exactly the conditions they had before.

        CBF rows among them (Remark 3.15) keep their limits of :mod:`.sampled_barrier`
        (``ends``) through every projection. ``T`` is the sampling time, ``phi`` is
        ``call.phi`` (both known to be given here).
        """
        rows, params, gain = call.rows, call.params, call.abs_gain
        a, b, rate_a, rate_b = rows.a, rows.b, rows.rate_a, rows.rate_b
        moving = None
        if rate_a is not None:
            moving = (rate_a != 0).any(axis=1) | (rate_b != 0)
            if not moving.any():
                moving = None
        if call.fixed or not self.projector.within_bounds(call.u_no):
            proj, barrier_owner, projections = self._project(call, [])
            start = _Round(proj, barrier_owner)
        else:
            start = _Round(Projection(call.u_no.copy(), "nominal", True), call.barrier_owner)
            projections = 0

        def pseudo_input(round_: _Round) -> np.ndarray:
            u = round_.projection.u
            z = a @ u + b
            if gain is not None:
                z = z + gain @ np.abs(u)
            if moving is not None:  # the larger of z at t_k and at t_k + T
                z = np.maximum(z, z + T * (rate_a @ u + rate_b))
            return z

        def project(in_b_max: np.ndarray, z_c: np.ndarray) -> _Round:
            nonlocal projections
            own = [Conditions(a[in_b_max], z_c[in_b_max] - b[in_b_max], _rows_of(gain, in_b_max))]
            owner = None
            end = None if moving is None else in_b_max & moving
            if end is not None and end.any():  # the same conditions at t_k + T
                # (moving rows are rows with rates)
                end_a, end_b = cast(np.ndarray, rate_a), cast(np.ndarray, rate_b)
                own.append(
                    Conditions(
                        a[end] + T * end_a[end],
                        z_c[end] - b[end] - T * end_b[end],
                        _rows_of(gain, end),
                    )
                )
                owner = np.concatenate((np.flatnonzero(in_b_max), np.flatnonzero(end)))
            proj, barrier_owner, count = self._project(call, own)
            projections += count
            return _Round(proj, barrier_owner, owner)

        last, in_b_max, _ = grow_maximum_active_set(
            rows,
            phi,
            params.gamma,
            T,
            start,
            pseudo_input,
            project,
            call.u_no,
            excluded=params.barrier if params.any_barrier else None,
        )
        report = self._report(
            call, last.projection, in_b_max, projections, last.barrier_owner, last.owner
        )
        return last.projection.u, report

    def _report(
        self,
        call: _Call,
        proj: Projection,
        active: np.ndarray,
        projections: int,
        barrier_owner: np.ndarray | None = None,
        invariance_owner: np.ndarray | None = None,
    ) -> FilterReport:
        """The report; ``invariance_owner`` names the row of each invariance condition where
        rows have more than one (the sampled-time conditions at both ends of the interval),
        None when each row in ``active`` has one, in order."""
        params, u = call.params, proj.u
        if invariance_owner is None:
            invariance_owner = np.flatnonzero(active)
        if proj.path == "nominal":
            correction = 0.0
        else:
            diff = u - call.u_no
            correction = float(np.sqrt(diff @ diff))
        outside = call.outside
        if params.any_barrier and proj.nominal_violated is not None:
            # A CBF row counts as active when the nominal input violated its condition (so it
            # shaped the correction) or it is outside and carries the recovery condition. Its
            # conditions follow the invariance rows' conditions in the projection.
            offset = int(invariance_owner.shape[0])
            if barrier_owner is None:
                shaped = proj.nominal_violated[offset : offset + params.barrier_count]
            else:  # several conditions per CBF row (uncertain r = 2 rows): any of them
                conditions = proj.nominal_violated[offset : offset + barrier_owner.shape[0]]
                shaped = np.zeros(params.barrier_count, dtype=bool)
                np.logical_or.at(shaped, barrier_owner, conditions)
            if shaped.any() or outside.any():
                active = active.copy()
                active[params.barrier] = shaped | outside[params.barrier]
        violated = proj.violated
        if violated.size:
            # Positions in the stacked conditions -> constraint indices (-1: boundedness row).
            owners = [invariance_owner]
            if params.any_barrier:
                barrier_rows = np.flatnonzero(params.barrier)
                owners.append(
                    barrier_rows if barrier_owner is None else barrier_rows[barrier_owner]
                )
            owners.append(np.array([-1]))
            violated = np.unique(np.concatenate(owners)[violated])
        return FilterReport(
            active=active,
            values=call.values,
            h=call.rows.h,
            intervened=correction > 0.0,
            correction=correction,
            feasible=proj.feasible,
            path=proj.path,
            solver=proj.solver,
            solver_status=proj.solver_status,
            fallback=proj.fallback,
            violated=violated,
            outside=outside,
            iterations=projections,
        )


@dataclass(frozen=True, slots=True)
class _KernelOutput:
    """What :func:`.kernel.filter_rows` fills, per call of the batch."""

    u: np.ndarray
    active: np.ndarray
    values: np.ndarray
    outside: np.ndarray
    status: np.ndarray
    path: np.ndarray
    projections: np.ndarray
    correction: np.ndarray


@dataclass(frozen=True, slots=True)
class Conditions:
    """Linear conditions G u + G_abs |u| <= g on the input (G_abs: the |u| gain of the
    robust conditions (4.17) / (4.24); None where they have none)."""

    G: np.ndarray
    g: np.ndarray
    G_abs: np.ndarray | None = None


@dataclass(frozen=True)
class _RowParameters:
    gamma: np.ndarray
    mu: np.ndarray
    zeta_a: np.ndarray
    zeta_b: np.ndarray
    barrier: np.ndarray
    any_barrier: bool
    barrier_count: int
    all_barrier: bool
    none: np.ndarray  # read-only all-False mask, shared by reports
    kernel_mode: int | None  # the mode of :mod:`.kernel`, None: general path only


@dataclass(slots=True)
class _Call:
    """What the steps of one :meth:`CorrectiveControl.filter` call share."""

    u_no: np.ndarray
    rows: ConstraintRows  # for uncertain rows their worst instance, (4.15) and (4.17)
    abs_gain: np.ndarray | None  # |Delta_a|^max of (4.17); None without uncertainty
    params: _RowParameters
    fixed: list[Conditions]  # CBF conditions first, then the boundedness condition
    barrier_owner: np.ndarray | None  # row among the CBF rows of each CBF condition
    outside: np.ndarray  # CBF rows outside the admissible set
    values: np.ndarray  # the report's values: Phi_i, or B_i for CBF rows
    phi: np.ndarray | None  # Phi_i; None when every row is a CBF row
    ends: HeldBarrierRows | None  # sampled-time CBF rows held to t_k + T


@dataclass(frozen=True, slots=True)
class _Round:
    """One round of Algorithm 1: the projection, the row of each CBF condition in it (None:
    one each), and the row of each invariance condition (None: one per row of B_max, in
    order)."""

    projection: Projection
    barrier_owner: np.ndarray | None
    owner: np.ndarray | None = None


def _worst_instance(rows: ConstraintRows) -> tuple[ConstraintRows, np.ndarray | None]:
    """The rows' worst instance and the |u| gain of their conditions: for rows with
    uncertainty bounds the chain h^(k) + Delta_h^(k),max (4.15) and b + Delta_b^max (4.17),
    a kept at its nominal value, and |Delta_a|^max; the rows themselves and None without."""
    bounds = rows.uncertainty
    if bounds is None:
        return rows, None
    worst = ConstraintRows.trusted(
        rows.derivatives + bounds.derivative_max,
        rows.a,
        rows.b + bounds.b_max,
        rows.relative_degree,
        rows.groups,
        None,
        rows.rate_a,
        rows.rate_b,
    )
    return worst, bounds.a_abs_max


def _invariance_values(
    rows: ConstraintRows, params: _RowParameters, barrier_values: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray, float]:
    """Phi_i of the rows (None when every row is a CBF row), the report's values (Phi_i,
    B_i in the CBF rows) and max_i Phi_i (-inf without invariance rows). A NaN / +inf Phi is
    an error: NaN would read as "inactive"."""
    if params.all_barrier:
        # (every row a CBF row: computed)
        return None, cast(np.ndarray, barrier_values), -math.inf
    phi = invariance_function(rows.derivatives, rows.relative_degree, params.gamma)
    peak = phi.max() if phi.shape[0] else -np.inf
    if math.isnan(peak) or peak == math.inf:
        _require_finite(peak)
    if not params.any_barrier:
        return phi, phi, peak
    values = phi.copy()
    values[params.barrier] = barrier_values
    return phi, values, peak


def _nominal_report(params: _RowParameters, values: np.ndarray, h: np.ndarray) -> FilterReport:
    """The report of a call whose nominal input stands (no projection)."""
    return FilterReport(
        active=params.none,
        values=values,
        h=h,
        intervened=False,
        correction=0.0,
        feasible=True,
        path="nominal",
        solver=None,
        solver_status="not called",
        fallback=None,
        violated=_EMPTY_INT,
        outside=params.none,
        iterations=0,
    )


def _int64(values: np.ndarray) -> np.ndarray:
    return values if values.dtype == np.int64 else values.astype(np.int64)


def _rows_of(gain: np.ndarray | None, mask: np.ndarray) -> np.ndarray | None:
    return None if gain is None else gain[mask]


def _with_limits(
    report: FilterReport, params: _RowParameters, ends: HeldBarrierRows | None
) -> FilterReport:
    """The report with the sampled-time CBF limits of ``ends`` per row (if any)."""
    if ends is not None:
        if params.all_barrier:
            report.limits = ends.limit
        else:
            report.limits = np.full(params.barrier.shape[0], np.inf)
            report.limits[params.barrier] = ends.limit
    return report


def _require_finite(total: float) -> None:
    if not math.isfinite(total):
        raise ValueError("constraint rows contain NaN or inf (check the state / kinematics)")


def _scatter(base: np.ndarray, mask: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = base.copy()
    out[mask] = values
    return out


def _stack(parts: list[Conditions], m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(G, g, G_abs)`` of the stacked conditions; G_abs None unless a part has a |u| term
    (then zeros for the parts without)."""
    robust = any(c.G_abs is not None for c in parts)
    parts = [c for c in parts if c.G.shape[0]]
    if not parts:
        return np.zeros((0, m)), np.zeros(0), None
    gains = None
    if robust:
        gains = [np.zeros_like(c.G) if c.G_abs is None else c.G_abs for c in parts]
    if len(parts) == 1:
        return parts[0].G, parts[0].g, None if gains is None else gains[0]
    G = np.concatenate([c.G for c in parts])
    g = np.concatenate([c.g for c in parts])
    return G, g, None if gains is None else np.concatenate(gains)
