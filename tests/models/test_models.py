"""Plant models: the cart-pole's equations, the generic model's numerical Lie derivatives."""

import numpy as np
import pytest

from safe_envs.control import Box, ConstraintSet
from safe_envs.models import CartesianMass, CartPole, ControlAffineModel


def cart_pole_energy(model, x):
    _, ds, th, dth = x
    m, M, length, g = model.m, model.M, model.l, model.g
    kinetic = (
        0.5 * (M + m) * ds**2 - m * length * np.cos(th) * ds * dth + 0.5 * m * length**2 * dth**2
    )
    return kinetic + m * g * length * np.cos(th)


def test_cart_pole_conserves_energy_without_input():
    """The equations are the Lagrange equations of the stated geometry: energy is conserved."""
    model = CartPole(pole_mass=0.5, cart_mass=1.0, length=0.3)
    x = np.array([0.0, 0.3, 0.4, -1.0])
    e0 = cart_pole_energy(model, x)
    for _ in range(2000):
        x = model.step(x, [0.0], 1e-3)
    assert abs(cart_pole_energy(model, x) - e0) < 1e-6  # RK4 error at dt = 1 ms
    assert abs(x[2]) > 0.1  # it moved


def test_cart_pole_input_work_equals_energy_change():
    model = CartPole()
    x = np.zeros(4)
    x[2] = 0.05
    work = 0.0
    for _ in range(1000):
        force = 0.5
        # Power of the cart force: F s'; midpoint rule for the step's work.
        x_next = model.step(x, [force], 1e-4)
        work += force * 0.5 * (x[1] + x_next[1]) * 1e-4
        x = x_next
    e = cart_pole_energy(model, x) - cart_pole_energy(model, np.array([0, 0, 0.05, 0]))
    assert e == pytest.approx(work, rel=1e-5)


def test_generic_model_lie_derivatives_match_analytic_rows():
    model = CartPole()
    generic = ControlAffineModel(
        model.f,
        model.G,
        [lambda x: x[3] - 0.2, lambda x: x[0] - 1.0, lambda x: -1.0 - x[0]],
    )
    x = np.array([0.3, 0.2, 0.1, 0.05])
    rows = generic.rows(x)
    assert rows.relative_degree.tolist() == [1, 2, 2]
    f, G = model.f(x), model.G(x)
    np.testing.assert_allclose(rows.a[:, 0], [G[3, 0], G[1, 0], -G[1, 0]], rtol=1e-7)
    np.testing.assert_allclose(rows.b, [f[3], f[1], -f[1]], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(rows.derivatives[1:, 1], [x[1], -x[1]], rtol=1e-7)


def test_generic_model_second_order_lie_derivative_of_nonlinear_output():
    # Pendulum angle with relative degree 2 w.r.t. the cart force, on the thesis's model.
    model = CartPole()
    generic = ControlAffineModel(model.f, model.G, [lambda x: x[2] - 0.3], relative_degree=[2])
    x = np.array([0.0, 0.1, 0.2, -0.4])
    rows = generic.rows(x)
    np.testing.assert_allclose(rows.a[0], model.G(x)[3], rtol=1e-6)
    np.testing.assert_allclose(rows.b[0], model.f(x)[3], rtol=1e-6)


def test_generic_model_reports_missing_relative_degree():
    generic = ControlAffineModel(lambda x: np.zeros(2), lambda x: np.eye(2), [lambda x: 1.0])
    with pytest.raises(ValueError, match="no relative degree"):
        generic.rows(np.zeros(2))


def test_cartesian_mass_kinematics_and_exact_step():
    plant = CartesianMass(mass=np.diag([2.0, 4.0]))
    x = np.array([0.0, 1.0, 1.0, 0.0])
    rows = ConstraintSet([Box([-1, -1], [1, 2])]).linearize(plant.kinematics(x))
    np.testing.assert_allclose(rows.a[2], [0.5, 0.0])  # upper x-bound: h'' = u1 / 2
    x1 = plant.step(x, [2.0, 4.0], 0.1)
    np.testing.assert_allclose(x1, [0.1 + 0.005, 1.0 + 0.005, 1.1, 0.1])
    with pytest.raises(ValueError, match="positive definite"):
        CartesianMass(mass=-np.eye(2))
