"""Centralized sharing (thesis sec. 5.1.1): one projection (5.1) over the stacked inputs of
the agents that conditions join, solved per group of agents."""

from __future__ import annotations

import numpy as np

from .state import Conditions, Solution, StepState, components, flag


def centralized(state: StepState, conditions: Conditions) -> Solution:
    """One projection over the stacked inputs (5.1)-(5.2), solved per group of agents.

    Each round adds the conditions the last solution violates (at least one, or it is
    the solution), so every condition is in after as many rounds as there are; one more
    confirms it. A bound of n + 1 rounds cut chains of conditions that each become
    violated only once the one before holds (measured: 3 rounds for one agent).
    """
    control, n, m = state.control, state.control.n, state.control.m
    blocks, agents, g = conditions.blocks, conditions.agents, conditions.g
    safe = np.where(agents >= 0, agents, 0)
    used = agents >= 0
    result = state.nominal()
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
        labels = components(n, agents[work])
        touched = np.unique(labels[first[work]])
        u = control.clipped(state.u_no)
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
                state.u_no[members].reshape(-1), G, g[sel]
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
        flag(result, left, f"conditions still violated after {rounds} rounds")
    return result
