"""A control-affine model from user-given f(x), G(x) and constraint functions h(x).

The Lie derivatives behind the I/O-linearization (2.14)/(3.1),

    h^(k) = L_f^k h  (k < r),   a = L_G L_f^(r-1) h,   b = L_f^r h,

are computed numerically by nested central differences along the vector fields (directional
derivatives: d/ds phi(x + s v) at s = 0 is L_v phi). Their accuracy is about 1e-7 relative
for r = 2, which the closed-loop tests need; supply analytic rows where more is required.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..control._validation import as_vector
from ..control.rows import ConstraintRows

# Step of each nesting level of the central differences (balances truncation and rounding).
_STEPS = (1e-5, 1e-4, 1e-3, 5e-3)


class ControlAffineModel:
    """x' = f(x) + G(x) u with constraints h_i(x) <= 0 (Def. 2.1).

    Args:
        f: drift, ``f(x) -> (n,)``.
        G: input matrix, ``G(x) -> (n, m)``.
        constraints: callables ``h_i(x) -> float``.
        relative_degree: r_i per constraint; detected (first non-zero L_G L_f^k h) if omitted.
        groups: optional label per constraint.
    """

    def __init__(
        self,
        f: Callable[[np.ndarray], np.ndarray],
        G: Callable[[np.ndarray], np.ndarray],
        constraints: Sequence[Callable[[np.ndarray], float]],
        relative_degree: Sequence[int] | None = None,
        groups: Sequence[str] | None = None,
        max_relative_degree: int = 3,
    ) -> None:
        self.f, self.G = f, G
        self.constraints = list(constraints)
        if not self.constraints:
            raise ValueError("the model needs at least one constraint function")
        if relative_degree is not None:
            relative_degree = [int(r) for r in relative_degree]
            if len(relative_degree) != len(self.constraints) or min(relative_degree) < 1:
                raise ValueError("relative_degree needs one integer >= 1 per constraint")
            if max(relative_degree) > len(_STEPS) - 1:
                raise ValueError(f"numerical Lie derivatives support r <= {len(_STEPS) - 1}")
        if not 1 <= max_relative_degree <= len(_STEPS) - 1:
            raise ValueError(
                f"max_relative_degree must be between 1 and {len(_STEPS) - 1} "
                "(nested finite differences lose accuracy beyond)"
            )
        self.relative_degree = relative_degree
        self.max_relative_degree = max_relative_degree
        self.groups = groups

    def dynamics(self, x: np.ndarray, u: np.ndarray | Sequence[float]) -> np.ndarray:
        return self.f(x) + self.G(x) @ u

    def step(self, x: ArrayLike, u: np.ndarray | Sequence[float], dt: float) -> np.ndarray:
        """Classical Runge-Kutta step with the input held constant."""
        x = np.asarray(x, dtype=float)
        k1 = self.dynamics(x, u)
        k2 = self.dynamics(x + 0.5 * dt * k1, u)
        k3 = self.dynamics(x + 0.5 * dt * k2, u)
        k4 = self.dynamics(x + dt * k3, u)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def lie_derivative(self, phi: Callable, field: Callable, level: int) -> Callable:
        """x -> L_field phi(x) by a central difference along field(x)."""
        step = _STEPS[level]

        def derivative(x: np.ndarray) -> float:
            v = field(x)
            scale = np.sqrt(v @ v)
            if scale == 0.0:
                return 0.0
            s = step / scale * (1.0 + np.sqrt(x @ x))
            return (phi(x + s * v) - phi(x - s * v)) / (2.0 * s)

        return derivative

    def rows(self, x: ArrayLike) -> ConstraintRows:
        """I/O-linearization of every constraint at state x."""
        x = as_vector(x, "x")
        G = np.asarray(self.G(x), dtype=float)
        m = G.shape[1]
        degrees, chains, a_rows, b_vals = [], [], [], []
        for i, h in enumerate(self.constraints):
            known = None if self.relative_degree is None else self.relative_degree[i]
            chain, a, b, r = self._linearize(h, x, m, known)
            degrees.append(r)
            chains.append(chain)
            a_rows.append(a)
            b_vals.append(b)
        width = max(degrees)
        derivatives = np.zeros((len(chains), width))
        for i, chain in enumerate(chains):
            derivatives[i, : len(chain)] = chain
        return ConstraintRows(
            derivatives, np.array(a_rows), np.array(b_vals), np.array(degrees), self.groups
        )

    def _linearize(
        self, h: Callable[[np.ndarray], float], x: np.ndarray, m: int, known: int | None
    ) -> tuple[np.ndarray, np.ndarray, float, int]:
        columns = [lambda y, j=j: np.asarray(self.G(y), dtype=float)[:, j] for j in range(m)]
        phi = h
        chain = []
        top = known if known is not None else self.max_relative_degree
        for k in range(top):
            chain.append(float(phi(x)))
            a = np.array([self.lie_derivative(phi, col, k)(x) for col in columns])
            scale = 1.0 + abs(chain[0])
            if known == k + 1 or (known is None and np.abs(a).max() > 1e-6 * scale):
                b = float(self.lie_derivative(phi, self.f, k)(x))
                return np.array(chain), a, b, k + 1
            phi = self.lie_derivative(phi, self.f, k)
        raise ValueError(
            f"constraint {h!r} has no relative degree <= {top} at x = {x} "
            "(L_G L_f^k h vanishes); give relative_degree explicitly"
        )
