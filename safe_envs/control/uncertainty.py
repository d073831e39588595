"""Descriptions of uncertain constraint parameters (thesis ch. 4, sec. 2.2).

A constraint's parameter (e.g. a sphere's centre) is x_eta = x_eta_bar + Delta_eta (2.17):
the nominal value the filter is told plus an error described here, in one of the three ways
chapter 4 works with:

* bounded (Assumption 4.1): Delta lies in a known set D_rob, a ball or a box, for robust
  satisfaction (sec. 4.1);
* a probability distribution (Assumption 4.2): the radial distribution of (4.30)-(4.33) or a
  Gaussian, with the radius r_p of a ball that holds Delta with probability p, for
  probabilistic satisfaction (sec. 4.2, (4.34));
* samples (Assumption 4.3): instances drawn from a distribution or taken from measured data,
  for scenario-based satisfaction (sec. 4.3), with the scenario count N_i of Theorems 4.8/4.9.

Every description can :meth:`sample` and says how large the error is: ``bound`` (robust) and
``radius(p)`` (probabilistic), both radii of balls around the nominal value.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from ._validation import as_array, integer, nonnegative, positive, probability


class UncertaintyModel(Protocol):
    """What a satisfaction type asks of an uncertainty description (the classes below)."""

    #: radius of a ball holding every instance (inf for an unbounded model)
    bound: float
    #: dimension of Delta
    dim: int

    def radius(self, p: float) -> float:
        """r_p: radius of a ball holding Delta with probability at least p."""
        ...

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` instances of Delta, shape ``(count, dim)``."""
        ...


def scenario_count(p: float, beta: float, input_dim: int) -> int:
    """N_i = ceil(2 / (1 - p) (ln(1 / beta) + m)), Theorems 4.8 and 4.9.

    With N_i scenarios of constraint i, corrective control achieves (p, beta)-satisfaction
    (Def. 4.6): p-satisfaction with a confidence of at least 1 - beta. m is the input dimension.
    """
    p, beta = probability(p, "p"), probability(beta, "beta")
    input_dim = integer(input_dim, "input_dim", minimum=1)
    return math.ceil(2.0 / (1.0 - p) * (math.log(1.0 / beta) + input_dim))


def _check_probability(p: float) -> float:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must lie in [0, 1], got {p!r}")
    return float(p)


class BallUncertainty:
    """||Delta|| <= ``radius`` in ``dim`` dimensions (a bounded D_rob, Assumption 4.1).

    Samples are uniform in the ball; with no distribution given, ``radius(p)`` is the bound
    for every p (the set is all that is known).
    """

    def __init__(self, radius: float, dim: int) -> None:
        self.bound = nonnegative(radius, "radius")
        self.dim = integer(dim, "dim", minimum=1)

    def radius(self, p: float) -> float:
        _check_probability(p)
        return self.bound

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        direction = _directions(rng, count, self.dim)
        lengths = self.bound * rng.uniform(size=count) ** (1.0 / self.dim)
        return direction * lengths[:, None]


class BoxUncertainty:
    """|Delta_j| <= ``half_widths[j]`` (a bounded D_rob); ``bound`` is the box's half diagonal."""

    def __init__(self, half_widths: ArrayLike) -> None:
        widths = np.atleast_1d(as_array(half_widths, "half_widths"))
        if widths.ndim != 1 or not (np.isfinite(widths).all() and (widths >= 0).all()):
            raise ValueError(f"half_widths must be non-negative numbers, got {half_widths!r}")
        self.half_widths = widths
        self.dim = widths.shape[0]
        self.bound = float(np.linalg.norm(widths))

    def radius(self, p: float) -> float:
        _check_probability(p)
        return self.bound

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, (count, self.dim)) * self.half_widths


class RadialUncertainty:
    """The distribution of the numerical example, (4.30)-(4.33).

    Delta = Delta_r^alpha r_max * direction with Delta_r uniform in [0, 1] and the direction
    uniform (the angle rho uniform in [0, 2 pi) in the plane). Then
    P(||Delta|| <= r_p) = (r_p / r_max)^(1/alpha) (4.33), so the ball holding Delta with
    probability p has radius r_p = p^alpha r_max (4.34); the bound is r_max.
    """

    def __init__(self, r_max: float, alpha: float, dim: int = 2) -> None:
        self.bound = nonnegative(r_max, "r_max")
        self.alpha = positive(alpha, "alpha")
        self.dim = integer(dim, "dim", minimum=1)

    def radius(self, p: float) -> float:
        """r_p = p^alpha r_max, (4.34)."""
        return _check_probability(p) ** self.alpha * self.bound

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        lengths = rng.uniform(size=count) ** self.alpha * self.bound
        return _directions(rng, count, self.dim) * lengths[:, None]


class GaussianUncertainty:
    """Delta ~ N(0, ``covariance``): the common practical model of a tracker's error.

    ``radius(p)`` is the radius of the smallest ball around the mean that contains the
    p-ellipsoid {Delta^T Sigma^-1 Delta <= chi2_d(p)}: sqrt(lambda_max(Sigma) chi2_d(p)), so
    the ball holds Delta with probability at least p (exactly p when Sigma is isotropic).
    A Gaussian is unbounded: ``bound`` is inf and robust satisfaction needs a bounded model.
    """

    def __init__(self, covariance: ArrayLike) -> None:
        cov = np.atleast_2d(as_array(covariance, "covariance"))
        if cov.shape[0] != cov.shape[1] or not np.isfinite(cov).all():
            raise ValueError(f"covariance must be a finite square matrix, got shape {cov.shape}")
        if not np.allclose(cov, cov.T):
            raise ValueError("covariance must be symmetric")
        eigenvalues = np.linalg.eigvalsh(cov)
        if eigenvalues.min() < 0:
            raise ValueError("covariance must be positive semi-definite")
        self.covariance = cov
        self.dim = cov.shape[0]
        self.bound = math.inf
        self._largest = float(eigenvalues.max())

    def radius(self, p: float) -> float:
        p = _check_probability(p)
        if p == 1.0:
            return math.inf
        return math.sqrt(self._largest * chi2.ppf(p, self.dim))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        return rng.multivariate_normal(np.zeros(self.dim), self.covariance, size=count)


class SampledUncertainty:
    """Measured instances of the error, ``data`` of shape (N, d) (Assumption 4.3).

    :meth:`sample` resamples the data (with replacement); ``radius(p)`` is the empirical
    p-quantile of ||Delta|| and ``bound`` the largest measured error.
    """

    def __init__(self, data: ArrayLike) -> None:
        arr = as_array(data, "data")
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[0] == 0 or not np.isfinite(arr).all():
            raise ValueError(f"data must be a finite (N, d) array with N >= 1, got {arr.shape}")
        self.data = arr
        self.dim = arr.shape[1]
        self._norms = np.linalg.norm(arr, axis=1)
        self.bound = float(self._norms.max())

    def radius(self, p: float) -> float:
        return float(np.quantile(self._norms, _check_probability(p)))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        return self.data[rng.integers(0, self.data.shape[0], size=count)]


def _directions(rng: np.random.Generator, count: int, dim: int) -> np.ndarray:
    """Unit vectors uniform on the sphere in ``dim`` dimensions."""
    v = rng.normal(size=(count, dim))
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    norms[norms == 0.0] = 1.0
    return v / norms
