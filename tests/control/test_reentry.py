"""Re-entry into the admissible set in bounded time (Theorem 3.2, completed).

Closed loop: integrator chains of relative degree r = 1, 2, 3 on the half-space h = x <= 0,
started outside with the nominal input pushing further out, under continuous-time and
sampled-time invariance control and CBF control (whose rows outside carry the invariance
recovery condition). Each run must reach h <= 0 within T_re of
:func:`~safe_envs.control.invariance.reentry_time_bound` (plus one sampling step: the bound
is for the continuous trajectory, the test sees the samples) and stay admissible after.
The thesis's own law (3.22) on the same reproduction is run beside it and stalls outside.
"""

from math import factorial

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.control import (
    ConstraintRows,
    ConstraintSet,
    CorrectiveControl,
    HalfSpaces,
    Kinematics,
)
from safe_envs.control.invariance import invariance_function, reentry_time_bound
from safe_envs.control.rows import UncertaintyBounds
from safe_envs.wrappers import SafetyFilter

DT = 1e-3  # simulation step = sampling time T_A of the sampled runs
GAMMA = -4.0


def hold(chain: np.ndarray, u: float, dt: float) -> np.ndarray:
    """The integrator chain x^(r) = u after ``dt`` with u held, by (3.8)-(3.9)."""
    r = len(chain)
    return np.array(
        [
            sum(chain[k + j] * dt**j / factorial(j) for j in range(r - k))
            + u * dt ** (r - k) / factorial(r - k)
            for k in range(r)
        ]
    )


def chain_rows(chain: np.ndarray) -> ConstraintRows:
    """h = x of the chain x^(r) = u: a = 1, b = 0, relative degree r."""
    r = len(chain)
    if r == 1:  # built through the constraint primitives, as envs do
        kin = Kinematics(chain[:1], input_map=np.eye(1), order=1)
        return HalfSpaces([[1.0]], [0.0]).linearize(kin)
    if r == 2:
        kin = Kinematics(chain[:1], chain[1:2], input_map=np.eye(1))
        return HalfSpaces([[1.0]], [0.0]).linearize(kin)
    return ConstraintRows(chain[None, :], np.ones((1, 1)), np.zeros(1), np.array([r]))


def closed_loop(control, chain, nominal: float, seconds: float):
    """Run the chain under ``control``; returns (re-entry time or None, worst h after it)."""
    chain = np.array(chain, dtype=float)
    entered, worst_after = None, -np.inf
    for k in range(round(seconds / DT)):
        u, report = control.filter(np.array([nominal]), chain_rows(chain))
        assert report.feasible and np.isfinite(u).all()
        chain = hold(chain, float(u[0]), DT)
        if entered is None and chain[0] <= 0.0:
            entered = (k + 1) * DT
        elif entered is not None:
            worst_after = max(worst_after, chain[0])
    return entered, worst_after


def bound(chain, gamma: float = GAMMA) -> float:
    chain = np.array(chain, dtype=float)
    degree = np.array([len(chain)])
    return float(reentry_time_bound(chain[None, :], degree, np.array([gamma]))[0])


def thesis_law_run(h: float, dh: float, nominal: float, seconds: float) -> float:
    """The double integrator under (3.22)-(3.28) as printed: z = min(nominal, z_c)."""
    for _ in range(round(seconds / DT)):
        phi = invariance_function(np.array([[h, dh]]), np.array([2]), np.array([GAMMA]))[0]
        z = nominal
        if phi >= 0:
            if (h > 0 and dh < 0) or (h == 0 and dh == 0):  # N_2d, N_2c
                z = min(nominal, 0.0)
            else:  # N_2a, N_2b
                z = min(nominal, GAMMA)
        h, dh = h + DT * dh + 0.5 * DT * DT * z, dh + DT * z
    return h


def test_reproduction_stalls_under_the_thesis_law_and_reenters_within_the_bound():
    """The issue's reproduction: x = 0.05 m, v = 0.3 m/s, nominal +2, gamma = -4, T = 1 ms."""
    # (3.22) brakes until h' < 0 and then coasts at h' ~ -1e-16: still 6 cm out after 10 s.
    assert thesis_law_run(0.05, 0.3, 2.0, 10.0) > 0.06
    T_re = bound([0.05, 0.3])  # t_gamma = 0.25 s, + sqrt(Phi / (2 |gamma|)) = 0.0875 s
    assert T_re == pytest.approx(0.3375)
    control = CorrectiveControl(1, gamma=GAMMA, sampling_time=1e-3)
    entered, worst_after = closed_loop(control, [0.05, 0.3], 2.0, 2.0)
    assert entered is not None and entered <= T_re + DT  # measured: 0.261 s
    assert worst_after <= 1e-12


STATES = {
    1: [[0.1], [1e-6], [2.0]],
    # the reproduction, at rest, creeping inward (100 s under (3.28)), fast inward (coasts)
    2: [[0.05, 0.3], [0.2, 0.0], [0.1, -1e-3], [0.1, -5.0], [1e-6, 2.0]],
    3: [[0.05, 0.3, 0.0], [0.1, -0.01, 0.5], [0.02, 0.0, -0.1], [0.3, -1.0, 2.0]],
}
CASES = [
    (r, method, sampling)
    for r in (1, 2, 3)
    for method in ("invariance", "cbf")
    for sampling in (1e-3, None)
    if not (method == "cbf" and r == 3)  # CBFs are defined for r <= 2 (3.71)-(3.72)
]


@pytest.mark.parametrize(("r", "method", "sampling_time"), CASES)
def test_reentry_within_the_stated_bound(r, method, sampling_time):
    for state in STATES[r]:
        control = CorrectiveControl(1, method=method, gamma=GAMMA, sampling_time=sampling_time)
        T_re = bound(state)
        entered, worst_after = closed_loop(control, state, 2.0, T_re + 2.0)
        assert entered is not None and entered <= T_re + DT, (state, entered, T_re)
        # After re-entry the sampled law (Theorem 3.5) and the CBF rows keep h <= 0. The
        # continuous-time invariance law, sampled at 1 ms, re-violates as it does from inside
        # (the chattering of sec. 3.2.2, tests/control/test_sampled.py): for r = 1 by at most
        # one step of the nominal input from h <= 0, T z_no; for r = 2, 3 measured 5.5e-5 ..
        # 1.3e-3 here.
        if sampling_time or method == "cbf":
            assert worst_after <= 1e-12, (state, worst_after)
        elif r == 1:
            assert worst_after <= 2.0 * DT + 1e-15, (state, worst_after)


@pytest.mark.parametrize("r", [1, 2, 3])
@pytest.mark.parametrize("sampling_time", [1e-3, None])
def test_random_states_outside_reenter_within_the_bound(r, sampling_time):
    rng = np.random.default_rng(100 + r)
    for _ in range(12):
        state = np.concatenate(([rng.uniform(1e-4, 0.5)], rng.normal(scale=0.5, size=r - 1)))
        gamma = -rng.uniform(0.5, 20.0)
        nominal = rng.uniform(-3.0, 3.0)
        control = CorrectiveControl(1, gamma=gamma, sampling_time=sampling_time)
        T_re = bound(state, gamma)
        entered, _ = closed_loop(control, state, nominal, T_re + 0.1)
        assert entered is not None and entered <= T_re + DT, (state, gamma, nominal)


def test_bound_values_for_each_relative_degree():
    D = np.array([[0.2, 0.0, 0.0], [0.05, 0.3, 0.0], [0.1, -5.0, 0.0], [0.1, 0.0, 0.0]])
    T = reentry_time_bound(D, np.array([1, 2, 2, 3]), np.full(4, -4.0))
    assert T[0] == pytest.approx(0.05)  # h / |gamma|
    assert T[1] == pytest.approx(0.25 + np.sqrt(0.06125 / 8.0))
    assert T[2] == pytest.approx(0.1 / 5.0)  # below the re-entry curve: coasting, h / |h'|
    assert T[3] == pytest.approx((6 * 0.1 / 4.0) ** (1 / 3))  # root of h + gamma t^3 / 6
    inside = reentry_time_bound(-D, np.array([1, 2, 2, 3]), -4.0)
    np.testing.assert_array_equal(inside, 0.0)
    with pytest.raises(ValueError, match="gamma must be negative"):
        reentry_time_bound(D, np.array([1, 2, 2, 3]), 0.0)


@pytest.mark.parametrize("sampling_time", [1e-3, None])
def test_robust_row_every_instance_reenters_within_its_bound(sampling_time):
    """A plane known up to +-rho (ch. 4): the filter sees the worst chain x + rho and z_c is
    taken on it; each instance x + delta re-enters within T_re of its own chain."""
    rho = 0.02
    control = CorrectiveControl(1, gamma=GAMMA, sampling_time=sampling_time)
    x = np.array([0.05, 0.3])
    delta_max = np.array([[rho, 0.0]])
    bounds = UncertaintyBounds(-delta_max, delta_max, np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    one, zero, two = np.ones((1, 1)), np.zeros(1), np.array([2])
    T_worst = bound(x + np.array([rho, 0.0]))
    T_best = bound(x - np.array([rho, 0.0]))
    entered = {}
    for k in range(round((T_worst + 0.5) / DT)):
        rows = ConstraintRows(x[None, :], one, zero, two, uncertainty=bounds)
        u, report = control.filter(np.array([2.0]), rows)
        assert report.feasible
        x = hold(x, float(u[0]), DT)
        for delta in (-rho, rho):
            if delta not in entered and x[0] + delta <= 0:
                entered[delta] = (k + 1) * DT
    assert entered[rho] <= T_worst + DT and entered[-rho] <= T_best + DT
    assert x[0] + rho <= 1e-9  # and stays inside for the worst instance


def test_plane_added_at_run_time_while_violated():
    """A ConstraintSet rebuilt at t = 1 s with a new plane x <= o lying 0.135 m behind the
    state, which the nominal (a PD law toward a goal beyond the plane) keeps driving out:
    h <= 0 within T_re of the state at that instant, and h <= 0 after."""
    walls = HalfSpaces([[1.0, 0.0], [0.0, 1.0]], [5.0, 5.0], group="walls")
    constraints = ConstraintSet([walls])
    gamma = -10.0
    control = CorrectiveControl(2, gamma=gamma, sampling_time=DT)
    p, v = np.array([0.0, 0.0]), np.array([0.0, 0.0])
    goal = np.array([4.0, 2.0])
    plane, entered, T_re, worst_after = None, None, None, -np.inf
    for k in range(4000):
        if k == 1000:
            plane = HalfSpaces([[1.0, 0.0]], [p[0] - 0.135], group="added")
            constraints = ConstraintSet([walls, plane])
        kin = Kinematics.trusted(p, v, np.eye(2), np.zeros(2))
        rows = constraints.linearize(kin)
        if k == 1000:
            assert rows.derivatives[-1, 0] == pytest.approx(0.135) and v[0] > 0
            T_re = bound(rows.derivatives[-1], gamma)
        u, report = control.filter(4.0 * (goal - p) - 3.0 * v, rows)
        assert report.feasible
        p, v = p + DT * v + 0.5 * DT * DT * u, v + DT * u
        if plane is not None:
            h = float(plane.values(p)[0])
            if entered is None and h <= 0:
                entered = (k + 1 - 1000) * DT
            elif entered is not None:
                worst_after = max(worst_after, h)
    assert entered is not None and entered <= T_re + DT, (entered, T_re)
    assert worst_after <= 1e-9


def test_plane_added_to_an_env_filter_at_run_time_while_violated():
    """SafePointMass-v0 behind SafetyFilter: after 1 s the filter is told of a new wall
    (the env's ``told_constraints``, from which its safety rows come) lying 0.135 m behind
    the robot, which the goal-seeking policy keeps driving through. The wall's h <= 0 within
    T_re (gamma = -50 1/s^2, the env's default) plus one control period, and stays."""
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0", obstacles=0))
    try:
        env.reset(seed=3)
        base = env.unwrapped
        T_A = base.control_period
        toward_goal = np.array([1.0, 1.0])
        for _ in range(50):
            env.step(toward_goal)
        p, v = base.position.copy(), base.velocity.copy()
        normal = v / np.linalg.norm(v)  # the wall faces the robot's motion
        wall = HalfSpaces([normal], [float(normal @ p) - 0.135], group="added")
        assert wall.values(p, v)[0] == pytest.approx(0.135)
        base.told_constraints = ConstraintSet([*base.told_constraints.items, wall])
        T_re = bound(base.safety_rows().derivatives[-1], -50.0)
        entered, worst_after = None, -np.inf
        for k in range(200):
            _, _, _, _, info = env.step(toward_goal)
            assert info["safety"]["feasible"]
            h = float(wall.values(base.position, base.velocity)[0])
            if entered is None and h <= 0:
                entered = (k + 1) * T_A
            elif entered is not None:
                worst_after = max(worst_after, h)
        assert entered is not None and entered <= T_re + T_A, (entered, T_re)
        assert worst_after <= 1e-9
    finally:
        env.close()
