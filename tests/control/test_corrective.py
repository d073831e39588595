"""CorrectiveControl: methods, mixing, reports, bounds and bad input at the API boundary."""

import numpy as np
import pytest

from safe_envs.control import (
    BoundednessCondition,
    Box,
    ConstraintRows,
    ConstraintSet,
    CorrectiveControl,
    Kinematics,
    LyapunovRate,
    Spheres,
)
from safe_envs.models import CartesianMass


def rows_1d(h, dh, a=1.0, b=0.0):
    return ConstraintRows([[h, dh]], [[a]], [b], [2])


def test_inactive_constraints_pass_nominal_through_cheaply():
    control = CorrectiveControl(1, gamma=-2.0)
    u, report = control.filter([3.0], rows_1d(-1.0, 0.1))
    assert u[0] == 3.0
    assert report.path == "nominal" and not report.intervened and report.iterations == 0
    assert report.active_count == 0 and report.feasible


def test_active_constraint_gets_corrective_pseudo_input():
    control = CorrectiveControl(1, gamma=-2.0)
    # Phi = h - h'^2/(2 gamma) = -0.01 + 1/4 > 0 and h' > 0: z_c = gamma (3.22).
    u, report = control.filter([3.0], rows_1d(-0.01, 1.0, a=0.5, b=0.2))
    np.testing.assert_allclose(0.5 * u[0] + 0.2, -2.0)
    assert report.intervened and report.active_count == 1
    assert report.correction == pytest.approx(abs(u[0] - 3.0))
    assert report.values[0] > 0


def test_cbf_condition_and_barrier_value():
    control = CorrectiveControl(1, method="cbf", mu=10.0, zeta_a=1.0, zeta_b=1.0)
    rows = rows_1d(-0.1, 0.5)  # y_B = 0.1 moving towards the bound at 0.5
    u, report = control.filter([100.0], rows)
    y, dy = 0.1, -0.5
    barrier = -np.log(y / (1 + y)) + dy**2 / (1 + dy**2)
    assert report.values[0] == pytest.approx(barrier)
    kappa = 2 * dy / (1 + dy**2) ** 2
    b_dot = -dy / (y * (1 + y)) + kappa * (-(u[0]))
    assert b_dot == pytest.approx(10.0 / barrier)  # (3.74) binds
    assert report.intervened and report.active[0]


def test_cbf_outside_admissible_set_uses_recovery_condition():
    control = CorrectiveControl(1, method="cbf", gamma=-3.0)
    u, report = control.filter([5.0], rows_1d(0.05, 0.2))
    assert report.outside[0] and np.isinf(report.values[0])
    np.testing.assert_allclose(u, [-3.0])  # h'' <= gamma pushes back (Theorem 3.2)
    assert np.isfinite(u).all() and report.feasible


def test_mixed_methods_per_row():
    control = CorrectiveControl(1, method=["invariance", "cbf"], gamma=-2.0)
    rows = ConstraintRows([[-1.0, 0.0], [-0.2, 0.0]], [[1.0], [-1.0]], [0.0, 0.0], [2, 2])
    _, report = control.filter([0.0], rows)
    assert report.values[0] == -1.0  # Phi for the invariance row
    assert report.values[1] == pytest.approx(-np.log(0.2 / 1.2))  # B for the CBF row
    with pytest.raises(ValueError, match="method names 2 rows"):
        control.filter([0.0], rows_1d(-1.0, 0.0))


def test_input_bounds_conflict_reports_fallback_and_stays_finite():
    control = CorrectiveControl(1, gamma=-50.0, input_lower=[-1.0], input_upper=[1.0])
    u, report = control.filter([1.0], rows_1d(0.0, 1.0))  # needs u = -50
    assert not report.feasible and report.fallback == "slack"
    np.testing.assert_allclose(u, [-1.0], atol=1e-6)  # bounds kept hard, brakes as hard as allowed
    assert list(report.violated) == [0]


def test_nominal_outside_bounds_is_clipped_by_projection():
    control = CorrectiveControl(2, input_lower=[-1.0, -1.0], input_upper=[1.0, 1.0])
    rows = ConstraintRows([[-5.0, 0.0]], [[1.0, 0.0]], [0.0], [2])
    u, report = control.filter([3.0, -0.5], rows)
    np.testing.assert_allclose(u, [1.0, -0.5], atol=1e-9)
    assert report.intervened and report.feasible


def test_input_error_enters_b():
    rows = rows_1d(-0.01, 1.0, a=2.0, b=0.0).with_input_error([0.5])
    assert rows.b[0] == 1.0  # (3.1): b + a e_u


def test_boundedness_condition_requires_lyapunov_rate():
    control = CorrectiveControl(2, boundedness=BoundednessCondition(v_max=1.0, alpha=1.0))
    rows = ConstraintRows([[0.0]], [[1.0, 1.0]], [0.0], [1])  # active: u1 + u2 <= 0
    with pytest.raises(ValueError, match="LyapunovRate"):
        control.filter([1.0, 1.0], rows)
    # V' = -u1, V = 2 > V_max: (3.39) allows V' <= max(alpha (V_max - V), V'_nominal) = -1,
    # so the correction may not lower u1; without the condition u would be (0, 0).
    rate = LyapunovRate(value=2.0, input_gain=[-1.0, 0.0], drift=0.0)
    u, report = control.filter([1.0, 1.0], rows, lyapunov=rate)
    np.testing.assert_allclose(u, [1.0, -1.0], atol=1e-9)
    assert report.intervened and report.feasible
    plain, _ = CorrectiveControl(2).filter([1.0, 1.0], rows)
    np.testing.assert_allclose(plain, [0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda c, r: c.filter([np.nan, 0.0, 0.0], r), "NaN"),
        (lambda c, r: c.filter([np.inf, 0.0, 0.0], r), "NaN or inf"),
        (lambda c, r: c.filter([0.0, 0.0], r), "length 3"),
        (lambda c, r: c.filter([[0.0, 0.0, 0.0]], r), "1-D"),
        (lambda c, r: c.filter([0.0, 0.0, 0.0], "rows"), "ConstraintRows"),
        (
            lambda c, r: c.filter([0.0, 0.0, 0.0], ConstraintRows([[-1.0]], [[1.0]], [0.0], [1])),
            "1 inputs",
        ),
        (
            lambda c, r: c.filter(
                [0.0, 0.0, 0.0],
                ConstraintRows.trusted(
                    np.array([[np.nan, 0.0]]),
                    np.ones((1, 3)),
                    np.zeros(1),
                    np.array([2]),
                    np.array(["x"], dtype=object),
                ),
            ),
            "NaN or inf",
        ),
    ],
)
def test_bad_input_raises_value_error(call, message):
    plant = CartesianMass(10.0)
    rows = ConstraintSet([Box([0, 0, 0], [1, 1, 1])]).linearize(plant.kinematics(np.full(6, 0.5)))
    with pytest.raises(ValueError, match=message):
        call(CorrectiveControl(3), rows)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma": 1.0}, "negative"),
        ({"gamma": [-1.0, np.nan]}, "NaN"),
        ({"mu": -1.0}, "positive"),
        ({"method": "barrier"}, "method"),
        ({"sampling_time": 0.0}, "sampling_time"),
        ({"boundedness": (1.0, 2.0)}, "BoundednessCondition"),
    ],
)
def test_bad_parameters_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CorrectiveControl(1, **kwargs)


def test_rows_validate_shapes():
    with pytest.raises(ValueError, match="relative_degree"):
        ConstraintRows([[0.0]], [[1.0]], [0.0], [0])
    with pytest.raises(ValueError, match="columns"):
        ConstraintRows([[0.0]], [[1.0]], [0.0], [2])
    with pytest.raises(ValueError, match="length 1"):
        ConstraintRows([[0.0]], [[1.0]], [0.0, 1.0], [1])


def test_same_inputs_same_outputs():
    plant = CartesianMass(10.0)
    ball = Spheres([[0.5, 0.5, 0.5]], 0.2)
    cs = ConstraintSet([Box([0, 0, 0], [1, 1, 1]), ball])
    outs = []
    for _ in range(2):
        control = CorrectiveControl(3, gamma=-5.0, sampling_time=1e-3)
        x = np.array([0.5, 0.5, 0.9, 0.0, 0.0, 0.0])
        us = []
        for k in range(300):
            ball.move([[0.5, 0.5, 0.5 + 0.001 * k]], [[0.0, 0.0, 1.0]])
            u, _ = control.filter(np.array([0.0, 0.0, 40.0]), cs.linearize(plant.kinematics(x)))
            x = plant.step(x, u, 1e-3)
            us.append(u)
        outs.append(np.array(us))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_kinematics_rows_for_order_one_point():
    # A velocity-controlled point (p' = u) has relative degree 1 for position constraints.
    kin = Kinematics([0.9], None, np.eye(1), order=1)
    rows = ConstraintSet([Box([0.0], [1.0])]).linearize(kin)
    control = CorrectiveControl(1, sampling_time=0.01)
    u, report = control.filter([50.0], rows)
    # gamma_hat = -h/T (3.55) lets the point reach the bound exactly at the end of the step.
    np.testing.assert_allclose(0.9 + 0.01 * u[0], 1.0)
    assert report.intervened


def test_zero_constraint_rows_pass_the_nominal_input():
    rows = ConstraintRows(np.zeros((0, 1)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))
    for kwargs in ({}, {"sampling_time": 1e-3}, {"method": "cbf"}):
        u, report = CorrectiveControl(2, **kwargs).filter([1.0, -2.0], rows)
        np.testing.assert_array_equal(u, [1.0, -2.0])
        assert report.feasible and not report.intervened
    bounded = CorrectiveControl(2, input_lower=[-1, -1], input_upper=[1, 1])
    u, _ = bounded.filter([3.0, 0.0], rows)
    np.testing.assert_allclose(u, [1.0, 0.0])


def test_violated_names_constraint_indices():
    # Constraint 2 alone conflicts with the input bounds; the report names it, not the row
    # of its condition in the stacked projection.
    rows = ConstraintRows(
        [[-5.0, 0.0], [-5.0, 0.0], [0.0, 1.0]], [[1.0], [1.0], [1.0]], [0.0, 0.0, 0.0], [2, 2, 2]
    )
    control = CorrectiveControl(1, gamma=-50.0, input_lower=[-1.0], input_upper=[1.0])
    _, report = control.filter([1.0], rows)
    assert report.fallback == "slack"
    assert report.violated.tolist() == [2]


def test_nominal_path_returns_a_copy():
    u_no = np.array([1.0])
    u, _ = CorrectiveControl(1).filter(u_no, rows_1d(-1.0, 0.0))
    assert u is not u_no


def triple_integrator_run(sampling_time, steps=3000, dt=1e-3, filtered=True):
    """y^(3) = u with y <= 0 (r = 3) and a nominal input pushing the output up."""
    control = CorrectiveControl(1, gamma=-5.0, sampling_time=sampling_time)
    chain = np.array([-1.0, 0.0, 0.0])
    worst = -np.inf
    for _ in range(steps):
        rows = ConstraintRows(chain[None, :], [[1.0]], [0.0], [3])
        u, report = control.filter([1.0], rows) if filtered else (np.array([1.0]), None)
        assert report is None or report.feasible
        y, dy, ddy = chain
        z = u[0]
        chain = np.array(
            [
                y + dt * dy + dt**2 / 2 * ddy + dt**3 / 6 * z,
                dy + dt * ddy + dt**2 / 2 * z,
                ddy + dt * z,
            ]
        )
        worst = max(worst, chain[0])
    return worst


def test_relative_degree_three_constraint_is_kept():
    """A triple integrator: the corrective pseudo input for r >= 3 must brake on the
    invariant set's boundary (where (3.20)'s N_d would pass z = 0 and let y grow)."""
    sampled_worst = triple_integrator_run(1e-3)
    assert -0.05 < sampled_worst <= 1e-9  # exact chain, sampled-time method; bound approached
    continuous_worst = triple_integrator_run(None)
    assert continuous_worst < 1e-3  # only the one-step switching delay (measured ~-0.011)
    assert triple_integrator_run(None, filtered=False) > 1.0  # unfiltered: y = -1 + t^3/6


@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_nan_in_input_rows_raises_for_every_method(method):
    rows = ConstraintRows.trusted(
        np.array([[-0.01, 1.0]]),
        np.array([[np.nan]]),
        np.zeros(1),
        np.array([2]),
        np.array(["x"], dtype=object),
    )
    with pytest.raises(ValueError, match="NaN or inf"):
        CorrectiveControl(1, method=method, sampling_time=1e-3).filter([1.0], rows)
