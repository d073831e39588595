"""Closed-loop reproductions of the small examples of thesis ch. 3.

* Fig. 3.4 (sec. 3.2.1 / 3.2.2): a double integrator x1'' = u at the bound x1 <= 0 under the
  sampled-time method (Algorithm 1) versus continuous invariance control run in sampled time.
* Examples 3.6 and 3.7 (Theorem 3.3): two integrators x' = u, a moving bound
  h = 9 + cos(2 pi t) - x1 <= 0 and the Lyapunov boundedness condition (3.39).
* Table 3.1 / Fig. 3.6 (sec. 3.2.1): the pendulum of the cart-pole under a switching velocity
  bound, standard invariance control versus augmented invariance control (Example 3.8).

Every simulation is short enough for the default suite; the measured numbers are quoted next
to each assertion (dt as given in the module constants).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from safe_envs.control import (
    AugmentedInvarianceControl,
    BoundednessCondition,
    ConstraintRows,
    CorrectiveControl,
    HalfSpaces,
    LyapunovRate,
)
from safe_envs.control.augmented import augment_rows
from safe_envs.models import CartesianMass, CartPole, ControlAffineModel


def _switch_count(active: np.ndarray) -> int:
    """Number of active <-> inactive transitions of a boolean sequence."""
    active = np.asarray(active, dtype=bool)
    return int(np.count_nonzero(active[1:] != active[:-1]))


# ---------------------------------------------------------------------------------------------
# Fig. 3.4: double integrator x1'' = u, x1 <= 0, u_nominal = -(x1 - 1)
# ---------------------------------------------------------------------------------------------

FIG34_DT = 1e-3
FIG34_DURATION = 5.0
FIG34_GAMMA = -1.0
FIG34_X0 = (-0.5, 0.0)  # at rest inside; the nominal input drives x1 towards +1


@cache
def _fig34_run(mode: str) -> dict:
    """mode: "sampled" (Algorithm 1), "continuous" (sec. 3.1 switching law) or "nominal"."""
    plant = CartesianMass(1.0, dim=1)
    bound = HalfSpaces([[1.0]], [0.0])
    control = CorrectiveControl(
        1,
        method="invariance",
        gamma=FIG34_GAMMA,
        sampling_time=FIG34_DT if mode == "sampled" else None,
    )
    steps = round(FIG34_DURATION / FIG34_DT)
    x = np.array(FIG34_X0, dtype=float)
    x1 = np.empty(steps + 1)
    x2 = np.empty(steps + 1)
    inputs = np.empty(steps)
    active = np.zeros(steps, dtype=bool)
    for k in range(steps):
        x1[k], x2[k] = x
        u = np.array([-(x[0] - 1.0)])
        if mode != "nominal":
            u, report = control.filter(u, bound.linearize(plant.kinematics(x)))
            active[k] = report.active[0]
        inputs[k] = u[0]
        x = plant.step(x, u, FIG34_DT)
    x1[steps], x2[steps] = x
    return {"x1": x1, "x2": x2, "u": inputs, "active": active}


def test_fig_3_4_nominal_control_leaves_the_admissible_set():
    run = _fig34_run("nominal")
    assert run["x1"].max() > 0.5  # measured 2.5 (undamped oscillation about x1 = 1)


def test_fig_3_4_sampled_invariance_keeps_x1_nonpositive_without_chattering():
    run = _fig34_run("sampled")
    # Theorem 3.5: with Assumption 3.6 exact (p'' = u held over the step, exact ZOH step),
    # the bound holds up to rounding. Measured max x1 = -6.0e-9.
    assert run["x1"].max() <= 1e-9
    # The bound is actually reached (the run is not trivially inside): x1 ends near 0.
    assert run["x1"][-1] > -1e-6  # measured -6e-8
    assert run["active"][-1]
    # One switch to corrective control, none back: measured 1 switch.
    assert _switch_count(run["active"]) <= 3


def test_fig_3_4_continuous_invariance_in_sampled_time_chatters_and_violates():
    run = _fig34_run("continuous")
    sampled = _fig34_run("sampled")
    # Fig. 3.4 / sec. 3.2.2: the switch is only executed at the sampling instants, so the
    # input jumps between nominal and corrective control every couple of steps.
    # Measured: 1069 switches in 5 s (sampled method: 1).
    assert _switch_count(run["active"]) >= 100
    assert _switch_count(run["active"]) > 100 * max(_switch_count(sampled["active"]), 1)
    # ... and the late switch lets x1 overshoot slightly: Phi (3.13) rises for one more step
    # before corrective control (z = gamma) holds it, so x1 <= Phi stays below the largest
    # one-step rise of Phi, an O(T) violation. Measured max x1 = 3.7e-4, max rise 1.7e-3.
    phi = run["x1"] + np.maximum(run["x2"], 0.0) ** 2 / (2.0 * abs(FIG34_GAMMA))
    assert 0.0 < run["x1"].max() <= np.diff(phi).max()


# ---------------------------------------------------------------------------------------------
# Examples 3.6 / 3.7: x' = u, h = 9 + eta - x1 with eta = cos(2 pi t), Theorem 3.3
# ---------------------------------------------------------------------------------------------

EX_DT = 1e-3
EX_DURATION = 20.0
EX_GAMMA = -1.0
EX_X0 = (11.0, -85.0)
EX_V_MAX = 2700.0
EX_ALPHA = 35.0
EX_P = {"3.6": np.array([[51.0, 5.0], [5.0, 1.0]]), "3.7": np.eye(2)}
# Assumption 3.6 holds up to the parameter's curvature: over one step eta moves by
# T eta' + T^2/2 eta'' while the prediction uses T eta'(t_k), so h[k+1] can exceed the
# predicted value (<= 0) by at most T^2/2 max|eta''| = T^2/2 (2 pi)^2 (2.0e-5 for T = 1e-3).
EX_H_TOL = EX_DT**2 / 2.0 * (2.0 * np.pi) ** 2


def _example_nominal(example: str, x: np.ndarray) -> np.ndarray:
    if example == "3.6":
        return np.array([-0.1 * x[0], x[0] - 0.1 * x[1]])
    return np.array([-0.1 * x[0], -0.1 * x[1]])


@cache
def _example_run(example: str, bounded: bool) -> dict:
    P = EX_P[example]
    condition = BoundednessCondition(v_max=EX_V_MAX, alpha=EX_ALPHA) if bounded else None
    control = CorrectiveControl(
        2, method="invariance", gamma=EX_GAMMA, sampling_time=EX_DT, boundedness=condition
    )
    steps = round(EX_DURATION / EX_DT)
    x = np.array(EX_X0, dtype=float)
    states = np.empty((steps + 1, 2))
    h = np.empty(steps + 1)
    V = np.empty(steps + 1)
    # Whether the boundedness condition changes the input. The constraint row a = [-1, 0] acts
    # on u1 only, so by the KKT conditions (u - u_no = -sum lambda_i G_i) the projection moves
    # u2 only through the Lyapunov row: the condition binds exactly where u2 != u2_nominal.
    binding = np.zeros(steps, dtype=bool)
    feasible = np.ones(steps, dtype=bool)
    input_energy = 0.0  # max u^T P u over the run (the O(T^2) term of V[k+1] - V[k])
    for k in range(steps + 1):
        t = k * EX_DT
        eta = np.cos(2.0 * np.pi * t)
        eta_rate = -2.0 * np.pi * np.sin(2.0 * np.pi * t)
        states[k] = x
        h[k] = 9.0 + eta - x[0]
        V[k] = x @ P @ x
        if k == steps:
            break
        # h' = eta' - u1: relative degree 1, a = [-1, 0], b = eta'.
        rows = ConstraintRows(
            derivatives=[[h[k]]], a=[[-1.0, 0.0]], b=[eta_rate], relative_degree=[1]
        )
        u_no = _example_nominal(example, x)
        if bounded:
            rate = LyapunovRate(value=V[k], input_gain=2.0 * P @ x, drift=0.0)  # V' = 2 x^T P u
            u, report = control.filter(u_no, rows, rate)
        else:
            u, report = control.filter(u_no, rows)
        binding[k] = abs(u[1] - u_no[1]) > 1e-9 * (1.0 + abs(u_no[1]))
        feasible[k] = report.feasible
        input_energy = max(input_energy, float(u @ P @ u))
        x = x + EX_DT * u  # exact: u is held over the step
    return {
        "x": states,
        "h": h,
        "V": V,
        "binding": binding,
        "feasible": feasible,
        "input_energy": input_energy,
    }


def _v_overshoot(run: dict) -> float:
    """Discrete-time slack of Theorem 3.3's bound.

    V[k+1] = V[k] + T V' + T^2 u^T P u with V' <= alpha (V_max - V) gives the fixed point
    V_max + T max(u^T P u) / alpha: the continuous-time bound plus an O(T) term.
    """
    return EX_DT * run["input_energy"] / EX_ALPHA


def _late(values: np.ndarray, seconds: float) -> np.ndarray:
    return values[-round(seconds / EX_DT) :]


@pytest.mark.parametrize("example", ["3.6", "3.7"])
@pytest.mark.parametrize("bounded", [True, False], ids=["theorem_3_3", "plain"])
def test_examples_3_6_3_7_moving_bound_holds(example, bounded):
    run = _example_run(example, bounded)
    assert run["feasible"].all()
    # Measured max h = -4.9e-6 in all four runs (the bound is touched where eta'' < 0, so the
    # curvature error is negative there); tolerance EX_H_TOL = 2.0e-5, derived above.
    assert run["h"].max() <= EX_H_TOL
    # The constraint is really active (x1 sits on 9 + eta near eta = 1) ...
    assert run["h"].max() > -1e-3
    # ... and, as in Fig. 3.3, the constrained states stay at x1 > 8.
    assert run["x"][:, 0].min() > 8.0


def test_example_3_6_theorem_3_3_bounds_the_lyapunov_function():
    run = _example_run("3.6", True)
    V, V0 = run["V"], run["V"][0]  # V0 = 4046 > V_max
    slack = _v_overshoot(run)  # measured 0.12
    # Bounded by max(V_max, V(x0)) (Theorem 3.3): measured max V = V0 = 4046.
    assert V.max() <= max(V0, EX_V_MAX) + slack
    # Once inside V <= V_max (from t = 1.2 s) the state stays there: measured max 2699.93.
    inside = int(np.argmax(V <= EX_V_MAX))
    assert 0 < inside < len(V) // 2
    assert V[inside:].max() <= EX_V_MAX + slack
    # Fig. 3.3a: the state ends in a limit cycle close to V = V_max (measured V in
    # [2499, 2700] over the last 5 s).
    late = _late(V, 5.0)
    assert late.max() >= 0.99 * EX_V_MAX
    assert late.min() >= 0.9 * EX_V_MAX
    # The condition is what keeps it there: it binds on the late limit cycle (measured on 1010
    # of the last 5000 steps; 3527 steps in all with V <= V_max).
    assert _late(run["binding"], 5.0).any()


def test_example_3_6_without_the_condition_x2_grows():
    plain = _example_run("3.6", False)
    bounded = _example_run("3.6", True)
    # Fig. 3.3a: corrective control (3.31) alone lets x2 grow (towards x2 = 10 x1 ~ 100 where
    # the nominal u2 = x1 - 0.1 x2 vanishes). Measured: V(20 s) = 17491, x2 rising
    # monotonically from -85 to 72.
    assert _late(plain["V"], 1.0).min() > 3.0 * EX_V_MAX
    x2 = plain["x"][:, 1]
    samples = x2[:: round(2.0 / EX_DT)][2:]  # every 2 s from t = 4 s
    assert (np.diff(samples) > 0).all()
    assert x2[-1] > 50.0
    # With the condition x2 stays near the constrained minimum x2 = -5 x1 (measured -40).
    assert bounded["x"][-1, 1] < 0.0


def test_example_3_7_both_runs_stay_bounded():
    bounded = _example_run("3.7", True)
    plain = _example_run("3.7", False)
    V0 = bounded["V"][0]  # 7346 > V_max
    for run in (bounded, plain):
        assert run["V"].max() <= max(V0, EX_V_MAX) + _v_overshoot(run)
        # Both decay well inside V_max (measured max V over the last 2 s: 293 / 297).
        assert _late(run["V"], 2.0).max() < 0.2 * EX_V_MAX
    # Example 3.7: the projection of nominal control onto the constraint does not increase V
    # beyond the bound, so once V <= V_max the condition never binds and the two runs follow
    # the same law (they differ only in the initial phase with V > V_max, where the
    # condition asks for V' <= V'_nominal).
    inside = bounded["V"][:-1] <= EX_V_MAX
    assert inside.any()
    assert not bounded["binding"][inside].any()
    assert bounded["binding"][~inside].any()  # measured: binds at 0.97 s < t < 4.98 s only
    # Same late behaviour: the final states agree closely (measured |dx| = 0.12 at 20 s).
    assert np.abs(bounded["x"][-1] - plain["x"][-1]).max() < 0.05 * np.abs(plain["x"][-1]).max()


# ---------------------------------------------------------------------------------------------
# Table 3.1 / Fig. 3.6: pendulum with a velocity bound, standard vs augmented invariance control
# ---------------------------------------------------------------------------------------------
# Plant: the theta-subsystem of CartPole (Table 3.1 parameters). Three choices the text leaves
# open or that the model forces:
# * kP: CartPole has the correct sign of the g cos(theta) term (see its docstring), which
#   turns the effective gravity stiffness from (M - m) g = 8.83 N into (M + m) g = 10.79 N,
#   so Table 3.1's kP = 10 N no longer stabilizes the upright pendulum; kP = 10 + 2 m g gives
#   the closed-loop linearization of the printed model with kP = 10 (checked below).
# * chi(0) = u_nominal(x0): with chi(0) = 0 and k0 = 1 the pendulum falls before chi catches
#   up; starting at the nominal input gives e_no(0) = 0 in (3.47) / Lemma 3.5.
# * The integrator chi' = u_a is simulated as part of the continuous augmented system (3.43),
#   u_a held over the step, so the plant sees u = chi ramping within the step; this is the
#   system the sampled-time conditions on the augmented rows predict. (Holding chi[k] over
#   the step instead breaks that prediction by T^2/2 a u_a per step, an O(T) overshoot;
#   ``AugmentedInvarianceControl.step`` returns the ramp's mean for plants with a zero-order
#   hold, tested separately.)

DEG = np.pi / 180.0
PEND_DT = 2e-4  # the thesis uses 1e-5 s; 2e-4 s keeps the three runs at a few seconds
PEND_DURATION = 3.0
PEND_SWITCH_TIME = 1.0
PEND_X0 = (0.0, 0.0, -5.0 * DEG, 0.0)  # [s, s', theta, theta']
PEND_KD = 1.0


def _pendulum_bound(t: float) -> float:
    """theta'_max of Table 3.1: 1 deg/s, switched to 1.5 deg/s at t = 1 s."""
    return (1.0 if t < PEND_SWITCH_TIME else 1.5) * DEG


def _pendulum_kp(plant: CartPole) -> float:
    """Stiffness that gives CartPole the linearization of the thesis's pendulum with kP = 10.

    The thesis's pendulum (sec. 3.2.1) linearizes to l M theta'' = (M - m) g theta + u; the
    CartPole model (the correct derivation, see its docstring) to (M + m) g theta + u. With
    kP = 10 N < (M + m) g = 10.79 N the printed PD gains do not stabilize the CartPole (see
    the test below); kP = 10 + 2 m g gives both the same closed-loop linearization.
    """
    return 10.0 + 2.0 * plant.m * plant.g


def _theta_closed_loop_eigenvalues(plant: CartPole, kp: float) -> np.ndarray:
    """Eigenvalues of the linearized (theta, theta') loop under u = -kp theta - kD theta'."""

    def rate(theta_state):
        x = np.array([0.0, 0.0, theta_state[0], theta_state[1]])
        u = np.array([-kp * x[2] - PEND_KD * x[3]])
        return (plant.f(x) + plant.G(x) @ u)[2:]

    eps = 1e-7
    jac = np.column_stack([(rate(eps * e) - rate(-eps * e)) / (2.0 * eps) for e in np.eye(2)])
    return np.linalg.eigvals(jac)


def test_table_3_1_gains_versus_the_cartpole_model():
    plant = CartPole()
    # Table 3.1's kP = 10 N leaves the upright CartPole unstable (measured eigenvalue +0.69).
    assert _theta_closed_loop_eigenvalues(plant, 10.0).real.max() > 0.5
    # The adjusted stiffness gives the printed model's loop with kP = 10: s^2 + 5 s + 5.86,
    # overdamped, eigenvalues -1.87 and -3.13.
    eig = _theta_closed_loop_eigenvalues(plant, _pendulum_kp(plant))
    assert eig.real.max() < -1.0
    assert np.abs(eig.imag).max() < 1e-6


def _direction_rate(func, x: np.ndarray, v: np.ndarray) -> float:
    """d/ds func(x + s v) at s = 0 by a central difference (the Lie derivative L_v func)."""
    s = 1e-6
    return (func(x + s * v) - func(x - s * v)) / (2.0 * s)


@cache
def _pendulum_run(mode: str) -> dict:
    """mode: "standard" (sec. 3.1, gamma = -0.1) or "k0=1" / "k0=5" (augmented, gamma = -10)."""
    plant = CartPole()
    kp = _pendulum_kp(plant)
    steps = round(PEND_DURATION / PEND_DT)
    theta = np.empty(steps)
    theta_rate = np.empty(steps)
    bounds = np.empty(steps)
    inputs = np.empty(steps)
    active = np.zeros(steps, dtype=bool)
    row_errors = []
    x = np.array(PEND_X0, dtype=float)

    if mode == "standard":
        control = CorrectiveControl(1, method="invariance", gamma=-0.1)
        for k in range(steps):
            bound = _pendulum_bound(k * PEND_DT)
            f, G = plant.f(x), plant.G(x)
            # y = theta' - theta'_max, y' = f_4 + G_4 u: relative degree 1.
            rows = ConstraintRows([[x[3] - bound]], [[G[3, 0]]], [f[3]], [1])
            u, report = control.filter(np.array([-kp * x[2] - PEND_KD * x[3]]), rows)
            theta[k], theta_rate[k], bounds[k], inputs[k] = x[2], x[3], bound, u[0]
            active[k] = report.active[0]
            x = plant.step(x, u, PEND_DT)
        return {"theta": theta, "rate": theta_rate, "bound": bounds, "u": inputs, "active": active}

    # Augmented system (3.43)-(3.44) with the single integrator of Example 3.8: state
    # [x, chi], f~ = [f(x) + G(x) chi, 0], G~ = [0; 1], simulated as one continuous system
    # with u_a held over the step, so u = chi is continuous (piecewise linear).
    k0 = float(mode.split("=")[1])
    current = {"bound": _pendulum_bound(0.0)}
    g_aug = np.zeros((5, 1))
    g_aug[4, 0] = 1.0
    augmented = ControlAffineModel(
        f=lambda z: np.concatenate((plant.f(z[:4]) + plant.G(z[:4])[:, 0] * z[4], [0.0])),
        G=lambda z: g_aug,
        constraints=[lambda z: z[3] - current["bound"]],
        relative_degree=[2],
    )
    u0 = -kp * x[2] - PEND_KD * x[3]
    # chi starts at the nominal input, so e_no = u - u_no starts at 0 (Lemma 3.5).
    control = AugmentedInvarianceControl(
        1, k0=k0, sampling_time=PEND_DT, gamma=-10.0, initial_input=[u0]
    )
    z = np.concatenate((x, [u0]))
    check_every = steps // 10
    for k in range(steps):
        current["bound"] = bound = _pendulum_bound(k * PEND_DT)
        x, chi = z[:4], control.input
        f, G = plant.f(x), plant.G(x)
        x_rate = f + G @ chi
        rows = ConstraintRows([[x[3] - bound]], [[G[3, 0]]], [f[3]], [1])
        # (3.45): the augmented rows need a' and b' along the augmented drift.
        a_rate = _direction_rate(lambda y: plant.G(y)[3, 0], x, x_rate)
        b_rate = _direction_rate(lambda y: plant.f(y)[3], x, x_rate)
        rows_aug = augment_rows(rows, chi, [[a_rate]], [b_rate])
        if k % check_every == 0:
            # Cross-check against the model's numerical Lie derivatives of the augmented system.
            ref = augmented.rows(z)
            row_errors.append(
                max(
                    np.abs(ref.derivatives - rows_aug.derivatives).max(),
                    np.abs(ref.a - rows_aug.a).max(),
                    np.abs(ref.b - rows_aug.b).max(),
                )
            )
        u_no = np.array([-kp * x[2] - PEND_KD * x[3]])
        u_no_rate = np.array([-kp * x_rate[2] - PEND_KD * x_rate[3]])
        chi_now = control.input
        _, report = control.step(u_no, u_no_rate, rows_aug)
        u_a = control.rate
        theta[k], theta_rate[k], bounds[k], inputs[k] = x[2], x[3], bound, chi_now[0]
        active[k] = report.active[0]
        z = augmented.step(z, u_a, PEND_DT)
    return {
        "theta": theta,
        "rate": theta_rate,
        "bound": bounds,
        "u": inputs,
        "active": active,
        "row_errors": np.array(row_errors),
        "chi_drift": abs(z[4] - control.input[0]),
    }


AUGMENTED = ["k0=1", "k0=5"]


@pytest.mark.parametrize("mode", AUGMENTED)
def test_pendulum_augmented_rows_match_the_models_lie_derivatives(mode):
    run = _pendulum_run(mode)
    # augment_rows (analytic chain + a', b' by directional differences) against
    # ControlAffineModel's nested differences (accuracy ~1e-7 relative): measured <= 5e-10.
    assert run["row_errors"].max() < 1e-6  # ~1e-7 relative of entries up to ~5
    # The filter's integrator and the simulated chi agree (chi' = u_a integrates exactly).
    assert run["chi_drift"] < 1e-9


@pytest.mark.parametrize("mode", ["standard", *AUGMENTED])
def test_pendulum_velocity_bound_holds_and_is_reached(mode):
    run = _pendulum_run(mode)
    excess = run["rate"] - run["bound"]
    if mode == "standard":
        # Continuous invariance control run in sampled time reacts one step late: the "tiny
        # chattering" of Fig. 3.6a, an O(T) overshoot of at most one step's rise of theta'.
        # Measured 8.1e-5 rad/s (0.5 % of 1 deg/s), largest one-step rise 9.9e-5 rad/s.
        assert 0.0 < excess.max() <= np.diff(run["rate"]).max()
    else:
        # Augmented invariance control with the sampled-time conditions on the augmented
        # rows (r = 2). The only error is Assumption 3.6's: z = a~ u_a + b~ drifts within a
        # step (|z'| <= 27 rad/s^4 measured along these runs), which moves the chain's top
        # state y' by at most T^2/2 |z'| per step and y by less. Tolerance T^2/2 * 30
        # (6e-7 rad/s); measured max excess -3e-13 / -8e-13 rad/s (never above the bound).
        assert excess.max() <= PEND_DT**2 / 2.0 * 30.0
    # The bound is reached before and after the switch at t = 1 s (measured within 1e-4
    # rad/s of 1 deg/s and of 1.5 deg/s).
    before = run["bound"] == _pendulum_bound(0.0)
    assert excess[before].max() > -0.05 * DEG
    assert excess[~before].max() > -0.05 * DEG


def test_pendulum_theta_approaches_upright_as_in_fig_3_6():
    runs = {mode: _pendulum_run(mode) for mode in ["standard", *AUGMENTED]}
    for run in runs.values():
        theta = run["theta"]
        # Held at the velocity bound, theta rises monotonically from -5 deg towards 0.
        assert (np.diff(theta[int(0.1 / PEND_DT) :]) > 0).all()
        assert theta.max() < 0.0
        assert theta[-1] > -1.5 * DEG  # measured -1.03 / -1.30 / -1.07 deg at 3 s
    # Fig. 3.6c: standard invariance control is fastest; larger k0 tracks it more closely.
    end = {mode: run["theta"][-1] for mode, run in runs.items()}
    assert end["standard"] >= end["k0=5"] >= end["k0=1"]
    assert end["standard"] - end["k0=5"] < 0.5 * (end["standard"] - end["k0=1"])


def test_pendulum_augmented_input_is_continuous():
    standard = _pendulum_run("standard")
    # Standard invariance control switches between nominal and corrective input every few
    # steps (measured 8000+ switches, jumps of 0.10 N).
    standard_jump = np.abs(np.diff(standard["u"])).max()
    assert standard_jump > 0.05
    assert _switch_count(standard["active"]) > 1000
    for mode in AUGMENTED:
        run = _pendulum_run(mode)
        # u = chi moves by T u_a per step: measured max jump 4.4e-4 N, 1/230 of standard's.
        assert np.abs(np.diff(run["u"])).max() < standard_jump / 10.0
        # Switching moves to u' and happens rarely (measured 14 / 10 switches vs 8230).
        assert _switch_count(run["active"]) < _switch_count(standard["active"]) / 10
