"""Point mass / Cartesian virtual mass M_p p'' = u, (3.63) and (3.82)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..control._validation import as_vector
from ..control.constraints import Kinematics


class CartesianMass:
    """A mass M_p in d dimensions driven by a force: M_p p'' = u (3.63).

    State x = [p, p'] (2d); the constrained point is p with p'' = M_p^-1 u, so position
    constraints have relative degree 2 and velocity constraints relative degree 1.

    Args:
        mass: scalar mass or ``(d, d)`` positive definite mass matrix M_p.
        dim: dimension d when ``mass`` is a scalar.
    """

    def __init__(self, mass: float | ArrayLike = 1.0, dim: int = 3) -> None:
        matrix = np.asarray(mass, dtype=float)
        if matrix.ndim == 0:
            if not matrix > 0:
                raise ValueError(f"mass must be positive, got {matrix}")
            matrix = float(matrix) * np.eye(dim)
        if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
            raise ValueError(f"mass must be a scalar or a square matrix, got shape {matrix.shape}")
        if np.linalg.eigvalsh(0.5 * (matrix + matrix.T)).min() <= 0:
            raise ValueError("mass matrix must be positive definite")
        self.mass = matrix
        self.dim = matrix.shape[0]
        self.inverse_mass = np.linalg.inv(matrix)
        self._zero = np.zeros(self.dim)

    @property
    def state_dim(self) -> int:
        return 2 * self.dim

    @property
    def input_dim(self) -> int:
        return self.dim

    def f(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate((x[self.dim :], self._zero))

    def G(self, x: np.ndarray) -> np.ndarray:
        return np.vstack((np.zeros((self.dim, self.dim)), self.inverse_mass))

    def kinematics(self, x: ArrayLike) -> Kinematics:
        """Kinematics of p: p'' = M_p^-1 u (3.82)."""
        x = as_vector(x, "x", self.state_dim)
        d = self.dim
        return Kinematics.trusted(x[:d], x[d:], self.inverse_mass, self._zero)

    def step(self, x: ArrayLike, u: ArrayLike, dt: float) -> np.ndarray:
        """Exact zero-order-hold step: the acceleration is constant over ``dt``."""
        x = as_vector(x, "x", self.state_dim)
        acc = self.inverse_mass @ as_vector(u, "u", self.dim)
        p, v = x[: self.dim], x[self.dim :]
        return np.concatenate((p + dt * v + 0.5 * dt * dt * acc, v + dt * acc))
