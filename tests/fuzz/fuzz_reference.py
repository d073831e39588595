"""Independent reference for the fuzz tests: the conditions a safe input must satisfy.

Written out from the thesis for each row, case by case, without calling the library's
condition code (``invariance``, ``barrier``, ``sampled``, ``corrective``, ``projection``):

* invariance control (sec. 3.1): Phi of (3.12)/(3.13) on the (worst-instance, (4.15)) chain;
  rows with Phi >= 0 get a u + |Delta_a|^max |u| + b + Delta_b^max <= z_c, z_c of
  (3.21)-(3.28) (gamma where the chain keeps rising without input, 0 where it falls, except
  outside the admissible set for r = 2 above the re-entry curve h' = -sqrt(2 |gamma| h));
* sampled-time invariance control (sec. 3.2.2): a row inside (Phi[k] < 0) must keep
  Phi <= 0 over the whole sampling interval under the constant pseudo input z (Lemma 3.6), i.e.
  z <= z_max with z_max = sup{z : max_t Phi(t; z) <= 0}, found by bisection on the exact
  trajectory of the chain (Phi rises with z);
* CBF control (sec. 3.3): B of (3.71)/(3.72) with y_B = -h, the condition B' <= mu / B (3.74)
  in the normalisation the filter states (r = 1 divided by the barrier's slope); outside the
  admissible set the recovery condition h^(r) <= z_c (docs/control-notes.md); y_B is floored
  at 1e-12 (documented);
* robust / probabilistic CBF rows (4.18): r = 1 at the worst y (one condition); r = 2 as the
  conditions of a grid of instances (y, y') of the bounds' box, each with its worst Delta_a,
  Delta_b (necessary conditions: the filter promises every instance of the box);
* the boundedness condition of Theorem 3.3 (3.39);
* multi-agent rows (ch. 5) on the stacked input, and the per-agent shares (5.4) of distributed
  sharing with the weights (5.6).

Every condition has the form G u + C |u| <= g and a magnitude M (1 per input that carries it
plus the absolute values of the terms of g) so that it is checked with the filter's own
tolerance rule, ``tolerance * (M + |G| |u| + C |u|)`` (``Projector._tolerances``: the
tolerance times the magnitude of the condition's terms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

Y_MIN = 1e-12  # y_B floor of the CBF rows (docs/control-notes.md)


@dataclass
class Conditions:
    """Conditions G u + C |u| <= g on an input of dimension m."""

    G: np.ndarray
    C: np.ndarray
    g: np.ndarray
    magnitude: np.ndarray
    row: np.ndarray  # constraint row of each condition (-1: boundedness)
    kind: np.ndarray  # label of each condition (for messages)

    @staticmethod
    def empty(m: int) -> Conditions:
        return Conditions(
            np.zeros((0, m)),
            np.zeros((0, m)),
            np.zeros(0),
            np.zeros(0),
            np.zeros(0, int),
            _labels([]),
        )

    @staticmethod
    def concat(parts: list[Conditions], m: int) -> Conditions:
        parts = [p for p in parts if p.g.shape[0]]
        if not parts:
            return Conditions.empty(m)
        return Conditions(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in Conditions._fields())
        )

    @staticmethod
    def _fields():
        return ("G", "C", "g", "magnitude", "row", "kind")

    @property
    def count(self) -> int:
        return self.g.shape[0]

    def excess(self, u: np.ndarray) -> np.ndarray:
        return self.G @ u + self.C @ np.abs(u) - self.g

    def allowed(self, u: np.ndarray, tolerance: float) -> np.ndarray:
        mag = np.abs(u)
        return tolerance * (self.magnitude + np.abs(self.G) @ mag + self.C @ mag)

    def violated(self, u: np.ndarray, tolerance: float) -> np.ndarray:
        """Indices of the conditions ``u`` violates beyond the tolerance."""
        return np.flatnonzero(self.excess(u) > self.allowed(u, tolerance))

    def describe(self, u: np.ndarray, tolerance: float, index) -> str:
        ex, al = self.excess(u), self.allowed(u, tolerance)
        return "; ".join(
            f"{self.kind[i]} (row {self.row[i]}): excess {ex[i]:.3e} > allowed {al[i]:.3e}"
            for i in index
        )


def _labels(values) -> np.ndarray:
    return np.asarray(values, dtype=object).reshape(-1)


class _Builder:
    def __init__(self, m: int):
        self.m = m
        self.G, self.C, self.g, self.mag, self.row, self.kind = [], [], [], [], [], []

    def add(self, G, C, g, terms, row, kind, base: float = 1.0):
        self.G.append(np.asarray(G, dtype=float))
        self.C.append(np.zeros(self.m) if C is None else np.asarray(C, dtype=float))
        self.g.append(float(g))
        self.mag.append(base + float(sum(abs(t) for t in terms)))
        self.row.append(int(row))
        self.kind.append(kind)

    def build(self) -> Conditions:
        if not self.g:
            return Conditions.empty(self.m)
        return Conditions(
            np.array(self.G),
            np.array(self.C),
            np.array(self.g),
            np.array(self.mag),
            np.array(self.row),
            _labels(self.kind),
        )


# ------------------------------------------------------------------ invariance control


def invariance_value(h: float, dh: float, r: int, gamma: float) -> float:
    """Phi of (3.12) (r = 1) and (3.13) (r = 2)."""
    if r == 1 or dh <= 0:
        return h
    return h - dh * dh / (2.0 * gamma)


def pseudo_input(phi: float, h: float, dh: float, r: int, gamma: float) -> float | None:
    """z_c of (3.21)-(3.28); None for an inactive row (Phi < 0). Outside the admissible set
    an r = 2 row falling slower than h' = -sqrt(2 |gamma| h) gets gamma, not (3.28)'s 0
    (re-entry in bounded time, docs/control-notes.md)."""
    if phi < 0:
        return None
    if r == 2 and h > 0 and dh * dh < -2.0 * gamma * h:
        return gamma
    drift = np.sign(dh) if (r == 2 and dh != 0) else np.sign(h)
    if (phi > 0 and drift >= 0) or (phi == 0 and drift > 0):
        return gamma  # N_a, N_b: the chain keeps rising without input
    return 0.0  # N_c, N_d: it falls already


def _phi_over_interval(h, dh, gamma, z, T):
    """max over t in [0, T] of Phi of the r = 2 chain under constant z (vectorized in z)."""
    z = np.asarray(z, dtype=float)
    times = np.linspace(0.0, T, 33)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = np.where(z != 0, -dh / z, -1.0)  # h' = 0
    crossing = np.clip(np.nan_to_num(crossing, nan=0.0), 0.0, T)
    t = np.concatenate((np.broadcast_to(times, (*z.shape, times.size)), crossing[..., None]), -1)
    zz = z[..., None]
    ht = h + dh * t + 0.5 * zz * t * t
    rate = np.maximum(dh + zz * t, 0.0)
    return (ht - rate * rate / (2.0 * gamma)).max(axis=-1)


def interval_bound(h: float, dh: float, r: int, gamma: float, T: float) -> float:
    """sup{z : Phi <= 0 over [0, T] under constant z} for a row with Phi[k] < 0."""
    if r == 1:
        return -h / T  # Phi = h + z t, largest at t = T
    lo, hi = -1.0, 1.0
    while _phi_over_interval(h, dh, gamma, lo, T) > 0:
        lo *= 4.0
        if lo < -1e300:
            return lo
    while _phi_over_interval(h, dh, gamma, hi, T) <= 0:
        lo, hi = hi, hi * 4.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _phi_over_interval(h, dh, gamma, mid, T) <= 0:
            lo = mid
        else:
            hi = mid
    return lo


def adapted_gamma_reference(h: float, dh: float, r: int, T: float) -> float:
    """gamma_hat of the refined rule before Table 3.2 (docs/control-notes.md): -h/T for r = 1;
    for r = 2 the braking parabola dh^2/(2h) while h' > 0, else -h'/T."""
    if r == 1:
        return -h / T
    return dh * dh / (2.0 * h) if dh > 0 else -dh / T


# ------------------------------------------------------------------ CBF control


def _barrier_parts(h: float, dh: float, zeta_a: float, zeta_b: float):
    """y_B, slope s = 1/(y (1 + y)), B of (3.72) and kappa = dB/dy' at (h, h')."""
    y = max(-h, Y_MIN)
    dy = -dh
    s = 1.0 / (y * (1.0 + y))
    B = np.log1p(1.0 / y) + zeta_a * zeta_b * dy * dy / (1.0 + zeta_b * dy * dy)
    kappa = 2.0 * zeta_a * zeta_b * dy / (1.0 + zeta_b * dy * dy) ** 2
    return y, dy, s, B, kappa


def held_cbf_admissible(h, dh, r, z, mu, zeta_a, zeta_b, T) -> bool:
    """Sampled-time CBF (docs/control-notes.md): the chain under z held for T stays inside
    (h < 0 at 33 times and where h' = 0), and B' <= mu / B at t = T, unless z brakes to
    h'(T) <= 0."""
    dh = dh if r == 2 else 0.0
    times = np.linspace(0.0, T, 33)
    if r == 2:
        if z != 0 and 0 < -dh / z < T:
            times = np.append(times, -dh / z)
        path = h + dh * times + 0.5 * z * times * times
        h_end, dh_end = h + dh * T + 0.5 * z * T * T, dh + z * T
    else:
        path = h + z * times
        h_end, dh_end = h + z * T, z
    if path.max() >= 0:
        return False
    if dh_end <= 0:  # braked: moving away (or at rest) at t = T
        return True
    y, dy = -h_end, -dh_end
    s = 1.0 / (y * (1.0 + y))
    if r == 1:
        return -s * dy <= mu / np.log1p(1.0 / y)
    B = np.log1p(1.0 / y) + zeta_a * zeta_b * dy * dy / (1.0 + zeta_b * dy * dy)
    kappa = 2.0 * zeta_a * zeta_b * dy / (1.0 + zeta_b * dy * dy) ** 2
    return -s * dy - kappa * z <= mu / B


def held_cbf_limit(h, dh, r, mu, zeta_a, zeta_b, T) -> float:
    """The largest z below which every held input is admissible (:func:`held_cbf_admissible`):
    from a braking start, up in steps that double until one fails, then bisection."""

    def ok(z):
        return held_cbf_admissible(h, dh, r, z, mu, zeta_a, zeta_b, T)

    start = -dh / T if r == 2 else 0.0
    step = 1.0 + abs(start)
    while not ok(start):
        start -= step
        step *= 2.0
        if step > 1e300:
            return -np.inf
    lo, step = start, 1e-9 * (1.0 + abs(start))
    while ok(lo + step):
        step *= 2.0
        if step > 1e300:
            return np.inf
    lo, hi = lo + step / 2.0 if step > 1e-9 * (1.0 + abs(start)) else lo, lo + step
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _instance_grid(low: float, high: float, extra=()) -> np.ndarray:
    points = list(np.linspace(low, high, 7)) + [p for p in extra if low < p < high]
    return np.unique(np.asarray(points, dtype=float))


# ------------------------------------------------------------------ single agent


@dataclass
class RowSpec:
    """What the reference needs about a set of rows and a filter configuration."""

    derivatives: np.ndarray  # (l, w)
    a: np.ndarray  # (l, m)
    b: np.ndarray
    degree: np.ndarray
    barrier: np.ndarray  # (l,) bool
    gamma: np.ndarray
    mu: np.ndarray
    zeta_a: np.ndarray
    zeta_b: np.ndarray
    sampling_time: float | None = None
    d_min: np.ndarray | None = None  # uncertainty bounds (or None)
    d_max: np.ndarray | None = None
    a_abs: np.ndarray | None = None
    b_min: np.ndarray | None = None
    b_max: np.ndarray | None = None
    base: np.ndarray | None = None  # per-row tolerance base (inputs carrying the row)

    @property
    def count(self) -> int:
        return self.a.shape[0]

    def chain(self, i: int):
        """(h, h', a, C, b, uncertain) of row i on the worst instance, (4.15)/(4.17)."""
        D = self.derivatives[i].astype(float).copy()
        b = float(self.b[i])
        C = np.zeros(self.a.shape[1])
        uncertain = False
        if self.d_max is not None:
            D = D + self.d_max[i]
            b += float(self.b_max[i])
            C = self.a_abs[i]
            uncertain = bool(
                np.any(self.d_max[i][:2] != 0)
                or np.any(self.d_min[i][:2] != 0)
                or np.any(self.a_abs[i] != 0)
                or self.b_min[i] != 0
                or self.b_max[i] != 0
            )
        r = int(self.degree[i])
        dh = float(D[1]) if r >= 2 else 0.0
        return float(D[0]), dh, self.a[i], C, b, uncertain


def row_conditions(
    spec: RowSpec,
    view: str = "safety",
    active: np.ndarray | None = None,
    limits: np.ndarray | None = None,
) -> Conditions:
    """The conditions of every row.

    ``view``:
      * ``"safety"``: what a safe input must satisfy (property 2): sampled rows inside keep
        Phi <= 0 over the interval; robust r = 2 CBF rows hold for a grid of instances.
      * ``"admissible"``: conditions a nominal input must satisfy strictly to pass unchanged:
        as ``"safety"`` but robust r = 2 CBF rows take the filter's own (conservative)
        conditions, ``barrier.uncertain_barrier_conditions`` (the library's, not independent;
        used only to construct nominal inputs).
      * ``"decision"``: the conditions the filter's projection decided on (property 3): as
        ``"admissible"``, but sampled rows inside only where ``active`` (B_max of
        Algorithm 1) and with the adapted gamma_hat.

    Exact CBF rows inside, in sampled time, also get z <= z^* (:func:`held_cbf_limit`) in
    the ``"admissible"`` view, and the filter's own ``limits`` (report.limits) in the
    ``"decision"`` view; the ``"safety"`` view leaves them to :func:`held_cbf_violations`
    (the held input is admissible or not, a condition that is not linear).
    """
    m = spec.a.shape[1]
    out = _Builder(m)
    base = np.ones(spec.count) if spec.base is None else spec.base
    library_rows = []
    for i in range(spec.count):
        h, dh, a, C, b, uncertain = spec.chain(i)
        r = int(spec.degree[i])
        gamma = float(spec.gamma[i])
        if spec.barrier[i]:
            if h >= 0:  # outside: the invariance recovery condition
                phi = max(invariance_value(h, dh, r, gamma), 0.0)
                z_c = pseudo_input(phi, h, dh, r, gamma)
                out.add(a, C, z_c - b, (z_c, b), i, "cbf recovery", base[i])
                continue
            mu, za, zb = float(spec.mu[i]), float(spec.zeta_a[i]), float(spec.zeta_b[i])
            T = spec.sampling_time
            if T is not None and not uncertain and view != "safety":
                z_star = (
                    held_cbf_limit(h, dh, r, mu, za, zb, T)
                    if view == "admissible"
                    else (np.inf if limits is None else float(limits[i]))
                )
                if np.isfinite(z_star):
                    out.add(a, None, z_star - b, (z_star, b), i, "cbf held limit", base[i])
            if r == 1:
                _, _, s, B, _ = _barrier_parts(h, 0.0, za, zb)
                rhs = mu / (B * s)
                out.add(a, C, rhs - b, (rhs, b), i, "cbf r=1", base[i])
            elif not uncertain:
                _, dy, s, B, kappa = _barrier_parts(h, dh, za, zb)
                terms = (mu / B, s * dy, kappa * b)
                out.add(-kappa * a, None, sum(terms), terms, i, "cbf r=2", base[i])
            elif view == "safety":
                _instance_conditions(out, spec, i, base[i])
            else:
                library_rows.append(i)
            continue
        phi = invariance_value(h, dh, r, gamma)
        if phi >= 0:
            z_c = pseudo_input(phi, h, dh, r, gamma)
            out.add(a, C, z_c - b, (z_c, b), i, "invariance", base[i])
        elif spec.sampling_time is not None:
            T = spec.sampling_time
            if view == "decision":
                if active is not None and active[i]:
                    z_hat = adapted_gamma_reference(h, dh, r, T)
                    out.add(a, C, z_hat - b, (z_hat, b), i, "sampled gamma_hat", base[i])
            else:
                z_max = interval_bound(h, dh, r, gamma, T)
                out.add(a, C, z_max - b, (z_max, b), i, "sampled interval", base[i])
    result = out.build()
    if library_rows:
        result = Conditions.concat([result, _library_conditions(spec, library_rows)], m)
    return result


def held_cbf_violations(spec: RowSpec, u: np.ndarray, tolerance: float) -> list[tuple[int, str]]:
    """Exact CBF rows inside, in sampled time, whose held input u is not admissible
    (:func:`held_cbf_admissible`), after moving z down by the filter's tolerance times the
    magnitude of its terms: (row, description) of each."""
    if spec.sampling_time is None:
        return []
    base = np.ones(spec.count) if spec.base is None else spec.base
    out = []
    for i in np.flatnonzero(spec.barrier):
        h, dh, a, _, b, uncertain = spec.chain(i)
        if uncertain or h >= 0:
            continue
        r = int(spec.degree[i])
        mu, za, zb = float(spec.mu[i]), float(spec.zeta_a[i]), float(spec.zeta_b[i])
        z = float(a @ u + b)
        slack = tolerance * (base[i] + float(np.abs(a) @ np.abs(u)) + abs(b))
        if not held_cbf_admissible(h, dh, r, z - slack, mu, za, zb, spec.sampling_time):
            out.append((int(i), f"cbf held input (row {i}): z = {z:.6e} not admissible"))
    return out


def _instance_conditions(out: _Builder, spec: RowSpec, i: int, base: float) -> None:
    """Robust / probabilistic r = 2 CBF row (4.18): every instance of the bounds' box.

    For an instance (y, y') the true condition is -s(y) y' - kappa(y') h''_true <= mu / B(y, y')
    with h''_true in [a u + b + Delta_b^min - C|u|, a u + b + Delta_b^max + C|u|]; its worst
    case is -kappa a u + |kappa| C |u| <= mu / B + s y' + kappa (b + Delta_b^min or ^max).
    """
    D = spec.derivatives[i]
    h_lo, h_hi = D[0] + spec.d_min[i][0], D[0] + spec.d_max[i][0]
    dh_lo, dh_hi = D[1] + spec.d_min[i][1], D[1] + spec.d_max[i][1]
    a, C, b = spec.a[i], spec.a_abs[i], float(spec.b[i])
    mu, za, zb = float(spec.mu[i]), float(spec.zeta_a[i]), float(spec.zeta_b[i])
    peak = 1.0 / np.sqrt(3.0 * zb)  # kappa's extremes
    for h in _instance_grid(h_lo, h_hi):
        for dy in _instance_grid(-dh_hi, -dh_lo, (0.0, peak, -peak)):
            _, _, s, B, kappa = _barrier_parts(h, -dy, za, zb)
            b_side = b + (spec.b_min[i] if kappa >= 0 else spec.b_max[i])
            terms = (mu / B, s * dy, kappa * b_side)
            out.add(-kappa * a, abs(kappa) * C, sum(terms), terms, i, "cbf instance", base)


def _library_conditions(spec: RowSpec, index: list[int]) -> Conditions:
    from safe_envs.control.barrier import uncertain_barrier_conditions
    from safe_envs.control.rows import UncertaintyBounds

    sel = np.asarray(index)
    bounds = UncertaintyBounds(
        spec.d_min[sel], spec.d_max[sel], spec.a_abs[sel], spec.b_min[sel], spec.b_max[sel]
    )
    G, C, g, _, _, owner = uncertain_barrier_conditions(
        spec.derivatives[sel],
        spec.degree[sel],
        spec.a[sel],
        spec.b[sel],
        bounds,
        spec.mu[sel],
        spec.zeta_a[sel],
        spec.zeta_b[sel],
        spec.gamma[sel],
    )
    owner = np.arange(sel.size) if owner is None else owner
    return Conditions(G, C, g, 1.0 + np.abs(g), sel[owner], _labels(["cbf library"] * g.size))


def boundedness_conditions(boundedness, lyapunov, u_nominal: np.ndarray) -> Conditions:
    """(3.39): c_V u + d_V <= max(alpha (V_max - V), c_V u_nominal + d_V)."""
    out = _Builder(u_nominal.shape[0])
    if boundedness is not None:
        gain, drift = np.asarray(lyapunov.input_gain), float(lyapunov.drift)
        bound = max(
            boundedness.alpha * (boundedness.v_max - lyapunov.value), gain @ u_nominal + drift
        )
        out.add(gain, None, bound - drift, (bound, drift), -1, "boundedness")
    return out.build()


def bound_violations(u, lower, upper, tolerance: float) -> np.ndarray:
    """Input components outside lower/upper beyond the filter's absolute tolerance."""
    bad = np.zeros(u.shape[0], dtype=bool)
    if lower is not None:
        bad |= u < lower - tolerance
    if upper is not None:
        bad |= u > upper + tolerance
    return np.flatnonzero(bad)


# ------------------------------------------------------------------ LP (scipy / HiGHS)


def largest_margin(conditions: Conditions, lower=None, upper=None):
    """Radius and centre of the largest ball of inputs that satisfy every condition.

    Solves max t s.t. G_i u + C_i s + t ||(G_i, C_i)|| <= g_i, s >= |u|,
    lower + t <= u <= upper - t with scipy's HiGHS (independent of the filter's backends), on
    rows scaled to unit norm, t capped at 1; when HiGHS gives up (distances of ~1e20), again
    with the unknowns scaled by the largest distance. HiGHS's point is then checked in the
    original units: the radius returned is the verified margin of that point (the smallest
    distance to a condition's or bound's boundary), never HiGHS's own t.

    Returns ``(radius, u)``: ``(-inf, None)`` when a condition without input gain
    (G_i = C_i = 0) has g_i < 0, so no input satisfies it; ``(nan, None)`` when HiGHS fails.
    """
    G0, C0, g0 = conditions.G, conditions.C, conditions.g
    m = G0.shape[1]
    norms0 = np.sqrt((G0 * G0).sum(axis=1) + (C0 * C0).sum(axis=1))
    zero = norms0 == 0
    if (g0[zero] < 0).any():
        return -np.inf, None
    keep = ~zero
    G, C, norms = G0[keep], C0[keep], norms0[keep]
    G, C, g = G / norms[:, None], C / norms[:, None], g0[keep] / norms
    lo0 = np.full(m, -np.inf) if lower is None else np.asarray(lower, dtype=float)
    hi0 = np.full(m, np.inf) if upper is None else np.asarray(upper, dtype=float)
    fixed = lo0 == hi0
    finite = np.concatenate(
        (np.abs(g), np.abs(lo0[np.isfinite(lo0)]), np.abs(hi0[np.isfinite(hi0)]))
    )
    largest = max(1.0, float(finite.max())) if finite.size else 1.0
    for scale in (1.0, largest):
        point = _margin_lp(G, C, g / scale, lo0 / scale, hi0 / scale, fixed)
        if point is not None:
            break
    else:
        return np.nan, None
    u = point * scale
    u[fixed] = lo0[fixed]
    margins = [(g - G @ u - C @ np.abs(u))]
    free = ~fixed
    margins.append((u - lo0)[free & np.isfinite(lo0)])
    margins.append((hi0 - u)[free & np.isfinite(hi0)])
    margins = np.concatenate(margins)
    return (float(margins.min()) if margins.size else np.inf), u


def _margin_lp(G, C, g, lo, hi, fixed):
    """HiGHS on the margin LP (rows of unit norm); the point u, or None when it fails."""
    n, m = G.shape
    # variables x = (u, s, t)
    A = [np.hstack((G, C, np.ones((n, 1))))]
    rhs = [g]
    eye = np.eye(m)
    A.append(np.hstack((eye, -eye, np.zeros((m, 1)))))  # u - s <= 0
    A.append(np.hstack((-eye, -eye, np.zeros((m, 1)))))  # -u - s <= 0
    rhs += [np.zeros(m), np.zeros(m)]
    for j in range(m):
        if fixed[j]:
            continue
        if np.isfinite(lo[j]):  # -u_j + t <= -lo_j
            row = np.zeros(2 * m + 1)
            row[j], row[-1] = -1.0, 1.0
            A.append(row[None])
            rhs.append(np.array([-lo[j]]))
        if np.isfinite(hi[j]):
            row = np.zeros(2 * m + 1)
            row[j], row[-1] = 1.0, 1.0
            A.append(row[None])
            rhs.append(np.array([hi[j]]))
    bounds = (
        [(lo[j], hi[j]) if fixed[j] else (None, None) for j in range(m)]
        + [(0, None)] * m
        + [(None, 1.0)]
    )
    cost = np.zeros(2 * m + 1)
    cost[-1] = -1.0
    result = scipy.optimize.linprog(
        cost,
        A_ub=np.vstack(A),
        b_ub=np.concatenate(rhs),
        bounds=bounds,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if result.status != 0 or result.x is None or not np.isfinite(result.x).all():
        return None
    return result.x[:m]
