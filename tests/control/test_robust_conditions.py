"""Robust / probabilistic / scenario conditions of ch. 4 at the filter's output.

* The projection with |u| terms (Corollary 4.2.1): G u + C |u| <= g holds at the result and
  the result is the global optimum, checked against brute force over the sign orthants
  (quadprog through qpsolvers, independent of the DAQP path the library uses).
* Theorem 4.2 (robust invariance control): at the filter's input, every sampled instance of
  the uncertainty satisfies the bound the proof enforces, a_true u + b_true <= z_c with z_c
  from (3.16) on the robust chain h^(k) + Delta_h^(k),max; in addition Phi_true <= Phi_rob
  (Theorem 4.1), and whenever the instance's own Phi_true >= 0 its own invariance condition
  a_true u + b_true <= z_c,true holds (z_c on the robust chain is never above z_c,true then).
* Theorem 4.3 (robust CBF control): inside the robust admissible set every sampled instance
  satisfies its own CBF condition B'_true(u) <= mu / B_true (r = 1 and r = 2).
* Sampled-time control with uncertain rows; a short closed loop of the sec. 4.5 system.
* Theorem 4.10: exact, bounded and scenario rows with invariance and CBF rows in one QP.

Tolerances: conditions at 1e-8 relative to the magnitude of their terms
(1 + |rhs| + |a| |u| + |b|); optimal costs within a relative 1e-6 (the lifted problem, used for
more than 4 columns with |u| terms, is exact up to a relative 1e-9 regularization; DAQP and
quadprog solve to ~1e-10).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st
from uncertain_instances import shifted_sphere_rows

from safe_envs.control import (
    Box,
    ConstraintSet,
    CorrectiveControl,
    Kinematics,
    Projector,
    Spheres,
    corrective_pseudo_input,
    invariance_function,
)
from safe_envs.control.satisfaction import Bounded, Scenarios

GAMMA = -50.0  # Table 4.1
R = 2.0  # r_x + r_i of (4.29)
RHO = 0.5  # r_max of Table 4.1
TOL = 1e-8


# ----------------------------------------------------------------------------------------------
# projection with |u| terms


def orthant_optimum(hessian, u_nominal, G, g, C):
    """Global minimum of (u - u_no)^T H (u - u_no) s.t. G u + C |u| <= g, by brute force:
    in the orthant of a sign vector sigma, |u| = sigma o u is linear, so the problem is a QP
    there; the best orthant optimum is the global one. Returns (u, cost) or (None, inf)."""
    m = u_nominal.shape[0]
    best, best_cost = None, np.inf
    for signs in itertools.product((-1.0, 1.0), repeat=m):
        sigma = np.array(signs)
        A = np.vstack((G + C * sigma, -np.diag(sigma)))
        b = np.concatenate((g, np.zeros(m)))
        for solver in ("quadprog", "daqp"):  # quadprog gives up on some degenerate orthants
            u = qpsolvers.solve_qp(hessian, -hessian @ u_nominal, A, b, solver=solver)
            if u is not None:
                break
        if u is None or (A @ u - b > 1e-9 * (1 + np.abs(b) + np.abs(A) @ np.abs(u))).any():
            continue
        cost = float((u - u_nominal) @ hessian @ (u - u_nominal))
        if cost < best_cost:
            best, best_cost = u, cost
    return best, best_cost


@st.composite
def robust_problems(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    m = draw(st.integers(2, 5))
    n = draw(st.integers(1, 6))
    zero_columns = draw(st.lists(st.booleans(), min_size=m, max_size=m))
    weighted = draw(st.booleans())
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, m)) * rng.uniform(0.1, 3.0, size=(n, 1))
    C = rng.uniform(0.0, 1.0, size=(n, m)) * (rng.uniform(size=(n, m)) < 0.7)
    C[:, np.array(zero_columns)] = 0.0
    u_feasible = rng.normal(size=m) * 2.0
    g = G @ u_feasible + C @ np.abs(u_feasible) + rng.uniform(0.0, 2.0, size=n)
    u_nominal = rng.normal(size=m) * 10.0
    W = None
    if weighted:  # a well-conditioned weighting W = Q diag(s), (3.33)
        Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
        W = Q * rng.uniform(0.3, 3.0, size=m)
    return G, g, C, u_nominal, W


def residual_tolerance(G, g, C, u):
    return TOL * (1.0 + np.abs(g) + np.abs(G) @ np.abs(u) + C @ np.abs(u))


@settings(max_examples=150, deadline=None)
@given(robust_problems())
def test_projection_with_abs_terms_is_feasible_and_globally_optimal(problem):
    G, g, C, u_nominal, W = problem
    projector = Projector(len(u_nominal), weights=W)
    result = projector.project(u_nominal, G, g, abs_gain=C)
    u = result.u
    assert result.feasible
    assert np.isfinite(u).all()
    assert (G @ u + C @ np.abs(u) - g <= residual_tolerance(G, g, C, u)).all()
    hessian = projector.hessian
    reference, best = orthant_optimum(hessian, u_nominal, G, g, C)
    assert reference is not None
    cost = float((u - u_nominal) @ hessian @ (u - u_nominal))
    assert cost <= best * (1.0 + 1e-6) + 1e-9
    # strictly convex: the minimizer is unique
    scale = 1.0 + np.abs(reference).max()
    np.testing.assert_allclose(u, reference, atol=1e-4 * scale)


@settings(max_examples=100, deadline=None)
@given(robust_problems())
def test_projection_with_abs_terms_passes_admissible_nominal_unchanged(problem):
    G, _, C, u_nominal, W = problem
    g = G @ u_nominal + C @ np.abs(u_nominal) + 0.1
    result = Projector(len(u_nominal), weights=W).project(u_nominal, G, g, abs_gain=C)
    assert result.path == "nominal" and result.feasible
    assert np.array_equal(result.u, u_nominal)


@pytest.mark.parametrize(
    ("dims", "method"), [((3, 4), "_project_enumerated"), ((5, 6), "_project_lifted")]
)
def test_projection_with_strong_abs_terms_on_every_column(dims, method, monkeypatch):
    """Large C on every column, so the sign-fixed relaxations rarely settle: up to 4 such
    columns the conditions are enumerated over the sign vectors, beyond that the problem is
    lifted to (u, s). Both paths must be used here and reach the brute-force optimum."""
    calls = []
    original = getattr(Projector, method)

    def spy(self, *args, **kwargs):
        calls.append(method)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Projector, method, spy)
    rng = np.random.default_rng(dims[0])
    for _ in range(30):
        m = int(rng.integers(dims[0], dims[1] + 1))
        n = int(rng.integers(2, 7))
        G = rng.normal(size=(n, m))
        C = rng.uniform(0.2, 1.5, size=(n, m))
        u_feasible = rng.normal(size=m) * 0.5
        g = G @ u_feasible + C @ np.abs(u_feasible) + rng.uniform(0.0, 1.0, size=n)
        u_nominal = rng.normal(size=m) * 5.0
        result = Projector(m).project(u_nominal, G, g, abs_gain=C)
        assert result.feasible
        u = result.u
        assert (G @ u + C @ np.abs(u) - g <= residual_tolerance(G, g, C, u)).all()
        _, best = orthant_optimum(np.eye(m), u_nominal, G, g, C)
        assert (u - u_nominal) @ (u - u_nominal) <= best * (1.0 + 1e-6) + 1e-9
    assert len(calls) >= 15


def test_projection_with_abs_terms_on_kinks():
    """u_no = (1, 0), condition u_1 + 2 |u_2| <= -1: the optimum (-1, 0) lies on the kink
    u_2 = 0 (|u_2| only costs)."""
    G = np.array([[1.0, 0.0]])
    C = np.array([[0.0, 2.0]])
    result = Projector(2).project(np.array([1.0, 0.0]), G, np.array([-1.0]), abs_gain=C)
    assert result.feasible
    np.testing.assert_allclose(result.u, [-1.0, 0.0], atol=1e-7)
    # 1-norm-like cone: u_1 + |u_2| <= 0 and -u_1 + |u_2| <= 0 leave only u = (0, 0) on the
    # u_2 axis; from u_no = (0, 3) the optimum is (0, 0).
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    C = np.array([[0.0, 1.0], [0.0, 1.0]])
    result = Projector(2).project(np.array([0.0, 3.0]), G, np.zeros(2), abs_gain=C)
    assert result.feasible
    np.testing.assert_allclose(result.u, [0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("bounds", [None, (-np.ones(3), np.ones(3))])
def test_infeasible_projection_with_abs_terms_falls_back_finitely(bounds):
    """u_1 + |u_2| <= -1 and -u_1 + |u_3| <= -1 contradict (their sum: |u_2| + |u_3| <= -2)."""
    G = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    lower, upper = bounds if bounds else (None, None)
    projector = Projector(3, lower=lower, upper=upper)
    result = projector.project(np.array([0.5, -2.0, 3.0]), G, np.array([-1.0, -1.0]), C)
    assert np.isfinite(result.u).all()
    assert not result.feasible
    assert result.fallback in ("slack", "least_squares")
    if bounds:
        assert projector.within_bounds(result.u)


# ----------------------------------------------------------------------------------------------
# the sec. 4.5 system: p'' = u in 2-D, two spheres h = (r_x + r_i) - ||p - c_i||


def instances(rng, n: int, count: int, radius: float, dim: int = 2):
    """Offsets ||Delta|| <= radius: half on the boundary, half uniform inside."""
    directions = rng.normal(size=(n, count, dim))
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)
    lengths = np.ones((n, count, 1))
    lengths[n // 2 :] = rng.uniform(size=(n - n // 2, count, 1)) ** (1.0 / dim)
    return directions * lengths * radius


def sec45_state(rng, order: int = 2, gap=(-0.05, 0.3), speed=(0.5, 4.0), gap_2=(-0.05, 1.5)):
    """p next to sphere 1 (distance R + rho + gap), approaching it; sphere 2 (distance
    R + rho + gap_2) within 115 deg of the direction to sphere 1; moving centres; u_nominal
    drives into sphere 1."""
    p = rng.normal(size=2)
    angle = rng.uniform(0, 2 * np.pi)
    n1 = np.array([np.cos(angle), np.sin(angle)])  # from c1 to p
    c1 = p - (R + RHO + rng.uniform(*gap)) * n1
    turn = angle + np.pi + rng.uniform(-2.0, 2.0)
    c2 = p + (R + RHO + rng.uniform(*gap_2)) * np.array([np.cos(turn), np.sin(turn)])
    velocities = rng.normal(size=(2, 2)) * 0.3
    accelerations = rng.normal(size=(2, 2)) * 0.3
    spheres = Spheres(
        np.vstack((c1, c2)),
        R,
        velocities=velocities,
        accelerations=accelerations,
        group="obstacles",
    )
    tangent = np.array([-n1[1], n1[0]])
    dp = velocities[0] - rng.uniform(*speed) * n1 + rng.normal() * 0.5 * tangent
    u_nominal = -30.0 * n1 + rng.normal(size=2)
    if order == 2:
        kin = Kinematics(p, dp, np.eye(2), np.zeros(2))
    else:  # p' = u: relative degree 1, u_nominal the velocity into the sphere
        kin = Kinematics(p, None, np.eye(2), np.zeros(2), order=1)
        u_nominal = u_nominal / 10.0
    return kin, spheres, u_nominal


def condition_tolerance(rhs, a, b, u):
    return TOL * (1.0 + np.abs(rhs) + np.abs(a) @ np.abs(u) + np.abs(b))


@pytest.mark.parametrize("order", [1, 2])
def test_robust_invariance_conditions_hold_for_every_sampled_instance(order):
    """Theorem 4.2 at the filter's input: with z_c from (3.16) on the robust chain (4.14)-
    (4.15), every sampled instance has a_true u + b_true <= z_c on the active rows; every
    instance has Phi_true <= Phi_rob (4.16); and an instance with Phi_true >= 0 satisfies its
    own invariance condition. The same checks fail for the nominal (non-robust) filter."""
    rng = np.random.default_rng(40 + order)
    control = CorrectiveControl(2, gamma=GAMMA)
    active_rows = nominal_failures = 0
    for _ in range(30):
        # r = 1: active only within the rho band (Phi_rob = h + rho)
        gap = (-0.05, 0.15) if order == 2 else (-0.3, 0.05)
        kin, spheres, u_nominal = sec45_state(rng, order, gap=gap, speed=(2.0, 6.0))
        cset = ConstraintSet([spheres])
        rows = cset.linearize(kin, {"obstacles": Bounded(RHO)})
        u, report = control.filter(u_nominal, rows)
        assert report.feasible and np.isfinite(u).all()
        U = rows.uncertainty
        robust = rows.derivatives + U.derivative_max
        gamma = np.full(rows.count, GAMMA)
        phi_rob = invariance_function(robust, rows.relative_degree, gamma)
        active = phi_rob >= 0
        np.testing.assert_array_equal(report.active, active)
        z_c = corrective_pseudo_input(phi_rob, robust, rows.relative_degree, gamma)
        active_rows += int(active.sum())

        chains, a_true, b_true = shifted_sphere_rows(kin, spheres, instances(rng, 400, 2, RHO))
        # the robust condition itself, as the filter stated it (4.17)
        robust_lhs = rows.a @ u + U.a_abs_max @ np.abs(u) + rows.b + U.b_max
        assert (robust_lhs[active] <= z_c[active] + TOL * (1 + np.abs(robust_lhs[active]))).all()
        z_true = np.einsum("nim,m->ni", a_true, u) + b_true
        tol = condition_tolerance(np.where(active, z_c, 0.0), rows.a, rows.b, u)
        assert (z_true[:, active] <= z_c[active] + tol[active]).all()
        phi_true = invariance_function(
            chains.reshape(-1, chains.shape[2]),
            np.tile(rows.relative_degree, 400),
            np.tile(gamma, 400),
        ).reshape(400, 2)
        assert (phi_true <= phi_rob + 1e-9 * (1 + np.abs(phi_rob))).all()
        # not vacuous: the input of the nominal (non-robust) filter breaks the own
        # invariance condition of some instance
        u_plain, _ = control.filter(u_nominal, cset.linearize(kin))
        z_plain = np.einsum("nim,m->ni", a_true, u_plain) + b_true
        broken = False
        for i in range(rows.count):
            own = phi_true[:, i] >= 0
            if own.any():
                assert active[i]
                z_own = corrective_pseudo_input(
                    phi_true[own, i],
                    chains[own, i],
                    np.full(own.sum(), rows.relative_degree[i]),
                    np.full(own.sum(), GAMMA),
                )
                assert (z_true[own, i] <= z_own + tol[i]).all()
                broken |= bool((z_plain[own, i] > z_own + tol[i]).any())
        nominal_failures += broken
    assert active_rows >= 20
    assert nominal_failures >= 10


def cbf_rate(chains, a, b, u, degree, mu, zeta_a, zeta_b):
    """(B', mu / B, scale) of the true rows from the formulas of barrier.py, y = -h:
    r = 1: B = -ln(y/(1+y)), B' = s (a u + b); r = 2: B = -ln(y/(1+y)) +
    zeta_a zeta_b y'^2 / (1 + zeta_b y'^2), B' = -s y' + kappa y'' with s = 1/(y (1 + y)),
    kappa = 2 zeta_a zeta_b y' / (1 + zeta_b y'^2)^2 and y'' = -(a u + b)."""
    y = -chains[..., 0]
    assert (y > 0).all()
    s = 1.0 / (y * (1.0 + y))
    pseudo = np.einsum("...m,m->...", a, u) + b
    magnitude = np.abs(a) @ np.abs(u) + np.abs(b)
    if degree == 1:
        barrier = np.log1p(1.0 / y)
        rate = s * pseudo
        scale = s * magnitude
    else:
        dy = -chains[..., 1]
        barrier = np.log1p(1.0 / y) + zeta_a * zeta_b * dy**2 / (1.0 + zeta_b * dy**2)
        kappa = 2.0 * zeta_a * zeta_b * dy / (1.0 + zeta_b * dy**2) ** 2
        rate = -s * dy - kappa * pseudo
        scale = np.abs(s * dy) + np.abs(kappa) * magnitude
    return rate, mu / barrier, scale + mu / barrier


@pytest.mark.parametrize("order", [1, 2])
def test_robust_cbf_conditions_hold_for_every_sampled_instance(order):
    """Theorem 4.3 / (4.18): for states in the robust admissible set (h + rho < 0), every
    sampled instance satisfies its own CBF condition B'_true(u) <= mu / B_true at the filter's
    input whenever the robust problem is feasible (the theorem's premise). Random mu, zeta_a,
    zeta_b. The robust r = 2 conditions are conservative (interval bounds), so a few states
    may be infeasible although an input satisfying every instance exists; those must still
    return a finite fallback input."""
    rng = np.random.default_rng(60 + order)
    feasible = corrected = 0
    for _ in range(30):
        kin, spheres, u_nominal = sec45_state(
            rng, order, gap=(0.02, 1.0), speed=(0.0, 3.0), gap_2=(0.02, 1.5)
        )
        mu = rng.uniform(1.0, 20.0)
        zeta_a, zeta_b = rng.uniform(0.2, 3.0, size=2)
        control = CorrectiveControl(
            2, method="cbf", gamma=GAMMA, mu=mu, zeta_a=zeta_a, zeta_b=zeta_b
        )
        rows = ConstraintSet([spheres]).linearize(kin, {"obstacles": Bounded(RHO)})
        assert (rows.h + rows.uncertainty.derivative_max[:, 0] < 0).all()
        u, report = control.filter(u_nominal, rows)
        assert np.isfinite(u).all()
        assert not report.outside.any()
        if not report.feasible:
            assert report.fallback in ("slack", "least_squares")
            continue
        feasible += 1
        corrected += report.intervened
        chains, a_true, b_true = shifted_sphere_rows(kin, spheres, instances(rng, 400, 2, RHO))
        rate, bound, scale = cbf_rate(chains, a_true, b_true, u, order, mu, zeta_a, zeta_b)
        assert (rate <= bound + TOL * (1.0 + scale)).all()
    assert feasible >= 26
    assert corrected >= 10  # the conditions shaped the input in many states


@pytest.mark.xfail(
    reason="known limit: robust r = 2 CBF conditions bound y, y' and h'' independently and can "
    "be empty in benign states (see safe_envs.control.barrier.uncertain_barrier_conditions)",
    strict=True,
)
def test_robust_cbf_accepts_an_input_that_satisfies_every_instance():
    """Tangential motion at 2 m/s, 5 cm outside the robust bound: u = 0 satisfies the CBF
    condition of every instance (margin > 2, checked on 20000 sampled instances), yet the
    robust conditions (4.18) admit no input at all (feasible False, slack fallback)."""
    kin = Kinematics([0.0, 0.0], [0.0, 2.0], np.eye(2))
    spheres = Spheres([[2.55, 0.0]], R, group="obstacles")
    chains, a_true, b_true = shifted_sphere_rows(
        kin, spheres, instances(np.random.default_rng(0), 20000, 1, RHO)
    )
    rate, bound, _ = cbf_rate(chains, a_true, b_true, np.zeros(2), 2, 10.0, 1.0, 1.0)
    assert (rate - bound).max() < -2.0
    rows = ConstraintSet([spheres]).linearize(kin, {"obstacles": Bounded(RHO)})
    u, report = CorrectiveControl(2, method="cbf").filter(np.zeros(2), rows)
    assert np.isfinite(u).all()
    assert report.feasible


def test_robust_cbf_outside_the_robust_admissible_set_recovers():
    """Worst instance outside (h + rho >= 0, nominal h < 0): the row carries the invariance
    recovery condition on the robust chain and the report flags it."""
    kin = Kinematics([0.0, 0.0], [1.0, 0.0], np.eye(2))
    spheres = Spheres([[2.3, 0.0]], R, group="obstacles")
    rows = ConstraintSet([spheres]).linearize(kin, {"obstacles": Bounded(RHO)})
    assert rows.h[0] < 0 <= rows.h[0] + rows.uncertainty.derivative_max[0, 0]
    u, report = CorrectiveControl(2, method="cbf", gamma=GAMMA).filter(np.array([5.0, 0.0]), rows)
    assert report.outside[0] and report.feasible and np.isfinite(u).all()
    robust = rows.derivatives + rows.uncertainty.derivative_max
    phi = invariance_function(robust, rows.relative_degree, np.array([GAMMA]))
    z_c = corrective_pseudo_input(phi, robust, rows.relative_degree, np.array([GAMMA]))
    U = rows.uncertainty
    lhs = rows.a @ u + U.a_abs_max @ np.abs(u) + rows.b + U.b_max
    assert lhs[0] <= z_c[0] + TOL * (1 + abs(z_c[0]))


# ----------------------------------------------------------------------------------------------
# sampled time


def test_sampled_time_with_uncertain_rows():
    """Sampled-time control (sec. 3.2.2) on uncertain rows returns finite inputs; an
    admissible state far from the spheres passes the nominal input unchanged."""
    rng = np.random.default_rng(80)
    control = CorrectiveControl(2, gamma=GAMMA, sampling_time=1e-3)
    for _ in range(20):
        kin, spheres, u_nominal = sec45_state(rng)
        rows = ConstraintSet([spheres]).linearize(kin, {"obstacles": Bounded(RHO)})
        u, report = control.filter(u_nominal, rows)
        assert np.isfinite(u).all()
    far = Kinematics([10.0, 10.0], [0.1, 0.0], np.eye(2))
    spheres = Spheres([[0.0, 0.0], [-5.0, 3.0]], R, group="obstacles")
    rows = ConstraintSet([spheres]).linearize(far, {"obstacles": Bounded(RHO)})
    u_nominal = np.array([3.0, -4.0])
    u, report = control.filter(u_nominal, rows)
    assert np.array_equal(u, u_nominal)
    assert report.path == "nominal" and not report.intervened and not report.active.any()


@pytest.mark.parametrize("sampling_time", [None, 1e-3])
def test_closed_loop_keeps_every_instance_outside(sampling_time):
    """Sec. 4.5 in miniature: p'' = u under zero-order hold (T = 1 ms), PD tracking through a
    moving sphere whose true centre is unknown within rho. The trajectory depends only on the
    nominal centre, so one run is checked against 64 true centres on the boundary of the ball:
    no instance's h becomes positive (the sampled-time method exactly, the continuous-time
    switching law up to < 1 mm of chattering, as in sec. 4.5.4)."""
    T = 1e-3
    control = CorrectiveControl(2, gamma=GAMMA, sampling_time=sampling_time)
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    offsets = RHO * np.column_stack((np.cos(angles), np.sin(angles)))
    p, dp = np.array([0.0, 0.3]), np.zeros(2)
    centre_v = np.array([-0.5, 0.0])
    worst = -np.inf
    for k in range(1500):
        t = k * T
        centre = np.array([6.0, 0.0]) + centre_v * t
        spheres = Spheres(centre[None], R, velocities=centre_v[None], group="obstacles")
        kin = Kinematics(p, dp, np.eye(2), np.zeros(2))
        rows = ConstraintSet([spheres]).linearize(kin, {"obstacles": Bounded(RHO)})
        # PD tracking (Table 4.1 gains) of p_des = (3 t, 0.3), into the sphere's path
        u_nominal = 100.0 * (np.array([3.0 * t, 0.3]) - p) + 20.0 * (np.array([3.0, 0.0]) - dp)
        u, report = control.filter(u_nominal, rows)
        assert report.feasible
        h_true = R - np.linalg.norm(p - (centre + offsets), axis=1)
        worst = max(worst, h_true.max())
        p = p + dp * T + 0.5 * u * T**2
        dp = dp + u * T
    assert worst <= (1e-9 if sampling_time else 1e-3)
    assert worst > -0.05  # the state did get close: the constraint was the limit


# ----------------------------------------------------------------------------------------------
# Theorem 4.10: every satisfaction type and both methods in one projection


def test_mixed_satisfaction_types_and_methods_in_one_projection():
    """Box (exact, invariance) + a Bounded sphere group (one invariance row, one CBF row) +
    a Scenarios sphere group (scenario rows alternating invariance / CBF): the filter returns
    a finite input that satisfies the exact rows' conditions, every scenario row's own
    condition, and the robust conditions of every sampled instance of the bounded group."""
    rng = np.random.default_rng(100)
    mu = 10.0
    checked_active = 0
    for _ in range(15):
        p = rng.normal(size=2) * 0.02
        dp = np.array([2.5, 2.5]) + rng.normal(size=2) * 0.3
        kin = Kinematics(p, dp, np.eye(2), np.zeros(2))
        box = Box([-3.0, -3.0], [0.05, 3.0], group="room")
        toward_1 = np.array([1.0, 0.3]) / np.hypot(1.0, 0.3)
        toward_2 = np.array([0.3, 1.0]) / np.hypot(1.0, 0.3)
        robust = Spheres(
            [
                p + (R + RHO + rng.uniform(0.0, 0.2)) * toward_1,
                p + (R + RHO + rng.uniform(0.2, 0.5)) * toward_2,
            ],
            R,
            velocities=rng.normal(size=(2, 2)) * 0.2,
            group="robust",
        )
        sampled = Spheres(p + (R + 0.5) * np.sqrt(0.5) * np.ones((1, 2)), R, group="scenario")
        n = 20
        offsets = rng.normal(size=(n, 1, 2)) * 0.1
        rows = ConstraintSet([box, robust, sampled]).linearize(
            kin, {"robust": Bounded(RHO), "scenario": Scenarios(offsets)}
        )
        assert rows.count == 4 + 2 + n
        methods = ["invariance"] * 4 + ["invariance", "cbf"]
        methods += ["invariance" if s % 2 == 0 else "cbf" for s in range(n)]
        control = CorrectiveControl(2, method=methods, gamma=GAMMA, mu=mu)
        u_nominal = np.array([20.0, 20.0]) + rng.normal(size=2)
        u, report = control.filter(u_nominal, rows)
        assert report.feasible and np.isfinite(u).all()
        assert not report.outside.any()
        gamma = np.full(rows.count, GAMMA)
        z = rows.a @ u + rows.b
        tol = condition_tolerance(np.zeros(rows.count), rows.a, rows.b, u)

        # exact rows and invariance scenario rows: their own condition (3.30)
        plain = np.array([i < 4 or (i >= 6 and (i - 6) % 2 == 0) for i in range(rows.count)])
        phi = invariance_function(rows.derivatives, rows.relative_degree, gamma)
        z_c = corrective_pseudo_input(phi, rows.derivatives, rows.relative_degree, gamma)
        own = plain & (phi >= 0)
        assert (z[own] <= z_c[own] + tol[own]).all()
        checked_active += int(own.sum())
        # CBF scenario rows: their own condition (4.27)
        cbf = np.array([i >= 6 and (i - 6) % 2 == 1 for i in range(rows.count)])
        rate, bound, scale = cbf_rate(
            rows.derivatives[cbf], rows.a[cbf], rows.b[cbf], u, 2, mu, 1.0, 1.0
        )
        assert (rate <= bound + TOL * (1 + scale)).all()

        # robust rows: every sampled instance (row 4 invariance, row 5 CBF)
        U = rows.uncertainty
        assert not U.derivative_max[:4].any() and not U.derivative_max[6:].any()
        chain_rob = rows.derivatives[4:5] + U.derivative_max[4:5]
        phi_rob = invariance_function(chain_rob, rows.relative_degree[4:5], gamma[4:5])
        z_rob = corrective_pseudo_input(phi_rob, chain_rob, rows.relative_degree[4:5], gamma[4:5])
        chains, a_true, b_true = shifted_sphere_rows(kin, robust, instances(rng, 300, 2, RHO))
        z_true = np.einsum("nim,m->ni", a_true, u) + b_true
        if phi_rob[0] >= 0:
            checked_active += 1
            assert (z_true[:, 0] <= z_rob[0] + tol[4]).all()
        assert (rows.h[5] + U.derivative_max[5, 0]) < 0
        rate, bound, scale = cbf_rate(chains[:, 1], a_true[:, 1], b_true[:, 1], u, 2, mu, 1.0, 1.0)
        assert (rate <= bound + TOL * (1 + scale)).all()
    assert checked_active >= 10


def test_uncertain_rows_with_zero_radius_match_the_exact_rows_for_cbf():
    """Bounded(0) keeps h, h' and a exact; the robust CBF input then satisfies the nominal
    CBF condition (the b bound of order-2 spheres stays slightly conservative)."""
    kin = Kinematics([0.0, 0.0], [1.5, 0.2], np.eye(2))
    spheres = Spheres([[3.5, 0.0]], R, group="obstacles")
    cset = ConstraintSet([spheres])
    rows = cset.linearize(kin, {"obstacles": Bounded(0.0)})
    u, report = CorrectiveControl(2, method="cbf").filter(np.array([10.0, 0.0]), rows)
    assert report.feasible
    exact = cset.linearize(kin)
    rate, bound, scale = cbf_rate(exact.derivatives, exact.a, exact.b, u, 2, 10.0, 1.0, 1.0)
    assert (rate <= bound + TOL * (1 + scale)).all()
