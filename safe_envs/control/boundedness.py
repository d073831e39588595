"""The boundedness condition of Theorem 3.3, (3.39).

With a Lyapunov function V(e) of the nominally controlled tracking error e = x_des - x, its rate
is affine in the input, V' = dV/de (x_des' - f(x) - G(x) u) = c_V u + d_V. Theorem 3.3 adds

    c_V u + d_V <= max(alpha (V_max - V), V'_nominal),   V'_nominal = c_V u_nominal + d_V,

to the projection, which bounds the tracking error inside V(e) = max(V_max, V(e(t_0))).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_matrix, as_vector


@dataclass(frozen=True)
class LyapunovRate:
    """V and its rate V' = input_gain @ u + drift at the current state."""

    value: float
    input_gain: np.ndarray
    drift: float

    def __post_init__(self) -> None:
        if not np.isfinite(self.value) or not np.isfinite(self.drift):
            raise ValueError("Lyapunov value and drift must be finite")
        object.__setattr__(self, "input_gain", as_vector(self.input_gain, "input_gain"))

    @classmethod
    def from_tracking_error(
        cls,
        value: float,
        gradient: ArrayLike,
        f: ArrayLike,
        G: ArrayLike,
        desired_rate: ArrayLike,
    ) -> LyapunovRate:
        """From dV/de, the plant's f(x), G(x) and x_des' (Theorem 3.3)."""
        grad = as_vector(gradient, "gradient")
        G = as_matrix(G, "G", (grad.shape[0], None))
        f = as_vector(f, "f", grad.shape[0])
        desired_rate = as_vector(desired_rate, "desired_rate", grad.shape[0])
        return cls(float(value), -(grad @ G), float(grad @ (desired_rate - f)))


@dataclass(frozen=True)
class BoundednessCondition:
    """Parameters V_max > 0 and alpha > 0 of Theorem 3.3."""

    v_max: float
    alpha: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.v_max) and self.v_max > 0):
            raise ValueError(f"v_max must be positive and finite, got {self.v_max}")
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be positive and finite, got {self.alpha}")

    def row(self, rate: LyapunovRate, u_nominal: np.ndarray) -> tuple[np.ndarray, float]:
        """The condition as ``(G_row, g)`` with G_row u <= g."""
        if rate.input_gain.shape != u_nominal.shape:
            raise ValueError(
                f"LyapunovRate.input_gain has length {rate.input_gain.shape[0]}, the input "
                f"{u_nominal.shape[0]}"
            )
        nominal_rate = float(rate.input_gain @ u_nominal) + rate.drift
        bound = max(self.alpha * (self.v_max - rate.value), nominal_rate)
        return rate.input_gain, bound - rate.drift
