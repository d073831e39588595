"""Constraint primitives: analytic derivatives checked against finite differences in time.

Along a smooth trajectory p(t) driven by u(t) through p'' = A u + c (and a sphere centre eta(t)
with known derivatives), h' must equal dh/dt and h'' = a u + b must equal d^2h/dt^2.
"""

import numpy as np
import pytest

from safe_envs.control import (
    Box,
    ConstraintSet,
    HalfSpaces,
    JointPositionLimits,
    Kinematics,
    Spheres,
    VelocityLimits,
)

RNG = np.random.default_rng(7)
A = RNG.normal(size=(3, 2))
C = RNG.normal(size=3)


def trajectory(t):
    """p(t), p'(t), p''(t) and the input u(t) with p'' = A u + c (u chosen to realize it)."""
    p = np.array([np.sin(t), 0.5 * np.cos(2 * t), 0.3 * t**2])
    v = np.array([np.cos(t), -np.sin(2 * t), 0.6 * t])
    acc = np.array([-np.sin(t), -2 * np.cos(2 * t), 0.6])
    return p, v, acc


def centre(t):
    eta = np.array([0.2 * t, 1.0 + 0.1 * np.sin(3 * t), -0.5])
    eta_d = np.array([0.2, 0.3 * np.cos(3 * t), 0.0])
    eta_dd = np.array([0.0, -0.9 * np.sin(3 * t), 0.0])
    return eta, eta_d, eta_dd


def rows_at(con, t, order=2):
    p, v, acc = trajectory(t)
    # A (3x2) is not onto R^3: put the residual of the wanted acceleration into the drift.
    u = np.linalg.lstsq(A, acc - C, rcond=None)[0]
    drift = acc - A @ u
    if isinstance(con, Spheres):
        eta, eta_d, eta_dd = centre(t)
        con.move(eta[None], eta_d[None], eta_dd[None])
    if order == 2:
        kin = Kinematics(p, v, A, drift)
        rows = con.linearize(kin)
        return rows, u
    kin = Kinematics(p, None, A, v - A @ u, order=1)
    return con.linearize(kin), u


@pytest.mark.parametrize(
    "con",
    [
        HalfSpaces([[1.0, -2.0, 0.5], [0.0, 1.0, 1.0]], [0.3, -0.2]),
        Box([-1, -1, -1], [1, 1, 1]),
        Spheres([[0.0, 1.0, -0.5]], 0.4, keep="out"),
        Spheres([[0.0, 1.0, -0.5]], 3.0, keep="in"),
    ],
    ids=["half_space", "box", "sphere_out", "sphere_in"],
)
def test_position_constraints_match_finite_differences(con):
    eps = 1e-5
    for t in np.linspace(0.1, 2.0, 7):
        rows, u = rows_at(con, t)
        h = lambda s: rows_at(con, s)[0].h  # noqa: E731
        dh = (h(t + eps) - h(t - eps)) / (2 * eps)
        ddh = (h(t + eps) - 2 * h(t) + h(t - eps)) / eps**2
        assert (rows.relative_degree == 2).all()
        np.testing.assert_allclose(rows.derivatives[:, 1], dh, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(rows.a @ u + rows.b, ddh, rtol=1e-4, atol=1e-4)


def test_sphere_with_order_one_kinematics_has_relative_degree_one():
    con = Spheres([[0.0, 1.0, -0.5]], 0.4)
    eps = 1e-6
    for t in (0.3, 1.1):
        rows, u = rows_at(con, t, order=1)
        h = lambda s: rows_at(con, s, order=1)[0].h  # noqa: E731
        assert (rows.relative_degree == 1).all()
        np.testing.assert_allclose(
            rows.a @ u + rows.b, (h(t + eps) - h(t - eps)) / (2 * eps), rtol=1e-6, atol=1e-8
        )


def test_velocity_limits_have_relative_degree_one():
    con = VelocityLimits([2.0, 2.0, 2.0])
    eps = 1e-6
    for t in (0.3, 1.1):
        rows, u = rows_at(con, t)
        v = lambda s: con.normals @ trajectory(s)[1] - con.offsets  # noqa: E731
        assert (rows.relative_degree == 1).all()
        np.testing.assert_allclose(rows.h, v(t))
        np.testing.assert_allclose(
            rows.a @ u + rows.b, (v(t + eps) - v(t - eps)) / (2 * eps), rtol=1e-6, atol=1e-8
        )


def test_values_agree_with_linearization_and_signs():
    box = Box([0, 0], [1, 1], group="workspace")
    ball = Spheres([[0.5, 0.5]], 0.2, group="hand")
    cs = ConstraintSet([box, ball])
    kin = Kinematics([0.5, 0.9], [0.0, 0.0], np.eye(2))
    rows = cs.linearize(kin)
    np.testing.assert_allclose(rows.h, cs.values(([0.5, 0.9], [0.0, 0.0])))
    np.testing.assert_allclose(rows.h, [-0.5, -0.9, -0.5, -0.1, 0.2 - 0.4])
    assert list(rows.groups) == ["workspace"] * 4 + ["hand"]
    assert (cs.values(([0.5, 0.55], None))[-1]) > 0  # inside the keep-out sphere violates


def test_constraints_on_several_kinematics():
    joints = JointPositionLimits([-1.0, -2.0], [1.0, 2.0])
    point = Box([-1.0], [1.0])
    cs = ConstraintSet([(joints, "joints"), (point, "ee")])
    rows = cs.linearize(
        {
            "joints": Kinematics([0.5, 0.0], [0.0, 0.0], np.eye(2)),
            "ee": Kinematics([0.2], [0.0], np.ones((1, 2))),
        }
    )
    assert rows.count == 6 and rows.input_dim == 2
    with pytest.raises(ValueError, match="no kinematics named"):
        cs.linearize({"joints": Kinematics([0.5, 0.0], [0.0, 0.0], np.eye(2))})


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Box([0, 1], [1, 0]), "lower < upper"),
        (lambda: Box([0, np.nan], [1, 1]), "NaN"),
        (lambda: HalfSpaces([[0.0, 0.0]], [1.0]), "non-zero"),
        (lambda: Spheres([[0.0, 0.0]], -1.0), "positive"),
        (lambda: Spheres([[0.0, 0.0]], 1.0, keep="around"), "keep"),
        (lambda: Kinematics([0.0, np.inf], [0, 0], np.eye(2)), "NaN or inf"),
        (lambda: Kinematics([0.0, 0.0], [0, 0], np.eye(3)), "shape"),
        (lambda: Kinematics([0.0, 0.0], None, np.eye(2)), "velocity"),
        (lambda: ConstraintSet([]), "at least one"),
        (
            lambda: Box([0, 0, 0], [1, 1, 1]).linearize(Kinematics([0.0], [0.0], np.eye(1))),
            "dimensions",
        ),
        (
            lambda: Spheres([[0.0, 0.0]], 1.0).move([[0.0, 0.0, 0.0]]),
            "shape",
        ),
        (
            lambda: VelocityLimits([1.0]).linearize(Kinematics([0.0], None, np.eye(1), order=1)),
            "input bounds",
        ),
    ],
)
def test_bad_constraint_input_raises_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_joint_and_task_space_kinematics_of_a_torque_controlled_robot():
    """Example 3.1 on a planar two-link arm: q'' and p'' from the dynamics match the rows."""
    l1, l2 = 0.5, 0.4
    q, dq = np.array([0.3, 0.7]), np.array([0.4, -0.2])
    mass = np.array([[2.0, 0.3], [0.3, 1.0]])
    bias = np.array([0.5, -0.1])
    tau = np.array([1.0, -2.0])
    qdd = np.linalg.solve(mass, tau - bias)

    joints = Kinematics.from_joint_dynamics(q, dq, mass, bias)
    np.testing.assert_allclose(joints.input_map @ tau + joints.drift, qdd)

    def fk(q):
        return np.array(
            [
                l1 * np.cos(q[0]) + l2 * np.cos(q[0] + q[1]),
                l1 * np.sin(q[0]) + l2 * np.sin(q[0] + q[1]),
            ]
        )

    def jac(q):
        s1, c1 = np.sin(q[0]), np.cos(q[0])
        s12, c12 = np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
        return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])

    eps = 1e-6
    jac_rate = (jac(q + eps * dq) - jac(q - eps * dq)) / (2 * eps)
    point = Kinematics.task_space(fk(q), jac(q), jac_rate, dq, mass, bias)
    # p'' by finite differences of p(t) along q(t) = q + dq t + qdd t^2 / 2.
    p_of_t = lambda t: fk(q + dq * t + 0.5 * qdd * t * t)  # noqa: E731
    h = 1e-4
    p_dd = (p_of_t(h) - 2 * p_of_t(0.0) + p_of_t(-h)) / h**2
    np.testing.assert_allclose(point.velocity, (p_of_t(eps) - p_of_t(-eps)) / (2 * eps), rtol=1e-7)
    np.testing.assert_allclose(point.input_map @ tau + point.drift, p_dd, rtol=1e-5, atol=1e-6)
    rows = ConstraintSet([(JointPositionLimits([-1, -1], [1, 1]), "q"), (Box([0, 0], [1, 1]), "p")])
    assert rows.linearize({"q": joints, "p": point}).relative_degree.tolist() == [2] * 8


def test_spheres_moved_restores_the_state_after_the_block():
    spheres = Spheres([[0.0, 0.0]], radii=1.0, velocities=[[1.0, 0.0]])
    before = (spheres.centers, spheres.velocities, spheres.accelerations)
    there = np.array([[3.0, 0.0]])
    with spheres.moved(there, np.zeros((1, 2)), np.zeros((1, 2))):
        assert spheres.values([0.0, 0.0])[0] == pytest.approx(1.0 - 3.0)
    assert spheres.values([0.0, 0.0])[0] == pytest.approx(1.0)
    for now, then in zip(
        (spheres.centers, spheres.velocities, spheres.accelerations), before, strict=True
    ):
        assert now is then
