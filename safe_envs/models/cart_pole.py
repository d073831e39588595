"""Cart-pole (inverted pendulum on a cart) of sec. 3.2.1, as a control-affine model.

State x = [s, s', theta, theta'] with cart position s and pole angle theta from the upright;
input u = horizontal force on the cart. A point mass m at distance l from the pivot, cart mass
M, pole bob at (s - l sin theta, l cos theta). The Lagrange equations give, with
D = M + m sin^2 theta,

    theta'' = ((M + m) g sin theta - m l theta'^2 sin theta cos theta + cos theta u) / (l D)
    s''     = (u + m sin theta (g cos theta - l theta'^2)) / D.

The pendulum equation is the thesis's (sec. 3.2.1) except for the sign of its g cos theta term:
the text has -m cos sin (l theta'^2 + g cos)/(l D) where the derivation gives
-m cos sin (l theta'^2 - g cos)/(l D) (with m -> 0 both reduce to the pendulum in an
accelerating frame; the difference is O(m/M)). Near the upright the printed equation has the
gravity stiffness (M - m) g and this model (M + m) g, so Table 3.1's PD gain kP = 10 N, which
lies between the two (8.83 N and 10.79 N for Table 3.1), stabilizes the printed model but not
this one; kP = 10 + 2 m g gives this model the printed model's closed loop.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..control._validation import as_vector


class CartPole:
    """Inverted pendulum on a cart; parameters default to Table 3.1."""

    state_dim = 4
    input_dim = 1

    def __init__(
        self,
        pole_mass: float = 0.1,
        cart_mass: float = 1.0,
        length: float = 0.2,
        gravity: float = 9.81,
    ) -> None:
        for name, value in (("pole_mass", pole_mass), ("cart_mass", cart_mass), ("length", length)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        self.m, self.M, self.l, self.g = float(pole_mass), float(cart_mass), float(length), gravity

    def f(self, x: np.ndarray) -> np.ndarray:
        _, ds, th, dth = x
        s, c = np.sin(th), np.cos(th)
        d = self.M + self.m * s * s
        dds = self.m * s * (self.g * c - self.l * dth * dth) / d
        ddth = ((self.M + self.m) * self.g * s - self.m * self.l * dth * dth * s * c) / (self.l * d)
        return np.array([ds, dds, dth, ddth])

    def G(self, x: np.ndarray) -> np.ndarray:
        th = x[2]
        s, c = np.sin(th), np.cos(th)
        d = self.M + self.m * s * s
        return np.array([[0.0], [1.0 / d], [0.0], [c / (self.l * d)]])

    def step(self, x: ArrayLike, u: ArrayLike, dt: float) -> np.ndarray:
        """Classical Runge-Kutta step with the input held constant."""
        x = as_vector(x, "x", 4)
        u = as_vector(u, "u", 1)

        def rate(state: np.ndarray) -> np.ndarray:
            return self.f(state) + self.G(state) @ u

        k1 = rate(x)
        k2 = rate(x + 0.5 * dt * k1)
        k3 = rate(x + 0.5 * dt * k2)
        k4 = rate(x + dt * k3)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
