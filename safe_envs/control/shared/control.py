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

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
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
from .centralized import centralized
from .communities import check_priorities
from .distributed import distributed, with_trap_handling
from .independent import independent
from .report import SharedReport
from .state import Conditions, Solution, StepState, agent_pairs, project_agents
from .traps import nearly_active

SHARING = ("distributed", "centralized", "independent")
_BIG = np.iinfo(np.int64).max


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
        self._projector_options: dict[str, Any] = {
            "solver": solver,
            "analytic": analytic,
            "tolerance": tolerance,
        }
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
        state = StepState(self, u_no, rows, c, levels, self._held_levels(levels, rows, phi), phi)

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
            conditions = Conditions(G.reshape(rows.a.shape), rows.agents, g, np.arange(rows.count))
            solution = solve(state, conditions)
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
            conditions = Conditions(rows.a[active], rows.agents[active], z_c - b[active], index)
            solution = solve(state, conditions)
            return solution.u, state.report(solution, phi, active, 1)
        return self._sampled(state, phi, gamma)

    # ------------------------------------------------------------------ internals
    def _held_barrier(
        self,
        state: StepState,
        conditions: Conditions,
        solution: Solution,
        barrier: np.ndarray,
        active: np.ndarray,
    ) -> tuple[np.ndarray, SharedReport]:
        """CBF rows in sampled time (:mod:`.sampled_barrier`): solve again while a row's held
        pseudo input breaks (3.74) at t_k + T, with the limits z_i <= z^*_i added (at both
        ends of the interval for rows with rates)."""
        rows, T = state.rows, self.sampling_time
        assert T is not None  # called in sampled time only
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
            rate_a, rate_b = rows.rate_a, rows.rate_b
            if rate_a is not None and rate_b is not None:
                moving = index[(rate_a[index] != 0).any(axis=(1, 2)) | (rate_b[index] != 0)]
                blocks.append(rows.a[moving] + T * rate_a[moving])
                g.append(ends.limit[moving] - rows.b[moving] - T * rate_b[moving])
                owners.append(moving)
            owner = np.concatenate(owners)
            limits = Conditions(
                np.concatenate([conditions.blocks, *blocks]),
                np.concatenate((conditions.agents, rows.agents[owner])),
                np.concatenate([conditions.g, *g]),
                np.concatenate((conditions.row, owner)),
            )
            solution = solve(state, limits)
            iterations += 1
        nominal = rows.residual(state.u_no) + rows.b
        active = active | (ends.limited & (nominal > ends.limit))
        report = state.report(solution, barrier, active, iterations)
        report.limits = ends.limit
        return solution.u, report

    def _sampled(
        self, state: StepState, phi: np.ndarray, gamma: np.ndarray
    ) -> tuple[np.ndarray, SharedReport]:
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
        assert T is not None  # called in sampled time only
        moving = (
            np.zeros(rows.count, dtype=bool)
            if rows.rate_a is None
            else (rows.rate_a != 0).any(axis=(1, 2)) | (rows.rate_b != 0)
        )

        def project(in_b_max: np.ndarray, z_c: np.ndarray) -> Solution:
            index = np.flatnonzero(in_b_max)
            conditions = Conditions(
                rows.a[in_b_max], rows.agents[in_b_max], z_c[in_b_max] - rows.b[in_b_max], index
            )
            end = in_b_max & moving
            if end.any():  # the same conditions at t_k + T (rows with rates only)
                rate_a, rate_b = rows.rate_a, rows.rate_b
                assert rate_a is not None and rate_b is not None
                conditions = Conditions(
                    np.concatenate((conditions.blocks, rows.a[end] + T * rate_a[end])),
                    np.concatenate((conditions.agents, rows.agents[end])),
                    np.concatenate((conditions.g, z_c[end] - rows.b[end] - T * rate_b[end])),
                    np.concatenate((index, np.flatnonzero(end))),
                )
            return solve(state, conditions)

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

    def hold_communities(self, communities: np.ndarray, members: np.ndarray) -> None:
        """Keep Algorithm 2's re-assigned ``communities`` of the emergency ``members`` (a
        mask) for the next calls, while they stay nearly active (sec. 5.2.2)."""
        self._held = (communities.copy(), members)

    def reset(self) -> None:
        """Forget the communities held from earlier steps (a new episode)."""
        self._held = None

    def _held_levels(self, levels: np.ndarray, rows: AgentRows, phi: np.ndarray) -> np.ndarray:
        """The given levels, with the held ones of emergency members still nearly active."""
        if self._held is None:
            return levels
        held, members = self._held
        near = nearly_active(phi, self.threshold) & rows.shared()
        pairs = agent_pairs(rows.agents[near])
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
            lower = None if limit is None else np.full(dim, -limit)
            upper = None if limit is None else np.full(dim, limit)
            proj = self._projectors[dim] = Projector(
                dim, lower=lower, upper=upper, **self._projector_options
            )
        return proj

    def clipped(self, u: np.ndarray) -> np.ndarray:
        """``u`` within the input limit (a copy)."""
        if self.input_limit is None:
            return u.copy()
        return np.clip(u, -self.input_limit, self.input_limit)


def solve(state: StepState, conditions: Conditions) -> Solution:
    """The inputs that satisfy ``conditions`` (5.2) under the filter's sharing mode:
    :mod:`.centralized`, :mod:`.independent`, or :mod:`.distributed` (with Algorithm 2 when
    trap handling is on)."""
    sharing = state.control.sharing
    if sharing == "centralized":
        return centralized(state, conditions)
    if sharing == "independent":
        return project_agents(state, independent(state, conditions))
    if not state.control.trap_handling:
        solution = distributed(state, conditions, state.communities, detect_traps=True)
        state.trapped_before = solution.trapped.copy()
        return solution
    return with_trap_handling(state, conditions)


def _interval_pseudo_input(rows: AgentRows, u: np.ndarray, T: float) -> np.ndarray:
    """``(l,)`` the largest pseudo input z_i over [t_k, t_k + T] under the inputs ``u`` held:
    z_i at t_k, or z_i + T z_i' at t_k + T where the rows have rates (first order in T)."""
    z = rows.residual(u) + rows.b
    if rows.rate_a is None:
        return z
    return np.maximum(z, z + T * rows.rate(u))


def _check_parameter(
    name: str, value: float | Mapping[str, float], sign: int
) -> float | dict[str, float]:
    check = negative if sign < 0 else positive
    if isinstance(value, Mapping):
        return {str(k): check(v, f"{name}[{k!r}]") for k, v in value.items()}
    return check(value, name)
