"""Augmented invariance control (thesis sec. 3.2.1) with a single integrator, v = 1.

The plant input becomes the state of an integrator chi' = u_a, u = chi (3.42), so A_a = I and
b_a = 0. Invariance control then acts on u_a against the augmented rows of relative degree
r_i + 1 (Lemma 3.4, (3.45)-(3.46)) and the applied input u = chi is continuous: switching moves
to its derivative. Augmented nominal control (3.47) for v = 1 is

    u_nominal,a = u_nominal' - k0 (u - u_nominal),   k0 > 0 (Lemma 3.5).

The filter is stateful (chi); call :meth:`reset` at the start of every episode.

Rows of augmented relative degree 3 (position constraints on a force-driven plant) brake to
rest. The invariance function (3.10) brakes with z = gamma for ever: h'' falls without bound,
so a face's braking ends with an acceleration toward the opposite face of a box, both faces
become active at once and Assumption 3.1 fails (a box of +-0.2 m at gamma = -3000: 144-295
infeasible steps in 8 s and the mass kilometres away). Here the braking is the time-optimal
stop of (h', h'') with |z| <= |gamma| (bang-bang, one switch), which ends at h' = h'' = 0 like
the r = 2 braking of (3.22) ends at h' = 0; the invariance function is the largest h along it
(:func:`rest_invariance_function`). The stop from (h', h'') is odd in (h', h''), so the two
faces of a box (chains (y - u, y', y'') and (l - y, -y', -y'')) brake with the same z, and the
rest braking z_M of one face meets the other face's condition too: wherever both are in their
invariant sets, z = z_M satisfies both (continuous time). The set is only a little smaller
than that of (3.10): from h'' = 0 the braking distance is h'^(3/2) / sqrt(|gamma|) instead of
0.943 h'^(3/2) / sqrt(|gamma|).

Over a sampling interval the pseudo input z = a u_a + b~ of a row moves with the state and
with chi's ramp; rows that carry its rate (:func:`augmented_pseudo_input_rates`) hold their
conditions at both ends of the interval, as the rows of standard sampled-time control do.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_vector, boolean, per_row, positive
from ._validation import sampling_time as check_sampling_time
from .corrective import CorrectiveControl, PerRow
from .report import FilterReport
from .rows import ConstraintRows


def augment_rows(
    rows: ConstraintRows,
    chi: ArrayLike,
    a_rate: ArrayLike,
    b_rate: ArrayLike,
    rate_a: ArrayLike | None = None,
    rate_b: ArrayLike | None = None,
) -> ConstraintRows:
    """Rows of the augmented system (3.45) from the plant's rows.

    With h^(r) = a chi + b along the augmented system, h^(r+1) = a u_a + (a' chi + b'), so the
    chain gains the state a chi + b, the input row stays a (A_a = I) and b~ = a' chi + b'.

    Args:
        rows: the plant's rows at the current state (input u = chi).
        chi: the current plant input.
        a_rate, b_rate: time derivatives a' ``(l, m)`` and b' ``(l,)`` along the augmented
            system's drift.
        rate_a, rate_b: the rate of the augmented pseudo input z = h^(r+1) over the coming
            step, z' = rate_a u_a + rate_b (``(l, m)``, ``(l,)``; see :mod:`.rows`), e.g. from
            :func:`augmented_pseudo_input_rates`; None (both) takes a, b~ as constant over the
            step (Assumption 3.6).
    """
    chi = as_vector(chi, "chi", rows.input_dim)
    a_rate = np.asarray(a_rate, dtype=float).reshape(rows.a.shape)
    b_rate = as_vector(b_rate, "b_rate", rows.count)
    width = rows.derivatives.shape[1] + 1
    derivatives = np.zeros((rows.count, width))
    derivatives[:, : width - 1] = rows.derivatives
    top = rows.a @ chi + rows.b
    derivatives[np.arange(rows.count), rows.relative_degree] = top
    return ConstraintRows(
        derivatives,
        rows.a,
        a_rate @ chi + b_rate,
        rows.relative_degree + 1,
        rows.groups,
        rate_a=rate_a,
        rate_b=rate_b,
    )


def augmented_pseudo_input_rates(
    drift: np.ndarray,
    drift_chi: np.ndarray,
    a_end: np.ndarray,
    drift_end: np.ndarray,
    a: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The rate z' = rate_a u_a + rate_b of the augmented pseudo input over a step of ``dt``.

    z = a u_a + b~(x, chi) with b~ = a' chi + b' (3.45). Over the step the state moves (a and
    b~ at its end: ``a_end``, ``drift_end``, from the plant's prediction under chi held) and
    chi ramps by dt u_a, which moves b~ by dt (d b~/d chi) u_a (``drift_chi``, ``(l, m)``).
    So z at the end of the step is (a_end + dt drift_chi) u_a + drift_end, to first order in
    dt, and the secant rate from ``drift`` = b~ at its start is returned: the sampled-time
    conditions then hold at both ends of the interval (Lemma 3.7's S_a, S_b, (3.57)).
    """
    rate_a = (a_end + dt * drift_chi - a) / dt
    rate_b = (drift_end - drift) / dt
    return rate_a, rate_b


def _arc_peak(
    y: np.ndarray, v: np.ndarray, c: np.ndarray, z: np.ndarray, t: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Largest y(s) = y + v s + c s^2/2 + z s^3/6 over 0 <= s <= t, and the state at t.

    Vectorized over rows; the interior maximum lies where y'(s) = v + c s + z s^2/2 = 0.
    """
    y_end = y + t * v + (t * t / 2) * c + (t**3 / 6) * z
    v_end = v + t * c + (t * t / 2) * z
    c_end = c + t * z
    peak = np.maximum(y, y_end)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c * c - 2.0 * z * v
        root = np.sqrt(np.maximum(disc, 0.0))
        for sign in (1.0, -1.0):
            s = np.where(z != 0, (-c + sign * root) / z, np.where(c != 0, -v / c, 0.0))
            inside = (disc >= 0) & (s > 0) & (s < t)
            y_s = y + s * v + (s * s / 2) * c + (s**3 / 6) * z
            peak = np.where(inside, np.maximum(peak, y_s), peak)
    return peak, y_end, v_end, c_end


def rest_braking(
    dh: np.ndarray, ddh: np.ndarray, jerk: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The time-optimal stop of (h', h'') with |z| <= ``jerk``: (z_1, t_1, t_2).

    z = z_1 for t_1, then -z_1 for t_2, and then h' = h'' = 0. Switching curve
    sigma = h' + h''|h''| / (2 jerk): z_1 = -jerk for sigma >= 0, +jerk below it.
    """
    sigma = dh + ddh * np.abs(ddh) / (2.0 * jerk)
    d = np.where(sigma >= 0, -1.0, 1.0)
    q = np.sqrt(np.maximum(0.5 * ddh * ddh - d * jerk * dh, 0.0))
    return d * jerk, np.maximum((q - d * ddh) / jerk, 0.0), q / jerk


def rest_invariance_function(derivatives: np.ndarray, jerk: np.ndarray) -> np.ndarray:
    """Phi_rest of rows of relative degree 3: the largest h along the rest braking.

    The analogue of (3.10) with z = gamma replaced by :func:`rest_braking` (``jerk`` =
    |gamma|); ``derivatives`` are ``(l, 3)`` chains h, h', h''.
    """
    h, dh, ddh = derivatives[:, 0], derivatives[:, 1], derivatives[:, 2]
    z1, t1, t2 = rest_braking(dh, ddh, jerk)
    first, h1, dh1, ddh1 = _arc_peak(h, dh, ddh, z1, t1)
    second = _arc_peak(h1, dh1, ddh1, -z1, t2)[0]
    return np.maximum(first, second)


def rest_pseudo_input_limit(
    derivatives: np.ndarray,
    jerk: np.ndarray,
    dt: float | None,
    reach: np.ndarray,
    held: bool = False,
    drift: np.ndarray | None = None,
) -> np.ndarray:
    """The largest pseudo input z_i of each relative-degree-3 row that keeps it, (3.53)-(3.55).

    Sampled time (``dt``): the largest z held over the step with h <= 0 over the step and
    Phi_rest <= 0 at its end (regula falsi; Phi^max grows with z), searched in [-reach, reach]
    (no limit below ``reach``: the limit is ``reach``). Where no z in that range keeps the row
    (the state is outside the invariant set), and in continuous time (``dt`` None) for rows
    with Phi_rest >= 0, the limit is the rest braking's own z_1 (Phi_rest stays), less
    ``jerk`` where Phi_rest > 0 (Phi_rest falls, the recovery of Theorem 3.2); continuous-time
    rows with Phi_rest < 0 get +inf.

    ``held``: the plant holds its input over the step. Of z = a u_a + b~ only the input's
    part a u_a is then held (h'' moves by dt (z - b~)/2 at once), while the drift b~
    (``drift``, zero when None) ramps h'' as in the chain: h''(s) = h'' + dt (z - b~)/2 + s b~.
    """
    h, dh, ddh = derivatives[:, 0], derivatives[:, 1], derivatives[:, 2]
    phi = rest_invariance_function(derivatives, jerk)
    braking = rest_braking(dh, ddh, jerk)[0]
    recovery = np.where(phi > 0, braking - jerk, braking)
    if dt is None:
        return np.where(phi >= 0, recovery, np.inf)

    def excess(z: np.ndarray) -> np.ndarray:
        """Phi^max over the step under z: the largest h in it, or Phi_rest at its end."""
        if held:
            ramp = 0.0 * z if drift is None else drift + 0.0 * z
            peak, h1, dh1, _ = _arc_peak(h, dh, ddh + (0.5 * dt) * (z - ramp), ramp, dt)
            ddh1 = ddh + dt * z
        else:
            peak, h1, dh1, ddh1 = _arc_peak(h, dh, ddh, z, dt)
        after = rest_invariance_function(np.stack((h1, dh1, ddh1), axis=1), jerk)
        return np.maximum(peak, after)

    at_top, at_bottom = excess(reach), excess(-reach)
    free, stuck = at_top <= 0, at_bottom > 0
    limit = np.where(free, reach, recovery)
    search = np.flatnonzero(~free & ~stuck)
    if search.size:
        # Regula falsi (Illinois) on the bracket Phi^max(lo) <= 0 < Phi^max(hi): lo stays
        # on the safe side; Phi^max grows with z.
        h, dh, ddh, jerk = h[search], dh[search], ddh[search], jerk[search]
        if drift is not None:
            drift = drift[search]
        lo, hi = -reach[search], reach[search].copy()
        f_lo, f_hi = at_bottom[search], at_top[search]
        side = np.zeros(search.size)
        halve = np.zeros(search.size, dtype=bool)  # bisect where the last step shrank < 1/2
        for _ in range(100):
            width = hi - lo
            if (width <= 1e-9 * reach[search]).all():  # h then within T^3/6 of that
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                mid = hi - f_hi * width / (f_hi - f_lo)
            usable = np.isfinite(mid) & (mid > lo) & (mid < hi) & ~halve
            mid = np.where(usable, mid, lo + 0.5 * width)
            f_mid = excess(mid)
            safe = f_mid <= 0
            lo, f_lo = np.where(safe, mid, lo), np.where(safe, f_mid, f_lo)
            hi, f_hi = np.where(safe, hi, mid), np.where(safe, f_hi, f_mid)
            # Illinois: halve the value of the end that stayed twice in a row.
            f_hi = np.where(safe & (side > 0), 0.5 * f_hi, f_hi)
            f_lo = np.where(~safe & (side < 0), 0.5 * f_lo, f_lo)
            side = np.where(safe, 1.0, -1.0)
            halve = (hi - lo) > 0.5 * width
        limit[search] = lo
    return limit


class AugmentedInvarianceControl:
    """Continuous-input invariance control by augmentation with one integrator (Example 3.8).

    Args:
        input_dim: m.
        k0: gain of augmented nominal control (3.47), k0 > 0 makes s + k0 Hurwitz.
        sampling_time: step T of the integrator chi (forward Euler) and of the sampled-time
            invariance conditions when ``sampled`` is True.
        gamma: gamma_i < 0 of the augmented invariance functions (units of h^(r+1)).
        sampled: use the sampled-time conditions (sec. 3.2.2) on the augmented rows.
        held: the plant holds the input :meth:`step` returns (the ramp's mean) over the step
            (zero-order hold) rather than following chi's ramp; rows of relative degree 3 then
            predict the held motion (:func:`rest_pseudo_input_limit`).
        **kwargs: further :class:`CorrectiveControl` options (weights, solver, ...).
    """

    def __init__(
        self,
        input_dim: int,
        k0: float,
        sampling_time: float,
        gamma: PerRow = -10.0,
        sampled: bool = True,
        initial_input: ArrayLike | None = None,
        held: bool = False,
        **kwargs: Any,
    ) -> None:
        k0 = positive(k0, "k0 (Lemma 3.5: s + k0 Hurwitz)")
        sampling_time = check_sampling_time(sampling_time, required=True)
        sampled = boolean(sampled, "sampled")
        held = boolean(held, "held")
        for key in ("method", "boundedness", "sampling_time"):
            if key in kwargs:
                raise ValueError(
                    f"{key!r} is fixed by augmented invariance control (invariance conditions "
                    "on the augmented rows, sampled or not); it cannot be passed through"
                )
        self.k0 = float(k0)
        self.dt = float(sampling_time)
        self.sampled = bool(sampled)
        self.held = held
        self._gamma = gamma
        self.inner = CorrectiveControl(
            input_dim,
            method="invariance",
            gamma=gamma,
            sampling_time=self.dt if sampled else None,
            **kwargs,
        )
        self.input_dim = self.inner.input_dim
        self.reset(initial_input)

    def reset(self, initial_input: ArrayLike | None = None) -> None:
        """Start a new episode with u = chi = ``initial_input`` (zero when omitted)."""
        self.chi = (
            np.zeros(self.input_dim)
            if initial_input is None
            else as_vector(initial_input, "initial_input", self.input_dim).copy()
        )
        self.rate = np.zeros(self.input_dim)

    @property
    def input(self) -> np.ndarray:
        """The integrator state chi: the plant input at the current sampling instant.

        After :meth:`step`, :attr:`rate` holds u_a, the slope of chi over the step just
        decided.
        """
        return self.chi.copy()

    def nominal_rate(
        self, u_nominal: np.ndarray | Sequence[float], u_nominal_rate: np.ndarray | Sequence[float]
    ) -> np.ndarray:
        """Augmented nominal control (3.47) for v = 1."""
        return u_nominal_rate - self.k0 * (self.chi - u_nominal)

    def step(
        self, u_nominal: ArrayLike, u_nominal_rate: ArrayLike, augmented_rows: ConstraintRows
    ) -> tuple[np.ndarray, FilterReport]:
        """Return the input to hold over the coming step and advance chi by one step.

        ``augmented_rows`` are the rows of the augmented system at (x[k], chi[k]), e.g. from
        :func:`augment_rows` or a model's Lie derivatives of the augmented dynamics. Rows with
        rates (``rate_a``, ``rate_b``: z' over the step, :func:`augmented_pseudo_input_rates`)
        hold their sampled-time conditions at both ends of the interval; without them z is
        taken as constant over the step (Assumption 3.6), which a fast pass along a sphere
        breaks (docs/control-notes.md, "Rates of the augmented pseudo input").

        The integrator makes chi ramp from chi[k] to chi[k+1] = chi[k] + T u_a over the step;
        the sampled-time conditions predict the constraints for that ramp. A plant that holds
        its input constant over the step (zero-order hold) gets the ramp's mean
        chi[k] + T u_a / 2: with it, a constraint of relative degree 1 reaches at t_{k+1}
        exactly the state the prediction assumed (and is linear in between), while one of
        relative degree 2 differs by T^3/12 * a u_a, so there the guarantee holds only up to
        that term. A plant that can follow the ramp itself uses :attr:`input` and
        :attr:`rate`, and then the sampled-time guarantee holds exactly.
        """
        u_no = as_vector(u_nominal, "u_nominal", self.input_dim)
        u_no_rate = as_vector(u_nominal_rate, "u_nominal_rate", self.input_dim)
        u_a_nominal = self.nominal_rate(u_no, u_no_rate)
        rows, braking = self._rest_rows(augmented_rows, u_a_nominal)
        u_a, report = self.inner.filter(u_a_nominal, rows)
        if braking is not None:
            index, phi = braking
            report.values = report.values.copy()
            report.values[index] = phi
            report.h = augmented_rows.h.copy()
        held = self.chi + (0.5 * self.dt) * u_a
        self.rate = u_a
        self.chi = self.chi + self.dt * u_a
        return held, report

    def _rest_rows(
        self, rows: ConstraintRows, u_a_nominal: np.ndarray
    ) -> tuple[ConstraintRows, tuple[np.ndarray, np.ndarray] | None]:
        """Rows of relative degree 3 as their limits z_i <= z_i^max under the rest braking.

        Each such row becomes a row of relative degree 1 whose sampled-time (or
        continuous-time) condition of :class:`CorrectiveControl` is exactly
        a_i u_a + b_i <= z_i^max of :func:`rest_pseudo_input_limit`: sampled, h~ = -T and
        b~ = b_i - z_i^max + 1, so h~ + T z~ >= 0 (the row enters B_max) exactly when
        z_i > z_i^max and the adapted gamma -h~/T = 1 gives that condition; continuous,
        h~ = 0 and b~ = b_i - z_i^max (active, z_c = 0) where Phi_rest >= 0. Other rows pass
        unchanged. Returns the rows and (index, Phi_rest) of the replaced rows, or None.
        """
        degree = rows.relative_degree
        index = np.flatnonzero(degree == 3)
        if index.size == 0:
            return rows, None
        gamma = per_row(self._gamma, "gamma", rows.count, negative=True)
        jerk = -gamma[index]
        chain = rows.derivatives[index, :3]
        a, b = rows.a[index], rows.b[index]
        # The search range caps the limit: a row is never held below it, and z beyond it is
        # only needed where the nominal rate itself goes there.
        reach = 4.0 * jerk + 2.0 * np.abs(a @ u_a_nominal + b)
        dt = self.dt if self.sampled else None
        limit = rest_pseudo_input_limit(chain, jerk, dt, reach, self.held, b)
        derivatives = rows.derivatives.copy()
        derivatives[index] = 0.0
        new_a, new_b = rows.a.copy(), rows.b.copy()
        if dt is not None:
            derivatives[index, 0] = -dt
            new_b[index] = b - limit + 1.0
        else:
            bounded = np.isfinite(limit)
            derivatives[index, 0] = np.where(bounded, 0.0, -1.0)
            new_a[index[~bounded]] = 0.0
            new_b[index] = np.where(bounded, b - np.where(bounded, limit, 0.0), 0.0)
        new_degree = degree.copy()
        new_degree[index] = 1
        # Rates pass through: the replaced row's pseudo input is z_i - z_i^max + 1, so its
        # condition at t_k + T (CorrectiveControl._sampled) is z_i + T z_i' <= z_i^max.
        replaced = ConstraintRows(
            derivatives,
            new_a,
            new_b,
            new_degree,
            rows.groups,
            rate_a=rows.rate_a,
            rate_b=rows.rate_b,
        )
        return replaced, (index, rest_invariance_function(chain, jerk))
