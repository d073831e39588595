"""Shared corrective control of several agents (thesis sec. 5.1, 5.2).

``u_safe, report = control.filter(u_nominal, rows, priorities, communities)`` takes the
``(n, m)`` nominal inputs of n agents and the :class:`~.agent_rows.AgentRows` of their
environmental and inter-agent constraints, builds each row's condition on the stacked input
exactly as single-agent corrective control does (invariance control, sec. 3.1, in continuous
or sampled time, sec. 3.2.2; or CBF-based control, sec. 3.3),

    sum_j alpha_ij^T u_j <= g_i     (5.2),

and shares it between the agents in one of three ways:

* ``"centralized"`` (sec. 5.1.1): one projection over the stacked inputs (5.1). The problem
  separates into the groups of agents joined by conditions, so each group is solved on its
  own, starting from the conditions the nominal input violates and adding any that the
  solution violates until none is (the solution of a relaxation that satisfies every
  condition is the solution).
* ``"distributed"`` (sec. 5.1.2, Theorem 5.1): each agent projects its own input (5.3) onto
  its weighted conditions (5.4) with the weights (5.6) over the active agents of the minimal
  priority community (Defs. 5.2-5.5). Inactive agents are in higher communities; their safe
  inputs are computed first (highest community first), so the active agents know them
  (Corollary 5.1.2). Environmental rows stay with their agent (Remark 5.2). With trap
  handling (sec. 5.2.2) every agent whose nominal input violates its conditions is checked
  for a trap by Farkas' lemma (Theorem 5.2, :mod:`.traps`), and Algorithm 2 re-assigns the
  priority communities of the emergency communities (Def. 5.8) until no agent is trapped.
  Should an agent still be trapped when Algorithm 2 ends (its round bound), its emergency
  community is solved jointly (beyond the thesis): one projection (5.1) over the members'
  stacked inputs, as centralized sharing does; where that is feasible the members get its
  inputs and ``joint`` in the report, otherwise the distributed fallback stays.
* ``"independent"``: every involved agent enforces every condition alone, taking the others'
  nominal inputs as known -- the conservative baseline the thesis argues against (sec. 5.1).

An agent whose conditions no input satisfies gets the projection's documented fallback (the
least-violating input, :mod:`.projection`) and ``feasible = False`` in the report.

``input_limit`` bounds every input component, |u_j,k| <= input_limit (beyond the thesis,
which has no input bounds, ch. 6). Distributed sharing needs it in practice: two nearly
parallel conditions of opposite sense (a disc pressed against a wall by a neighbour that
touches it a hair off the wall's normal) admit only inputs of enormous magnitude along the
wall (measured: 1.2e5 m/s^2 in Fig. 5.8b's corners). With the limit such an agent is trapped
-- the bounds enter the Farkas LP as rows -- and Algorithm 2 resolves it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from numpy.typing import ArrayLike

from .._validation import boolean, integer, nearly_active_threshold, negative, positive
from .._validation import sampling_time as check_sampling_time
from ..algorithm1 import grow_maximum_active_set
from ..barrier import barrier_conditions
from ..corrective import METHODS
from ..invariance import corrective_pseudo_input, invariance_function
from ..projection import Projector
from ..sampled_barrier import HeldBarrierRows
from .agent_rows import AgentRows, agent_inputs
from .communities import affected_blocks, check_priorities
from .planar import project_polygons
from .traps import (
    TrapState,
    assign_communities,
    emergency_communities,
    nearly_active,
    trap_certificate,
)

SHARING = ("distributed", "centralized", "independent")
_BIG = np.iinfo(np.int64).max
#: Algorithm 1 (sampled time) stops growing B_max after this many projections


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


@dataclass(slots=True)
class _Conditions:
    """Conditions on the stacked input: sum_k blocks[q, k] u_{agents[q, k]} <= g[q]."""

    blocks: np.ndarray  # (c, K, m)
    agents: np.ndarray  # (c, K), -1 unused
    g: np.ndarray  # (c,)
    row: np.ndarray  # (c,) index of the constraint row


@dataclass(slots=True)
class _Solution:
    u: np.ndarray
    feasible: np.ndarray
    fallback: list
    status: list
    weight: np.ndarray
    conditions: np.ndarray
    trapped: np.ndarray
    severity: np.ndarray
    certificates: dict


class SharedCorrectiveControl:
    """Corrective control of n agents with shared constraints (see the module docstring).

    Args:
        n_agents: n.
        input_dim: m, each agent's input dimension.
        method: ``"invariance"`` or ``"cbf"``.
        sharing: ``"distributed"``, ``"centralized"`` or ``"independent"``.
        gamma, mu, zeta_a, zeta_b: the single-agent parameters (see
            :class:`~.corrective.CorrectiveControl`), a number or a mapping from constraint
            group to number.
        sampling_time: T_A for the sampled-time invariance control of sec. 3.2.2; CBF rows
            then also hold (3.74) at the end of the interval (:mod:`.sampled_barrier`).
        trap_handling: re-assign communities by Algorithm 2 when an agent is trapped
            (distributed sharing; traps are detected and reported either way).
        hold_communities: keep the communities Algorithm 2 assigned in the next steps, for
            the members of the emergency community that stay joined to another member by a
            nearly active constraint (sec. 5.2.2: the assignment is monitored constantly, and
            Algorithm 2 runs again whenever an agent is trapped). Without it every step
            starts from the given communities, the trap recurs at once, and in Fig. 5.8b's
            corners the agents keep trading places instead of coming to rest (measured).
            :meth:`reset` forgets held communities.
        joint_fallback: solve an emergency community jointly when Algorithm 2 ends with an
            agent still trapped (see the module docstring; beyond the thesis).
        threshold: the margin |Phi_th| >= 0 of Def. 5.7: a constraint is nearly active when
            Phi_i >= -threshold [units of h] (Table 5.2: 0.05 m; Table 5.3's Phi_th = -0.025
            m is threshold = 0.025; a negative value is refused).
        input_limit: bound on |u_j,k| (see the module docstring), or None.
        solver, analytic, tolerance: as for :class:`~.projection.Projector`.
    """

    def __init__(
        self,
        n_agents: int,
        input_dim: int,
        method: str = "invariance",
        sharing: str = "distributed",
        gamma: float | Mapping[str, float] = -1.0,
        mu: float | Mapping[str, float] = 10.0,
        zeta_a: float | Mapping[str, float] = 1.0,
        zeta_b: float | Mapping[str, float] = 1.0,
        sampling_time: float | None = None,
        trap_handling: bool = True,
        hold_communities: bool = True,
        threshold: float = 0.05,
        input_limit: float | None = None,
        solver: str = "daqp",
        analytic: bool = True,
        tolerance: float = 1e-9,
        joint_fallback: bool = True,
    ):
        n_agents = integer(n_agents, "n_agents", minimum=1)
        input_dim = integer(input_dim, "input_dim", minimum=1)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if sharing not in SHARING:
            raise ValueError(f"sharing must be one of {SHARING}, got {sharing!r}")
        sampling_time = check_sampling_time(sampling_time)
        threshold = nearly_active_threshold(threshold)
        self.input_limit = None if input_limit is None else positive(input_limit, "input_limit")
        trap_handling = boolean(trap_handling, "trap_handling")
        hold_communities = boolean(hold_communities, "hold_communities")
        joint_fallback = boolean(joint_fallback, "joint_fallback")
        self.n = int(n_agents)
        self.m = int(input_dim)
        self.method = method
        self.sharing = sharing
        self.sampling_time = sampling_time
        self.trap_handling = bool(trap_handling) and sharing == "distributed"
        self.hold = bool(hold_communities)
        self.joint_fallback = bool(joint_fallback)
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # (levels, members)
        self.threshold = float(threshold)
        self._projector_options = {"solver": solver, "analytic": analytic, "tolerance": tolerance}
        self.tolerance = Projector(1, **self._projector_options).tolerance  # checks them now
        self._parameters = {}
        for name, value, sign in (
            ("gamma", gamma, -1),
            ("mu", mu, 1),
            ("zeta_a", zeta_a, 1),
            ("zeta_b", zeta_b, 1),
        ):
            self._parameters[name] = _check_parameter(name, value, sign)
        self._projectors: dict[int, Projector] = {}

    # ------------------------------------------------------------------ public
    def filter(
        self,
        u_nominal: ArrayLike,
        rows: AgentRows,
        priorities: ArrayLike | None = None,
        communities: ArrayLike | None = None,
    ) -> tuple[np.ndarray, SharedReport]:
        """The safe inputs ``(n, m)`` and a :class:`SharedReport`.

        Args:
            u_nominal: ``(n, m)`` nominal inputs.
            rows: the constraints at the current state.
            priorities: c_j of Def. 5.1 (weights (5.6)); default all 1.
            communities: integer priority community of each agent (Def. 5.2, lowest
                evades first); default all in one community.
        """
        n, m = self.n, self.m
        u_no = agent_inputs(u_nominal, n, m, "u_nominal")
        if not isinstance(rows, AgentRows):
            raise ValueError(f"rows must be AgentRows, got {type(rows).__name__}")
        if rows.n_agents != n or rows.input_dim != m:
            raise ValueError(
                f"rows are for {rows.n_agents} agents with {rows.input_dim} inputs; the filter "
                f"has {n} agents with {m}"
            )
        c = np.ones(n) if priorities is None else check_priorities(priorities)
        if c.shape != (n,):
            raise ValueError(f"priorities must be {n} numbers, one per agent, got {c.shape}")
        levels = np.zeros(n, dtype=np.int64) if communities is None else np.asarray(communities)
        if levels.shape != (n,) or not np.issubdtype(levels.dtype, np.integer):
            raise ValueError(f"communities must be {n} integers, one per agent")
        levels = levels.astype(np.int64)

        D, r, b = rows.derivatives, rows.relative_degree, rows.b
        gamma = self.per_row("gamma", rows.groups)
        if not np.isfinite(D).all() or not np.isfinite(b).all():
            raise ValueError("constraint rows contain NaN or inf (check the state)")
        phi = invariance_function(D, r, gamma)
        state = _StepState(self, u_no, rows, c, levels, self._held_levels(levels, rows, phi), phi)

        if self.method == "cbf":
            flat = rows.a.reshape(rows.count, -1)
            G, g, barrier, _ = barrier_conditions(
                D,
                r,
                flat,
                b,
                self.per_row("mu", rows.groups),
                self.per_row("zeta_a", rows.groups),
                self.per_row("zeta_b", rows.groups),
                gamma,
            )
            conditions = _Conditions(G.reshape(rows.a.shape), rows.agents, g, np.arange(rows.count))
            solution = state.solve(conditions)
            excess = np.einsum("lkm,lkm->l", conditions.blocks, u_no[state.safe]) - g
            active = excess > self.tolerance * (1.0 + np.abs(g))
            if self.sampling_time is None:
                return solution.u, state.report(solution, barrier, active, 1)
            return self._held_barrier(state, conditions, solution, barrier, active)

        if self.sampling_time is None:
            active = phi >= 0
            if not active.any():
                solution = state.nominal()
                return solution.u, state.report(solution, phi, active, 0)
            z_c = corrective_pseudo_input(phi[active], D[active], r[active], gamma[active])
            index = np.flatnonzero(active)
            conditions = _Conditions(rows.a[active], rows.agents[active], z_c - b[active], index)
            solution = state.solve(conditions)
            return solution.u, state.report(solution, phi, active, 1)
        return self._sampled(state, phi, gamma)

    # ------------------------------------------------------------------ internals
    def _held_barrier(self, state: _StepState, conditions, solution, barrier, active):
        """CBF rows in sampled time (:mod:`.sampled_barrier`): solve again while a row's held
        pseudo input breaks (3.74) at t_k + T, with the limits z_i <= z^*_i added (at both
        ends of the interval for rows with rates)."""
        rows, T = state.rows, self.sampling_time
        groups = rows.groups
        ends = HeldBarrierRows(
            rows.derivatives,
            rows.relative_degree,
            self.per_row("mu", groups),
            self.per_row("zeta_a", groups),
            self.per_row("zeta_b", groups),
            T,
        )
        iterations = 1
        while ends.grow(_interval_pseudo_input(rows, solution.u, T)):  # once per row at most
            index = np.flatnonzero(ends.limited)
            blocks, g = [rows.a[index]], [ends.limit[index] - rows.b[index]]
            owners = [index]
            if rows.rate_a is not None:
                moving = index[
                    (rows.rate_a[index] != 0).any(axis=(1, 2)) | (rows.rate_b[index] != 0)
                ]
                blocks.append(rows.a[moving] + T * rows.rate_a[moving])
                g.append(ends.limit[moving] - rows.b[moving] - T * rows.rate_b[moving])
                owners.append(moving)
            owner = np.concatenate(owners)
            limits = _Conditions(
                np.concatenate([conditions.blocks, *blocks]),
                np.concatenate((conditions.agents, rows.agents[owner])),
                np.concatenate([conditions.g, *g]),
                np.concatenate((conditions.row, owner)),
            )
            solution = state.solve(limits)
            iterations += 1
        nominal = rows.residual(state.u_no) + rows.b
        active = active | (ends.limited & (nominal > ends.limit))
        report = state.report(solution, barrier, active, iterations)
        report.limits = ends.limit
        return solution.u, report

    def _sampled(self, state: _StepState, phi: np.ndarray, gamma: np.ndarray):
        """Algorithm 1 on the stacked input: grow B_max until no row can become active.

        Rows with rates (:class:`~.agent_rows.AgentRows`) hold their condition at both ends
        of the interval, z_i <= z_c,i at t_k and z_i + T z_i' <= z_c,i at t_k + T, and their
        Phi_i^max is taken with the larger of the two: to first order in T, z_i is linear
        over the interval, so that is (3.57) over Lemma 3.7's S_a, S_b. With the value at
        t_k alone (Assumption 3.6) a pair approaching at speed gains Phi_i ~ h' z' T^2/(2
        |gamma|) per step while z_c,i = gamma holds it, and the gains add up over the
        braking (swarm_v0 at T = 10 ms under saturated actions: pairs overlapped by up to
        2.2 cm with every step feasible; with the rates, none did).
        """
        rows, T = state.rows, self.sampling_time
        moving = (
            np.zeros(rows.count, dtype=bool)
            if rows.rate_a is None
            else (rows.rate_a != 0).any(axis=(1, 2)) | (rows.rate_b != 0)
        )

        def project(in_b_max: np.ndarray, z_c: np.ndarray) -> _Solution:
            index = np.flatnonzero(in_b_max)
            conditions = _Conditions(
                rows.a[in_b_max], rows.agents[in_b_max], z_c[in_b_max] - rows.b[in_b_max], index
            )
            end = in_b_max & moving
            if end.any():  # the same conditions at t_k + T
                conditions = _Conditions(
                    np.concatenate((conditions.blocks, rows.a[end] + T * rows.rate_a[end])),
                    np.concatenate((conditions.agents, rows.agents[end])),
                    np.concatenate((conditions.g, z_c[end] - rows.b[end] - T * rows.rate_b[end])),
                    np.concatenate((index, np.flatnonzero(end))),
                )
            return state.solve(conditions)

        solution, in_b_max, iterations = grow_maximum_active_set(
            rows,
            phi,
            gamma,
            T,
            state.nominal(),
            lambda solution: _interval_pseudo_input(rows, solution.u, T),
            project,
            state.u_no,
        )
        return solution.u, state.report(solution, phi, in_b_max, iterations)

    def reset(self) -> None:
        """Forget the communities held from earlier steps (a new episode)."""
        self._held = None

    def _held_levels(self, levels: np.ndarray, rows: AgentRows, phi: np.ndarray) -> np.ndarray:
        """The given levels, with the held ones of emergency members still nearly active."""
        if self._held is None:
            return levels
        held, members = self._held
        near = nearly_active(phi, self.threshold) & rows.shared()
        pairs = _agent_pairs(rows.agents[near])
        joined = members[pairs[:, 0]] & members[pairs[:, 1]]
        keep = np.zeros(self.n, dtype=bool)
        keep[pairs[joined].reshape(-1)] = True
        if not keep.any():
            self._held = None
            return levels
        self._held = (held, keep)
        out = levels.copy()
        out[keep] = held[keep]
        return out

    @property
    def parameters(self) -> Mapping[str, float | dict[str, float]]:
        """gamma, mu, zeta_a, zeta_b as given: a number, or a dict group -> number
        (read-only)."""
        return MappingProxyType(self._parameters)

    def per_row(self, name: str, groups: np.ndarray) -> np.ndarray:
        """``(l,)`` the parameter ``name`` for rows of the given constraint ``groups``;
        ValueError naming the groups a per-group parameter has no value for."""
        value = self._parameters[name]
        if not isinstance(value, dict):
            return np.full(groups.shape[0], value)
        missing = set(np.unique(groups)) - set(value)
        if missing:
            raise ValueError(f"{name} has no value for the constraint groups {sorted(missing)}")
        out = np.empty(groups.shape[0])
        for group, v in value.items():
            out[groups == group] = v
        return out

    def projector(self, dim: int) -> Projector:
        proj = self._projectors.get(dim)
        if proj is None:
            limit = self.input_limit
            bounds = (
                {}
                if limit is None
                else {"lower": np.full(dim, -limit), "upper": np.full(dim, limit)}
            )
            proj = self._projectors[dim] = Projector(dim, **self._projector_options, **bounds)
        return proj

    def clipped(self, u: np.ndarray) -> np.ndarray:
        """``u`` within the input limit (a copy)."""
        if self.input_limit is None:
            return u.copy()
        return np.clip(u, -self.input_limit, self.input_limit)


class _StepState:
    """The data of one filter call, shared by the sharing modes and Algorithm 2."""

    def __init__(self, control: SharedCorrectiveControl, u_no, rows, c, given, start, phi):
        self.control = control
        self.u_no = u_no
        self.rows = rows
        self.c = c
        self.phi = phi
        self.given = given  # the caller's communities
        self.communities = start  # the given ones with held re-assignments; then Algorithm 2's
        self.emergency = np.full(control.n, -1, dtype=np.int64)
        self.trapped_before = np.zeros(control.n, dtype=bool)
        self.certificates: dict = {}
        self.rounds = 0
        self.joint = np.zeros(control.n, dtype=bool)
        # projections already solved this call, by (agent, conditions): Algorithm 2 and
        # Algorithm 1 re-solve many agents whose conditions did not change
        self.memo: dict[tuple, tuple] = {}

    @functools.cached_property
    def safe(self) -> np.ndarray:
        """Agent index of every slot, 0 for unused slots (their blocks are zero)."""
        return np.where(self.rows.agents >= 0, self.rows.agents, 0)

    @functools.cached_property
    def environmental(self) -> np.ndarray:
        """Rows of one agent (they count toward a trap's severity)."""
        return ~self.rows.shared()

    # -------------------------------------------------------------- results
    def nominal(self) -> _Solution:
        """Every agent at its nominal input (within the input limit), nothing violated."""
        n = self.control.n
        return _Solution(
            self.control.clipped(self.u_no),
            np.ones(n, dtype=bool),
            [None] * n,
            ["not called"] * n,
            np.full(n, np.nan),
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=bool),
            np.zeros(n, dtype=np.int64),
            {},
        )

    def report(self, solution: _Solution, values, active, iterations) -> SharedReport:
        diff = solution.u - self.u_no
        correction = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        return SharedReport(
            values=values,
            h=self.rows.h,
            active=active,
            correction=correction,
            feasible=solution.feasible,
            trapped=solution.trapped,
            trapped_before=self.trapped_before | solution.trapped,
            communities=self.communities,
            reassigned=self.communities != self.given,
            emergency=self.emergency,
            priorities=self.c,
            weight=solution.weight,
            conditions=solution.conditions,
            fallback=solution.fallback,
            solver_status=solution.status,
            certificates=self.certificates or solution.certificates,
            rounds=self.rounds,
            iterations=iterations,
            joint=self.joint.copy(),
        )

    # -------------------------------------------------------------- solving
    def solve(self, conditions: _Conditions) -> _Solution:
        sharing = self.control.sharing
        if sharing == "centralized":
            return self._centralized(conditions)
        if sharing == "independent":
            return self._project_agents(self._independent(conditions))
        if not self.control.trap_handling:
            solution = self._distributed(conditions, self.communities, detect_traps=True)
            self.trapped_before = solution.trapped.copy()
            return solution
        return self._with_trap_handling(conditions)

    def _with_trap_handling(self, conditions: _Conditions) -> _Solution:
        """Algorithm 2 around the distributed solution (sec. 5.2.2).

        The agent graph joins the agents of nearly active inter-agent rows (Def. 5.7) and of
        the shared rows that are conditions this step, so no condition links a member of an
        emergency community to an outsider: re-assigning members' communities changes no
        outsider's conditions, and each round re-solves the members only.
        """
        # Algorithm 1 solves several times per step: later solves start from the
        # communities an earlier one assigned. ``joint`` describes the solution returned
        # (the last solve's), not an earlier solve's.
        start = self.communities
        self.joint = np.zeros(self.control.n, dtype=bool)
        first = self._distributed(conditions, start, detect_traps=True)
        if not first.trapped.any():
            return first
        self.trapped_before = self.trapped_before | first.trapped
        self.certificates.update(first.certificates)
        rows = self.rows
        near = nearly_active(self.phi, self.control.threshold) & rows.shared()
        in_conditions = ((conditions.agents >= 0).sum(axis=1) > 1) & ~self._slack(conditions)
        pairs = np.concatenate(
            (_agent_pairs(rows.agents[near]), _agent_pairs(conditions.agents[in_conditions]))
        )
        members = emergency_communities(self.control.n, pairs, first.trapped) >= 0
        touches = (
            members[np.where(conditions.agents >= 0, conditions.agents, 0)]
            & (conditions.agents >= 0)
        ).any(axis=1)
        sub = _Conditions(
            conditions.blocks[touches],
            conditions.agents[touches],
            conditions.g[touches],
            conditions.row[touches],
        )
        last: dict[str, object] = {}

        def detect(communities: np.ndarray) -> TrapState:
            solution = _merged(
                first, self._distributed(sub, communities, detect_traps=True), members
            )
            last["solution"], last["communities"] = solution, np.asarray(communities).copy()
            return TrapState(solution.trapped, solution.severity, solution.certificates)

        assignment = assign_communities(start, pairs, detect)
        if not np.array_equal(last["communities"], assignment.communities):
            detect(assignment.communities)
        self.communities = assignment.communities
        self.emergency = assignment.emergency
        self.rounds = assignment.rounds
        if self.control.hold and (assignment.emergency >= 0).any():
            self.control._held = (assignment.communities.copy(), assignment.emergency >= 0)
        solution = last["solution"]
        if self.control.joint_fallback and (solution.trapped & members).any():
            # Algorithm 2 ended with an agent trapped: one projection over the members.
            joint = self._centralized(sub)
            if joint.feasible[members].all():
                solution = _merged(solution, joint, members)
                self.joint = self.joint | members
        return solution

    def _slack(self, conditions: _Conditions) -> np.ndarray:
        """Conditions that every input within the input limit satisfies, whatever share of
        them (5.6) an agent carries and whichever agents are active (Defs. 5.3-5.5): agent
        j's part alpha_j^T u_j <= w_j (g - known) holds for all |u_k| <= limit where
        max_j ||alpha_j||_1 limit <= w_min g and sum_k ||alpha_k||_1 limit <= g. Re-assigning
        communities changes no input through them, so they join no agents in Algorithm 2's
        graph: a CBF condition (3.74) is a condition at every distance, and whether a far,
        slack one is built (pair culling) must not change the emergency communities."""
        limit = self.control.input_limit
        if limit is None:
            return np.zeros(conditions.g.shape[0], dtype=bool)
        largest = np.abs(conditions.blocks).sum(axis=2) * limit  # max |alpha_j^T u_j|
        share = self.c.min() / (self.c.min() + self.c.max())  # the smallest w_ij
        g = conditions.g
        return (largest.sum(axis=1) <= g) & (largest.max(axis=1) <= share * g)

    def _distributed(self, conditions: _Conditions, levels, detect_traps: bool = False):
        """The conditions (5.4) per agent, solved from the highest community down."""
        blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
        safe = np.where(agents >= 0, agents, 0)
        affected = affected_blocks(np.where(agents >= 0, np.abs(blocks).max(axis=2), 0.0))
        level = np.where(affected, levels[safe], _BIG)
        lowest = level.min(axis=1)
        active = affected & (level == lowest[:, None])
        inverse = np.where(active, 1.0 / self.c[safe], 0.0)
        total = inverse.sum(axis=1, keepdims=True)
        weights = np.divide(inverse, total, out=np.zeros_like(inverse), where=total > 0)
        shared = affected.sum(axis=1) > 1
        result = self.nominal()
        u = result.u
        for value in np.unique(lowest[lowest < _BIG])[::-1]:
            sel = lowest == value
            known = np.einsum(
                "qkm,qkm->q", np.where(active[sel][..., None], 0.0, blocks[sel]), u[safe[sel]]
            )
            allowance = g[sel] - known
            q, k = np.nonzero(active[sel])
            part = _AgentConditions(
                owner=agents[sel][q, k],
                G=blocks[sel][q, k],
                h=weights[sel][q, k] * allowance[q],
                weight=np.where(shared[sel][q], weights[sel][q, k], np.nan),
                row=conditions.row[sel][q],
            )
            self._project_agents(part, result, detect_traps)
        return result

    def _independent(self, conditions: _Conditions):
        """Every affected agent carries each condition alone, the others at their nominal."""
        blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
        safe = np.where(agents >= 0, agents, 0)
        affected = affected_blocks(np.where(agents >= 0, np.abs(blocks).max(axis=2), 0.0))
        contribution = np.einsum("qkm,qkm->qk", blocks, self.u_no[safe])
        contribution = np.where(agents >= 0, contribution, 0.0)
        others = contribution.sum(axis=1, keepdims=True) - contribution
        q, k = np.nonzero(affected)
        shared = affected.sum(axis=1) > 1
        return _AgentConditions(
            owner=agents[q, k],
            G=blocks[q, k],
            h=g[q] - others[q, k],
            weight=np.where(shared[q], 1.0, np.nan),
            row=conditions.row[q],
        )

    def _project_agents(
        self, part: _AgentConditions, result: _Solution | None = None, detect_traps=False
    ) -> _Solution:
        """Project each agent's nominal input onto its own conditions."""
        control = self.control
        if result is None:
            result = self.nominal()
        if part.owner.shape[0] == 0:
            return result
        order = np.argsort(part.owner, kind="stable")
        owner, G, h = part.owner[order], part.G[order], part.h[order]
        weight, row = part.weight[order], part.row[order]
        u0 = self.u_no[owner]
        residual = np.einsum("qm,qm->q", G, u0) - h
        tol = control.tolerance * (1.0 + np.abs(h) + np.einsum("qm,qm->q", np.abs(G), np.abs(u0)))
        agents, starts, counts = np.unique(owner, return_index=True, return_counts=True)
        result.conditions[agents] = counts
        with np.errstate(invalid="ignore"):
            sums = np.add.reduceat(np.nan_to_num(weight, nan=0.0), starts)
            shared = np.add.reduceat((~np.isnan(weight)).astype(float), starts)
            result.weight[agents] = np.where(shared > 0, sums / np.maximum(shared, 1), np.nan)
        violated = np.add.reduceat((residual > tol).astype(np.int64), starts) > 0
        limit = control.input_limit
        if limit is not None:
            violated |= (np.abs(self.u_no[agents]) > limit).any(axis=1)
        todo = violated
        # One condition, and the nominal input violates it (not just the input limit).
        single = violated & (counts == 1) & (residual[starts] > tol[starts])
        if single.any():
            # The analytic projection (3.38), accepted within the input limit.
            j, first = agents[single], starts[single]
            row_G, excess = G[first], residual[first]
            norm2 = np.einsum("qm,qm->q", row_G, row_G)
            ok = norm2 > 0
            u = u0[first] - row_G * (excess / np.where(ok, norm2, 1.0))[:, None]
            if limit is not None:
                ok &= (np.abs(u) <= limit).all(axis=1)
            result.u[j[ok]] = u[ok]
            todo = violated.copy()
            todo[np.flatnonzero(single)[ok]] = False
        if control.m == 2 and todo.any():
            todo = self._planar(result, G, h, agents, starts, counts, todo)
        projector = control.projector(control.m)
        environmental = self.environmental
        memo = self.memo
        for j, s, count in zip(agents[todo], starts[todo], counts[todo], strict=True):
            Gj, hj = G[s : s + count], h[s : s + count]
            key = (int(j), Gj.tobytes(), hj.tobytes())
            known = memo.get(key)
            if known is None:
                trapped, rows_j = False, None
                if detect_traps:
                    trapped, cert_rows = self._trap(Gj, hj)
                    rows_j = row[s : s + count][cert_rows] if trapped else None
                proj = projector.project(self.u_no[j], Gj, hj)
                known = memo[key] = (
                    proj.u,
                    proj.feasible,
                    proj.fallback,
                    proj.solver_status,
                    trapped,
                    rows_j,
                )
            u, feasible, fallback, status, trapped, rows_j = known
            result.u[j] = u
            result.status[j] = status
            if trapped:
                result.trapped[j] = True
                result.severity[j] = int(environmental[rows_j].sum())
                result.certificates[int(j)] = rows_j
            if not feasible:
                result.feasible[j] = False
            if fallback is not None:  # reported even when the fallback's input is feasible
                result.fallback[j] = fallback
        return result

    def _planar(self, result, G, h, agents, starts, counts, todo) -> np.ndarray:
        """Two-dimensional inputs: every agent of ``todo`` at once (:mod:`.planar`).

        Returns the agents left for the general projection: those whose conditions (with the
        input bounds) admit no input -- trapped, to be certified by Farkas' lemma there.
        """
        limit = self.control.input_limit
        index = np.flatnonzero(todo)
        width = int(counts[index].max())
        slot = np.arange(width)
        valid = slot[None, :] < counts[index, None]
        take = np.where(valid, starts[index, None] + slot[None, :], 0)
        Gp = np.where(valid[..., None], G[take], 0.0)
        hp = np.where(valid, h[take], 0.0)
        if limit is not None:
            box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            Gp = np.concatenate((Gp, np.broadcast_to(box, (index.size, 4, 2))), axis=1)
            hp = np.concatenate((hp, np.full((index.size, 4), limit)), axis=1)
            valid = np.concatenate((valid, np.ones((index.size, 4), dtype=bool)), axis=1)
        u, found = project_polygons(
            self.u_no[agents[index]], Gp, hp, valid, self.control.tolerance, bound=limit
        )
        result.u[agents[index[found]]] = u[found]
        left = todo.copy()
        left[index[found]] = False
        return left

    def _trap(self, G: np.ndarray, h: np.ndarray) -> tuple[bool, np.ndarray]:
        """Theorem 5.2 for one agent's conditions (and its input bounds): trapped, rows."""
        limit, m = self.control.input_limit, self.control.m
        if limit is None:
            certificate = trap_certificate(G, h)
            return certificate.trapped, certificate.rows
        eye = np.eye(m)  # |u_k| <= limit are conditions too
        certificate = trap_certificate(
            np.vstack((G, eye, -eye)), np.concatenate((h, np.full(2 * m, limit)))
        )
        return certificate.trapped, certificate.rows[certificate.rows < G.shape[0]]

    def _centralized(self, conditions: _Conditions) -> _Solution:
        """One projection over the stacked inputs (5.1)-(5.2), solved per group of agents.

        Each round adds the conditions the last solution violates (at least one, or it is
        the solution), so every condition is in after as many rounds as there are; one more
        confirms it. A bound of n + 1 rounds cut chains of conditions that each become
        violated only once the one before holds (measured: 3 rounds for one agent).
        """
        control, n, m = self.control, self.control.n, self.control.m
        blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
        safe = np.where(agents >= 0, agents, 0)
        used = agents >= 0
        result = self.nominal()
        result.conditions = np.bincount(agents[used], minlength=n).astype(np.int64)
        first = agents[np.arange(agents.shape[0]), np.argmax(used, axis=1)]
        work = np.zeros(g.shape[0], dtype=bool)
        rounds = g.shape[0] + 1
        for _ in range(rounds):
            excess = np.einsum("qkm,qkm->q", blocks, result.u[safe]) - g
            scale = np.einsum("qkm,qkm->q", np.abs(blocks), np.abs(result.u[safe]))
            new = (excess > control.tolerance * (1.0 + np.abs(g) + scale)) & ~work
            if not new.any():
                break
            work |= new
            labels = _components(n, agents[work])
            touched = np.unique(labels[first[work]])
            u = control.clipped(self.u_no)
            feasible = np.ones(n, dtype=bool)
            fallback: list = [None] * n
            status: list = ["not called"] * n
            for label in touched:
                members = np.flatnonzero(labels == label)
                local = np.full(n, -1)
                local[members] = np.arange(members.shape[0])
                sel = np.flatnonzero(work & (labels[first] == label))
                G = np.zeros((sel.shape[0], members.shape[0] * m))
                for k in range(agents.shape[1]):
                    have = used[sel, k]
                    rows_k = np.flatnonzero(have)
                    cols = local[agents[sel[rows_k], k]][:, None] * m + np.arange(m)
                    np.add.at(G, (rows_k[:, None], cols), blocks[sel[rows_k], k])
                proj = control.projector(members.shape[0] * m).project(
                    self.u_no[members].reshape(-1), G, g[sel]
                )
                u[members] = proj.u.reshape(-1, m)
                for j in members:
                    status[j] = proj.solver_status
                    fallback[j] = proj.fallback
                if not proj.feasible:
                    feasible[members] = False
            result.u, result.feasible, result.fallback, result.status = (
                u,
                feasible,
                fallback,
                status,
            )
        else:  # every round added conditions: check the last solution against all of them
            excess = np.einsum("qkm,qkm->q", blocks, result.u[safe]) - g
            scale = np.einsum("qkm,qkm->q", np.abs(blocks), np.abs(result.u[safe]))
            bad = excess > control.tolerance * (1.0 + np.abs(g) + scale)
            left = np.zeros(n, dtype=bool)
            left[agents[bad][used[bad]]] = True
            _flag(result, left, f"conditions still violated after {rounds} rounds")
        return result


@dataclass(slots=True)
class _AgentConditions:
    """Conditions G_q u_{owner_q} <= h_q, each on one agent's input."""

    owner: np.ndarray
    G: np.ndarray
    h: np.ndarray
    weight: np.ndarray  # w_ij for shared rows, nan for environmental ones
    row: np.ndarray


def _flag(solution: _Solution, agents: np.ndarray, why: str) -> None:
    """Mark ``agents`` (a mask) as not feasible, saying ``why`` in their solver status."""
    for j in np.flatnonzero(agents):
        solution.feasible[j] = False
        solution.status[j] = f"{solution.status[j]}; {why}"


def _merged(base: _Solution, update: _Solution, members: np.ndarray) -> _Solution:
    """``base`` with the entries of ``members`` taken from ``update``."""
    out = _Solution(
        np.where(members[:, None], update.u, base.u),
        np.where(members, update.feasible, base.feasible),
        [u if m else b for b, u, m in zip(base.fallback, update.fallback, members, strict=True)],
        [u if m else b for b, u, m in zip(base.status, update.status, members, strict=True)],
        np.where(members, update.weight, base.weight),
        np.where(members, update.conditions, base.conditions),
        np.where(members, update.trapped, base.trapped),
        np.where(members, update.severity, base.severity),
        {j: c for j, c in base.certificates.items() if not members[j]},
    )
    out.certificates.update({j: c for j, c in update.certificates.items() if members[j]})
    return out


def _interval_pseudo_input(rows: AgentRows, u: np.ndarray, T: float) -> np.ndarray:
    """``(l,)`` the largest pseudo input z_i over [t_k, t_k + T] under the inputs ``u`` held:
    z_i at t_k, or z_i + T z_i' at t_k + T where the rows have rates (first order in T)."""
    z = rows.residual(u) + rows.b
    if rows.rate_a is None:
        return z
    return np.maximum(z, z + T * rows.rate(u))


def _agent_pairs(agents: np.ndarray) -> np.ndarray:
    """``(e, 2)`` pairs of agents that share a row (all pairs of a row's used slots)."""
    pairs = []
    for a in range(agents.shape[1]):
        for b in range(a + 1, agents.shape[1]):
            both = (agents[:, a] >= 0) & (agents[:, b] >= 0)
            pairs.append(np.column_stack((agents[both, a], agents[both, b])))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(pairs).astype(np.int64)


def _components(n: int, agents: np.ndarray) -> np.ndarray:
    """Connected-component label of every agent in the graph of rows joining agents."""
    pairs = _agent_pairs(agents)
    graph = scipy.sparse.coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n)
    )
    return scipy.sparse.csgraph.connected_components(graph, directed=False)[1]


def _check_parameter(name: str, value, sign: int):
    check = negative if sign < 0 else positive
    if isinstance(value, Mapping):
        return {str(k): check(v, f"{name}[{k!r}]") for k, v in value.items()}
    return check(value, name)
