"""Satisfaction types for constraints with uncertain parameters (thesis ch. 4).

What the user picks per constraint group, and what it turns into for the rows:

* :class:`Robust` (Def. 4.1): the constraint holds for every instance of a bounded
  uncertainty -> :class:`Bounded` with the model's bound (the ball D_rob);
* :class:`Probabilistic` (Def. 4.4): it holds with probability at least p ->
  :class:`Bounded` with the radius r_p of a ball holding the error with probability p
  (Assumption 4.2; r_pr = p^alpha r_max (4.34) for the radial model);
* :class:`Scenario` (Def. 4.6): (p, beta)-satisfaction from N_i samples (Theorems 4.8,
  4.9) -> :class:`Scenarios` holding the drawn offsets, one row per scenario.

Any mix of them, and of invariance / CBF rows, goes into one projection (Theorem 4.10): each
group's rows simply carry their own bounds or scenarios.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike

from ._validation import integer, probability
from .uncertainty import UncertaintyModel, scenario_count

if TYPE_CHECKING:
    from .constraints import Constraint


class Bounded:
    """Row spec: the geometry is translated by an unknown Delta with ||Delta|| <= ``radius``
    (a scalar, or one radius per constraint of the group)."""

    __slots__ = ("radius",)

    def __init__(self, radius: float | ArrayLike) -> None:
        arr = np.asarray(radius, dtype=float)
        if not (np.isfinite(arr).all() and (arr >= 0).all()):
            raise ValueError(
                f"the uncertainty radius must be finite and non-negative, got {radius!r} "
                "(an unbounded model needs probabilistic or scenario satisfaction)"
            )
        self.radius = arr

    def radii(self, count: int) -> np.ndarray:
        if self.radius.ndim == 0:
            return np.full(count, float(self.radius))
        if self.radius.shape != (count,):
            raise ValueError(f"radius must be a scalar or {count} radii, got {self.radius.shape}")
        return self.radius

    def __repr__(self) -> str:
        return f"Bounded(radius={self.radius.tolist()})"


class Scenarios:
    """Row spec: scenarios Delta_s of the translation, ``offsets`` of shape (N, count, dim)
    (N scenarios of each of the group's ``count`` constraints)."""

    __slots__ = ("offsets",)

    def __init__(self, offsets: ArrayLike) -> None:
        arr = np.asarray(offsets, dtype=float)
        if arr.ndim != 3 or arr.shape[0] == 0 or not np.isfinite(arr).all():
            raise ValueError(
                f"scenario offsets must be a finite (N, count, dim) array with N >= 1, "
                f"got shape {arr.shape}"
            )
        self.offsets = arr

    @property
    def count(self) -> int:
        return self.offsets.shape[0]

    def for_rows(self, constraint: Constraint) -> np.ndarray:
        shape = (constraint.count, constraint.uncertainty_dim)
        if self.offsets.shape[1:] != shape:
            raise ValueError(
                f"scenario offsets for group {constraint.group!r} must have shape "
                f"(N, {shape[0]}, {shape[1]}), got {self.offsets.shape}"
            )
        return self.offsets

    def __repr__(self) -> str:
        return f"Scenarios(N={self.offsets.shape[0]}, shape={self.offsets.shape[1:]})"


@dataclass(frozen=True)
class Robust:
    """Robust satisfaction (Def. 4.1, Theorems 4.2/4.3): needs a bounded model."""

    name = "robust"

    def rows(
        self,
        model: UncertaintyModel,
        count: int,
        input_dim: int,
        rng: np.random.Generator | None,  # (not used: nothing is drawn)
    ) -> Bounded:
        if not math.isfinite(model.bound):
            raise ValueError(
                f"robust satisfaction needs a bounded uncertainty (Assumption 4.1); "
                f"{type(model).__name__} is unbounded: use probabilistic or scenario satisfaction "
                "(Probabilistic(p), Scenario(p, beta))"
            )
        return Bounded(model.bound)


@dataclass(frozen=True)
class Probabilistic:
    """p-satisfaction (Def. 4.4, Theorems 4.5/4.6) with the ball D_p of radius r_p."""

    p: float = 0.9
    name = "probabilistic"

    def __post_init__(self) -> None:
        probability(self.p, "p")

    def rows(
        self,
        model: UncertaintyModel,
        count: int,
        input_dim: int,
        rng: np.random.Generator | None,  # (not used: nothing is drawn)
    ) -> Bounded:
        return Bounded(model.radius(self.p))


@dataclass(frozen=True)
class Scenario:
    """(p, beta)-satisfaction (Def. 4.6, Theorems 4.8/4.9) from N_i scenarios per constraint.

    ``count`` overrides N_i = ceil(2 / (1 - p) (ln(1 / beta) + m)); the scenarios are drawn
    from the model (or resampled from its data) with the caller's generator.
    """

    p: float = 0.9
    beta: float = 0.1
    count: int | None = None
    name = "scenario"

    def __post_init__(self) -> None:
        scenario_count(self.p, self.beta, 1)  # validates p and beta
        if self.count is not None:
            integer(self.count, "count", minimum=1)

    def sample_count(self, input_dim: int) -> int:
        return int(self.count) if self.count else scenario_count(self.p, self.beta, input_dim)

    def rows(
        self, model: UncertaintyModel, count: int, input_dim: int, rng: np.random.Generator
    ) -> Scenarios:
        n = self.sample_count(input_dim)
        samples = model.sample(rng, n * count)
        return Scenarios(samples.reshape(n, count, model.dim))


SATISFACTION_TYPES = {"robust": Robust, "probabilistic": Probabilistic, "scenario": Scenario}


#: a satisfaction type, by name or as an instance (None and "nominal": exactly known)
SatisfactionSpec = (
    Literal["nominal", "robust", "probabilistic", "scenario"]
    | Robust
    | Probabilistic
    | Scenario
    | None
)


def satisfaction_type(
    spec: SatisfactionSpec, p: float = 0.9, beta: float = 0.1
) -> Robust | Probabilistic | Scenario | None:
    """A satisfaction type from a name (with ``p``, ``beta``) or an instance; None: nominal."""
    if spec is None or spec == "nominal":
        return None
    if isinstance(spec, (Robust, Probabilistic, Scenario)):
        return spec
    if spec == "robust":
        return Robust()
    if spec == "probabilistic":
        return Probabilistic(p)
    if spec == "scenario":
        return Scenario(p, beta)
    raise ValueError(
        f"satisfaction must be one of {['nominal', *SATISFACTION_TYPES]} or a Robust / "
        f"Probabilistic / Scenario instance, got {spec!r}"
    )
