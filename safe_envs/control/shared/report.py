"""What every shared filter call reports next to the safe inputs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class SharedReport:
    """Report of one shared filter call (per row and per agent).

    Attributes:
        values: ``(l,)`` invariance functions Phi_i (CBF: barrier values, +inf outside).
        h: ``(l,)`` constraint values.
        active: ``(l,)`` rows whose condition entered the projection: the active set
            (3.29) / B_max of Algorithm 1, or CBF rows whose condition the nominal violated.
        correction: ``(n,)`` ||u_safe,j - u_nominal,j||.
        feasible: ``(n,)`` whether the agent's input satisfies all of its conditions.
        trapped: ``(n,)`` agents trapped (Def. 5.6) with the final communities.
        trapped_before: ``(n,)`` agents trapped with the given communities (trap events).
        communities: ``(n,)`` the priority communities used (after Algorithm 2).
        reassigned: ``(n,)`` agents whose community differs from the given one (Algorithm 2,
            this step or held from an earlier one).
        emergency: ``(n,)`` emergency community label (Def. 5.8), -1 for none.
        priorities: ``(n,)`` c_j used for the weights (5.6).
        weight: ``(n,)`` mean weight w_ij over the agent's shared conditions (nan if none).
        conditions: ``(n,)`` number of conditions on each agent's input.
        fallback: ``(n,)`` fallback used per agent (None when solved exactly).
        solver_status: ``(n,)`` the QP backend's answer for the projection that gave each
            agent's input (``"not called"`` for the nominal, analytic and planar solutions; a
            failed backend reads as in :class:`~.projection.Projection`).
        certificates: Farkas certificates of the agents trapped before re-assignment.
        rounds: Algorithm 2 rounds; iterations: projections of Algorithm 1.
        joint: ``(n,)`` agents whose inputs come from the joint projection of their
            emergency community after Algorithm 2 left one of them trapped (then ``trapped``
            is False for them and ``trapped_before`` True).
        limits: ``(l,)`` CBF rows in sampled time: the limit z^*_i of the rows whose held
            pseudo input needed one (:mod:`.sampled_barrier`), +inf for the others; None
            otherwise.
    """

    values: np.ndarray
    h: np.ndarray
    active: np.ndarray
    correction: np.ndarray
    feasible: np.ndarray
    trapped: np.ndarray
    trapped_before: np.ndarray
    communities: np.ndarray
    reassigned: np.ndarray
    emergency: np.ndarray
    priorities: np.ndarray
    weight: np.ndarray
    conditions: np.ndarray
    fallback: list
    solver_status: list = field(default_factory=list)
    certificates: dict = field(default_factory=dict)
    rounds: int = 0
    iterations: int = 1
    joint: np.ndarray | None = None
    limits: np.ndarray | None = None

    @property
    def intervened(self) -> np.ndarray:
        return self.correction > 0.0

    def agent(self, j: int) -> dict:
        """Plain summary of agent j for ``info[agent]["safety"]``."""
        weight = float(self.weight[j])
        return {
            "intervened": bool(self.correction[j] > 0.0),
            "correction_norm": float(self.correction[j]),
            "conditions": int(self.conditions[j]),
            "feasible": bool(self.feasible[j]),
            "fallback": self.fallback[j],
            "solver_status": self.solver_status[j] if self.solver_status else "not called",
            "priority": float(self.priorities[j]),
            "community": int(self.communities[j]),
            "weight_share": None if math.isnan(weight) else weight,
            "trapped": bool(self.trapped_before[j]),
            "reassigned": bool(self.reassigned[j]),
            "joint": self.joint is not None and bool(self.joint[j]),
        }
