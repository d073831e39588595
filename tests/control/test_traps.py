"""Trap detection (Theorem 5.2) and priority community re-assignment (sec. 5.2.2, Alg. 2)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from safe_envs.control.invariance import invariance_function
from safe_envs.control.shared import communities, traps
from safe_envs.control.shared.traps import (
    TrapState,
    assign_communities,
    detect_traps,
    emergency_communities,
    nearly_active,
    proximity,
    trap_certificate,
)

# ---------------------------------------------------------------------------------------------
# Trap detection


def assert_certificate(A, beta, cert, tolerance=1e-9):
    """A trapped result must carry a Farkas certificate: z >= 0, A^T z = 0, beta^T z < 0."""
    assert cert.trapped
    assert (cert.z >= 0).all()
    np.testing.assert_allclose(A.T @ cert.z, 0.0, atol=1e-9 * max(1.0, np.abs(A).max()))
    assert beta @ cert.z == pytest.approx(cert.value, abs=1e-9)
    assert cert.value < -tolerance
    np.testing.assert_array_equal(cert.rows, np.flatnonzero(cert.z > 0))


def brute_force_minimum(A, beta):
    """min beta_n^T z over z >= 0, A_n^T z = 0, sum z <= 1 (normalized rows), by enumerating
    the vertices of {z >= 0, A_n^T z = 0, sum z = 1}: supports of at most m + 1 rows whose
    columns [A_S^T; 1] are independent (rows with A_i = 0 are left out, as in the module)."""
    norms = np.linalg.norm(A, axis=1)
    keep = np.flatnonzero(norms > 1e-12 * max(norms.max(), 1e-300))
    An, bn = A[keep] / norms[keep, None], beta[keep] / norms[keep]
    k, m = An.shape
    best = 0.0
    for size in range(2, min(k, m + 1) + 1):
        for support in itertools.combinations(range(k), size):
            S = list(support)
            lhs = np.vstack((An[S].T, np.ones((1, size))))
            rhs = np.zeros(m + 1)
            rhs[m] = 1.0
            if np.linalg.matrix_rank(lhs, tol=1e-10) < size:
                continue
            z, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
            if np.abs(lhs @ z - rhs).max() > 1e-9 or z.min() < -1e-12:
                continue
            best = min(best, float(bn[S] @ z))
    return best


def primal_feasible(A, beta):
    """scipy's HiGHS on the primal: is {u : A u <= beta} non-empty?"""
    result = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=beta, bounds=(None, None), method="highs")
    assert result.status in (0, 2), result.message
    return result.status == 0


def test_three_half_planes_around_a_point_trap_and_give_a_certificate():
    # n_k^T u >= 1 for three directions 120 degrees apart: they sum to 0, so no u exists.
    angles = np.deg2rad([90.0, 210.0, 330.0])
    n = np.column_stack((np.cos(angles), np.sin(angles)))
    A, beta = -n, -np.ones(3)
    cert = trap_certificate(A, beta)
    assert_certificate(A, beta, cert)
    np.testing.assert_array_equal(cert.rows, [0, 1, 2])
    np.testing.assert_allclose(cert.z, 1.0 / 3.0)  # symmetric: the only certificate
    assert cert.value == pytest.approx(-1.0)
    # Moving the half-planes out (beta = +1) frees the agent: u = 0 works.
    assert not trap_certificate(A, np.ones(3)).trapped


def test_value_is_the_gap_in_input_units_whatever_the_row_scaling():
    # u <= -1 and u >= 1: the two half-lines miss each other by 2, each would have to move 1.
    A, beta = np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0])
    assert trap_certificate(A, beta).value == pytest.approx(-1.0)
    scale = np.array([10.0, 0.1])
    cert = trap_certificate(A * scale[:, None], beta * scale)
    assert cert.value == pytest.approx(-1.0)
    assert_certificate(A * scale[:, None], beta * scale, cert)
    # Tolerance in those units: a gap of 2e-10 (each row 1e-10 short) is within 1e-9.
    assert not trap_certificate(A, np.array([-1e-10, -1e-10])).trapped
    assert trap_certificate(A, np.array([-1e-10, -1e-10]), tolerance=1e-11).trapped
    # Scaling the rows does not move that boundary either.
    assert not trap_certificate(A * 1e6, np.array([-1e-4, -1e-4])).trapped


def test_only_the_trapping_rows_are_in_the_certificate():
    # Rows 0 and 2 contradict (x <= -1, x >= 1); rows 1 and 3 are loose.
    A = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    beta = np.array([-1.0, 5.0, -1.0, 5.0])
    cert = trap_certificate(A, beta)
    assert_certificate(A, beta, cert)
    np.testing.assert_array_equal(cert.rows, [0, 2])


def test_shortcuts_decide_without_an_lp(monkeypatch):
    def no_lp(*args):
        raise AssertionError("the LP should not run")

    monkeypatch.setattr(traps, "_farkas_daqp", no_lp)
    monkeypatch.setattr(traps, "_farkas_highs", no_lp)
    empty = trap_certificate(np.zeros((0, 2)), np.zeros(0))
    assert not empty.trapped and empty.z.shape == (0,) and empty.value == 0.0
    # beta >= 0: u = 0 is admissible, however many rows.
    rng = np.random.default_rng(0)
    cert = trap_certificate(rng.normal(size=(8, 3)), np.abs(rng.normal(size=8)))
    assert not cert.trapped and cert.rows.size == 0 and np.all(cert.z == 0)
    # One non-zero row is a half-space, never empty.
    assert not trap_certificate(np.array([[1.0, 2.0]]), np.array([-5.0])).trapped


def test_zero_rows_trap_alone_iff_their_beta_is_negative():
    A = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    cert = trap_certificate(A, np.array([-1.0, -0.5, -1.0]))
    assert cert.trapped
    np.testing.assert_array_equal(cert.rows, [1])
    assert cert.value == -0.5
    # A zero row with beta >= 0 is always met and drops out; the rest is free.
    assert not trap_certificate(A, np.array([-1.0, 0.0, -1.0])).trapped
    # ... or trapped by the other rows: x <= -1, x >= 1.
    A2 = np.array([[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    cert = trap_certificate(A2, np.array([-1.0, 3.0, -1.0]))
    np.testing.assert_array_equal(cert.rows, [0, 2])
    assert_certificate(A2, np.array([-1.0, 3.0, -1.0]), cert)
    # No input dimensions at all (m = 0): only the signs of beta matter.
    assert trap_certificate(np.zeros((2, 0)), np.array([1.0, -1.0])).trapped
    assert not trap_certificate(np.zeros((2, 0)), np.array([1.0, 0.0])).trapped


def test_shared_lp_buffers_stay_untouched():
    rng = np.random.default_rng(1)
    for _ in range(200):
        k = int(rng.integers(2, 6))
        trap_certificate(rng.normal(size=(k, 2)), rng.normal(size=k) - 0.3)
    for hessian, cost, sense, lower, bounds in traps._LP_CACHE.values():
        assert not hessian.any() and (sense == 0).all() and (lower == -traps._DAQP_INF).all()
        assert cost[-1] == -1.0 and not cost[:-1].any() and bounds[-1] == 0.0


def test_bad_input_raises():
    with pytest.raises(ValueError, match="shape"):
        trap_certificate(np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        trap_certificate(np.array([[np.nan, 1.0], [1.0, 0.0]]), np.array([-1.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        trap_certificate(np.eye(2), np.array([np.nan, 1.0]))


def test_detect_traps_tests_every_agent():
    angles = np.deg2rad([90.0, 210.0, 330.0])
    trapped = (-np.column_stack((np.cos(angles), np.sin(angles))), -np.ones(3))
    free = (np.eye(2), np.array([-1.0, -1.0]))
    result = detect_traps([free, trapped, (np.zeros((0, 2)), np.zeros(0))])
    assert [c.trapped for c in result] == [False, True, False]


matrices = st.integers(1, 7).flatmap(
    lambda k: st.integers(1, 3).flatmap(
        lambda m: st.tuples(
            st.one_of(
                # small integers: parallel, repeated and zero rows, exact degeneracies
                st.lists(st.integers(-2, 2), min_size=k * m, max_size=k * m),
                # floats rounded to 1e-3: no coefficients so small that HiGHS drops them
                st.lists(
                    st.floats(-3, 3, allow_nan=False).map(lambda x: round(x, 3)),
                    min_size=k * m,
                    max_size=k * m,
                ),
            ).map(lambda values, k=k, m=m: np.array(values, dtype=float).reshape(k, m)),
            st.lists(
                st.floats(-2, 2, allow_nan=False).map(lambda x: round(x, 3)),
                min_size=k,
                max_size=k,
            ).map(np.array),
        )
    )
)


@settings(max_examples=300, deadline=None)
@given(matrices)
def test_matches_vertex_enumeration_and_primal_feasibility(problem):
    A, beta = problem
    cert = trap_certificate(A, beta)
    norms = np.linalg.norm(A, axis=1)
    zero = norms <= 1e-12 * max(norms.max(), 1e-300)
    if zero.any() and beta[zero].min() < -1e-9:
        # A row 0 <= beta_i < 0 traps alone (its own certificate).
        assert cert.trapped and len(cert.rows) == 1 and zero[cert.rows[0]]
        assert not primal_feasible(A, beta)
        return
    expected = brute_force_minimum(A, beta)
    # Stay clear of the tolerance band, where "trapped" is a matter of rounding.
    assume(abs(expected) > 1e-6 or expected == 0.0)
    assert cert.value == pytest.approx(expected, rel=1e-9, abs=1e-8)
    assert cert.trapped == (expected < -1e-9)
    assert cert.trapped == (not primal_feasible(A, beta))
    if cert.trapped:
        assert_certificate(A, beta, cert)
    else:
        assert cert.rows.size == 0 and np.all(cert.z == 0)


@settings(max_examples=100, deadline=None)
@given(matrices)
def test_highs_fallback_agrees_with_daqp(problem):
    A, beta = problem
    daqp_answer = trap_certificate(A, beta)
    original = traps._farkas_daqp
    try:
        traps._farkas_daqp = lambda *args: None  # as if every DAQP answer failed its check
        highs_answer = trap_certificate(A, beta)
    finally:
        traps._farkas_daqp = original
    assume(abs(daqp_answer.value) > 1e-6 or daqp_answer.value == 0.0)
    assert highs_answer.trapped == daqp_answer.trapped
    assert highs_answer.value == pytest.approx(daqp_answer.value, rel=1e-9, abs=1e-8)
    if highs_answer.trapped:
        assert_certificate(A, beta, highs_answer)


# ---------------------------------------------------------------------------------------------
# Nearly active constraints, emergency communities, proximity


def test_nearly_active_accepts_either_sign_of_the_threshold():
    phi = np.array([-0.2, -0.05, -0.01, 0.0, 0.3, np.nan])
    expected = [False, True, True, True, True, False]
    np.testing.assert_array_equal(nearly_active(phi, 0.05), expected)  # Table 5.2's +0.05 m
    np.testing.assert_array_equal(nearly_active(phi, -0.05), expected)  # Def. 5.7's sign
    np.testing.assert_array_equal(nearly_active(phi, 0.0), [False, False, False, True, True, False])


def test_emergency_communities_are_the_components_with_a_trapped_agent():
    # components: {0, 1, 2} (agent 1 trapped), {3, 4} (nobody trapped), {5, 6} (6 trapped),
    # {7} trapped alone, {8} alone and free.
    pairs = np.array([[0, 1], [1, 2], [3, 4], [6, 5]])
    trapped = np.zeros(9, dtype=bool)
    trapped[[1, 6, 7]] = True
    labels = emergency_communities(9, pairs, trapped)
    np.testing.assert_array_equal(labels, [0, 0, 0, -1, -1, 1, 1, 2, -1])
    np.testing.assert_array_equal(emergency_communities(3, pairs[:2], np.zeros(3, bool)), -1)
    with pytest.raises(ValueError, match="index"):
        emergency_communities(2, pairs, np.zeros(2, bool))
    with pytest.raises(ValueError, match=r"\(e, 2\) integer"):
        emergency_communities(9, np.array([[0, 1, 2]]), trapped)
    with pytest.raises(ValueError, match=r"\(e, 2\) integer"):
        emergency_communities(9, np.array([[0.0, 1.0]]), trapped)


def test_proximity_counts_hops_from_the_nearest_free_member():
    # 0 - 1 - 2 - 3 - 4 and 2 - 5; free: 0 and 4.
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [2, 5]])
    free = np.array([True, False, False, False, True, False])
    members = np.ones(6, dtype=bool)
    np.testing.assert_array_equal(proximity(6, pairs, free, members), [0, 1, 2, 1, 0, 3])
    # Paths only run inside the members: without agent 3, 2 is reached over 1 only.
    members[3] = False
    np.testing.assert_array_equal(proximity(6, pairs, free, members), [0, 1, 2, 6, 0, 3])
    # Without agent 1 as well, 2 and 5 cannot be reached.
    members[1] = False
    np.testing.assert_array_equal(proximity(6, pairs, free, members), [0, 6, 6, 6, 0, 6])
    no_free = proximity(3, pairs[:2], np.zeros(3, bool), np.ones(3, bool))
    np.testing.assert_array_equal(no_free, [3, 3, 3])


# ---------------------------------------------------------------------------------------------
# Algorithm 2 with scripted trap states


def scripted(*states):
    """A detect callback that returns the given (trapped, severity) states in turn."""
    calls = []

    def detect(communities):
        calls.append(communities.copy())
        trapped, severity = states[min(len(calls) - 1, len(states) - 1)]
        return TrapState(np.array(trapped, dtype=bool), np.array(severity), [len(calls)])

    return detect, calls


def test_reassignment_orders_by_severity_then_proximity():
    # Chain 0 - 1 - 2 - 3 - 4, agent 5 elsewhere. Trapped: 1 (one wall), 2 and 3 (no wall).
    # Proximity to the free 0 and 4: 1 -> 1, 2 -> 2, 3 -> 1.
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    none = [False] * 6
    detect, calls = scripted(
        ([False, True, True, True, False, False], [0, 1, 0, 0, 0, 0]), (none, [0] * 6)
    )
    result = assign_communities(np.array([0, 0, 0, 0, 0, 7]), pairs, detect)
    # (severity, proximity): 3 (0, 1) < 2 (0, 2) < 1 (1, 1): levels 1, 2, 3 above m = 0.
    np.testing.assert_array_equal(result.communities, [0, 3, 2, 1, 0, 7])
    np.testing.assert_array_equal(result.reassigned, [False, True, True, True, False, False])
    np.testing.assert_array_equal(result.emergency, [0, 0, 0, 0, 0, -1])
    assert result.rounds == 1 and not result.trapped.any()
    assert result.certificates == [2]
    np.testing.assert_array_equal(calls[1], result.communities)


def test_equal_severity_and_proximity_share_a_community():
    # Star around free agent 0; trapped 1, 2, 3 all one hop away, no walls.
    pairs = np.array([[0, 1], [0, 2], [0, 3]])
    detect, _ = scripted(([False, True, True, True], [0, 0, 0, 0]), ([False] * 4, [0] * 4))
    result = assign_communities(np.array([2, 2, 2, 2]), pairs, detect)
    np.testing.assert_array_equal(result.communities, [2, 3, 3, 3])


def test_emergency_members_above_the_trapped_community_move_down_first():
    # Line 5: members of E above m (agents 1, 3, 4) move to m = 0; 2 is trapped there; agent 5
    # is outside E and keeps its community even though it equals a new level.
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    detect, calls = scripted(
        ([False, False, True, False, False, False], [0] * 6), ([False] * 6, [0] * 6)
    )
    result = assign_communities(np.array([0, 2, 0, 5, 1, 1]), pairs, detect)
    np.testing.assert_array_equal(calls[1], [0, 0, 1, 0, 0, 1])  # what line 19 re-tests
    np.testing.assert_array_equal(result.communities, [0, 0, 1, 0, 0, 1])
    np.testing.assert_array_equal(result.reassigned, [False, True, True, True, True, False])


def test_separate_emergency_communities_are_handled_separately():
    # {0, 1} with 1 trapped at level 3, {2, 3} with 3 trapped at level 0 (Fig. 5.10: two
    # emergency communities in opposite corners).
    pairs = np.array([[0, 1], [2, 3]])
    detect, _ = scripted(([False, True, False, True], [0, 0, 0, 0]), ([False] * 4, [0] * 4))
    result = assign_communities(np.array([3, 3, 0, 0]), pairs, detect)
    np.testing.assert_array_equal(result.communities, [3, 4, 0, 1])
    np.testing.assert_array_equal(result.emergency, [0, 0, 1, 1])


def test_gives_up_after_max_rounds_and_reports_the_trap():
    pairs = np.array([[0, 1]])
    detect, calls = scripted(([True, False, False], [0, 0, 0]))  # trapped forever
    result = assign_communities(np.array([0, 0, 0]), pairs, detect)
    assert result.trapped[0] and result.rounds == 3  # |E| + 1
    assert len(calls) == 4  # first detection and one per round
    result = assign_communities(np.array([0, 0, 0]), pairs, scripted(([True] * 3, [0] * 3))[0], 1)
    assert result.rounds == 1


def test_a_trap_outside_the_first_emergency_community_joins_it():
    pairs = np.array([[0, 1], [2, 3]])
    detect, _ = scripted(
        ([True, False, False, False], [0] * 4),
        ([False, False, True, False], [0] * 4),
        ([False] * 4, [0] * 4),
    )
    result = assign_communities(np.array([0, 0, 0, 0]), pairs, detect)
    np.testing.assert_array_equal(result.emergency, [0, 0, 1, 1])
    np.testing.assert_array_equal(result.communities, [1, 0, 1, 0])
    assert result.rounds == 2 and not result.trapped.any()


def test_bad_arguments_raise():
    detect, _ = scripted(([False, False], [0, 0]))
    with pytest.raises(ValueError, match="integer"):
        assign_communities(np.array([0.5, 1.0]), np.zeros((0, 2)), detect)
    with pytest.raises(ValueError, match="severity"):
        assign_communities(
            np.array([0, 0]), np.zeros((0, 2)), lambda c: TrapState(np.zeros(2, bool), [0], [])
        )


@settings(max_examples=60, deadline=None)
@given(
    st.integers(2, 7).flatmap(
        lambda n: st.tuples(
            st.just(n),
            st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=10),
            st.lists(st.integers(0, 3), min_size=n, max_size=n),
            st.lists(st.integers(1, 3), min_size=n, max_size=n),
        )
    )
)
def test_algorithm_2_invariants_on_a_capacity_model(case):
    # Agent i is trapped iff it is active (level <= the other's) for more of its pairs than it
    # can evade (capacity c_i): a toy stand-in for infeasible conditions (5.7).
    n, pair_list, start, capacity = case
    pairs = np.array([p for p in pair_list if p[0] != p[1]], dtype=np.int64).reshape(-1, 2)
    capacity = np.array(capacity)

    def detect(levels):
        load = np.zeros(n, dtype=int)
        for i, j in pairs:
            load[i] += levels[i] <= levels[j]
            load[j] += levels[j] <= levels[i]
        return TrapState(load > capacity, np.zeros(n, dtype=int), [])

    start = np.array(start)
    result = assign_communities(start, pairs, detect)
    outside = result.emergency < 0
    np.testing.assert_array_equal(result.communities[outside], start[outside])
    np.testing.assert_array_equal(result.reassigned, result.communities != start)
    assert result.rounds <= int((~outside).sum()) + 1
    np.testing.assert_array_equal(result.trapped, detect(result.communities).trapped)
    if not detect(start).trapped.any():
        assert result.rounds == 0 and not result.reassigned.any()


# ---------------------------------------------------------------------------------------------
# Algorithm 2 on real conditions (5.4), built with safe_envs.control.shared.communities


def shared_detect(blocks, g, environmental, u_nominal, sequential=False):
    """A ``detect`` from the stacked conditions sum_j G_ij u_j <= g_i (5.2).

    For a candidate assignment: active agents (Def. 5.4), weights (5.6), every agent's
    conditions (5.4), trap test (Theorem 5.2) and severity = environmental rows among the
    certificate's. The inactive agents' inputs are their nominal ones, or with ``sequential``
    (1-D agents only) the inputs the higher communities chose, solved from the top down as
    Corollary 5.1.2 requires (the nominal input clipped to the interval of conditions).
    """
    affected = communities.affected_agents(blocks)
    n = len(blocks)

    def detect(levels):
        active = communities.active_agents(affected, levels)
        weights = communities.sharing_weights((levels - levels.min() + 1).astype(float), active)
        inputs = [np.array(u, dtype=float) for u in u_nominal]
        certificates, rows = [None] * n, [None] * n
        order = sorted(set(levels.tolist()), reverse=True) if sequential else [None]
        for level in order:
            conditions = communities.distributed_conditions(blocks, g, active, weights, inputs)
            for j in range(n) if level is None else np.flatnonzero(levels == level):
                G, beta, rows[j] = conditions[j]
                certificates[j] = trap_certificate(G, beta)
                if sequential and not certificates[j].trapped and beta.size:
                    upper = beta / G[:, 0]
                    lo = np.max(upper[G[:, 0] < 0], initial=-np.inf)
                    hi = np.min(upper[G[:, 0] > 0], initial=np.inf)
                    inputs[j] = np.clip(inputs[j], lo, hi)
        trapped = np.array([c.trapped for c in certificates])
        severity = np.array(
            [int(environmental[r[c.rows]].sum()) for c, r in zip(certificates, rows, strict=True)]
        )
        return TrapState(trapped, severity, certificates)

    return detect


def pair_rows(p, v, i, j, n, k1, k0, radius):
    """Distance constraint y = 2 r - ||p_i - p_j|| <= 0 of double integrators as the condition
    y'' + k1 y' + k0 y <= 0 (a second-order barrier condition): G_i u_i + G_j u_j <= g."""
    e, de = p[i] - p[j], v[i] - v[j]
    d = np.linalg.norm(e)
    normal = e / d
    y, dy = 2 * radius - d, -normal @ de
    b = -(de @ de - (normal @ de) ** 2) / d  # y'' = -normal^T (u_i - u_j) + b
    rows = np.zeros((n, 2))
    rows[i], rows[j] = -normal, normal
    return rows, -(b + k1 * dy + k0 * y), y, dy


def test_four_agent_trap_of_fig_5_3_is_resolved():
    # Inner agent at rest at the origin, three outer agents at 120 degrees moving in
    # (Table 5.2's layout, scaled to radius 0.5 and speed 1.8) and pushing inward with 2 m/s^2.
    radius, n = 0.2, 4
    angles = np.deg2rad([90.0, 210.0, 330.0])
    outward = np.column_stack((np.cos(angles), np.sin(angles)))
    p = np.vstack(([0.0, 0.0], 0.5 * outward))
    v = np.vstack(([0.0, 0.0], -1.8 * outward))
    u_nominal = np.vstack(([0.0, 0.0], -2.0 * outward))
    blocks = [np.zeros((6, 2)) for _ in range(n)]
    g, phi, pairs_all = np.zeros(6), np.zeros(6), list(itertools.combinations(range(n), 2))
    for row, (i, j) in enumerate(pairs_all):
        G, g[row], y, dy = pair_rows(p, v, i, j, n, k1=2.0, k0=30.0, radius=radius)
        for agent in (i, j):
            blocks[agent][row] = G[agent]
        # Invariance function (3.13) with Table 5.2's gamma and threshold: nearly active?
        phi[row] = invariance_function(np.array([[y, dy]]), np.array([2]), np.array([-20.0]))[0]
    inter_agent = np.array(pairs_all)[nearly_active(phi, 0.05)]
    np.testing.assert_array_equal(inter_agent, [[0, 1], [0, 2], [0, 3]])  # the star only
    detect = shared_detect(blocks, g, np.zeros(6, dtype=bool), u_nominal)

    fixed = np.array([0, 1, 2, 3])  # inner agent in the lowest community (Fig. 5.3)
    before = detect(fixed)
    np.testing.assert_array_equal(before.trapped, [True, False, False, False])
    np.testing.assert_array_equal(before.certificates[0].rows, [0, 1, 2])  # all three pairs
    # The outer agents' nominal inputs meet their own conditions, so they are their inputs.
    active = communities.active_agents(communities.affected_agents(blocks), fixed)
    weights = communities.sharing_weights(fixed + 1.0, active)
    for j, (G, beta, _) in enumerate(
        communities.distributed_conditions(blocks, g, active, weights, list(u_nominal))
    ):
        if j > 0:
            assert (G @ u_nominal[j] <= beta + 1e-12).all()

    result = assign_communities(fixed, inter_agent, detect)
    assert not result.trapped.any() and result.rounds == 1
    np.testing.assert_array_equal(result.communities, [1, 0, 0, 0])
    np.testing.assert_array_equal(result.emergency, [0, 0, 0, 0])
    np.testing.assert_array_equal(result.reassigned, [True, True, True, True])


def test_chain_against_a_wall_needs_two_rounds():
    # 1-D: a wall left of agent 0, agents 1 and 2 pushing left (u_nominal = -2). Conditions:
    # wall -u_0 <= 0 (environmental), pairs u_i - u_{i+1} <= 0.5.
    n = 3
    blocks = [np.zeros((n, 1)) for _ in range(n)]
    g = np.array([0.0, 0.5, 0.5])
    blocks[0][0] = -1.0
    for i in range(n - 1):
        blocks[i][i + 1], blocks[i + 1][i + 1] = 1.0, -1.0
    environmental = np.array([True, False, False])
    u_nominal = [np.array([0.0]), np.array([-2.0]), np.array([-2.0])]
    detect = shared_detect(blocks, g, environmental, u_nominal, sequential=True)
    pairs = np.array([[0, 1], [1, 2]])
    seen = []

    def watched(levels):
        state = detect(levels)
        seen.append((levels.tolist(), state.trapped.tolist(), state.severity.tolist()))
        return state

    result = assign_communities(np.array([1, 0, 2]), pairs, watched)
    # Agent 1 is squeezed between the wall agent and agent 2. Round 1 lifts it; then the wall
    # agent carries the pair with 1 alone and is trapped by it and the wall (severity 1).
    # Round 2 drops everyone above 0 back (line 5); the lifted agent 1 is ranked again with
    # the trapped wall agent, which goes above it by severity: wall > 1 > 2.
    assert seen[0] == ([1, 0, 2], [False, True, False], [0, 0, 0])
    assert seen[1] == ([0, 1, 0], [True, False, False], [1, 0, 0])
    assert seen[2] == ([2, 1, 0], [False, False, False], [0, 0, 0])
    assert result.rounds == 2 and not result.trapped.any()
    np.testing.assert_array_equal(result.communities, [2, 1, 0])
