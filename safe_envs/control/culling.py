"""Which inter-agent rows a filter step can do without: the culling rule of each method.

A multi-agent env builds inter-agent rows only for the pairs whose condition can bind this
step; every other row is satisfied by every input the filter may apply, so leaving it out
changes no safe input. What "can bind" means depends on the method:

* invariance control (sec. 3.1, 3.2.2): a row becomes a condition only once its invariance
  function Phi comes near zero, so a pair is needed only within the braking reach of the
  invariance function (the env's own prediction, e.g. ``swarm_v0``'s ``_near_pairs``);
* CBF-based control (sec. 3.3): the condition (3.74) B' = a_B u + b_B <= mu / B is a condition
  at every distance. Its barrier (3.72) keeps the term zeta_a zeta_b y_B'^2 / (1 + zeta_b
  y_B'^2) however far apart the agents are, so the input gain kappa of a pair that approaches
  or separates does not vanish with the distance, and a large enough input breaks the
  condition. :func:`barrier_cannot_bind` keeps a row unless (3.74) holds for every input the
  filter can apply (the input limit) and every share of the condition an agent can carry.

In the h <= 0 convention (y_B = -h, (3.65)) a row of relative degree 2 with pseudo input
z = h'' = a u + b has, by (3.72),

    B' = -s(y_B) y_B' - kappa(y_B') z,   s(y) = 1 / (y (1 + y)),
    kappa(v) = 2 zeta_a zeta_b v / (1 + zeta_b v^2)^2,

(:func:`~.barrier.barrier_conditions`), and (3.74) reads -kappa a u <= g with
g = mu / B + s y_B' + kappa b = mu / B - B'(u = 0).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ._validation import fraction, nonnegative, positive

#: relative margin below which a row counts as possibly binding (rounding of g and kappa)
_MARGIN = 1e-9


@dataclass(frozen=True)
class BarrierCulling:
    """What a CBF filter step can do to an inter-agent row, for the env's culling.

    Attributes:
        mu, zeta_a, zeta_b: the filter's barrier parameters, a number or a mapping from
            constraint group to number (:meth:`value` picks the env's pair group).
        share: the smallest fraction w_ij (5.6) of a condition's allowance an agent may carry
            alone (distributed sharing: c_min / (c_min + c_max) over the priorities;
            centralized: 1/2, both inputs in one projection; independent: 1).
        known_input: a bound on ||u_k|| of the agents whose inputs another agent's condition
            takes as known (the higher community's safe inputs, or, with independent sharing,
            the others' nominal inputs).
        sampling_time: T_A when the filter also holds (3.74) at the end of the interval
            (:mod:`~.sampled_barrier`), else None.
    """

    mu: float | Mapping[str, float]
    zeta_a: float | Mapping[str, float]
    zeta_b: float | Mapping[str, float]
    share: float
    known_input: float
    sampling_time: float | None = None

    def __post_init__(self) -> None:
        if fraction(self.share, "share") == 0.0:
            raise ValueError(f"share must be in (0, 1], got {self.share!r}")
        nonnegative(self.known_input, "known_input")
        if self.sampling_time is not None:
            positive(self.sampling_time, "sampling_time")

    def value(self, name: str, group: str) -> float:
        """The parameter ``name`` (``"mu"``, ``"zeta_a"``, ``"zeta_b"``) of ``group``'s rows."""
        value = getattr(self, name)
        if isinstance(value, Mapping):
            if group not in value:
                raise ValueError(f"{name} has no value for the constraint group {group!r}")
            value = value[group]
        return float(value)


def barrier_excess_bound(
    y_lo: np.ndarray,
    y_hi: np.ndarray,
    dy_lo: np.ndarray,
    dy_hi: np.ndarray,
    z_lo: np.ndarray,
    z_hi: np.ndarray,
    mu: float,
    zeta_a: float,
    zeta_b: float,
) -> np.ndarray:
    """An upper bound of B' - mu / B over the box y_B in [y_lo, y_hi] (all > 0), y_B' in
    [dy_lo, dy_hi] and pseudo input z = h'' in [z_lo, z_hi], each interval bounded apart:

    * -s(y) y': s decreases in y, and the product is bilinear in (s, y'): its corners;
    * -kappa(y') z: kappa's extremes over [dy_lo, dy_hi] are at the ends or at
      +-1/sqrt(3 zeta_b), and the product is bilinear in (kappa, z): its corners;
    * -mu / B >= -mu / B_max, B_max = ln(1 + 1/y_lo) + zeta_a zeta_b q / (1 + zeta_b q),
      q = max(dy_lo^2, dy_hi^2) (B grows with y'^2 and falls with y).

    <= 0 means (3.74) holds everywhere in the box. For a single state (y_lo = y_hi, dy_lo =
    dy_hi) the bound is exact: B' is affine in z.
    """
    s_hi = 1.0 / (y_lo * (1.0 + y_lo))
    s_lo = 1.0 / (y_hi * (1.0 + y_hi))
    drift = np.maximum.reduce([-s_hi * dy_lo, -s_hi * dy_hi, -s_lo * dy_lo, -s_lo * dy_hi])

    def kappa(v: np.ndarray | np.floating) -> np.ndarray | np.floating:
        return 2.0 * zeta_a * zeta_b * v / (1.0 + zeta_b * v * v) ** 2

    peak = 1.0 / np.sqrt(3.0 * zeta_b)
    values = [kappa(dy_lo), kappa(dy_hi)]
    values.append(np.where((dy_lo < peak) & (peak < dy_hi), kappa(peak), values[0]))
    values.append(np.where((dy_lo < -peak) & (-peak < dy_hi), kappa(-peak), values[0]))
    k_lo, k_hi = np.minimum.reduce(values), np.maximum.reduce(values)
    gain = np.maximum.reduce([-k_lo * z_lo, -k_lo * z_hi, -k_hi * z_lo, -k_hi * z_hi])
    q = np.maximum(dy_lo * dy_lo, dy_hi * dy_hi)
    barrier_max = np.log1p(1.0 / y_lo) + zeta_a * zeta_b * q / (1.0 + zeta_b * q)
    allowed = mu / barrier_max
    slack = _MARGIN * (1.0 + np.abs(drift) + np.abs(gain) + allowed)
    return drift + gain - allowed + slack


def barrier_cannot_bind(
    h: np.ndarray,
    dh: np.ndarray,
    b: np.ndarray,
    span: np.ndarray | float,
    reach: np.ndarray | float,
    rate_b: np.ndarray | float,
    mu: float,
    zeta_a: float,
    zeta_b: float,
    sampling_time: float | None = None,
) -> np.ndarray:
    """Mask of the relative-degree-2 rows whose CBF condition (3.74) no admissible input
    breaks this step (such a row may be left out without changing any safe input).

    Args:
        h, dh, b: each row's h, h' and drift b of h'' = a u + b.
        span: the half-width of the pseudo inputs at t_k that matter: the row is left out
            only if (3.74) holds for every z in [b - span, b + span]. For a row of
            two agents with unit blocks ||a_j|| = 1 and inputs ||u_j|| <= U it is
            max(U / share, U + known_input) (:class:`BarrierCulling`): agent j's share
            -kappa a_j u_j <= w_j (g - known) holds for every admissible u_j iff
            |kappa| U <= w_j g (both agents active) or |kappa| (U + known) <= g (one).
        reach: the largest |a u| of the joint input (2 U for two unit blocks) plus, for rows
            with rates, T times the largest |rate_a u|: the range of the held pseudo input
            over the interval that the sampled-time check sees.
        rate_b: the drift of the rate of h'' (0 for rows without rates).
        mu, zeta_a, zeta_b: the barrier's parameters for these rows.
        sampling_time: T_A of the sampled-time check (:mod:`~.sampled_barrier`), or None.
            Then also every held z in [b - reach, b + reach + T max(rate_b, 0)] must be
            admissible at t_k + T: (3.74) at the end state for every end state that z can
            reach, with y_B positive throughout the interval.

    Rows outside or on the bound (h >= 0) carry the recovery condition and are kept.
    """
    h, dh, b = np.asarray(h, float), np.asarray(dh, float), np.asarray(b, float)
    y, dy = -h, -dh
    inside = y > 0
    y_safe = np.where(inside, y, 1.0)
    now = barrier_excess_bound(y_safe, y_safe, dy, dy, b - span, b + span, mu, zeta_a, zeta_b)
    free = inside & (now <= 0)
    if sampling_time is None:
        return free
    T = float(sampling_time)
    z_lo = b - reach
    z_hi = b + reach + T * np.maximum(rate_b, 0.0)
    # the state under any held z in [z_lo, z_hi]: y_B(t) = y + y' t - z t^2 / 2 (3.58)-(3.59)
    end_lo = y + dy * T - 0.5 * T * T * z_hi
    end_hi = y + dy * T - 0.5 * T * T * z_lo
    lowest = y - np.maximum(-dy, 0.0) * T - 0.5 * T * T * np.maximum(z_hi, 0.0)
    positive = lowest > 0
    end_lo = np.where(positive, end_lo, 1.0)
    end_hi = np.where(positive, np.maximum(end_hi, end_lo), 1.0)
    end = barrier_excess_bound(
        end_lo, end_hi, dy - z_hi * T, dy - z_lo * T, z_lo, z_hi, mu, zeta_a, zeta_b
    )
    return free & positive & (end <= 0)
