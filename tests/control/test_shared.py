"""SharedCorrectiveControl: the three sharing modes against independent formulations (sec. 5.1),
trap detection and Algorithm 2 on real conditions (sec. 5.2), input limits, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.control import Projector
from safe_envs.control.invariance import corrective_pseudo_input, invariance_function
from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.agent_rows import AgentRows


def disc_rows(p, v, radius=0.2, n=None):
    """Rows of every pair of discs (h = 2r - ||p_i - p_j||, double integrators), no walls."""
    p, v = np.asarray(p, float), np.asarray(v, float)
    n = p.shape[0] if n is None else n
    pairs = np.array([(i, j) for i in range(p.shape[0]) for j in range(i + 1, p.shape[0])])
    e, de = p[pairs[:, 0]] - p[pairs[:, 1]], v[pairs[:, 0]] - v[pairs[:, 1]]
    d = np.linalg.norm(e, axis=1)
    ede = np.einsum("ij,ij->i", e, de)
    normal = e / d[:, None]
    b = -np.einsum("ij,ij->i", de, de) / d + ede**2 / d**3
    D = np.column_stack((2 * radius - d, -ede / d))
    return AgentRows(D, np.stack((-normal, normal), axis=1), pairs, b, 2, n, ["agents"] * len(b))


def wall_rows(n, agent, normal, h, dh):
    """One environmental row n^T p_agent <= c, as h = n^T p - c (h'' = n^T u)."""
    a = np.zeros((1, 2, 2))
    a[0, 0] = normal
    return AgentRows([[h, dh]], a, [[agent, -1]], [0.0], 2, n, ["walls"])


def active_conditions(rows, gamma):
    """The stacked conditions of continuous-time invariance control: active rows (3.29)."""
    g = np.full(rows.count, gamma)
    phi = invariance_function(rows.derivatives, rows.relative_degree, g)
    active = phi >= 0
    z_c = corrective_pseudo_input(
        phi[active], rows.derivatives[active], rows.relative_degree[active], g[active]
    )
    return rows.stacked_a()[active], z_c - rows.b[active]


def approaching(n_agents=4, seed=0, ring=0.23):
    """Discs close together and moving toward each other (several active pair rows)."""
    rng = np.random.default_rng(seed)
    angle = 2 * np.pi * np.arange(n_agents) / n_agents + rng.uniform(-0.05, 0.05, n_agents)
    p = ring * np.column_stack((np.cos(angle), np.sin(angle)))
    v = -0.8 * p / np.linalg.norm(p, axis=1, keepdims=True) + rng.normal(0, 0.1, p.shape)
    return p, v, rng.normal(0, 2.0, p.shape)


@pytest.mark.parametrize("seed", range(5))
def test_centralized_is_the_stacked_projection(seed):
    p, v, u_no = approaching(4, seed)
    rows = disc_rows(p, v)
    G, g = active_conditions(rows, -5.0)
    assert G.shape[0] >= 2  # the case is not trivial
    expected = Projector(8).project(u_no.reshape(-1), G, g)
    assert expected.feasible
    control = SharedCorrectiveControl(4, 2, sharing="centralized", gamma=-5.0)
    u, report = control.filter(u_no, rows)
    np.testing.assert_allclose(u.reshape(-1), expected.u, atol=1e-8)
    assert report.feasible.all()


def test_distributed_conditions_sum_to_the_centralized_ones():
    # Theorem 5.1: each agent satisfies its share (5.4), so every stacked condition holds.
    p, v, u_no = approaching(5, 3)
    rows = disc_rows(p, v)
    G, g = active_conditions(rows, -5.0)
    control = SharedCorrectiveControl(5, 2, sharing="distributed", gamma=-5.0)
    u, report = control.filter(u_no, rows, priorities=[1, 2, 3, 1, 2], communities=[0] * 5)
    if report.feasible.all():
        assert (G @ u.reshape(-1) <= g + 1e-9 * (1 + np.abs(g))).all()
    assert np.isfinite(u).all()


@given(
    c=st.lists(st.floats(0.2, 5.0), min_size=3, max_size=3),
    direction=st.floats(0, 2 * np.pi),
    push=st.floats(0.5, 20.0),
    tangential=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
)
@settings(max_examples=40, deadline=None)
def test_distributed_equals_the_priority_weighted_centralized_qp(c, direction, push, tangential):
    """One row shared by three agents whose blocks alpha_j have equal norms.

    The distributed solution with the weights (5.6) minimizes sum_j c_j ||u_j - u_no,j||^2
    under the stacked row when the agents' nominal terms alpha_j^T u_no,j split like the
    weights (then (5.4) hands each agent the share w_j of the excess the centralized
    multiplier gives it). Components along the row's null space are free in both.
    """
    n = 3
    angles = direction + np.array([0.0, 2.1, 4.0])
    alpha = np.column_stack((np.cos(angles), np.sin(angles)))  # unit norms
    rows = AgentRows([[0.0, 0.0]], alpha[None], [[0, 1, 2]], [0.0], 2, n, ["agents"])
    inverse = 1.0 / np.asarray(c)
    w = inverse / inverse.sum()
    # Phi = 0, h' = 0: the condition is sum_j alpha_j^T u_j <= 0 (z_c = 0, N_c).
    normal = (3 * push * w)[:, None] * alpha
    u_no = normal + np.asarray(tangential)[:, None] * alpha[:, ::-1] * [1, -1]
    control = SharedCorrectiveControl(n, 2, sharing="distributed", gamma=-1.0)
    u, report = control.filter(u_no, rows, priorities=c)
    weights = np.diag(np.repeat(1.0 / np.sqrt(c), 2))  # cost ||W^-1 du||^2 = sum c_j ||du_j||^2
    expected = Projector(6, weights=weights).project(
        u_no.reshape(-1), rows.stacked_a(), np.zeros(1)
    )
    np.testing.assert_allclose(u.reshape(-1), expected.u, atol=1e-8 * (1 + push))
    np.testing.assert_allclose(report.weight, w)


def test_the_lowest_community_evades_alone_and_the_others_keep_their_input():
    p, v, u_no = approaching(4, 1)
    rows = disc_rows(p, v)
    control = SharedCorrectiveControl(4, 2, sharing="distributed", gamma=-5.0)
    communities = np.array([0, 1, 2, 3])
    u, report = control.filter(u_no, rows, communities=communities)
    top = 3
    np.testing.assert_array_equal(u[top], u_no[top])  # inactive in every row it shares
    assert report.correction[0] > 0
    G, g = active_conditions(rows, -5.0)
    if report.feasible.all() and not report.trapped_before.any():
        assert (G @ u.reshape(-1) <= g + 1e-9 * (1 + np.abs(g))).all()


def test_independent_agents_each_hold_every_condition_against_the_others_nominal():
    p, v, u_no = approaching(3, 2)
    rows = disc_rows(p, v)
    G, g = active_conditions(rows, -5.0)
    control = SharedCorrectiveControl(3, 2, sharing="independent", gamma=-5.0)
    u, report = control.filter(u_no, rows)
    for j in range(3):
        mixed = u_no.copy()
        mixed[j] = u[j]  # agent j's own input, the others as it assumed them
        involved = np.abs(G[:, 2 * j : 2 * j + 2]).max(axis=1) > 0
        if report.feasible[j]:
            assert (G[involved] @ mixed.reshape(-1) <= g[involved] + 1e-9).all()
    # More conservative than centralized: the corrections are larger.
    central, _ = SharedCorrectiveControl(3, 2, sharing="centralized", gamma=-5.0).filter(u_no, rows)
    assert np.linalg.norm(u - u_no) > np.linalg.norm(central - u_no)


def fig_5_3_rows():
    """Fig. 5.3: an inner disc at rest touched by three outer discs moving and pushed inward."""
    s3 = np.sqrt(3.0)
    p = 0.4 * np.array([[0.0, 0.0], [0.0, 1.0], [-s3 / 2, -0.5], [s3 / 2, -0.5]])
    p[1:] *= 1.0 + 1e-9  # just touching, the outer discs closing in at 0.1 m/s
    v = -0.25 * p
    u_no = 2.0 * np.array([[0.0, 0.0], [0.0, -1.0], [s3 / 2, 0.5], [-s3 / 2, 0.5]])
    return disc_rows(p, v), u_no


def test_the_inner_agent_of_fig_5_3_is_trapped_and_algorithm_2_frees_it():
    rows, u_no = fig_5_3_rows()
    communities = np.array([0, 1, 2, 3])  # fixed priorities, the inner agent lowest
    plain = SharedCorrectiveControl(4, 2, gamma=-20.0, trap_handling=False)
    _, report = plain.filter(u_no, rows, communities=communities)
    assert report.trapped_before[0] and report.trapped[0] and not report.feasible[0]
    assert set(rows.keys[report.certificates[0]]) == {0, 1, 2}  # the three pairs trap it
    handled = SharedCorrectiveControl(4, 2, gamma=-20.0, hold_communities=False)
    u, report = handled.filter(u_no, rows, communities=communities)
    assert report.trapped_before[0] and not report.trapped.any() and report.feasible.all()
    assert report.rounds >= 1 and report.reassigned.any()
    assert report.communities[0] > report.communities[1:].min()  # the inner agent lifted
    assert (report.emergency >= 0).all()
    G, g = active_conditions(rows, -20.0)
    assert (G @ u.reshape(-1) <= g + 1e-9 * (1 + np.abs(g))).all()  # the trap is resolved


def test_an_emergency_community_algorithm_2_leaves_trapped_is_solved_jointly(monkeypatch):
    """Algorithm 2 stopped before its first round (as at its round bound) leaves the inner
    agent of Fig. 5.3 trapped; the joint projection over its emergency community satisfies
    every condition, as centralized sharing does, and says so."""
    import functools

    import safe_envs.control.shared.distributed as shared
    from safe_envs.control.shared.traps import assign_communities

    rows, u_no = fig_5_3_rows()
    communities = np.array([0, 1, 2, 3])
    cut = functools.partial(assign_communities, max_rounds=0)
    monkeypatch.setattr(shared, "assign_communities", cut)
    options = {"gamma": -20.0, "hold_communities": False}
    without = SharedCorrectiveControl(4, 2, joint_fallback=False, **options)
    _, report = without.filter(u_no, rows, communities=communities)
    assert report.trapped[0] and not report.feasible[0] and not report.joint.any()
    u, report = SharedCorrectiveControl(4, 2, **options).filter(u_no, rows, communities=communities)
    assert report.feasible.all() and not report.trapped.any() and report.trapped_before[0]
    assert report.joint.all()  # the whole emergency community, every agent of Fig. 5.3
    assert report.agent(0)["joint"] and report.fallback == [None] * 4
    G, g = active_conditions(rows, -20.0)
    assert (G @ u.reshape(-1) <= g + 1e-9 * (1 + np.abs(g))).all()
    central, _ = SharedCorrectiveControl(4, 2, sharing="centralized", gamma=-20.0).filter(
        u_no, rows
    )
    np.testing.assert_allclose(u, central, atol=1e-9)


def test_held_communities_last_while_the_emergency_stays_nearly_active():
    rows, u_no = fig_5_3_rows()
    control = SharedCorrectiveControl(4, 2, gamma=-20.0)
    _, first = control.filter(u_no, rows, communities=np.array([0, 1, 2, 3]))
    assert first.trapped_before[0]
    _, second = control.filter(u_no, rows, communities=np.array([0, 1, 2, 3]))
    assert not second.trapped_before.any()  # started from the held assignment
    np.testing.assert_array_equal(second.communities, first.communities)
    far = disc_rows(3.0 * np.eye(4, 2) + np.arange(4)[:, None], np.zeros((4, 2)))
    _, third = control.filter(u_no, far, communities=np.array([0, 1, 2, 3]))
    np.testing.assert_array_equal(third.communities, [0, 1, 2, 3])  # released
    control.filter(u_no, rows, communities=np.array([0, 1, 2, 3]))
    control.reset()
    _, fresh = control.filter(u_no, rows, communities=np.array([0, 1, 2, 3]))
    assert fresh.trapped_before[0]


def test_input_limit_bounds_every_output_and_counts_in_the_trap_test():
    p, v, u_no = approaching(4, 4)
    rows = disc_rows(p, v)
    for sharing in ("distributed", "centralized", "independent"):
        control = SharedCorrectiveControl(4, 2, sharing=sharing, gamma=-5.0, input_limit=3.0)
        u, _ = control.filter(50.0 * u_no, rows)
        assert (np.abs(u) <= 3.0 + 1e-9).all()
    # A pair that asks agent 0 for more than the limit: trapped by the limit alone.
    n = 2
    pair = AgentRows([[0.0, 0.0]], [[[-1.0, 0.0], [1.0, 0.0]]], [[0, 1]], [3.0], 2, n, ["agents"])
    u_no = np.array([[0.0, 0.0], [4.0, 0.0]])  # agent 0 must take u_x >= 4 + b = 7
    free = SharedCorrectiveControl(n, 2, gamma=-5.0, trap_handling=False)
    _, report = free.filter(u_no, pair, communities=[0, 1])
    assert not report.trapped_before.any()  # unbounded: agent 0 just accelerates away
    bounded = SharedCorrectiveControl(n, 2, gamma=-5.0, trap_handling=False, input_limit=5.0)
    u, report = bounded.filter(u_no, pair, communities=[0, 1])
    assert report.trapped_before[0] and not report.feasible[0]
    assert (np.abs(u) <= 5.0 + 1e-9).all()


def test_sampled_time_leaves_no_row_that_can_become_active_unhandled():
    from safe_envs.control.sampled import max_invariance_over_interval

    p, v, _ = approaching(5, 5, ring=0.4)  # admissible: no disc overlaps another
    rows = disc_rows(p, v)
    u_no = -30.0 * p / np.linalg.norm(p, axis=1, keepdims=True)  # all pushed to the centre
    gamma = np.full(rows.count, -20.0)
    phi = invariance_function(rows.derivatives, rows.relative_degree, gamma)
    assert (phi < 0).all()  # inside the invariant set
    T = 0.01
    for sharing in ("distributed", "centralized"):
        control = SharedCorrectiveControl(5, 2, sharing=sharing, gamma=-20.0, sampling_time=T)
        u, report = control.filter(u_no, rows)
        z = rows.residual(u) + rows.b
        phi_max = max_invariance_over_interval(
            rows.derivatives, rows.relative_degree, gamma, z, T, phi
        )
        assert (phi_max[~report.active] < 0).all()
        assert report.active.any() and report.feasible.all()
        assert (phi_max[report.active] <= 1e-9).all()  # Lemma 3.6: Phi stays <= 0


def test_cbf_conditions_hold_at_the_output():
    from safe_envs.control.barrier import barrier_conditions

    p, v, u_no = approaching(4, 6)
    rows = disc_rows(p, v * 0.2)
    for sharing in ("distributed", "centralized"):
        control = SharedCorrectiveControl(4, 2, method="cbf", sharing=sharing, mu=5.0, gamma=-5.0)
        u, report = control.filter(u_no, rows)
        ones = np.ones(rows.count)
        G, g, _, _ = barrier_conditions(
            rows.derivatives,
            rows.relative_degree,
            rows.stacked_a(),
            rows.b,
            5 * ones,
            ones,
            ones,
            -5 * ones,
        )
        if report.feasible.all():
            assert (G @ u.reshape(-1) <= g + 1e-8 * (1 + np.abs(g))).all()


def test_environmental_rows_stay_with_their_agent():
    n = 2
    rows = AgentRows.stack(
        [wall_rows(n, 0, [1.0, 0.0], 0.0, 0.5), wall_rows(n, 1, [0.0, 1.0], -1.0, 0.0)]
    )
    control = SharedCorrectiveControl(n, 2, gamma=-5.0)
    u_no = np.array([[3.0, 1.0], [0.0, 4.0]])
    u, report = control.filter(u_no, rows, priorities=[5.0, 1.0])
    assert u[0, 0] <= -5.0 + 1e-9 and u[0, 1] == 1.0  # agent 0 brakes for its own wall
    np.testing.assert_array_equal(u[1], u_no[1])  # agent 1's wall is far (Phi < 0)
    assert np.isnan(report.weight[0])  # no shared condition


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sharing": "voting"}, "sharing must be one of"),
        ({"method": "mpc"}, "method must be one of"),
        ({"gamma": 1.0}, "gamma must be a finite negative"),
        ({"mu": -1.0}, "mu must be a finite positive"),
        ({"sampling_time": 0.0}, "sampling_time"),
        ({"input_limit": -2.0}, "input_limit"),
        ({"solver": "nope"}, "QP backend .nope. is not installed"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SharedCorrectiveControl(2, 2, **kwargs)


def test_bad_calls_are_named():
    rows, u_no = fig_5_3_rows()
    control = SharedCorrectiveControl(4, 2)
    with pytest.raises(ValueError, match=r"u_nominal must have shape \(4, 2\)"):
        control.filter(u_no[:3], rows)
    bad = u_no.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        control.filter(bad, rows)
    with pytest.raises(ValueError, match="AgentRows"):
        control.filter(u_no, "rows")
    with pytest.raises(ValueError, match="rows are for 4 agents"):
        SharedCorrectiveControl(5, 2).filter(np.zeros((5, 2)), rows)
    with pytest.raises(ValueError, match="priorities"):
        control.filter(u_no, rows, priorities=[1, 2])
    with pytest.raises(ValueError, match="positive"):
        control.filter(u_no, rows, priorities=[1, 0, 1, 1])
    with pytest.raises(ValueError, match="communities"):
        control.filter(u_no, rows, communities=[0.5, 1, 2, 3])
    grouped = SharedCorrectiveControl(4, 2, gamma={"walls": -1.0})
    with pytest.raises(ValueError, match="no value for the constraint groups"):
        grouped.filter(u_no, rows)


def test_a_nominal_input_beyond_the_limit_is_clipped_not_moved_onto_its_condition():
    # One active condition u_x <= -1 (Phi > 0: z_c = gamma = -1) that the nominal input
    # satisfies, and a nominal input beyond the limit: the nearest admissible input is the
    # clipped nominal input (-5, 0), not the point (-1, 0) on the condition's line.
    rows = AgentRows([[-1e-3, 1.0]], [[[1.0, 0.0], [0.0, 0.0]]], [[0, -1]], [0.0], 2, 2, ["walls"])
    control = SharedCorrectiveControl(2, 2, gamma=-1.0, input_limit=5.0)
    u_no = np.array([[-30.0, 0.0], [0.0, 0.0]])
    u, report = control.filter(u_no, rows)
    assert report.active[0]
    np.testing.assert_allclose(u[0], [-5.0, 0.0])


def test_joint_flag_describes_the_last_solve(monkeypatch):
    """Algorithm 1 and the sampled-time CBF limits solve several times per step; the report's
    ``joint`` must name the agents whose inputs came from the joint projection in the solve
    whose inputs are returned. It accumulated over the solves, so a later solve that freed
    every agent (distributed inputs) still reported them joint (and the fuzz properties,
    which hold joint agents to the stacked rows instead of their shares, skipped them)."""
    import functools

    import safe_envs.control.shared.distributed as distributed
    from safe_envs.control.shared.control import solve
    from safe_envs.control.shared.state import Conditions, StepState
    from safe_envs.control.shared.traps import assign_communities

    rows, u_no = fig_5_3_rows()
    communities = np.array([0, 1, 2, 3])
    monkeypatch.setattr(
        distributed, "assign_communities", functools.partial(assign_communities, max_rounds=0)
    )
    control = SharedCorrectiveControl(4, 2, gamma=-20.0, hold_communities=False)
    phi = invariance_function(rows.derivatives, rows.relative_degree, np.full(rows.count, -20.0))
    state = StepState(control, u_no, rows, np.ones(4), communities, communities, phi)
    active = phi >= 0
    z_c = corrective_pseudo_input(
        phi[active],
        rows.derivatives[active],
        rows.relative_degree[active],
        np.full(active.sum(), -20.0),
    )
    trapping = Conditions(
        rows.a[active], rows.agents[active], z_c - rows.b[active], np.flatnonzero(active)
    )
    solve(state, trapping)
    assert state.joint.all()  # Algorithm 2 cut at zero rounds: the joint fallback
    free = Conditions(
        np.zeros((0, 2, 2)),
        np.zeros((0, 2), dtype=np.int64),
        np.zeros(0),
        np.zeros(0, dtype=np.int64),
    )
    solution = solve(state, free)
    assert solution.feasible.all() and not state.joint.any()
