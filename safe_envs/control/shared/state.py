"""The data of one shared filter call, and the per-agent projection the sharing modes share.

:class:`StepState` holds one call of :class:`~.control.SharedCorrectiveControl`: the nominal
inputs, rows, priorities, communities (the caller's and Algorithm 2's), the invariance
functions and the projections already solved. :class:`Conditions` are conditions on the
stacked input (5.2), :class:`AgentConditions` conditions on one agent's input each (the
distributed (5.4) or independent ones), and :func:`project_agents` projects each agent's
nominal input onto its own (the analytic solution (3.38), the planar one of :mod:`.planar`,
else the QP), with the trap test of Theorem 5.2 where asked.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from .planar import project_polygons
from .report import SharedReport
from .traps import trap_certificate

if TYPE_CHECKING:
    from .agent_rows import AgentRows
    from .control import SharedCorrectiveControl


@dataclass(slots=True)
class Conditions:
    """Conditions on the stacked input: sum_k blocks[q, k] u_{agents[q, k]} <= g[q]."""

    blocks: np.ndarray  # (c, K, m)
    agents: np.ndarray  # (c, K), -1 unused
    g: np.ndarray  # (c,)
    row: np.ndarray  # (c,) index of the constraint row


@dataclass(slots=True)
class Solution:
    """The inputs of every agent and what their projections reported."""

    u: np.ndarray
    feasible: np.ndarray
    fallback: list
    status: list
    weight: np.ndarray
    conditions: np.ndarray
    trapped: np.ndarray
    severity: np.ndarray
    certificates: dict


@dataclass(slots=True)
class AgentConditions:
    """Conditions G_q u_{owner_q} <= h_q, each on one agent's input."""

    owner: np.ndarray
    G: np.ndarray
    h: np.ndarray
    weight: np.ndarray  # w_ij for shared rows, nan for environmental ones
    row: np.ndarray


class StepState:
    """The data of one filter call, shared by the sharing modes and Algorithm 2."""

    def __init__(
        self,
        control: SharedCorrectiveControl,
        u_no: np.ndarray,
        rows: AgentRows,
        c: np.ndarray,
        given: np.ndarray,
        start: np.ndarray,
        phi: np.ndarray,
    ) -> None:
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
    def nominal(self) -> Solution:
        """Every agent at its nominal input (within the input limit), nothing violated."""
        n = self.control.n
        return Solution(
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

    def report(
        self, solution: Solution, values: np.ndarray, active: np.ndarray, iterations: int
    ) -> SharedReport:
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


def project_agents(
    state: StepState,
    part: AgentConditions,
    result: Solution | None = None,
    detect_traps: bool = False,
) -> Solution:
    """Project each agent's nominal input onto its own conditions."""
    control = state.control
    if result is None:
        result = state.nominal()
    if part.owner.shape[0] == 0:
        return result
    order = np.argsort(part.owner, kind="stable")
    owner, G, h = part.owner[order], part.G[order], part.h[order]
    weight, row = part.weight[order], part.row[order]
    u0 = state.u_no[owner]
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
        violated |= (np.abs(state.u_no[agents]) > limit).any(axis=1)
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
        todo = _planar(state, result, G, h, agents, starts, counts, todo)
    projector = control.projector(control.m)
    environmental = state.environmental
    memo = state.memo
    for j, s, count in zip(agents[todo], starts[todo], counts[todo], strict=True):
        Gj, hj = G[s : s + count], h[s : s + count]
        key = (int(j), Gj.tobytes(), hj.tobytes())
        known = memo.get(key)
        if known is None:
            trapped, rows_j = False, None
            if detect_traps:
                trapped, cert_rows = _trap(state, Gj, hj)
                rows_j = row[s : s + count][cert_rows] if trapped else None
            proj = projector.project(state.u_no[j], Gj, hj)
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


def _planar(
    state: StepState,
    result: Solution,
    G: np.ndarray,
    h: np.ndarray,
    agents: np.ndarray,
    starts: np.ndarray,
    counts: np.ndarray,
    todo: np.ndarray,
) -> np.ndarray:
    """Two-dimensional inputs: every agent of ``todo`` at once (:mod:`.planar`).

    Returns the agents left for the general projection: those whose conditions (with the
    input bounds) admit no input -- trapped, to be certified by Farkas' lemma there.
    """
    limit = state.control.input_limit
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
        state.u_no[agents[index]], Gp, hp, valid, state.control.tolerance, bound=limit
    )
    result.u[agents[index[found]]] = u[found]
    left = todo.copy()
    left[index[found]] = False
    return left


def _trap(state: StepState, G: np.ndarray, h: np.ndarray) -> tuple[bool, np.ndarray]:
    """Theorem 5.2 for one agent's conditions (and its input bounds): trapped, rows."""
    limit, m = state.control.input_limit, state.control.m
    if limit is None:
        certificate = trap_certificate(G, h)
        return certificate.trapped, certificate.rows
    eye = np.eye(m)  # |u_k| <= limit are conditions too
    certificate = trap_certificate(
        np.vstack((G, eye, -eye)), np.concatenate((h, np.full(2 * m, limit)))
    )
    return certificate.trapped, certificate.rows[certificate.rows < G.shape[0]]


def flag(solution: Solution, agents: np.ndarray, why: str) -> None:
    """Mark ``agents`` (a mask) as not feasible, saying ``why`` in their solver status."""
    for j in np.flatnonzero(agents):
        solution.feasible[j] = False
        solution.status[j] = f"{solution.status[j]}; {why}"


def merged(base: Solution, update: Solution, members: np.ndarray) -> Solution:
    """``base`` with the entries of ``members`` taken from ``update``."""
    out = Solution(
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


def agent_pairs(agents: np.ndarray) -> np.ndarray:
    """``(e, 2)`` pairs of agents that share a row (all pairs of a row's used slots)."""
    pairs = []
    for a in range(agents.shape[1]):
        for b in range(a + 1, agents.shape[1]):
            both = (agents[:, a] >= 0) & (agents[:, b] >= 0)
            pairs.append(np.column_stack((agents[both, a], agents[both, b])))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(pairs).astype(np.int64)


def components(n: int, agents: np.ndarray) -> np.ndarray:
    """Connected-component label of every agent in the graph of rows joining agents."""
    pairs = agent_pairs(agents)
    graph = scipy.sparse.coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n)
    )
    return scipy.sparse.csgraph.connected_components(graph, directed=False)[1]
