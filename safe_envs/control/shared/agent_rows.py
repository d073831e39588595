"""Constraint rows of several agents, each row involving a few of them (thesis sec. 5.1).

A multi-agent constraint i has the I/O-linearization h_i^(r) = sum_j alpha_ij^T u_j + b_i
(5.2). Inter-agent constraints involve two agents, environmental ones one (Remark 5.2), so
the stacked ``(l, n m)`` matrix of (5.2) is almost all zeros. :class:`AgentRows` keeps only the
blocks: ``a[i, k]`` is alpha_ij^T for the agent ``j = agents[i, k]`` in slot k, with
``agents[i, k] = -1`` (and a zero block) for unused slots. Everything that does not depend on
the input -- invariance functions, barrier values, pseudo inputs -- works on these rows exactly
as on single-agent :class:`~.rows.ConstraintRows`.

Sampled time (sec. 3.2.2): Theorem 3.5 needs the conditions for every alpha_ij, b_i the
interval [t_k, t_k + T] passes through (Lemma 3.7's S_a, S_b, (3.57)), not only the values at
t_k (Assumption 3.6). Rows may carry ``rate_a``, ``rate_b``: the pseudo input's rate with
the inputs held, z_i' = sum_j rate_a,ij^T u_j + rate_b,i at t_k (b_i depends on velocities,
so part of b_i' acts through the input). To first order in T, z_i moves along
z_i + t z_i' over the interval, so the conditions at t_k and at t_k + T bound it over the
whole interval (:class:`~.shared.SharedCorrectiveControl` enforces both).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_vector
from ..rows import ConstraintRows


class AgentRows:
    """I/O-linearization of ``l`` constraints of ``n`` agents with ``m`` inputs each.

    Attributes:
        derivatives: ``(l, r_max)`` chain states h^(k) (columns ``k >= r_i`` zero).
        a: ``(l, K, m)`` blocks alpha_ij^T, one per slot.
        agents: ``(l, K)`` agent index of each slot, -1 for an unused slot.
        b: ``(l,)`` offsets b_i of (5.2).
        relative_degree: ``(l,)`` r_i (the same for every agent, Assumption 5.1).
        groups: ``(l,)`` constraint group labels (e.g. ``"agents"``, ``"walls"``).
        keys: ``(l,)`` integer labels the env uses to name each row (e.g. the index of the
            row in ``constraint_values()``).
        n_agents: n.
        rate_a, rate_b: ``(l, K, m)`` and ``(l,)`` rate of the pseudo input with the inputs
            held, z_i' = sum_j rate_a,ij^T u_j + rate_b,i (see the module docstring), or
            None (both) where a and b are taken as constant over a sampling interval.
    """

    __slots__ = (
        "a",
        "agents",
        "b",
        "derivatives",
        "groups",
        "keys",
        "n_agents",
        "rate_a",
        "rate_b",
        "relative_degree",
    )

    def __init__(
        self,
        derivatives: ArrayLike,
        a: ArrayLike,
        agents: ArrayLike,
        b: ArrayLike,
        relative_degree: ArrayLike,
        n_agents: int,
        groups: Sequence[str] | np.ndarray | None = None,
        keys: ArrayLike | None = None,
        rate_a: ArrayLike | None = None,
        rate_b: ArrayLike | None = None,
    ) -> None:
        a = np.asarray(a, dtype=float)
        if a.ndim != 3:
            raise ValueError(f"a must be (constraints, slots, inputs), got shape {a.shape}")
        count, slots, _ = a.shape
        agents = np.asarray(agents)
        if agents.shape != (count, slots) or not np.issubdtype(agents.dtype, np.integer):
            raise ValueError(f"agents must be ({count}, {slots}) integers, got {agents.shape}")
        if isinstance(n_agents, bool) or int(n_agents) != n_agents or n_agents < 1:
            raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
        if count and (agents.min() < -1 or agents.max() >= n_agents):
            raise ValueError(f"agent indices must lie in [-1, {n_agents - 1}]")
        if not np.isfinite(a).all():
            raise ValueError("a contains NaN or inf")
        if (np.abs(a[agents < 0]) > 0).any():
            raise ValueError("unused slots (agent -1) must have zero blocks")
        base = ConstraintRows(derivatives, a.reshape(count, -1), b, relative_degree, groups)
        if keys is None:
            keys = np.arange(count)
        keys = np.asarray(keys)
        if keys.shape != (count,) or not np.issubdtype(keys.dtype, np.integer):
            raise ValueError(f"keys must be {count} integers")
        if (rate_a is None) != (rate_b is None):
            raise ValueError("rate_a and rate_b must be given together")
        rates_a = rates_b = None
        if rate_a is not None and rate_b is not None:  # (given together)
            rates_a = np.asarray(rate_a, dtype=float)
            rates_b = np.asarray(rate_b, dtype=float)
            if rates_a.shape != a.shape or rates_b.shape != (count,):
                raise ValueError(
                    f"rate_a must have a's shape {a.shape} and rate_b ({count},), got "
                    f"{rates_a.shape} and {rates_b.shape}"
                )
            if not (np.isfinite(rates_a).all() and np.isfinite(rates_b).all()):
                raise ValueError("rate_a or rate_b contains NaN or inf")
            if (np.abs(rates_a[agents < 0]) > 0).any():
                raise ValueError("unused slots (agent -1) must have zero rate_a blocks")
        self._set(
            base.derivatives,
            a,
            agents.astype(np.int64),
            base.b,
            base.relative_degree,
            int(n_agents),
            base.groups,
            keys.astype(np.int64),
            rates_a,
            rates_b,
        )

    def _set(
        self,
        derivatives: np.ndarray,
        a: np.ndarray,
        agents: np.ndarray,
        b: np.ndarray,
        degree: np.ndarray,
        n_agents: int,
        groups: np.ndarray,
        keys: np.ndarray,
        rate_a: np.ndarray | None,
        rate_b: np.ndarray | None,
    ) -> None:
        self.derivatives = derivatives
        self.a = a
        self.agents = agents
        self.b = b
        self.relative_degree = degree
        self.n_agents = n_agents
        self.groups = groups
        self.keys = keys
        self.rate_a = rate_a
        self.rate_b = rate_b

    @classmethod
    def trusted(
        cls,
        derivatives: np.ndarray,
        a: np.ndarray,
        agents: np.ndarray,
        b: np.ndarray,
        relative_degree: np.ndarray,
        n_agents: int,
        groups: np.ndarray,
        keys: np.ndarray,
        rate_a: np.ndarray | None = None,
        rate_b: np.ndarray | None = None,
    ) -> AgentRows:
        """Rows from arrays already known to be consistent (the per-step fast path)."""
        rows = cls.__new__(cls)
        rows._set(
            derivatives, a, agents, b, relative_degree, n_agents, groups, keys, rate_a, rate_b
        )
        return rows

    @property
    def h(self) -> np.ndarray:
        return self.derivatives[:, 0]

    @property
    def count(self) -> int:
        return self.a.shape[0]

    @property
    def input_dim(self) -> int:
        """m, the input dimension of each agent."""
        return self.a.shape[2]

    def __len__(self) -> int:
        return self.a.shape[0]

    def involved(self) -> np.ndarray:
        """``(l, n)`` mask: agent j appears in row i."""
        out = np.zeros((self.count, self.n_agents), dtype=bool)
        rows, slots = np.nonzero(self.agents >= 0)
        out[rows, self.agents[rows, slots]] = True
        return out

    def shared(self) -> np.ndarray:
        """``(l,)`` mask of inter-agent rows (more than one agent in the row)."""
        return (self.agents >= 0).sum(axis=1) > 1

    def stacked_a(self) -> np.ndarray:
        """The dense ``(l, n m)`` matrix of (5.2) (for tests and small problems)."""
        m = self.input_dim
        out = np.zeros((self.count, self.n_agents * m))
        for k in range(self.agents.shape[1]):
            rows = np.flatnonzero(self.agents[:, k] >= 0)
            cols = self.agents[rows, k][:, None] * m + np.arange(m)[None, :]
            np.add.at(out, (rows[:, None], cols), self.a[rows, k])
        return out

    def residual(self, u: np.ndarray) -> np.ndarray:
        """``(l,)`` sum_j alpha_ij^T u_j for the stacked inputs ``u`` of shape ``(n, m)``."""
        safe = np.where(self.agents >= 0, self.agents, 0)
        return np.einsum("lkm,lkm->l", self.a, u[safe])

    def rate(self, u: np.ndarray) -> np.ndarray:
        """``(l,)`` z_i' = sum_j rate_a,ij^T u_j + rate_b,i (zeros for rows without rates)."""
        if self.rate_a is None:
            return np.zeros(self.count)
        safe = np.where(self.agents >= 0, self.agents, 0)
        return np.einsum("lkm,lkm->l", self.rate_a, u[safe]) + self.rate_b

    @staticmethod
    def stack(parts: Sequence[AgentRows]) -> AgentRows:
        """Concatenate rows of the same agents (slots and chain widths padded)."""
        if not parts:
            raise ValueError("stack needs at least one AgentRows")
        n, m = parts[0].n_agents, parts[0].input_dim
        if any(p.n_agents != n or p.input_dim != m for p in parts):
            raise ValueError("cannot stack rows of different agent counts or input dimensions")
        slots = max(p.agents.shape[1] for p in parts)
        width = max(p.derivatives.shape[1] for p in parts)

        rated = any(p.rate_a is not None for p in parts)

        def pad(
            p: AgentRows,
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
            extra = slots - p.agents.shape[1]
            a = np.concatenate((p.a, np.zeros((p.count, extra, m))), axis=1)
            agents = np.concatenate((p.agents, np.full((p.count, extra), -1)), axis=1)
            d = np.zeros((p.count, width))
            d[:, : p.derivatives.shape[1]] = p.derivatives
            if not rated:
                return d, a, agents, None, None
            if p.rate_a is None:  # constant over the interval
                return d, a, agents, np.zeros_like(a), np.zeros(p.count)
            rate_a = np.concatenate((p.rate_a, np.zeros((p.count, extra, m))), axis=1)
            return d, a, agents, rate_a, p.rate_b

        padded = [pad(p) for p in parts]
        return AgentRows.trusted(
            np.concatenate([x[0] for x in padded]),
            np.concatenate([x[1] for x in padded]),
            np.concatenate([x[2] for x in padded]),
            np.concatenate([p.b for p in parts]),
            np.concatenate([p.relative_degree for p in parts]),
            n,
            np.concatenate([p.groups for p in parts]),
            np.concatenate([p.keys for p in parts]),
            np.concatenate([x[3] for x in padded]) if rated else None,
            np.concatenate([x[4] for x in padded]) if rated else None,
        )

    def __repr__(self) -> str:
        return (
            f"AgentRows(count={self.count}, agents={self.n_agents}, inputs={self.input_dim}, "
            f"slots={self.agents.shape[1]})"
        )


def agent_inputs(u: ArrayLike, n: int, m: int, name: str = "u") -> np.ndarray:
    """``u`` as a finite ``(n, m)`` array (ValueError naming the problem otherwise)."""
    arr = np.asarray(u, dtype=float)
    if arr.shape != (n, m):
        raise ValueError(f"{name} must have shape ({n}, {m}), got {arr.shape}")
    as_vector(arr.reshape(-1), name)
    return arr


__all__ = ["AgentRows", "agent_inputs"]
