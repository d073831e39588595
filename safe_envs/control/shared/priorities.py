"""Priority shares (5.9) and the priority criteria of the dual-arm experiments (sec. 5.3.3).

Each agent j gets the priority c_j = sum_i omega_i c_{j,i} (5.9) from criteria coefficients
c_{j,i} >= 0 that are large where the criterion makes the agent important or restricted, and
non-negative weights omega_i. The priorities feed the sharing weights (5.6) of
:mod:`.sharing` (high priority -> small share of the evasive action) and, outside emergency
communities, the priority communities (sec. 5.2.2). Def. 5.1 wants c_j > 0, so
:func:`priority_shares` refuses a share <= 0 instead of patching it.

Criteria of sec. 5.3.3 (one value per agent, higher = higher priority):

* task priority c_tsk -- a static number per agent, passed in as it is;
* :func:`nearly_active_count` -- c_Phi = |D|, D the agent's nearly active constraints
  (Def. 5.7);
* :func:`external_force_criterion` -- c_f = ||f_ext||_2;
* :func:`joint_limit_criterion` -- c_jl = 1 / min(q_max - q, q - q_min);
* :func:`manipulability_criterion` -- c_J = 1 / sqrt(det(J J^T)) (Yoshikawa's measure
  inverted).

The reciprocal criteria are capped at :data:`CRITERION_CAP` where their denominator reaches 0
(at or past a joint limit, at a singularity), so a share stays finite and simply dominates.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike

from .._validation import nonnegative
from .traps import nearly_active

#: largest value of a reciprocal criterion (joint limits, manipulability): 1 / 1e-9
CRITERION_CAP = 1e9


@dataclass(frozen=True)
class PriorityWeights:
    """The weights omega_i of (5.9), one per criterion of sec. 5.3.3.

    The defaults use the static task priority alone, as the thesis's first dual-arm
    experiment does (Table 5.3: c_tsk = 2, 1). :meth:`as_dict` gives the mapping that
    :func:`priority_shares` takes, keyed by the field names.
    """

    task: float = 1.0
    nearly_active: float = 0.0
    external_force: float = 0.0
    joint_limits: float = 0.0
    manipulability: float = 0.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            nonnegative(value, f"priority weight {name} (5.9)")

    @classmethod
    def table_5_3(cls) -> PriorityWeights:
        """The dynamic priority weights of Table 5.3.

        omega_Phi = 0.5, omega_f = 0.1 (1/N), omega_jl = 0.05, omega_J = 0.4. The task weight
        is 0: in that experiment "the static priorities are replaced by a weighted sum of the
        dynamic priority criteria" (sec. 5.3.3). The shares stay positive because
        c_J = 1/sqrt(det(J J^T)) > 0 for every Jacobian (capped, not infinite, at a
        singularity); give a positive task weight if the manipulability weight is set to 0.
        """
        return cls(
            task=0.0,
            nearly_active=0.5,
            external_force=0.1,
            joint_limits=0.05,
            manipulability=0.4,
        )

    def as_dict(self) -> dict[str, float]:
        """``{criterion name: weight}`` for :func:`priority_shares`."""
        return asdict(self)


def priority_shares(
    criteria: Mapping[str, ArrayLike], weights: Mapping[str, float] | PriorityWeights
) -> np.ndarray:
    """Agent priorities c_j = sum_i omega_i c_{j,i}, (5.9).

    Args:
        criteria: ``{name: (n,) coefficients c_{j,i} >= 0}``, e.g. ``{"task": c_tsk,
            "manipulability": manipulability_criterion(J)}``.
        weights: ``{name: omega_i >= 0}`` or a :class:`PriorityWeights`. Every criterion
            needs a weight; a weight without a criterion is allowed only when it is 0.

    Returns:
        ``(n,)`` priorities, all > 0 (Def. 5.1). Raises ValueError naming the problem for
        unknown or missing names, negative or NaN weights, NaN or negative coefficients,
        mismatched lengths, and for a priority <= 0.
    """
    if isinstance(weights, PriorityWeights):
        weights = weights.as_dict()
    if not criteria:
        raise ValueError("priority_shares needs at least one criterion (5.9)")
    for name, omega in weights.items():
        nonnegative(omega, f"the weight of criterion {name!r}")  # (5.9)
    unknown = sorted(set(criteria) - set(weights))
    if unknown:
        raise ValueError(
            f"no weight for the criteria {unknown}; weights are given for {sorted(weights)}"
        )
    missing = sorted(name for name, w in weights.items() if name not in criteria and w != 0)
    if missing:
        raise ValueError(
            f"the weights {missing} are non-zero but have no criterion values; give them or "
            f"set those weights to 0"
        )
    total = None
    for name, values in criteria.items():
        omega = float(weights[name])
        c = np.asarray(values, dtype=float)
        if c.ndim != 1:
            raise ValueError(f"criterion {name!r} must be one value per agent, got {c.shape}")
        if total is not None and c.shape != total.shape:
            raise ValueError(
                f"criterion {name!r} has {c.shape[0]} values, the others {total.shape[0]}"
            )
        if not np.isfinite(c).all():
            raise ValueError(f"criterion {name!r} contains NaN or inf: {c}")
        if (c < 0).any():
            raise ValueError(f"criterion {name!r} must be non-negative (sec. 5.2.3), got {c}")
        total = omega * c if total is None else total + omega * c
    total = cast(np.ndarray, total)  # (criteria is not empty)
    if (total <= 0).any():
        agents = np.flatnonzero(total <= 0).tolist()
        raise ValueError(
            f"the priorities of agents {agents} are {total[total <= 0]}, but priorities must "
            f"be positive (Def. 5.1); give the task priority a positive weight (and positive "
            f"task priorities) so that every share is positive"
        )
    return total


def nearly_active_count(phi: ArrayLike, involved: ArrayLike, threshold: float) -> np.ndarray:
    """c_Phi: number of nearly active constraints (Def. 5.7) of every agent, sec. 5.3.3.

    Args:
        phi: ``(l,)`` invariance function values Phi_i.
        involved: ``(l, n)`` mask, constraint i concerns agent j.
        threshold: Phi_th, used as -|threshold| (:func:`.traps.nearly_active`).
    """
    phi = np.asarray(phi, dtype=float)
    involved = np.asarray(involved, dtype=bool)
    if phi.ndim != 1 or involved.ndim != 2 or involved.shape[0] != phi.shape[0]:
        raise ValueError(
            f"need phi of shape (l,) and involved of shape (l, n), got {phi.shape} and "
            f"{involved.shape}"
        )
    return (nearly_active(phi, threshold)[:, None] & involved).sum(axis=0)


def external_force_criterion(forces: ArrayLike) -> np.ndarray:
    """c_f = ||f_ext||_2 of every agent, sec. 5.3.3; ``forces`` is ``(n, d)``."""
    forces = np.asarray(forces, dtype=float)
    if forces.ndim != 2:
        raise ValueError(f"forces must be (agents, dimensions), got shape {forces.shape}")
    return np.linalg.norm(forces, axis=1)


def joint_limit_criterion(q: ArrayLike, q_min: ArrayLike, q_max: ArrayLike) -> np.ndarray:
    """c_jl = 1 / min(q_max - q, q - q_min) of every agent, sec. 5.3.3.

    ``q`` is ``(n, dof)``; ``q_min`` and ``q_max`` broadcast to it (``(dof,)`` for equal
    arms). The minimum runs over both limits of every joint. At or past a limit the value is
    :data:`CRITERION_CAP`.
    """
    q = np.asarray(q, dtype=float)
    q_min = np.asarray(q_min, dtype=float)
    q_max = np.asarray(q_max, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"q must be (agents, joints), got shape {q.shape}")
    if (np.broadcast_to(q_max, q.shape) <= np.broadcast_to(q_min, q.shape)).any():
        raise ValueError("joint limits need q_min < q_max for every joint")
    distance = np.minimum(q_max - q, q - q_min).min(axis=1)
    return _capped_reciprocal(distance)


def manipulability_criterion(jacobians: ArrayLike) -> np.ndarray:
    """c_J = 1 / sqrt(det(J J^T)) of every agent, sec. 5.3.3 ([Yos85] inverted).

    ``jacobians`` is ``(n, 3, dof)`` (any ``(n, r, dof)`` with r <= dof). At a singularity
    (det -> 0) the value is :data:`CRITERION_CAP`.
    """
    J = np.asarray(jacobians, dtype=float)
    if J.ndim != 3 or J.shape[1] > J.shape[2]:
        raise ValueError(f"jacobians must be (agents, rows, dof) with rows <= dof, got {J.shape}")
    det = np.linalg.det(J @ np.swapaxes(J, 1, 2))
    return _capped_reciprocal(np.sqrt(np.maximum(det, 0.0)))


def _capped_reciprocal(x: np.ndarray) -> np.ndarray:
    """min(1 / x, CRITERION_CAP), with 1 / x = inf for x <= 0."""
    with np.errstate(divide="ignore"):
        return np.minimum(1.0 / np.maximum(x, 0.0), CRITERION_CAP)
