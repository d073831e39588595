"""Augmented invariance control on a fast pass along an obstacle (issue 18, item 6).

A scripted nominal input, not a policy's luck: SafePointMass-v0 with one small obstacle
(r_x + r_i = 0.5 m) and a strong input (200 m/s^2 at the nominal bound), the mass started just
outside the obstacle at speed ``v`` along its surface; the nominal input presses it into the
obstacle at full force while it keeps the tangential speed ``v``. The sphere row's pseudo
input z = h''' of the augmented chain then changes within a 20 ms step (Assumption 3.6): its
direction a turns at ~v / 0.5 m rad/s while |u_a| reaches thousands of m/s^3.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.wrappers import SafetyFilter
from safe_envs.wrappers.safety_filter import RATE_STEP

#: r_x = r_i [m]: the obstacle's sphere row has radius 0.5 m
RADIUS = 0.25
#: m/s^2 per unit action: the nominal bound (10 actions) is 200 m/s^2
ACCELERATION = 20.0


def _env(**kwargs):
    return gym.make(
        "safe_envs/SafePointMass-v0",
        walls=False,
        obstacles=1,
        robot_radius=RADIUS,
        obstacle_radius=RADIUS,
        max_acceleration=ACCELERATION,
        **kwargs,
    )


def fast_pass(env, speed: float, seed: int, steps: int = 300):
    """Run the pass; returns (largest h on steps reported feasible, infeasible steps,
    largest h overall). ``env`` is the filtered env or the bare one (control run)."""
    env.reset(seed=seed)
    base = env.unwrapped
    centre = base.obstacle_constraint.centers[0]
    base.position = centre + np.array([0.0, -2.0 * RADIUS - 0.05])
    base.velocity = np.array([speed, 0.0])
    largest = 10.0 * ACCELERATION
    worst_feasible, worst, infeasible = -np.inf, -np.inf, 0
    for _ in range(steps):
        inward = base.obstacle_constraint.centers[0] - base.position
        inward /= np.linalg.norm(inward)
        along = np.array([inward[1], -inward[0]])
        if along @ base.velocity < 0:
            along = -along  # whichever way it moves now: a reversal turns the push at once
        u = largest * inward + 10.0 * (speed - along @ base.velocity) * along
        u *= min(1.0, largest / np.linalg.norm(u))
        _, _, _, _, info = env.step(u / ACCELERATION)
        h = float(base.constraint_values()[0])
        worst = max(worst, h)
        if "safety" not in info or info["safety"]["feasible"]:
            worst_feasible = max(worst_feasible, h)
        else:
            infeasible += 1
    return worst_feasible, infeasible, worst


@pytest.mark.parametrize(
    ("speed", "seed"),
    [
        (5.0, 0),
        pytest.param(5.0, 1, marks=pytest.mark.slow),
        pytest.param(5.0, 2, marks=pytest.mark.slow),
        pytest.param(10.0, 2, marks=pytest.mark.slow),
    ],
)
def test_fast_pass_enters_no_obstacle_unannounced(speed, seed):
    """Behind augmented control the obstacle is entered by no more than its stated tolerance
    (1 mm) on any step reported feasible. Without the pseudo input's rates over the step
    (commit e09e9ea) the same pass at 5 m/s entered it by 41.7 mm on steps reported feasible
    (path "analytic"): h''' turned within the step and the end-of-step chain was off by
    ~T^2 (a' + b_v/2) u_a in h''. With the rates each condition holds at both ends of the
    interval and the entry is at most 0.07 mm (measured, 5-10 m/s)."""
    env = SafetyFilter(_env(), method="augmented")
    try:
        worst_feasible, infeasible, worst = fast_pass(env, speed, seed)
    finally:
        env.close()
    tolerance = env.unwrapped.violation_tolerance["obstacles"]
    assert worst_feasible <= tolerance
    assert infeasible == 0
    assert worst > -0.05  # the pass does press against the obstacle


def test_fast_pass_enters_the_obstacle_without_the_filter():
    """The control run: the same nominal input on the bare env drives into the obstacle."""
    env = _env()
    try:
        _, _, worst = fast_pass(env, 5.0, 0, steps=50)
    finally:
        env.close()
    assert worst > 0.1


def _end_of_step_errors(T: float) -> tuple[float, float]:
    """|z(t_k + T) - z(t_k)| and |z(t_k + T) - (z + T z')| for the wrapper's rates z', with
    z(t_k + T) from the augmented rows rebuilt where the ramp u = chi + s u_a takes the mass
    (the obstacle moved on too): a mass at 6 m/s beside the obstacle, |u_a| ~ 2500 m/s^3."""
    env = SafetyFilter(_env(), method="augmented")
    try:
        env.reset(seed=0)
        base = env.unwrapped
        base.position = base.obstacle_constraint.centers[0] + np.array([0.1, -0.52])
        base.velocity = np.array([6.0, 1.0])
        chi, u_a = np.array([-30.0, 80.0]), np.array([2000.0, -1500.0])

        def pseudo_input(chi):
            rows = base.safety_rows()
            ahead = base.safety_rows_ahead(chi, RATE_STEP)
            a_rate, b_rate = (ahead.a - rows.a) / RATE_STEP, (ahead.b - rows.b) / RATE_STEP
            drift = a_rate @ chi + b_rate
            return rows, drift, (rows.a @ u_a + drift)[0]

        rows, drift, start = pseudo_input(chi)
        rate_a, rate_b = env._pseudo_input_rates(base, rows, chi, drift, T)
        predicted = start + T * (rate_a @ u_a + rate_b)[0]
        base.position = base.position + T * base.velocity + T**2 / 2 * chi + T**3 / 6 * u_a
        base.velocity = base.velocity + T * chi + T**2 / 2 * u_a
        base.time += T
        base._move_obstacles()
        actual = pseudo_input(chi + T * u_a)[2]
    finally:
        env.close()
    return abs(actual - start), abs(actual - predicted)


def test_pseudo_input_rates_predict_the_end_of_the_step():
    """The rates take the error of z at the step's end from O(T) (z held over the step,
    Assumption 3.6) to O(T^2). Measured: 1820 -> 465 m/s^3 at T = 20 ms, 1038 -> 119 at 10 ms."""
    held, rated = _end_of_step_errors(0.02)
    held_half, rated_half = _end_of_step_errors(0.01)
    assert rated < 0.3 * held
    assert 0.4 < held_half / held < 0.7  # first order
    assert 0.15 < rated_half / rated < 0.35  # second order
