"""Distributed sharing (thesis sec. 5.1.2, Theorem 5.1) and Algorithm 2 around it (sec. 5.2.2).

Each agent projects its own input (5.3) onto its weighted conditions (5.4) with the weights
(5.6) over the active agents of the lowest priority community (Defs. 5.2-5.5), the higher
communities first so that the active agents know their inputs (Corollary 5.1.2). With trap
handling every agent whose conditions admit no input is certified by Farkas' lemma (Theorem
5.2) and Algorithm 2 re-assigns the communities of the emergency communities (Def. 5.8); an
agent still trapped after it is solved jointly with its community (beyond the thesis).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .centralized import centralized
from .communities import affected_blocks
from .state import (
    AgentConditions,
    Conditions,
    Solution,
    StepState,
    agent_pairs,
    merged,
    project_agents,
)
from .traps import TrapState, assign_communities, emergency_communities, nearly_active

_BIG = np.iinfo(np.int64).max


def distributed(
    state: StepState, conditions: Conditions, levels: np.ndarray, detect_traps: bool = False
) -> Solution:
    """The conditions (5.4) per agent, solved from the highest community down."""
    blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
    safe = np.where(agents >= 0, agents, 0)
    affected = affected_blocks(np.where(agents >= 0, np.abs(blocks).max(axis=2), 0.0))
    level = np.where(affected, levels[safe], _BIG)
    lowest = level.min(axis=1)
    active = affected & (level == lowest[:, None])
    inverse = np.where(active, 1.0 / state.c[safe], 0.0)
    total = inverse.sum(axis=1, keepdims=True)
    weights = np.divide(inverse, total, out=np.zeros_like(inverse), where=total > 0)
    shared = affected.sum(axis=1) > 1
    result = state.nominal()
    u = result.u
    for value in np.unique(lowest[lowest < _BIG])[::-1]:
        sel = lowest == value
        known = np.einsum(
            "qkm,qkm->q", np.where(active[sel][..., None], 0.0, blocks[sel]), u[safe[sel]]
        )
        allowance = g[sel] - known
        q, k = np.nonzero(active[sel])
        part = AgentConditions(
            owner=agents[sel][q, k],
            G=blocks[sel][q, k],
            h=weights[sel][q, k] * allowance[q],
            weight=np.where(shared[sel][q], weights[sel][q, k], np.nan),
            row=conditions.row[sel][q],
        )
        project_agents(state, part, result, detect_traps)
    return result


def with_trap_handling(state: StepState, conditions: Conditions) -> Solution:
    """Algorithm 2 around the distributed solution (sec. 5.2.2).

    The agent graph joins the agents of nearly active inter-agent rows (Def. 5.7) and of
    the shared rows that are conditions this step, so no condition links a member of an
    emergency community to an outsider: re-assigning members' communities changes no
    outsider's conditions, and each round re-solves the members only.
    """
    # Algorithm 1 solves several times per step: later solves start from the
    # communities an earlier one assigned. ``joint`` describes the solution returned
    # (the last solve's), not an earlier solve's.
    start = state.communities
    state.joint = np.zeros(state.control.n, dtype=bool)
    first = distributed(state, conditions, start, detect_traps=True)
    if not first.trapped.any():
        return first
    state.trapped_before = state.trapped_before | first.trapped
    state.certificates.update(first.certificates)
    rows = state.rows
    near = nearly_active(state.phi, state.control.threshold) & rows.shared()
    in_conditions = ((conditions.agents >= 0).sum(axis=1) > 1) & ~_slack(state, conditions)
    pairs = np.concatenate(
        (agent_pairs(rows.agents[near]), agent_pairs(conditions.agents[in_conditions]))
    )
    members = emergency_communities(state.control.n, pairs, first.trapped) >= 0
    touches = (
        members[np.where(conditions.agents >= 0, conditions.agents, 0)] & (conditions.agents >= 0)
    ).any(axis=1)
    sub = Conditions(
        conditions.blocks[touches],
        conditions.agents[touches],
        conditions.g[touches],
        conditions.row[touches],
    )
    last: dict[str, Any] = {}  # the last detection: its solution and communities

    def detect(communities: np.ndarray) -> TrapState:
        solution = merged(first, distributed(state, sub, communities, detect_traps=True), members)
        last["solution"], last["communities"] = solution, np.asarray(communities).copy()
        return TrapState(solution.trapped, solution.severity, solution.certificates)

    assignment = assign_communities(start, pairs, detect)
    if not np.array_equal(last["communities"], assignment.communities):
        detect(assignment.communities)
    state.communities = assignment.communities
    state.emergency = assignment.emergency
    state.rounds = assignment.rounds
    if state.control.hold and (assignment.emergency >= 0).any():
        state.control.hold_communities(assignment.communities, assignment.emergency >= 0)
    solution = last["solution"]
    if state.control.joint_fallback and (solution.trapped & members).any():
        # Algorithm 2 ended with an agent trapped: one projection over the members.
        joint = centralized(state, sub)
        if joint.feasible[members].all():
            solution = merged(solution, joint, members)
            state.joint = state.joint | members
    return solution


def _slack(state: StepState, conditions: Conditions) -> np.ndarray:
    """Conditions that every input within the input limit satisfies, whatever share of
    them (5.6) an agent carries and whichever agents are active (Defs. 5.3-5.5): agent
    j's part alpha_j^T u_j <= w_j (g - known) holds for all |u_k| <= limit where
    max_j ||alpha_j||_1 limit <= w_min g and sum_k ||alpha_k||_1 limit <= g. Re-assigning
    communities changes no input through them, so they join no agents in Algorithm 2's
    graph: a CBF condition (3.74) is a condition at every distance, and whether a far,
    slack one is built (pair culling) must not change the emergency communities."""
    limit = state.control.input_limit
    if limit is None:
        return np.zeros(conditions.g.shape[0], dtype=bool)
    largest = np.abs(conditions.blocks).sum(axis=2) * limit  # max |alpha_j^T u_j|
    share = state.c.min() / (state.c.min() + state.c.max())  # the smallest w_ij
    g = conditions.g
    return (largest.sum(axis=1) <= g) & (largest.max(axis=1) <= share * g)
