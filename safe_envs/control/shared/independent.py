"""Independent enforcement, the baseline the thesis argues against (sec. 5.1): every agent
affected by a condition carries it alone, taking the others' nominal inputs as known."""

from __future__ import annotations

import numpy as np

from .communities import affected_blocks
from .state import AgentConditions, Conditions, StepState


def independent(state: StepState, conditions: Conditions) -> AgentConditions:
    """Every affected agent carries each condition alone, the others at their nominal."""
    blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
    safe = np.where(agents >= 0, agents, 0)
    affected = affected_blocks(np.where(agents >= 0, np.abs(blocks).max(axis=2), 0.0))
    contribution = np.einsum("qkm,qkm->qk", blocks, state.u_no[safe])
    contribution = np.where(agents >= 0, contribution, 0.0)
    others = contribution.sum(axis=1, keepdims=True) - contribution
    q, k = np.nonzero(affected)
    shared = affected.sum(axis=1) > 1
    return AgentConditions(
        owner=agents[q, k],
        G=blocks[q, k],
        h=g[q] - others[q, k],
        weight=np.where(shared[q], 1.0, np.nan),
        row=conditions.row[q],
    )
