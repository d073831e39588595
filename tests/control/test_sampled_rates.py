"""The pseudo input's rate under the held input (rows' ``rate_a``, ``rate_b``) and the
sampled-time conditions at both ends of the interval (Theorem 3.5 over Lemma 3.7's S_a, S_b,
(3.57), instead of the values at t_k alone, Assumption 3.6)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.control import (
    Box,
    ConstraintRows,
    ConstraintSet,
    CorrectiveControl,
    HalfSpaces,
    Kinematics,
    Spheres,
)


def _rated_set(rng, keep):
    A, c = rng.normal(size=(3, 4)), rng.normal(size=3)
    p, v = rng.normal(size=3), 2.0 * rng.normal(size=3)
    eta, deta, ddeta = (rng.normal(size=(2, 3)) for _ in range(3))
    spheres = Spheres(eta, [0.3, 0.5], keep=keep, velocities=deta, accelerations=ddeta)
    constraints = ConstraintSet([Box(-5 * np.ones(3), 5 * np.ones(3)), spheres])
    u = rng.normal(size=4)

    def rows_at(t: float) -> ConstraintRows:
        """Rows at t along the zero-order hold of u, centres of constant acceleration."""
        acc = A @ u + c
        spheres.move(eta + t * deta + 0.5 * t * t * ddeta, deta + t * ddeta, ddeta)
        kin = Kinematics(p + t * v + 0.5 * t * t * acc, v + t * acc, A, c, constant_map=True)
        return constraints.linearize(kin)

    return rows_at, u, (A, c, p, v, constraints, spheres, (eta, deta, ddeta))


@pytest.mark.parametrize("keep", ["out", "in"])
def test_sphere_rates_are_the_derivative_of_the_pseudo_input(keep):
    """rate_a u + rate_b = d/dt (a u + b) along the held input (central differences)."""
    rng = np.random.default_rng(11)
    for _ in range(5):
        rows_at, u, _ = _rated_set(rng, keep)
        rows, dt = rows_at(0.0), 1e-5
        ahead, behind = rows_at(dt), rows_at(-dt)
        slope = (ahead.a @ u + ahead.b - behind.a @ u - behind.b) / (2 * dt)
        np.testing.assert_allclose(rows.rate(u), slope, rtol=1e-6, atol=1e-6)
        box = rows.groups == "box"
        assert not rows.rate_a[box].any() and not rows.rate_b[box].any()
        assert np.abs(rows.rate(u)[~box]).max() > 1.0  # the spheres' rates are not trivial


def test_rates_only_where_the_input_map_is_constant():
    """Without ``constant_map`` (e.g. an arm's J M^-1) and for order 1: no rates."""
    rng = np.random.default_rng(2)
    _, _, (A, c, p, v, constraints, *_) = _rated_set(rng, "out")
    assert constraints.linearize(Kinematics(p, v, A, c)).rate_a is None
    assert (
        constraints.linearize(Kinematics(p, None, A, c, order=1, constant_map=True)).rate_a is None
    )
    boxes = ConstraintSet([Box(-np.ones(3), np.ones(3)), HalfSpaces([[1.0, 1.0, 0.0]], [2.0])])
    assert boxes.linearize(Kinematics(p, v, A, c, constant_map=True)).rate_a is None
    plain = constraints.linearize(Kinematics(p, v, A, c))
    rated = constraints.linearize(Kinematics(p, v, A, c, constant_map=True))
    for name in ("derivatives", "a", "b", "relative_degree"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(rated, name))


def test_rows_carry_rates_through_stack_subset_and_input_error():
    rows = ConstraintRows(
        [[-1.0, 0.5], [-2.0, 0.1]], [[1.0, 0.0], [0.0, 2.0]], [0.1, 0.2], [2, 2],
        rate_a=[[0.5, 0.0], [0.0, -1.0]], rate_b=[3.0, 4.0],
    )  # fmt: skip
    u, e_u = np.array([1.0, 2.0]), np.array([0.3, -0.4])
    np.testing.assert_allclose(rows.rate(u), [3.5, 2.0])
    shifted = rows.with_input_error(e_u)
    np.testing.assert_allclose(shifted.rate(u), rows.rate(u + e_u))
    np.testing.assert_allclose(rows.subset(np.array([False, True])).rate(u), [2.0])
    plain = ConstraintRows([[-1.0]], [[1.0, 1.0]], [0.0], [1])
    assert plain.rate_a is None and not plain.rate(u).any()
    stacked = ConstraintRows.stack([rows, plain])
    np.testing.assert_allclose(stacked.rate(u), [3.5, 2.0, 0.0])
    assert ConstraintRows.stack([plain, plain]).rate_a is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate_a": [[1.0]]}, "given together"),
        ({"rate_a": [[1.0, 0.0]], "rate_b": [0.0]}, "rate_a must have shape"),
        ({"rate_a": [[1.0]], "rate_b": [0.0, 1.0]}, "rate_b must have length"),
        ({"rate_a": [[np.nan]], "rate_b": [0.0]}, "NaN or inf"),
    ],
)
def test_bad_rates_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ConstraintRows([[-1.0, 0.0]], [[1.0]], [0.0], [2], **kwargs)


def _filter_both(rows, u_no, T=0.1):
    control = CorrectiveControl(1, gamma=-1.0, sampling_time=T)
    return control.filter(u_no, rows)


def test_sampled_conditions_hold_at_both_ends_of_the_interval():
    """A row whose pseudo input rises over the step: z + T z' <= z_c binds at t_k + T."""
    T = 0.1
    chain, a, b = [[-0.01, 0.0]], [[1.0]], [0.0]
    fixed = ConstraintRows(chain, a, b, [2])
    rising = ConstraintRows(chain, a, b, [2], rate_a=[[0.0]], rate_b=[5.0])
    u_fixed, report_fixed = _filter_both(fixed, [10.0], T)
    u, report = _filter_both(rising, [10.0], T)
    assert report.feasible and report_fixed.feasible and report.active[0]
    # gamma_hat of the braking parabola at rest: -h'/T = 0 (3.54), held at both ends.
    assert u_fixed[0] == pytest.approx(0.0, abs=1e-9)
    assert u[0] + T * 5.0 == pytest.approx(0.0, abs=1e-9)
    # a falling rate: the condition at t_k is the binding one, as without rates
    falling = ConstraintRows(chain, a, b, [2], rate_a=[[0.0]], rate_b=[-5.0])
    np.testing.assert_allclose(_filter_both(falling, [10.0], T)[0], u_fixed, atol=1e-9)


def test_rows_with_zero_rates_filter_bit_for_bit_as_without():
    rng = np.random.default_rng(5)
    for _ in range(20):
        count = 4
        chain = np.column_stack((rng.uniform(-0.05, 0.0, count), rng.uniform(-1, 1, count)))
        a, b = rng.normal(size=(count, 3)), rng.normal(size=count)
        u_no = 5.0 * rng.normal(size=3)
        plain = ConstraintRows(chain, a, b, [2] * count)
        zero = ConstraintRows(
            chain, a, b, [2] * count, rate_a=np.zeros((count, 3)), rate_b=np.zeros(count)
        )
        control = CorrectiveControl(3, gamma=-1.0, sampling_time=0.05)
        u1, r1 = control.filter(u_no, plain)
        u2, r2 = control.filter(u_no, zero)
        np.testing.assert_array_equal(u1, u2)
        np.testing.assert_array_equal(r1.active, r2.active)
        assert (r1.iterations, r1.feasible, r1.correction) == (
            r2.iterations,
            r2.feasible,
            r2.correction,
        )


def test_report_names_the_rows_of_both_end_conditions():
    """Two rows that cannot both hold: the violated conditions map back to row indices."""
    T = 0.1
    rows = ConstraintRows(
        [[-1e-4, 1.0], [-1e-4, 1.0], [-5.0, 0.0]],
        [[1.0], [-1.0], [1.0]],
        [0.0, 0.0, 0.0],
        [2, 2, 2],
        rate_a=[[0.0], [0.0], [0.0]],
        rate_b=[1.0, 1.0, 0.0],
    )
    _, report = _filter_both(rows, [0.0], T)
    assert not report.feasible
    assert set(report.violated.tolist()) <= {0, 1}
    assert report.active[:2].all() and not report.active[2]
