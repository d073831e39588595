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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_vector, bound_vector, integer, per_row
from ._validation import sampling_time as check_sampling_time
from .algorithm1 import grow_maximum_active_set
from .barrier import barrier_conditions, uncertain_barrier_conditions
from .boundedness import BoundednessCondition, LyapunovRate
from .invariance import corrective_pseudo_input, invariance_function
from .projection import Projection, Projector
from .report import FilterReport
from .rows import ConstraintRows
from .sampled_barrier import HeldBarrierRows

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
        weights: ArrayLike | None = None,
        input_lower: ArrayLike | None = None,
        input_upper: ArrayLike | None = None,
        boundedness: BoundednessCondition | None = None,
        solver: str = "daqp",
        analytic: bool = True,
        tolerance: float = 1e-9,
    ):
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
        self._cache: dict[int, tuple] = {}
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
        )
        params.none.flags.writeable = False
        self._cache[count] = params
        return params

    def filter(
        self,
        u_nominal: ArrayLike,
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
        if rows.a.shape[1] != self.input_dim:
            raise ValueError(
                f"rows are linearized for {rows.a.shape[1]} inputs, the filter has {self.input_dim}"
            )
        if (self.boundedness is None) != (lyapunov is None):
            raise ValueError(
                "pass a LyapunovRate exactly when the filter has a boundedness condition"
            )
        p = self._params(rows.a.shape[0])
        D, r, a, b = rows.derivatives, rows.relative_degree, rows.a, rows.b
        U = rows.uncertainty
        C = None  # |Delta_a|^max of (4.17): the gain of |u| in each row's condition
        rows_nominal = rows
        if U is not None:
            # Worst instance of the chain (4.15) and of b (4.17); a keeps its nominal value.
            D = D + U.derivative_max
            b = b + U.b_max
            C = U.a_abs_max
            rows = ConstraintRows.trusted(D, a, b, r, rows.groups, None, rows.rate_a, rows.rate_b)

        # Conditions that hold regardless of the invariance active set: CBF rows (3.74) and
        # the boundedness condition (3.39).
        fixed_G: list[np.ndarray] = []
        fixed_g: list[np.ndarray] = []
        fixed_C: list[np.ndarray] = []
        barrier_owner = None  # condition -> row among the CBF rows, when not one each
        outside = p.none
        barrier_values = None
        if p.any_barrier:
            sel = slice(None) if p.all_barrier else p.barrier
            if U is None:
                barrier_G, barrier_g, barrier_values, out = barrier_conditions(
                    D[sel],
                    r[sel],
                    a[sel],
                    b[sel],
                    p.mu[sel],
                    p.zeta_a[sel],
                    p.zeta_b[sel],
                    p.gamma[sel],
                )
                barrier_C = None
            else:
                conditions = uncertain_barrier_conditions(
                    rows_nominal.derivatives[sel],
                    r[sel],
                    a[sel],
                    rows_nominal.b[sel],
                    U.subset(sel),
                    p.mu[sel],
                    p.zeta_a[sel],
                    p.zeta_b[sel],
                    p.gamma[sel],
                )
                barrier_G, barrier_C, barrier_g, barrier_values, out, barrier_owner = conditions
            if out is not None:
                outside = out if p.all_barrier else _scatter(p.none, p.barrier, out)
            fixed_G.append(barrier_G)
            fixed_g.append(barrier_g)
            fixed_C.append(barrier_C)
        if lyapunov is not None:
            row, bound = self.boundedness.row(lyapunov, u_no)
            fixed_G.append(row[None, :])
            fixed_g.append(np.array([bound]))
            fixed_C.append(None)

        if p.all_barrier:
            phi = None
            values = barrier_values
        else:
            phi = invariance_function(D, r, p.gamma)
            peak = phi.max() if phi.shape[0] else -np.inf
            if math.isnan(peak) or peak == math.inf:  # NaN would read as "inactive"
                _require_finite(peak)
            if p.any_barrier:
                values = phi.copy()
                values[p.barrier] = barrier_values
            else:
                values = phi
                if (
                    peak < 0
                    and C is None
                    and self.sampling_time is None
                    and lyapunov is None
                    and self.projector.within_bounds(u_no)
                ):
                    # Most steps: nothing active, nominal passes unchanged (cheapest path).
                    return u_no.copy(), FilterReport(
                        p.none,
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
                        p.none,
                        0,
                    )

        ends = None
        if self.sampling_time is not None and p.any_barrier:
            # Exact CBF rows hold (3.74) at t_k + T too; robust / probabilistic ones keep
            # (4.18) / (4.25) at t_k (their worst instances are not one chain to propagate).
            sel = slice(None) if p.all_barrier else p.barrier
            skip = None if U is None else U.uncertain()[sel]
            ends = HeldBarrierRows(
                D[sel], r[sel], p.mu[sel], p.zeta_a[sel], p.zeta_b[sel], self.sampling_time, skip
            )
        fixed = (fixed_G, fixed_g, fixed_C)
        if self.sampling_time is not None and phi is not None:
            return self._sampled(u_no, rows, C, phi, p, fixed, values, outside, barrier_owner, ends)

        if phi is None:
            active = p.none
        else:
            active = phi >= 0
            if p.any_barrier:
                active &= ~p.barrier
        if active.any():
            z_c = corrective_pseudo_input(phi[active], D[active], r[active], p.gamma[active])
            own = ([a[active]], [z_c - b[active]], None if C is None else [C[active]])
        else:
            own = ([], [], None if C is None else [])
        proj, barrier_owner, count = self._project(u_no, own, fixed, rows, p, barrier_owner, ends)
        report = self._report(u_no, proj, active, values, rows, outside, count, p, barrier_owner)
        return proj.u, _with_limits(report, p, ends)

    def _project(self, u_no, own, fixed, rows, p, barrier_owner, ends):
        """Project onto the invariance conditions ``own`` and the ``fixed`` ones.

        With ``ends`` (:class:`~.sampled_barrier.HeldBarrierRows`, CBF rows in sampled time)
        the projection is repeated while the held input of a CBF row breaks (3.74) at
        t_k + T, each time with the new limits z_i <= z^*_i after that row's own
        conditions. Returns ``(projection, barrier_owner, projections)``.
        """
        fixed_G, fixed_g, fixed_C = fixed
        G_own, g_own, C_own = own
        count = 0
        while True:
            if ends is not None and ends.limited.any():
                extra_G, extra_g, extra_owner = self._limit_conditions(rows, p, ends)
                G_parts = [*G_own, fixed_G[0], extra_G, *fixed_G[1:]]
                g_parts = [*g_own, fixed_g[0], extra_g, *fixed_g[1:]]
                C_parts = None if C_own is None else [*C_own, fixed_C[0], None, *fixed_C[1:]]
                base = np.arange(p.barrier_count) if barrier_owner is None else barrier_owner
                owner = np.concatenate((base, extra_owner))
            else:
                G_parts, g_parts = [*G_own, *fixed_G], [*g_own, *fixed_g]
                C_parts = None if C_own is None else [*C_own, *fixed_C]
                owner = barrier_owner
            G, g, G_abs = _stack(G_parts, g_parts, self.input_dim, C_parts)
            proj = self.projector.project(u_no, G, g, G_abs)
            count += 1
            if ends is None or not ends.grow(self._held_pseudo_input(rows, p, proj.u)):
                return proj, owner, count

    def _held_pseudo_input(self, rows, p, u) -> np.ndarray:
        """z of the CBF rows under u, the larger of t_k and t_k + T for rows with rates."""
        sel = slice(None) if p.all_barrier else p.barrier
        z = rows.a[sel] @ u + rows.b[sel]
        if rows.rate_a is not None:
            z = np.maximum(z, z + self.sampling_time * (rows.rate_a[sel] @ u + rows.rate_b[sel]))
        return z

    def _limit_conditions(self, rows, p, ends):
        """z_i <= z^*_i for the limited CBF rows, at t_k and (rows with rates) t_k + T."""
        sel = slice(None) if p.all_barrier else p.barrier
        index = np.flatnonzero(ends.limited)
        a, b, limit = rows.a[sel][index], rows.b[sel][index], ends.limit[index]
        if rows.rate_a is None:
            return a, limit - b, index
        T = self.sampling_time
        rate_a, rate_b = rows.rate_a[sel][index], rows.rate_b[sel][index]
        moving = (rate_a != 0).any(axis=1) | (rate_b != 0)
        G = np.concatenate((a, a[moving] + T * rate_a[moving]))
        g = np.concatenate((limit - b, limit[moving] - b[moving] - T * rate_b[moving]))
        return G, g, np.concatenate((index, index[moving]))

    def _sampled(self, u_no, rows, C, phi, p, fixed, values, outside, barrier_owner, ends):
        """Algorithm 1: grow B_max until the extended active set (3.52) stops changing.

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
        (``ends``) through every projection.
        """
        a, b, T = rows.a, rows.b, self.sampling_time
        rate_a, rate_b = rows.rate_a, rows.rate_b
        moving = None
        if rate_a is not None:
            moving = (rate_a != 0).any(axis=1) | (rate_b != 0)
            if not moving.any():
                moving = None
        if fixed[0] or not self.projector.within_bounds(u_no):
            none = ([], [], None if C is None else [])
            proj, conditions_owner, spent = self._project(
                u_no, none, fixed, rows, p, barrier_owner, ends
            )
            start = _Round(proj, conditions_owner)
        else:
            start, spent = _Round(Projection(u_no.copy(), "nominal", True), barrier_owner), 0

        def pseudo_input(round_: _Round) -> np.ndarray:
            u = round_.projection.u
            z = a @ u + b
            if C is not None:
                z = z + C @ np.abs(u)
            if moving is not None:  # the larger of z at t_k and at t_k + T
                z = np.maximum(z, z + T * (rate_a @ u + rate_b))
            return z

        def project(b_max: np.ndarray, z_c: np.ndarray) -> _Round:
            nonlocal spent
            G_rows, g_rows = [a[b_max]], [z_c[b_max] - b[b_max]]
            C_rows = None if C is None else [C[b_max]]
            end = None if moving is None else b_max & moving
            owner = None
            if end is not None and end.any():  # the same conditions at t_k + T
                G_rows.append(a[end] + T * rate_a[end])
                g_rows.append(z_c[end] - b[end] - T * rate_b[end])
                if C_rows is not None:
                    C_rows.append(C[end])
                owner = np.concatenate((np.flatnonzero(b_max), np.flatnonzero(end)))
            proj, conditions_owner, count = self._project(
                u_no, (G_rows, g_rows, C_rows), fixed, rows, p, barrier_owner, ends
            )
            spent += count
            return _Round(proj, conditions_owner, owner)

        last, b_max, _ = grow_maximum_active_set(
            rows,
            phi,
            p.gamma,
            T,
            start,
            pseudo_input,
            project,
            u_no,
            excluded=p.barrier if p.any_barrier else None,
        )
        proj, conditions_owner, owner = last.projection, last.barrier_owner, last.owner
        report = self._report(
            u_no, proj, b_max, values, rows, outside, spent, p, conditions_owner, owner
        )
        return proj.u, _with_limits(report, p, ends)

    def _report(
        self,
        u_no,
        proj,
        active,
        values,
        rows,
        outside,
        iterations,
        p: _RowParameters,
        barrier_owner: np.ndarray | None = None,
        invariance_owner: np.ndarray | None = None,
    ) -> FilterReport:
        """The report; ``invariance_owner`` names the row of each invariance condition where
        rows have more than one (the sampled-time conditions at both ends of the interval),
        None when each row in ``active`` has one, in order."""
        u = proj.u
        if invariance_owner is None:
            invariance_owner = np.flatnonzero(active)
        if proj.path == "nominal":
            correction = 0.0
        else:
            diff = u - u_no
            correction = float(np.sqrt(diff @ diff))
        if p.any_barrier and proj.nominal_violated is not None:
            # A CBF row counts as active when the nominal input violated its condition (so it
            # shaped the correction) or it is outside and carries the recovery condition. Its
            # conditions follow the invariance rows' conditions in the projection.
            offset = int(invariance_owner.shape[0])
            if barrier_owner is None:
                shaped = proj.nominal_violated[offset : offset + p.barrier_count]
            else:  # several conditions per CBF row (uncertain r = 2 rows): any of them
                conditions = proj.nominal_violated[offset : offset + barrier_owner.shape[0]]
                shaped = np.zeros(p.barrier_count, dtype=bool)
                np.logical_or.at(shaped, barrier_owner, conditions)
            if shaped.any() or outside.any():
                active = active.copy()
                active[p.barrier] = shaped | outside[p.barrier]
        violated = proj.violated
        if violated.size:
            # Positions in the stacked conditions -> constraint indices (-1: boundedness row).
            owners = [invariance_owner]
            if p.any_barrier:
                barrier_rows = np.flatnonzero(p.barrier)
                owners.append(
                    barrier_rows if barrier_owner is None else barrier_rows[barrier_owner]
                )
            owners.append(np.array([-1]))
            violated = np.unique(np.concatenate(owners)[violated])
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
            violated,
            outside,
            iterations,
        )


@dataclass(frozen=True, slots=True)
class _Round:
    """One round of Algorithm 1: the projection, the row of each CBF condition in it (None:
    one each), and the row of each invariance condition (None: one per row of B_max, in
    order)."""

    projection: Projection
    barrier_owner: np.ndarray | None
    owner: np.ndarray | None = None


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


def _with_limits(report: FilterReport, p: _RowParameters, ends) -> FilterReport:
    """The report with the sampled-time CBF limits of ``ends`` per row (if any)."""
    if ends is not None:
        if p.all_barrier:
            report.limits = ends.limit
        else:
            report.limits = np.full(p.barrier.shape[0], np.inf)
            report.limits[p.barrier] = ends.limit
    return report


def _require_finite(total) -> None:
    if not math.isfinite(total):
        raise ValueError("constraint rows contain NaN or inf (check the state / kinematics)")


def _scatter(base: np.ndarray, mask: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = base.copy()
    out[mask] = values
    return out


def _stack(G_parts, g_parts, m: int, C_parts=None):
    """Stacked conditions G u (+ C |u|) <= g; C is None when no part has a |u| term."""
    if C_parts is not None and all(c is None for c in C_parts):
        C_parts = None
    if C_parts is not None:
        pairs = zip(G_parts, C_parts, strict=True)
        C_parts = [np.zeros_like(G) if c is None else c for G, c in pairs if G.shape[0]]
    G_parts = [p for p in G_parts if p.shape[0]]
    g_parts = [p for p in g_parts if p.shape[0]]
    if not G_parts:
        return np.zeros((0, m)), np.zeros(0), None
    if len(G_parts) == 1:
        return G_parts[0], g_parts[0], None if C_parts is None else C_parts[0]
    C = None if C_parts is None else np.concatenate(C_parts)
    return np.concatenate(G_parts), np.concatenate(g_parts), C
