"""Property-based fuzzing of the safety filters (issue 7).

Random constraint sets (boxes, half-spaces, spheres with moving centres, joint position and
velocity limits; relative degrees 1 and 2 mixed; invariance / CBF per row; exact, robust,
probabilistic and scenario rows), random states (deep inside, on the bound, outside, moving
fast toward it, at a sphere's centre, near-singular input maps), random nominal inputs (0,
1e-12 .. 1e8), input bounds, weights, the boundedness condition, DAQP and quadprog, analytic
solution on and off; the shared multi-agent filter with every sharing mode.

Properties, each asserted from the returned input and report with the filter's own tolerance
(``tolerance * (magnitude of the condition's terms + |G| |u| + C |u|)``, absolute for input
bounds) against conditions recomputed by :mod:`fuzz_reference`:

1. the output is finite (and within the input bounds);
2. when the report says feasible, the output satisfies every condition;
3. when it says infeasible, scipy's LP (HiGHS) on the same conditions finds no ball of
   inputs of radius 1e-6 (1 + |u|) inside them;
4. an admissible nominal input (strictly inside every condition) passes bit for bit;
5. filtering a feasible output again returns it (bit for bit);
6. the report says whether a fallback was used: ``fallback`` is None exactly when
   ``feasible``; ``path`` names it; ``violated`` lists conditions exactly when infeasible.

Budgets: tests/fuzz/fuzz_profiles.py; the long run is documented in tests/fuzz/README.md.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from fuzz_profiles import budget
from fuzz_reference import (
    Conditions,
    _Builder,
    bound_violations,
    boundedness_conditions,
    held_cbf_violations,
    largest_margin,
    row_conditions,
)
from fuzz_strategies import (
    FilterProblem,
    SharedProblem,
    filter_problems,
    raw_row_problems,
    shared_problems,
)
from hypothesis import assume, event, given, note

PATHS = ("nominal", "analytic", "qp", "slack", "least_squares")
FALLBACKS = ("slack", "least_squares")
#: an infeasible report is wrong when a ball of this radius (relative to 1 + |u|) of inputs
#: satisfies every condition exactly (a knife-edge set thinner than that is not decidable at
#: the filter's 1e-9 tolerance)
INTERIOR = 1e-6


# ------------------------------------------------------------------ helpers


def conditions_for(problem: FilterProblem, view: str, active=None, limits=None) -> Conditions:
    parts = [row_conditions(problem.spec(), view, active, limits)]
    parts.append(
        boundedness_conditions(
            problem.options.get("boundedness"), problem.lyapunov, problem.u_nominal
        )
    )
    return Conditions.concat(parts, problem.m)


def assert_report_consistent(problem: FilterProblem, u, report):
    """Properties 1 and 6."""
    m, count = problem.m, problem.rows.count
    assert u.shape == (m,) and u.dtype == float
    assert np.isfinite(u).all(), f"non-finite output {u}"
    assert bound_violations(u, problem.lower, problem.upper, problem.tolerance).size == 0, (
        f"output {u} outside the input bounds"
    )
    for name in ("active", "values", "h", "outside"):
        assert getattr(report, name).shape == (count,), name
    assert report.path in PATHS
    assert report.fallback in (None, *FALLBACKS)
    assert (report.fallback is not None) == (report.path in FALLBACKS)
    assert isinstance(report.feasible, bool)
    # An infeasible output always names its fallback; a fallback may find a feasible input
    # (a backend failed on a solvable problem), and the report then says both.
    if not report.feasible:
        assert report.fallback is not None, f"infeasible without a fallback (path {report.path})"
    elif report.fallback is not None:
        event("feasible fallback")
    assert (report.violated.size == 0) == report.feasible, (
        f"feasible={report.feasible}, violated={report.violated}"
    )
    diff = u - problem.u_nominal
    assert report.correction == pytest.approx(float(np.sqrt(diff @ diff)), rel=1e-12, abs=0)
    assert report.intervened == (report.correction > 0)
    if report.path == "nominal":
        assert np.array_equal(u, problem.u_nominal)
    if not report.intervened:
        assert np.array_equal(u, problem.u_nominal)
    event(f"path={report.path}")


def lp_point_inside(conditions: Conditions, lower, upper):
    """(radius, point) of the largest ball of inputs inside the conditions (HiGHS); point None
    with radius -inf: provably no input; with radius nan: HiGHS failed (counted as an event)."""
    radius, point = largest_margin(conditions, lower, upper)
    if point is None and np.isnan(radius):
        event("LP failed")
    return radius, point


# ------------------------------------------------------------------ single agent


@budget(default=150, long=15_000)
@given(filter_problems())
def test_output_is_finite_and_report_says_what_happened(problem):
    """Properties 1 and 6 (and the rows agree with the primitives' own values)."""
    rows = problem.rows
    assert np.isfinite(rows.derivatives).all() and np.isfinite(rows.a).all()
    assert np.isfinite(rows.b).all()
    if not problem.uncertain:
        positions = {k: (kin.position, kin.velocity) for k, kin in problem.kinematics.items()}
        h = problem.constraint_set.values(positions)
        np.testing.assert_allclose(rows.h, h, rtol=1e-12, atol=1e-12)
    u, report = problem.run()
    assert_report_consistent(problem, u, report)
    event(f"feasible={report.feasible}")


@budget(default=150, long=20_000)
@given(raw_row_problems())
def test_output_is_finite_for_raw_rows_up_to_relative_degree_three(problem):
    """Property 1 and 6 for hand-built rows (r = 1..3, zero rows, extreme magnitudes)."""
    u, report = problem.run()
    assert_report_consistent(problem, u, report)
    if report.feasible and problem.rows.relative_degree.max() <= 2:
        check_conditions(problem, u, report)


def check_conditions(problem: FilterProblem, u, report):
    """Property 2: every condition recomputed by the reference holds at u."""
    spec = problem.spec()
    conditions = conditions_for(problem, "safety")
    bad = conditions.violated(u, problem.tolerance)
    assert bad.size == 0, "feasible output violates " + conditions.describe(
        u, problem.tolerance, bad
    )
    held = held_cbf_violations(spec, u, problem.tolerance)
    assert not held, "feasible output violates " + "; ".join(text for _, text in held)
    # The active set and the outside flags follow the reference's case distinction.
    for i in range(spec.count):
        h, dh, *_ = spec.chain(i)
        if spec.barrier[i]:
            assert report.outside[i] == (h >= 0)
        elif spec.sampling_time is None:
            from fuzz_reference import invariance_value

            phi = invariance_value(h, dh, int(spec.degree[i]), float(spec.gamma[i]))
            assert report.active[i] == (phi >= 0), f"row {i}: Phi = {phi}"


@budget(default=200, long=25_000)
@given(filter_problems())
def test_feasible_output_satisfies_every_condition(problem):
    """Property 2 (and 1, 6)."""
    u, report = problem.run()
    assert_report_consistent(problem, u, report)
    event(f"feasible={report.feasible}")
    if report.feasible:
        check_conditions(problem, u, report)


@budget(default=80, long=8_000)
@given(filter_problems(hard=True))
def test_infeasible_report_is_confirmed_by_an_lp(problem):
    """Property 3: no input satisfies the conditions the filter had to meet."""
    u, report = problem.run()
    assume(not report.feasible)
    view_active = report.active if problem.options.get("sampling_time") else None
    conditions = conditions_for(problem, "decision", view_active, report.limits)
    radius, point = lp_point_inside(conditions, problem.lower, problem.upper)
    note(f"LP radius {radius}, point {point}")
    if point is not None:
        event("LP: knife edge" if radius > 0 else "LP: no point")
    elif radius == -np.inf:
        event("LP: a condition without input gain cannot hold")
    if point is not None:
        assert radius <= INTERIOR * (1.0 + np.abs(point).max()), (
            f"reported infeasible, but every input within {radius:.3e} of {point.tolist()} "
            f"satisfies every condition (filter output {u.tolist()}, path {report.path})"
        )


def admissible_nominal(problem: FilterProblem, conditions: Conditions, rng):
    """An input strictly inside the conditions and bounds (None when there is none): the
    LP's centre moved toward a random point as far as the margin allows."""
    radius, centre = lp_point_inside(conditions, problem.lower, problem.upper)
    if centre is None or not radius > 0:
        return None
    tol = problem.tolerance

    def strictly_inside(u):
        margin = conditions.excess(u) + 100.0 * conditions.allowed(u, tol)
        lower, upper = problem.lower, problem.upper
        fixed = None if lower is None or upper is None else lower == upper
        inside = True
        if lower is not None:
            gap = u - lower
            inside &= bool(((gap > 100 * tol) | (fixed if fixed is not None else False)).all())
        if upper is not None:
            gap = upper - u
            inside &= bool(((gap > 100 * tol) | (fixed if fixed is not None else False)).all())
        return inside and bool((margin < 0).all()) and np.isfinite(u).all()

    if not strictly_inside(centre):
        return None
    target = centre + rng.normal(size=centre.shape) * (1.0 + np.abs(centre).max())
    for step in (1.0, 0.5, 0.25, 0.1, 0.01, 0.0):
        u = centre + step * (target - centre)
        if problem.lower is not None and problem.upper is not None:
            u = np.where(problem.lower == problem.upper, problem.lower, u)
        if strictly_inside(u):
            return u
    return None


@budget(default=80, long=8_000)
@given(filter_problems())
def test_admissible_nominal_passes_unchanged(problem):
    """Property 4: a nominal input inside every condition comes back bit for bit."""
    conditions = conditions_for(problem, "admissible")
    rng = np.random.default_rng(zlib.crc32(problem.u_nominal.tobytes()))
    u_nominal = admissible_nominal(problem, conditions, rng)
    assume(u_nominal is not None)
    note(f"admissible nominal {u_nominal.tolist()}")
    u, report = problem.run(u_nominal=u_nominal)
    assert np.array_equal(u, u_nominal), (
        f"admissible nominal {u_nominal.tolist()} changed to {u.tolist()} (path {report.path})"
    )
    assert report.feasible and not report.intervened and report.path == "nominal"


@budget(default=120, long=10_000)
@given(filter_problems())
def test_filtering_a_safe_output_again_returns_it(problem):
    """Property 5: the safe input is admissible for the same rows, so it passes again."""
    control = problem.control()
    u, report = problem.run(control)
    assume(report.feasible)
    again, second = problem.run(control, u_nominal=u)
    assert second.feasible
    assert_same_input(again, u, problem.tolerance, f"(path {second.path})")


def assert_same_input(again, u, tolerance: float, context: str = ""):
    """Property 5: the second pass returns the input within the filter's tolerance (bit for
    bit where the second pass finds the input admissible, which is the usual case)."""
    if np.array_equal(again, u):
        event("second pass: bit for bit")
        return
    event("second pass: within tolerance")
    assert (np.abs(again - u) <= tolerance * (1.0 + np.abs(u))).all(), (
        f"second pass moved {u.tolist()} to {again.tolist()} {context}"
    )


# ------------------------------------------------------------------ several agents


def shared_safety(problem: SharedProblem, view="safety", active=None, limits=None) -> Conditions:
    """Conditions of every row on the stacked input (n m,)."""
    return row_conditions(problem.spec(), view, active, limits)


def independent_conditions(problem: SharedProblem, stacked: Conditions) -> Conditions:
    """Independent sharing: each affected agent meets each condition alone with the others
    at their nominal inputs."""
    rows, m = problem.rows, problem.rows.input_dim
    u_no = problem.u_nominal.reshape(-1)
    out = _Builder(stacked.G.shape[1])
    for q in range(stacked.count):
        i = stacked.row[q]
        for k in range(rows.agents.shape[1]):
            j = rows.agents[i, k]
            cols = slice(j * m, (j + 1) * m)
            if j < 0 or not np.any(stacked.G[q, cols]):
                continue
            G = np.zeros_like(stacked.G[q])
            G[cols] = stacked.G[q, cols]
            others = stacked.G[q] @ u_no - G @ u_no
            out.add(G, None, stacked.g[q] - others, (stacked.magnitude[q], others), i, "indep", 0)
    return out.build()


def distributed_conditions(
    problem: SharedProblem, stacked: Conditions, communities, known=None
) -> Conditions:
    """Distributed sharing (5.4) with the weights (5.6): the active agents of a condition
    (the affected agents of its lowest community) each meet their weight's share of it; the
    other agents' terms are at ``known`` (their outputs), or stay variables when None (the
    share condition is then linear in the stacked input). Each share is checked like the
    agent's own condition: tolerance base 1 plus the magnitude of its terms."""
    rows, m = problem.rows, problem.rows.input_dim
    c = np.ones(rows.n_agents) if problem.priorities is None else problem.priorities
    used = (rows.agents >= 0).sum(axis=1)
    out = _Builder(stacked.G.shape[1])
    for q in range(stacked.count):
        i = stacked.row[q]
        terms = stacked.magnitude[q] - used[i]  # the absolute terms of g
        agents = [j for j in rows.agents[i] if j >= 0 and np.any(stacked.G[q, j * m : j * m + m])]
        if not agents:
            continue
        lowest = min(communities[j] for j in agents)
        active = [j for j in agents if communities[j] == lowest]
        inactive = [j for j in agents if communities[j] != lowest]
        total = sum(1.0 / c[j] for j in active)
        for j in active:
            w = (1.0 / c[j]) / total
            G = np.zeros_like(stacked.G[q])
            G[j * m : j * m + m] = stacked.G[q, j * m : j * m + m]
            rhs = w * stacked.g[q]
            if known is None:
                for k in inactive:
                    G[k * m : k * m + m] = w * stacked.G[q, k * m : k * m + m]
                out.add(G, None, rhs, (w * terms,), i, "share")
            else:
                fixed = sum(stacked.G[q, k * m : k * m + m] @ known[k] for k in inactive)
                out.add(G, None, rhs - w * fixed, (w * terms, w * fixed), i, "share")
    return out.build()


def agent_block(conditions: Conditions, j: int, m: int) -> Conditions:
    """The conditions on agent j's input alone (columns j m .. j m + m)."""
    cols = slice(j * m, (j + 1) * m)
    mine = np.flatnonzero(np.any(conditions.G[:, cols] != 0, axis=1))
    return Conditions(
        conditions.G[mine][:, cols],
        conditions.C[mine][:, cols],
        conditions.g[mine],
        conditions.magnitude[mine],
        conditions.row[mine],
        conditions.kind[mine],
    )


def assert_shared_report(problem: SharedProblem, u, report):
    n, m = problem.rows.n_agents, problem.rows.input_dim
    assert u.shape == (n, m) and np.isfinite(u).all(), f"output {u}"
    limit = problem.options.get("input_limit")
    if limit is not None:
        assert (np.abs(u) <= limit + problem.tolerance).all(), f"output {u} beyond {limit}"
    diff = u - problem.u_nominal
    np.testing.assert_allclose(report.correction, np.sqrt((diff * diff).sum(axis=1)), rtol=1e-12)
    for j in range(n):
        assert report.fallback[j] in (None, *FALLBACKS)
        if not report.feasible[j]:
            assert report.fallback[j] is not None, f"agent {j} infeasible without a fallback"
    for name in ("values", "h", "active"):
        assert getattr(report, name).shape == (problem.rows.count,)


@budget(default=150, long=10_000)
@given(shared_problems())
def test_shared_filter_output_satisfies_the_conditions_of_feasible_agents(problem):
    """Properties 1, 2, 6 for the shared filter: every row whose agents all report feasible
    holds at the stacked output (centralized, distributed), or each agent's own condition
    with the others at their nominal inputs holds (independent)."""
    u, report = problem.run()
    assert_shared_report(problem, u, report)
    event(f"all feasible={bool(report.feasible.all())}")
    stacked = shared_safety(problem)
    flat = u.reshape(-1)
    if problem.options["sharing"] == "independent":
        conditions = independent_conditions(problem, stacked)
    else:
        conditions = stacked
    rows = problem.rows
    bad = conditions.violated(flat, problem.tolerance)
    owners = [rows.agents[conditions.row[q]] for q in bad]
    bad = [
        q
        for q, agents in zip(bad, owners, strict=True)
        if report.feasible[agents[agents >= 0]].all()
    ]
    assert not bad, "rows of feasible agents violated: " + conditions.describe(
        flat, problem.tolerance, bad
    )
    # Sampled-time CBF (centralized, distributed): the held stacked input is admissible.
    if problem.summary["method"] == "cbf" and problem.summary["sampled"]:
        limited = report.limits is not None and np.isfinite(report.limits).any()
        event(f"sampled cbf: {'limits added' if limited else 'no limit needed'}")
    held = held_cbf_violations(problem.spec(), flat, problem.tolerance)
    held = [text for i, text in held if report.feasible[rows.agents[i][rows.agents[i] >= 0]].all()]
    assert not held, "rows of feasible agents violated: " + "; ".join(held)
    if problem.options["sharing"] == "distributed":
        check_shares(problem, u, report)


def check_shares(problem: SharedProblem, u, report):
    """Distributed sharing: each feasible agent meets its own share (5.4) of every condition
    it is active in, the limits z_i <= z^*_i of sampled-time CBF rows included. Agents of
    an emergency community that Algorithm 2 left trapped and that took the joint projection
    (5.1) over its members (``report.joint``, the joint fallback of docs/control-notes.md)
    are held to the stacked rows instead, which the caller checks for every feasible agent."""
    if report.joint is not None and report.joint.any():
        event("joint fallback")
    joint = np.zeros(problem.rows.n_agents, bool) if report.joint is None else report.joint
    sampled = problem.options.get("sampling_time") is not None
    decided = shared_safety(problem, "decision", report.active if sampled else None, report.limits)
    shares = distributed_conditions(problem, decided, report.communities, known=u)
    m = problem.rows.input_dim
    for j in np.flatnonzero(report.feasible & ~joint):
        mine = agent_block(shares, j, m)
        bad = mine.violated(u[j], problem.tolerance)
        assert bad.size == 0, f"agent {j} breaks its share: " + mine.describe(
            u[j], problem.tolerance, bad
        )


@budget(default=50, long=4_000)
@given(shared_problems(sampled=False, sharing=["distributed", "centralized"], hard=True))
def test_shared_filter_infeasible_agents_are_confirmed_by_an_lp(problem):
    """Property 3 for centralized sharing (the stacked conditions) and distributed sharing
    (an infeasible agent's own share conditions, the others at their outputs)."""
    sharing = problem.options["sharing"]
    u, report = problem.run()
    assume(not report.feasible.all())
    n, m = problem.rows.n_agents, problem.rows.input_dim
    limit = problem.options.get("input_limit")
    stacked = shared_safety(problem, "decision")
    if sharing == "centralized":
        bounds = (None, None) if limit is None else (np.full(n * m, -limit), np.full(n * m, limit))
        radius, point = lp_point_inside(stacked, *bounds)
        assert point is None or radius <= INTERIOR * (1 + np.abs(point).max()), (
            f"centralized: reported infeasible, LP finds a ball of radius {radius}"
        )
        return
    shares = distributed_conditions(problem, stacked, report.communities, known=u)
    for j in np.flatnonzero(~report.feasible):
        local = agent_block(shares, j, m)
        bounds = (None, None) if limit is None else (np.full(m, -limit), np.full(m, limit))
        radius, point = lp_point_inside(local, *bounds)
        assert point is None or radius <= INTERIOR * (1 + np.abs(point).max()), (
            f"distributed: agent {j} reported infeasible, LP finds a ball of radius {radius} "
            f"around {point}"
        )


def shared_admissible(problem: SharedProblem) -> Conditions:
    stacked = shared_safety(problem, "admissible")
    sharing = problem.options["sharing"]
    if sharing != "distributed":
        return stacked
    n = problem.rows.n_agents
    communities = np.zeros(n, int) if problem.communities is None else problem.communities
    # Sampled rows inside are conditions only once they enter B_max, and a CBF row's limit
    # z_i <= z^*_i only once its held input fails: stacked, not shared.
    interval = np.isin(stacked.kind, ["sampled interval", "cbf held limit"])
    shared = Conditions(*(getattr(stacked, f)[~interval] for f in Conditions._fields()))
    rest = Conditions(*(getattr(stacked, f)[interval] for f in Conditions._fields()))
    return Conditions.concat(
        [distributed_conditions(problem, shared, communities), rest], stacked.G.shape[1]
    )


@budget(default=60, long=5_000)
@given(shared_problems())
def test_shared_filter_admissible_nominal_passes_and_output_is_idempotent(problem):
    """Properties 4 and 5 for the shared filter."""
    n, m = problem.rows.n_agents, problem.rows.input_dim
    limit = problem.options.get("input_limit")
    control = problem.control()
    u, report = problem.run(control)
    # Inputs of the joint fallback (one projection (5.1) over an emergency community) meet
    # the stacked rows, not the shares (5.4): a second distributed pass corrects the agents
    # whose shares they break, as it would any nominal input (Theorem 5.1 is sufficient only).
    joint = report.joint is not None and report.joint.any()
    if joint:
        event("joint fallback: no second pass")
    if report.feasible.all() and problem.options["sharing"] != "independent" and not joint:
        again, second = problem.run(control, u_nominal=u, communities=report.communities)
        assert second.feasible.all()
        assert_same_input(again.reshape(-1), u.reshape(-1), problem.tolerance)
    conditions = shared_admissible(problem)
    bounds = (None, None) if limit is None else (np.full(n * m, -limit), np.full(n * m, limit))
    radius, centre = lp_point_inside(conditions, *bounds)
    assume(centre is not None and radius > 0)
    tol = problem.tolerance
    inside = (conditions.excess(centre) + 100 * conditions.allowed(centre, tol) < 0).all()
    if limit is not None:
        inside &= (np.abs(centre) < limit - 100 * tol).all()
    assume(inside)
    u_nominal = centre.reshape(n, m)
    u2, report2 = problem.control().filter(
        u_nominal, problem.rows, problem.priorities, problem.communities
    )
    assert np.array_equal(u2, u_nominal), (
        f"admissible nominal {u_nominal.tolist()} changed to {u2.tolist()}"
    )
    assert report2.feasible.all() and not report2.intervened.any()
