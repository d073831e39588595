"""Projection (3.31)/(3.38): properties over random problems, backends, fallbacks."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog

from safe_envs.control import Projector
from safe_envs.control.qp import solve_dense_qp

elements = st.floats(-10, 10, allow_nan=False, width=64)


@st.composite
def problems(draw, max_m=5, max_rows=8):
    m = draw(st.integers(1, max_m))
    n = draw(st.integers(1, max_rows))
    G = draw(arrays(float, (n, m), elements=elements))
    # Rows far from zero keep the problems well posed (a zero row is a different test).
    G = G + np.where(np.abs(G).sum(axis=1, keepdims=True) < 1e-3, 1.0, 0.0)
    x_feasible = draw(arrays(float, m, elements=elements))
    slack = draw(arrays(float, n, elements=st.floats(0, 5)))
    g = G @ x_feasible + slack  # feasible by construction
    u_no = draw(arrays(float, m, elements=st.floats(-50, 50)))
    return G, g, u_no


def knife_edge(G, g, u_no) -> bool:
    """Whether the feasible set is too thin for any solver to resolve: no ball of radius
    1e-6 (relative to the box searched) fits inside it within a box around the data. Such
    sets come from nearly opposite rows (e.g. u_1 <= 0 and -u_1 + 1.5e-9 u_2 <= -1.5e-9, a
    wedge 1.5e-9 |u_2| wide); a solver may call them infeasible, and the projector's slack
    fallback (reported) is then the documented answer."""
    R = 1e3 * (1.0 + np.abs(g).max() + np.abs(u_no).max())
    m = G.shape[1]
    cost = np.zeros(m + 1)
    cost[-1] = -1.0  # maximize the radius t of a ball inside G u <= g
    A = np.hstack((G, np.linalg.norm(G, axis=1, keepdims=True)))
    bounds = [(-R, R)] * m + [(0, R)]
    result = linprog(cost, A_ub=A, b_ub=g, bounds=bounds, method="highs")
    return result.status == 0 and -result.fun <= 1e-6 * (1.0 + R)


def reference_solution(G, g, u_no):
    """Independent KKT-checked reference from quadprog through qpsolvers."""
    u, _ = solve_dense_qp(np.eye(len(u_no)), -u_no, G, g, solver="quadprog")
    return u


@settings(max_examples=200, deadline=None)
@given(problems())
def test_output_satisfies_every_condition_when_feasible(problem):
    G, g, u_no = problem
    result = Projector(len(u_no)).project(u_no, G, g)
    assert np.isfinite(result.u).all()
    if not result.feasible:
        assert knife_edge(G, g, u_no), "a feasible set with room inside reported infeasible"
        return
    assert (G @ result.u - g <= 1e-9 * (1 + np.abs(g) + np.abs(G) @ np.abs(result.u))).all()


@settings(max_examples=200, deadline=None)
@given(problems())
def test_admissible_nominal_passes_unchanged(problem):
    G, _, u_no = problem
    g = G @ u_no + 0.1  # nominal strictly admissible
    result = Projector(len(u_no)).project(u_no, G, g)
    assert result.path == "nominal"
    assert np.array_equal(result.u, u_no)


KNIFE_EDGE = (
    np.array([[1.0, 0.0], [1.0, 1.0], [-1.0, 1.51261916e-09], [1.0, 0.0]]),
    np.array([0.0, 0.0, -1.51261916e-09, 0.0]),
    np.zeros(2),
)  # found by hypothesis: DAQP and quadprog call it infeasible


@settings(max_examples=200, deadline=None)
@given(problems())
@example(KNIFE_EDGE)
def test_analytic_and_qp_answers_agree(problem):
    G, g, u_no = problem
    analytic = Projector(len(u_no), analytic=True).project(u_no, G, g)
    qp = Projector(len(u_no), analytic=False).project(u_no, G, g)
    if not (analytic.feasible and qp.feasible):
        assert knife_edge(G, g, u_no), "a feasible set with room inside reported infeasible"
        return
    scale = 1.0 + np.abs(u_no).max()
    np.testing.assert_allclose(analytic.u, qp.u, atol=1e-8 * scale)
    # quadprog (the independent reference) can cycle on degenerate data with denormal-sized
    # entries; compare against it only on ordinary data.
    tiny = (np.abs(G) > 0) & (np.abs(G) < 1e-100)
    reference = None if tiny.any() else reference_solution(G, g, u_no)
    if reference is not None:  # quadprog gives up on some degenerate (single-point) sets
        np.testing.assert_allclose(qp.u, reference, atol=1e-6 * scale)


def test_analytic_path_used_for_independent_violated_rows():
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    result = Projector(3).project(np.array([2.0, 3.0, 1.0]), G, np.array([1.0, 1.0]))
    assert result.path == "analytic"
    np.testing.assert_allclose(result.u, [1.0, 1.0, 1.0])


def test_analytic_handles_dependent_rows_via_maximal_independent_subset():
    # The same condition twice and a scaled copy: rank 1, (3.37) keeps one of them.
    G = np.array([[1.0, 1.0], [1.0, 1.0], [2.0, 2.0]])
    g = np.array([1.0, 1.0, 2.0])
    result = Projector(2).project(np.array([3.0, 3.0]), G, g)
    assert result.path == "analytic"
    np.testing.assert_allclose(result.u, [0.5, 0.5])


def test_weighted_cost_moves_the_cheap_input():
    # Cost ||W^-1 (u - u_no)||^2 with W = diag(10, 1): changing u_1 is 100 times cheaper.
    weights = np.diag([10.0, 1.0])
    G, g = np.array([[1.0, 1.0]]), np.array([0.0])
    for analytic in (True, False):
        result = Projector(2, weights=weights, analytic=analytic).project(np.ones(2), G, g)
        expected = np.ones(2) - weights @ weights.T @ G[0] * (
            2.0 / (G[0] @ weights @ weights.T @ G[0])
        )
        np.testing.assert_allclose(result.u, expected, atol=1e-9)
        assert abs(result.u[0] - 1) > 50 * abs(result.u[1] - 1)


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_backends_and_bounds(solver):
    proj = Projector(2, lower=[-1.0, -1.0], upper=[1.0, 1.0], solver=solver)
    G, g = np.array([[1.0, 0.0]]), np.array([0.5])
    result = proj.project(np.array([3.0, 3.0]), G, g)
    assert result.feasible and result.path == "qp"
    np.testing.assert_allclose(result.u, [0.5, 1.0], atol=1e-9)


def test_infeasible_conditions_get_the_slack_fallback_with_bounds_kept():
    proj = Projector(2, lower=[-1.0, -1.0], upper=[1.0, 1.0])
    # u_1 <= -2 contradicts the bound u_1 >= -1.
    result = proj.project(np.array([0.5, 0.5]), np.array([[1.0, 0.0]]), np.array([-2.0]))
    assert not result.feasible
    assert result.fallback == "slack"
    assert list(result.violated) == [0]
    np.testing.assert_allclose(result.u, [-1.0, 0.5], atol=1e-6)


def test_contradicting_conditions_without_bounds():
    G = np.array([[1.0], [-1.0]])
    g = np.array([-1.0, -1.0])  # u <= -1 and u >= 1
    result = Projector(1).project(np.array([5.0]), G, g)
    assert not result.feasible and result.fallback is not None
    assert np.isfinite(result.u).all()
    np.testing.assert_allclose(result.u, [0.0], atol=1e-5)  # least violation of both


def test_wrong_point_from_backend_is_rejected(monkeypatch):
    import safe_envs.control.projection as projection

    calls = []

    def lying_solver(H, f, A, b, lower=None, upper=None, solver="daqp"):
        # Reports success with a wrong point first (as some backends do under defaults).
        calls.append(A.shape)
        if len(calls) == 1:
            return np.array([100.0, 100.0]), "optimal"
        return solve_dense_qp(H, f, A, b, lower, upper, solver)

    monkeypatch.setattr(projection, "solve_dense_qp", lying_solver)
    proj = Projector(2, analytic=False)
    proj.second_opinion = None
    result = proj.project(np.array([2.0, 2.0]), np.array([[1.0, 0.0]]), np.array([1.0]))
    assert "rejected" in result.solver_status
    assert result.fallback == "slack" and not result.feasible
    # The slack QP (a correct solve here) still returns the right point.
    np.testing.assert_allclose(result.u, [1.0, 2.0], atol=1e-6)


def test_a_rejected_point_gets_a_second_opinion(monkeypatch):
    import safe_envs.control.projection as projection

    solvers = []

    def lying_daqp(H, f, A, b, lower=None, upper=None, solver="daqp"):
        solvers.append(solver)
        if solver == "daqp":
            return np.array([100.0, 100.0]), "optimal"
        return solve_dense_qp(H, f, A, b, lower, upper, solver)

    monkeypatch.setattr(projection, "solve_dense_qp", lying_daqp)
    result = Projector(2, analytic=False).project(
        np.array([2.0, 2.0]), np.array([[1.0, 0.0]]), np.array([1.0])
    )
    assert solvers == ["daqp", "quadprog"]
    assert result.path == "qp" and result.feasible and result.solver == "quadprog"
    assert result.solver_status.startswith("optimal; rejected: ")
    np.testing.assert_allclose(result.u, [1.0, 2.0], atol=1e-9)


def test_second_opinions():
    assert Projector(2).second_opinion == "quadprog"  # the dev extra installs quadprog
    assert Projector(2, solver="quadprog").second_opinion == "daqp"


def test_raising_backend_falls_back_to_least_squares(monkeypatch):
    import safe_envs.control.projection as projection

    def broken(*args, **kwargs):
        raise RuntimeError("backend crashed")

    monkeypatch.setattr(projection, "solve_dense_qp", broken)
    result = Projector(2, analytic=False).project(
        np.array([2.0, 2.0]), np.array([[1.0, 0.0]]), np.array([1.0])
    )
    assert result.fallback == "least_squares"
    assert "backend crashed" in result.solver_status
    assert np.isfinite(result.u).all()
    np.testing.assert_allclose(result.u[0], 1.0, atol=1e-9)


def test_unknown_backend_is_a_construction_error():
    with pytest.raises(ValueError, match="not installed"):
        Projector(1, solver="no_such_solver")


def test_nan_or_inf_conditions_raise_value_error():
    proj = Projector(2)
    for G, g in (
        (np.array([[np.nan, 0.0]]), np.array([1.0])),
        (np.array([[1.0, 0.0]]), np.array([-np.inf])),
    ):
        with pytest.raises(ValueError, match="NaN or inf"):
            proj.project(np.zeros(2), G, g)


def test_badly_scaled_rows_are_solved():
    # A feasible set described by rows of very different norms (tiny CBF input gains).
    G = np.array([[1e-9, 1e-9], [1.0, -1.0], [-1e6, 0.0]])
    g = np.array([-1e-9, 0.5, 1e6])
    result = Projector(2, analytic=False).project(np.array([3.0, 3.0]), G, g)
    assert result.feasible and result.path == "qp"
    np.testing.assert_allclose(G @ result.u <= g + 1e-9 * (1 + np.abs(g)), True)


def test_least_squares_fallback_keeps_fixed_inputs_and_moves_least(monkeypatch):
    import safe_envs.control.projection as projection

    def broken(*args, **kwargs):
        raise RuntimeError("backend crashed")

    monkeypatch.setattr(projection, "solve_dense_qp", broken)
    # u_2 is fixed by equal bounds; the condition u_1 <= -3 is satisfiable with u_1 alone.
    proj = Projector(3, lower=[-10, 2, -10], upper=[10, 2, 10], analytic=False)
    result = proj.project(np.array([5.0, 0.0, 3.0]), np.array([[1.0, 0.0, 0.0]]), np.array([-3.0]))
    assert result.fallback == "least_squares"
    np.testing.assert_allclose(result.u, [-3.0, 2.0, 3.0], atol=1e-9)
    assert result.feasible and result.violated.size == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"weights": np.zeros((2, 2))}, "invertible"),
        ({"weights": np.eye(3)}, "matrix"),
        ({"lower": [1.0, 1.0], "upper": [0.0, 0.0]}, "lower <= upper"),
        ({"lower": [np.nan, 0.0]}, "NaN"),
    ],
)
def test_bad_projector_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Projector(2, **kwargs)


def test_a_missing_backend_is_one_exception_kind_wherever_it_is_found():
    """Projector (at construction) and the qpsolvers call (at a solve) raise SolverNotFound,
    which is also the ValueError / ImportError each raised before."""
    from safe_envs.control import SafeEnvsError, SolverNotFound
    from safe_envs.control.qp import solve_dense_qp

    with pytest.raises(SolverNotFound, match="come with safe-envs") as caught:
        Projector(2, solver="nope")
    assert isinstance(caught.value, ValueError) and isinstance(caught.value, SafeEnvsError)
    with pytest.raises(SolverNotFound) as caught:
        solve_dense_qp(np.eye(2), np.zeros(2), np.eye(2), np.ones(2), solver="nope")
    assert isinstance(caught.value, ImportError)
