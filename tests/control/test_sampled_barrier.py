"""CBF-based control in sampled time (safe_envs.control.sampled_barrier): a double integrator
pushed toward its bound x <= 0 with the input held for T, integrated exactly."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.control.barrier import barrier_conditions
from safe_envs.control.corrective import CorrectiveControl
from safe_envs.control.rows import ConstraintRows
from safe_envs.control.sampled_barrier import (
    end_excess,
    held_pseudo_input_limit,
    stopping_pseudo_input,
)

T = 0.01
PARAMS = {"mu": 2.0, "zeta_a": 2.0, "zeta_b": 0.5}
LIMIT = 100.0


def _rows(x: float, v: float) -> ConstraintRows:
    return ConstraintRows(np.array([[x, v]]), np.array([[1.0]]), np.array([0.0]), np.array([2]))


def _closed_loop(x0: float, sampled: bool, steps: int = 300, push: float = LIMIT):
    """Worst x over every interval (exact: x is quadratic in t), infeasible steps."""
    control = CorrectiveControl(
        1,
        method="cbf",
        sampling_time=T if sampled else None,
        input_lower=[-LIMIT],
        input_upper=[LIMIT],
        **PARAMS,
    )
    x, v, worst, infeasible = x0, 0.0, -np.inf, 0
    for _ in range(steps):
        u, report = control.filter([push], _rows(x, v))
        assert np.isfinite(u).all()
        infeasible += not report.feasible
        a = float(u[0])
        worst = max(worst, x, x + v * T + 0.5 * a * T * T)
        if v > 0 > a and -v / a < T:  # the turning point inside the interval
            worst = max(worst, x - v * v / (2 * a))
        x, v = x + v * T + 0.5 * a * T * T, v + a * T
    return worst, infeasible


@pytest.mark.parametrize("x0", [-26e-6, -1e-3, -0.1])
def test_the_held_push_stays_inside_in_sampled_time_and_crosses_without_it(x0):
    assert _closed_loop(x0, sampled=False)[0] > 0  # the condition at t_k alone
    worst, infeasible = _closed_loop(x0, sampled=True)
    assert worst < 0 and infeasible == 0


def test_an_admissible_nominal_passes_unchanged():
    control = CorrectiveControl(1, method="cbf", sampling_time=T, **PARAMS)
    u, report = control.filter([-3.0], _rows(-0.5, 0.0))  # pulling away from the bound
    assert u[0] == -3.0 and report.iterations == 1


@pytest.mark.parametrize(("x", "v"), [(-26e-6, 0.0), (-0.05, 0.5), (-1.0, 3.0), (-0.2, -0.1)])
def test_the_limit_is_admissible_and_keeps_the_next_step_feasible(x, v):
    D, r = np.array([[x, v]]), np.array([2])
    mu, za, zb = (np.array([PARAMS[k]]) for k in ("mu", "zeta_a", "zeta_b"))
    stop = stopping_pseudo_input(D, r, T)
    assert end_excess(D, r, stop, mu, za, zb, T)[0] <= 0  # h + h' T / 2 < 0 for these
    push = np.array([LIMIT])
    assert end_excess(D, r, push, mu, za, zb, T)[0] > 0
    z_star, found = held_pseudo_input_limit(D, r, push, mu, za, zb, T)
    assert found[0] and stop[0] <= z_star[0] < LIMIT
    assert end_excess(D, r, z_star, mu, za, zb, T)[0] <= 0
    # z^* held: the state at t_k + T admits z^* again under (3.74) at t_k + T
    x1, v1 = x + v * T + 0.5 * z_star[0] * T * T, v + z_star[0] * T
    G, g, _, outside = barrier_conditions(
        np.array([[x1, v1]]), r, np.array([[1.0]]), np.zeros(1), mu, za, zb, np.array([-1.0])
    )
    assert outside is None and G[0, 0] * z_star[0] <= g[0] + 1e-9 * (1 + abs(g[0]))


def test_outside_rows_keep_the_recovery_condition_alone():
    rows = _rows(1e-3, 0.0)
    u, report = CorrectiveControl(1, method="cbf", sampling_time=T, **PARAMS).filter([LIMIT], rows)
    continuous, _ = CorrectiveControl(1, method="cbf", **PARAMS).filter([LIMIT], rows)
    assert report.outside[0] and report.iterations == 1
    assert u[0] == continuous[0] < 0
