"""Shared constraint satisfaction for several agents (thesis sec. 5.1).

A constraint i that involves several agents has one linear condition on the stacked input,
sum_j G_ij u_j <= g_i (5.2) -- for invariance control G_ij = alpha_ij^T and
g_i = z_c,i - b_i, for CBF control the barrier condition (3.74) in the same form. The
centralized implementation (sec. 5.1.1) solves one projection over all inputs. The
distributed one (sec. 5.1.2, Theorem 5.1) gives each agent j of the set of active agents
A_i (Def. 5.4: the agents affected by i in the lowest priority community that has any,
Defs. 5.2, 5.3) its own condition (5.4),

    G_ij u_j <= w_ij (g_i - sum_{k in J_i} G_ik u_k),

where J_i are the inactive agents (Def. 5.5), whose inputs the active agents know, and the
weights w_ij sum to one over A_i (5.5), by default w_ij = (1/c_j) / sum_{k in A_i} 1/c_k
(5.6). Summing the conditions of the active agents gives the centralized one, so the
constraint holds whenever every agent satisfies its own condition. An environmental constraint
affects one agent, which then carries it alone (Remark 5.2).

This module does the bookkeeping on arrays: communities, active sets, weights and the
per-agent conditions. The priorities themselves (sec. 5.2) are an input here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array

#: a block G_ij whose largest absolute entry exceeds this fraction of the largest block of
#: its row counts as "affected" (alpha_ij != 0, Def. 5.3). Relative to the row: a condition
#: scaled by a positive factor (the CBF input gain of (3.74) can be ~1e-10) is the same
#: condition, and an agent left out of it by an absolute threshold still moves the row by
#: alpha_ij u_j, which is not negligible when its other conditions need a large u_j.
AFFECTED_TOLERANCE = 1e-12


def affected_blocks(largest: np.ndarray) -> np.ndarray:
    """Mask of the affected blocks (Def. 5.3) from ``largest``, ``(l, k)``: each block's
    largest absolute entry (0 for padding); relative to its row's largest block."""
    scale = largest.max(axis=1, keepdims=True)
    return (largest > 0) & (largest > AFFECTED_TOLERANCE * scale)


def check_priorities(priorities: ArrayLike, c_max: float | None = None) -> np.ndarray:
    """The priorities c_j in ]0, c_max] of Def. 5.1 as an array (ValueError otherwise)."""
    c = as_array(priorities, "priorities")
    if c.ndim != 1 or c.shape[0] == 0 or not np.isfinite(c).all():
        raise ValueError(f"priorities must be a finite 1-D array, got {priorities!r}")
    if (c <= 0).any():
        raise ValueError(f"priorities must be positive (Def. 5.1), got {c}")
    if c_max is not None and (c > c_max).any():
        raise ValueError(f"priorities must not exceed c_max = {c_max} (Def. 5.1), got {c}")
    return c


def priority_communities(priorities: ArrayLike, boundaries: ArrayLike | None = None) -> np.ndarray:
    """Index of the agent priority community P_j of every agent (Def. 5.2).

    ``boundaries`` s_0 < s_1 < ... < s_K (positive) define P_j = {i : s_j < c_i <= s_{j+1}};
    every priority must fall into one of them. Without boundaries, every distinct priority
    value is its own community (the finest partition), numbered from the lowest.
    """
    c = check_priorities(priorities)
    if boundaries is None:
        return np.unique(c, return_inverse=True)[1].astype(np.int64)
    s = np.asarray(boundaries, dtype=float)
    if s.ndim != 1 or s.shape[0] < 2 or (s < 0).any() or (np.diff(s) <= 0).any():
        raise ValueError(
            f"community boundaries must be increasing non-negative numbers, got {boundaries!r}"
        )
    index = np.searchsorted(s, c, side="left") - 1
    outside = (index < 0) | (index >= s.shape[0] - 1)
    if outside.any():
        raise ValueError(
            f"priorities {c[outside]} lie outside the communities ]{s[0]}, {s[-1]}] (Def. 5.2)"
        )
    return index.astype(np.int64)


def affected_agents(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """``(l, n)`` mask: agent j is affected by constraint i (alpha_ij != 0, Def. 5.3).

    ``blocks[j]`` is G_ij for every constraint, shape ``(l, m_j)``.
    """
    if not blocks:
        raise ValueError("need the input blocks of at least one agent")
    return affected_blocks(np.column_stack([np.abs(G).max(axis=1) for G in blocks]))


def active_agents(affected: np.ndarray, communities: ArrayLike) -> np.ndarray:
    """``(l, n)`` mask of the set of active agents A_i (Defs. 5.3, 5.4).

    Per constraint: the affected agents in the minimal active priority community, the lowest
    community that contains an affected agent. Constraints that affect no agent have none.
    """
    affected = np.asarray(affected, dtype=bool)
    communities = np.asarray(communities)
    if affected.ndim != 2 or communities.shape != (affected.shape[1],):
        raise ValueError(
            f"affected must be (constraints, agents) and communities one per agent; got "
            f"{affected.shape} and {communities.shape}"
        )
    big = np.iinfo(np.int64).max
    level = np.where(affected, communities[None, :], big)
    lowest = level.min(axis=1, keepdims=True)
    return affected & (level == lowest)


def sharing_weights(priorities: ArrayLike, active: np.ndarray) -> np.ndarray:
    """w_ij = (1/c_j) / sum_{k in A_i} (1/c_k) for j in A_i, 0 otherwise: (5.6), sums to 1 (5.5)."""
    c = check_priorities(priorities)
    active = np.asarray(active, dtype=bool)
    if active.ndim != 2 or active.shape[1] != c.shape[0]:
        raise ValueError(f"active must be (constraints, {c.shape[0]}), got {active.shape}")
    inverse = np.where(active, 1.0 / c[None, :], 0.0)
    total = inverse.sum(axis=1, keepdims=True)
    return np.divide(inverse, total, out=np.zeros_like(inverse), where=total > 0)


def distributed_conditions(
    blocks: Sequence[np.ndarray],
    g: ArrayLike,
    active: np.ndarray,
    weights: np.ndarray,
    inactive_inputs: Sequence[ArrayLike],
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The conditions (5.4) of every agent: ``[(G_j, g_j, rows_j), ...]``, one per agent.

    Args:
        blocks: ``blocks[j]`` = G_ij for every constraint i, ``(l, m_j)``.
        g: ``(l,)`` right-hand sides of the centralized conditions sum_j G_ij u_j <= g_i.
        active: ``(l, n)`` the sets A_i (:func:`active_agents`).
        weights: ``(l, n)`` the weights w_ij (:func:`sharing_weights` or any that sum to one
            over each A_i, (5.5)).
        inactive_inputs: the inputs u_k the active agents assume for every agent k -- they
            enter the conditions of the constraints where k is inactive (Corollary 5.1.2).

    Agent j gets G_ij u_j <= w_ij (g_i - sum_{k in J_i} G_ik u_k) for every constraint with
    j in A_i; ``rows_j`` are those constraints' indices.
    """
    n = len(blocks)
    g = np.asarray(g, dtype=float)
    active = np.asarray(active, dtype=bool)
    weights = np.asarray(weights, dtype=float)
    if (
        len(inactive_inputs) != n
        or active.shape != (g.shape[0], n)
        or weights.shape != active.shape
    ):
        raise ValueError(
            f"need {n} agents' inputs, and active / weights of shape ({g.shape[0]}, {n})"
        )
    sums = np.where(active, weights, 0.0).sum(axis=1)
    has_active = active.any(axis=1)
    if not np.allclose(sums[has_active], 1.0):
        raise ValueError("the weights of each set of active agents must sum to 1 (5.5)")
    contribution = np.column_stack(
        [G @ np.asarray(u, dtype=float) for G, u in zip(blocks, inactive_inputs, strict=True)]
    )  # (l, n): G_ik u_k
    inactive_part = np.where(active, 0.0, contribution).sum(axis=1)
    allowance = g - inactive_part
    out = []
    for j, G in enumerate(blocks):
        rows = np.flatnonzero(active[:, j])
        out.append((G[rows], weights[rows, j] * allowance[rows], rows))
    return out
