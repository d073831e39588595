"""Shared constraint satisfaction (thesis sec. 5.1): communities, active sets, weights (5.6)
and the per-agent conditions (5.4)."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safe_envs.control import Projector
from safe_envs.control.shared.communities import (
    active_agents,
    affected_agents,
    distributed_conditions,
    priority_communities,
    sharing_weights,
)


def test_priority_communities():
    np.testing.assert_array_equal(
        priority_communities([0.5, 2.0, 1.0, 2.0], boundaries=[0.0, 1.0, 3.0]), [0, 1, 0, 1]
    )
    # c_i = s_{j+1} belongs to P_j (s_j < c_i <= s_{j+1}).
    np.testing.assert_array_equal(priority_communities([1.0], boundaries=[0.0, 1.0, 2.0]), [0])
    np.testing.assert_array_equal(priority_communities([3.0, 1.0, 3.0, 2.0]), [2, 0, 2, 1])
    with pytest.raises(ValueError, match="outside"):
        priority_communities([5.0], boundaries=[0.0, 1.0, 3.0])
    with pytest.raises(ValueError, match="positive"):
        priority_communities([0.0, 1.0])
    with pytest.raises(ValueError, match="increasing"):
        priority_communities([1.0], boundaries=[2.0, 1.0])


def test_active_agents_are_the_affected_ones_of_the_lowest_community():
    affected = np.array(
        [
            [True, True, False, False],  # shared by agents 0 and 1
            [False, True, True, True],  # shared by 1, 2, 3
            [False, False, True, False],  # environmental constraint of agent 2 (Remark 5.2)
            [False, False, False, False],  # affects nobody
        ]
    )
    communities = np.array([2, 0, 1, 0])
    expected = np.array(
        [
            [False, True, False, False],
            [False, True, False, True],
            [False, False, True, False],
            [False, False, False, False],
        ]
    )
    np.testing.assert_array_equal(active_agents(affected, communities), expected)


def test_weights_follow_inverse_priorities_and_sum_to_one():
    active = np.array([[True, True], [True, False]])
    w = sharing_weights([2.0, 1.0], active)
    # priorities 2 and 1: the evasive action splits 1/3 : 2/3 (sec. 5.3.3)
    np.testing.assert_allclose(w, [[1 / 3, 2 / 3], [1.0, 0.0]])
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert (sharing_weights([1.0, 1.0], np.zeros((1, 2), bool)) == 0).all()


def test_affected_agents_from_input_blocks():
    blocks = [np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0], [2.0]])]
    np.testing.assert_array_equal(affected_agents(blocks), [[True, False], [False, True]])


def test_affected_agents_do_not_depend_on_the_scale_of_the_row():
    # a CBF row (3.74) scaled by a tiny input gain is the same condition (Def. 5.3)
    blocks = [np.array([[5e-13, -7e-13], [1.0, 0.0]]), np.array([[-5e-13, 7e-13], [1e-15, 0.0]])]
    np.testing.assert_array_equal(affected_agents(blocks), [[True, True], [True, False]])


@st.composite
def shared_problems(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(2, 5))
    m = [int(rng.integers(1, 4)) for _ in range(n)]
    count = draw(st.integers(1, 6))
    blocks = []
    for mj in m:
        G = rng.normal(size=(count, mj))
        G[rng.uniform(size=count) < 0.4] = 0.0  # not every agent is affected by every constraint
        blocks.append(G)
    priorities = rng.uniform(0.5, 3.0, size=n).round(1)
    nominal = [rng.normal(size=mj) * 3 for mj in m]
    g = rng.normal(size=count)
    return blocks, priorities, nominal, g


@settings(max_examples=150, deadline=None)
@given(shared_problems())
def test_agents_keeping_their_own_conditions_keep_every_shared_constraint(problem):
    """Theorem 5.1's core: the weighted conditions (5.4) of the active agents sum to the
    centralized condition (5.2), so if each active agent satisfies its own and the inactive
    agents apply the inputs the others assumed, every constraint holds."""
    blocks, priorities, nominal, g = problem
    affected = affected_agents(blocks)
    # Two communities, so that constraints often have several active agents to share with.
    active = active_agents(affected, priority_communities(priorities, [0.0, 1.5, 3.0]))
    weights = sharing_weights(priorities, active)
    conditions = distributed_conditions(blocks, g, active, weights, nominal)
    inputs = []
    for j, (G_j, g_j, rows) in enumerate(conditions):
        # Agents that are active somewhere project their nominal input onto their conditions;
        # everyone else applies the nominal input the others assumed.
        proj = Projector(blocks[j].shape[1]).project(nominal[j], G_j, g_j)
        assume(proj.feasible)  # Theorem 5.1 presumes each agent's problem has a solution
        inputs.append(proj.u if rows.size else nominal[j])
    total = sum(G @ u for G, u in zip(blocks, inputs, strict=True))
    # An agent active for one constraint may be inactive for another, with an input then
    # different from its nominal: the theorem's premise (known inactive inputs) holds only
    # where every agent of J_i kept its nominal input.
    kept = np.array(
        [
            all(np.allclose(inputs[k], nominal[k]) for k in np.flatnonzero(~active[i]))
            for i in range(len(g))
        ]
    )
    has_active = active.any(axis=1)
    assert (
        total[kept & has_active] <= g[kept & has_active] + 1e-7 * (1 + abs(g))[kept & has_active]
    ).all()


def test_distributed_split_equals_the_priority_weighted_centralized_qp():
    """One shared constraint alpha_1 u_1 + alpha_2 u_2 <= g with ||alpha_1|| = ||alpha_2||:
    the distributed solution with (5.6) equals argmin sum_j c_j ||u_j - u_no,j||^2 of the
    centralized problem, solved independently by qpsolvers. This holds when the nominal
    inputs' contributions alpha_j u_no,j split like the weights (here: proportionally), since
    (5.4) shares the allowance g, not the correction."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        a1 = rng.normal(size=2)
        a2 = rng.normal(size=3)
        a2 *= np.linalg.norm(a1) / np.linalg.norm(a2)
        c = rng.uniform(0.5, 3.0, size=2)
        w = sharing_weights(c, np.array([[True, True]]))[0]
        total = rng.uniform(1.0, 3.0)  # sum_j alpha_j u_no,j, split like the weights
        u1 = a1 * w[0] * total / (a1 @ a1) + _orthogonal(rng, a1)
        u2 = a2 * w[1] * total / (a2 @ a2) + _orthogonal(rng, a2)
        g = np.array([-rng.uniform(0.5, 2.0)])  # the nominal inputs violate it
        blocks = [a1[None, :], a2[None, :]]
        active = np.array([[True, True]])
        conditions = distributed_conditions(blocks, g, active, w[None, :], [u1, u2])
        distributed = [
            Projector(len(u)).project(u, G_j, g_j).u
            for u, (G_j, g_j, _) in zip((u1, u2), conditions, strict=True)
        ]
        H = np.diag(np.concatenate([np.full(2, c[0]), np.full(3, c[1])]))
        u_no = np.concatenate([u1, u2])
        central = qpsolvers.solve_qp(
            H, -H @ u_no, np.concatenate([a1, a2])[None, :], g, solver="quadprog"
        )
        np.testing.assert_allclose(np.concatenate(distributed), central, atol=1e-9)


def _orthogonal(rng, a):
    v = rng.normal(size=a.shape)
    return v - (v @ a) / (a @ a) * a


def test_bad_shapes_and_weights_are_named():
    blocks = [np.ones((2, 1)), np.ones((2, 1))]
    active = np.array([[True, True], [True, False]])
    with pytest.raises(ValueError, match="sum to 1"):
        distributed_conditions(blocks, np.zeros(2), active, np.full((2, 2), 0.5), [[0.0], [0.0]])
    with pytest.raises(ValueError, match="inputs"):
        distributed_conditions(blocks, np.zeros(2), active, np.ones((2, 2)), [[0.0]])
    with pytest.raises(ValueError, match="communities one per agent"):
        active_agents(np.ones((2, 3), bool), [0, 1])
