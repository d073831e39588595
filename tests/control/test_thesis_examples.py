"""Closed-loop reproductions of the small examples of thesis ch. 3.

* Fig. 3.4 (sec. 3.2.1 / 3.2.2): a double integrator x1'' = u at the bound x1 <= 0 under the
  sampled-time method (Algorithm 1) versus continuous invariance control run in sampled time.
* Examples 3.6 and 3.7 (Theorem 3.3): two integrators x' = u, a moving bound
  h = 9 + cos(2 pi t) - x1 <= 0 and the Lyapunov boundedness condition (3.39).
* Table 3.1 / Fig. 3.6 (sec. 3.2.1): the pendulum of the cart-pole under a switching velocity
  bound, standard invariance control versus augmented invariance control (Example 3.8).

The simulations live in :mod:`safe_envs.experiments.examples` and
:mod:`safe_envs.experiments.pendulum` (``safe-envs reproduce examples`` / ``pendulum``). Every
simulation is short enough for the default suite; the measured numbers are quoted next to each
assertion (dt as given in the module constants).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from safe_envs.experiments import examples, pendulum
from safe_envs.experiments.reporting import switch_count
from safe_envs.models import CartPole

# ---------------------------------------------------------------------------------------------
# Fig. 3.4: double integrator x1'' = u, x1 <= 0, u_nominal = -(x1 - 1)
# ---------------------------------------------------------------------------------------------

FIG34_GAMMA = examples.FIG34_GAMMA


@cache
def _fig34_run(mode: str) -> examples.DoubleIntegratorRun:
    """mode: "sampled" (Algorithm 1), "continuous" (sec. 3.1 switching law) or "nominal"."""
    return examples.run_double_integrator(mode)


def test_fig_3_4_nominal_control_leaves_the_admissible_set():
    run = _fig34_run("nominal")
    assert run.x1.max() > 0.5  # measured 2.5 (undamped oscillation about x1 = 1)


def test_fig_3_4_sampled_invariance_keeps_x1_nonpositive_without_chattering():
    run = _fig34_run("sampled")
    # Theorem 3.5: with Assumption 3.6 exact (p'' = u held over the step, exact ZOH step),
    # the bound holds up to rounding. Measured max x1 = -6.0e-9.
    assert run.x1.max() <= 1e-9
    # The bound is actually reached (the run is not trivially inside): x1 ends near 0.
    assert run.x1[-1] > -1e-6  # measured -6e-8
    assert run.active[-1]
    # One switch to corrective control, none back: measured 1 switch.
    assert switch_count(run.active) <= 3


def test_fig_3_4_continuous_invariance_in_sampled_time_chatters_and_violates():
    run = _fig34_run("continuous")
    sampled = _fig34_run("sampled")
    # Fig. 3.4 / sec. 3.2.2: the switch is only executed at the sampling instants, so the
    # input jumps between nominal and corrective control every couple of steps.
    # Measured: 1069 switches in 5 s (sampled method: 1).
    assert switch_count(run.active) >= 100
    assert switch_count(run.active) > 100 * max(switch_count(sampled.active), 1)
    # ... and the late switch lets x1 overshoot slightly: Phi (3.13) rises for one more step
    # before corrective control (z = gamma) holds it, so x1 <= Phi stays below the largest
    # one-step rise of Phi, an O(T) violation. Measured max x1 = 3.7e-4, max rise 1.7e-3.
    phi = run.x1 + np.maximum(run.x2, 0.0) ** 2 / (2.0 * abs(FIG34_GAMMA))
    assert 0.0 < run.x1.max() <= np.diff(phi).max()


# ---------------------------------------------------------------------------------------------
# Examples 3.6 / 3.7: x' = u, h = 9 + eta - x1 with eta = cos(2 pi t), Theorem 3.3
# ---------------------------------------------------------------------------------------------

EX_DT = examples.EX_DT
EX_V_MAX = examples.EX_V_MAX
# Assumption 3.6 holds up to the parameter's curvature: over one step eta moves by
# T eta' + T^2/2 eta'' while the prediction uses T eta'(t_k), so h[k+1] can exceed the
# predicted value (<= 0) by at most T^2/2 max|eta''| = T^2/2 (2 pi)^2 (2.0e-5 for T = 1e-3).
EX_H_TOL = EX_DT**2 / 2.0 * (2.0 * np.pi) ** 2


@cache
def _example_run(example: str, bounded: bool) -> examples.ExampleRun:
    return examples.run_example(example, bounded)


def _late(values: np.ndarray, seconds: float) -> np.ndarray:
    return values[-round(seconds / EX_DT) :]


@pytest.mark.parametrize("example", ["3.6", "3.7"])
@pytest.mark.parametrize("bounded", [True, False], ids=["theorem_3_3", "plain"])
def test_examples_3_6_3_7_moving_bound_holds(example, bounded):
    run = _example_run(example, bounded)
    assert run.feasible.all()
    # Measured max h = -4.9e-6 in all four runs (the bound is touched where eta'' < 0, so the
    # curvature error is negative there); tolerance EX_H_TOL = 2.0e-5, derived above.
    assert run.h.max() <= EX_H_TOL
    # The constraint is really active (x1 sits on 9 + eta near eta = 1) ...
    assert run.h.max() > -1e-3
    # ... and, as in Fig. 3.3, the constrained states stay at x1 > 8.
    assert run.x[:, 0].min() > 8.0


def test_example_3_6_theorem_3_3_bounds_the_lyapunov_function():
    run = _example_run("3.6", True)
    V, V0 = run.V, run.V[0]  # V0 = 4046 > V_max
    slack = examples.lyapunov_slack(run)  # measured 0.12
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
    assert _late(run.binding, 5.0).any()


def test_example_3_6_without_the_condition_x2_grows():
    plain = _example_run("3.6", False)
    bounded = _example_run("3.6", True)
    # Fig. 3.3a: corrective control (3.31) alone lets x2 grow (towards x2 = 10 x1 ~ 100 where
    # the nominal u2 = x1 - 0.1 x2 vanishes). Measured: V(20 s) = 17491, x2 rising
    # monotonically from -85 to 72.
    assert _late(plain.V, 1.0).min() > 3.0 * EX_V_MAX
    x2 = plain.x[:, 1]
    samples = x2[:: round(2.0 / EX_DT)][2:]  # every 2 s from t = 4 s
    assert (np.diff(samples) > 0).all()
    assert x2[-1] > 50.0
    # With the condition x2 stays near the constrained minimum x2 = -5 x1 (measured -40).
    assert bounded.x[-1, 1] < 0.0


def test_example_3_7_both_runs_stay_bounded():
    bounded = _example_run("3.7", True)
    plain = _example_run("3.7", False)
    V0 = bounded.V[0]  # 7346 > V_max
    for run in (bounded, plain):
        assert run.V.max() <= max(V0, EX_V_MAX) + examples.lyapunov_slack(run)
        # Both decay well inside V_max (measured max V over the last 2 s: 293 / 297).
        assert _late(run.V, 2.0).max() < 0.2 * EX_V_MAX
    # Example 3.7: the projection of nominal control onto the constraint does not increase V
    # beyond the bound, so once V <= V_max the condition never binds and the two runs follow
    # the same law (they differ only in the initial phase with V > V_max, where the
    # condition asks for V' <= V'_nominal).
    inside = bounded.V[:-1] <= EX_V_MAX
    assert inside.any()
    assert not bounded.binding[inside].any()
    assert bounded.binding[~inside].any()  # measured: binds at 0.97 s < t < 4.98 s only
    # Same late behaviour: the final states agree closely (measured |dx| = 0.12 at 20 s).
    assert np.abs(bounded.x[-1] - plain.x[-1]).max() < 0.05 * np.abs(plain.x[-1]).max()


# ---------------------------------------------------------------------------------------------
# Table 3.1 / Fig. 3.6: pendulum with a velocity bound, standard vs augmented invariance control
# ---------------------------------------------------------------------------------------------
# Plant, gains and the choices the text leaves open: see safe_envs.experiments.pendulum.

DEG = pendulum.DEG
PEND_DT = pendulum.DT


def test_table_3_1_gains_versus_the_cartpole_model():
    plant = CartPole()
    # Table 3.1's kP = 10 N leaves the upright CartPole unstable (measured eigenvalue +0.69).
    assert pendulum.theta_closed_loop_eigenvalues(plant, 10.0).real.max() > 0.5
    # The adjusted stiffness gives the printed model's loop with kP = 10: s^2 + 5 s + 5.86,
    # overdamped, eigenvalues -1.87 and -3.13.
    eig = pendulum.theta_closed_loop_eigenvalues(plant, pendulum.stiffness(plant))
    assert eig.real.max() < -1.0
    assert np.abs(eig.imag).max() < 1e-6


@cache
def _pendulum_run(mode: str) -> pendulum.PendulumRun:
    """mode: "standard" (sec. 3.1, gamma = -0.1) or "k0=1" / "k0=5" (augmented, gamma = -10)."""
    return pendulum.run_pendulum(mode)


AUGMENTED = ["k0=1", "k0=5"]


@pytest.mark.parametrize("mode", AUGMENTED)
def test_pendulum_augmented_rows_match_the_models_lie_derivatives(mode):
    run = _pendulum_run(mode)
    # augment_rows (analytic chain + a', b' by directional differences) against
    # ControlAffineModel's nested differences (accuracy ~1e-7 relative): measured <= 5e-10.
    assert run.row_errors.max() < 1e-6  # ~1e-7 relative of entries up to ~5
    # The filter's integrator and the simulated chi agree (chi' = u_a integrates exactly).
    assert run.chi_drift < 1e-9


@pytest.mark.parametrize("mode", ["standard", *AUGMENTED])
def test_pendulum_velocity_bound_holds_and_is_reached(mode):
    run = _pendulum_run(mode)
    excess = run.rate - run.bound
    if mode == "standard":
        # Continuous invariance control run in sampled time reacts one step late: the "tiny
        # chattering" of Fig. 3.6a, an O(T) overshoot of at most one step's rise of theta'.
        # Measured 8.1e-5 rad/s (0.5 % of 1 deg/s), largest one-step rise 9.9e-5 rad/s.
        assert 0.0 < excess.max() <= np.diff(run.rate).max()
    else:
        # Augmented invariance control with the sampled-time conditions on the augmented
        # rows (r = 2). The only error is Assumption 3.6's: z = a~ u_a + b~ drifts within a
        # step (|z'| <= 27 rad/s^4 measured along these runs), which moves the chain's top
        # state y' by at most T^2/2 |z'| per step and y by less. Tolerance T^2/2 * 30
        # (6e-7 rad/s); measured max excess -3e-13 / -8e-13 rad/s (never above the bound).
        assert excess.max() <= PEND_DT**2 / 2.0 * 30.0
    # The bound is reached before and after the switch at t = 1 s (measured within 1e-4
    # rad/s of 1 deg/s and of 1.5 deg/s).
    before = run.bound == pendulum.velocity_bound(0.0)
    assert excess[before].max() > -0.05 * DEG
    assert excess[~before].max() > -0.05 * DEG


def test_pendulum_theta_approaches_upright_as_in_fig_3_6():
    runs = {mode: _pendulum_run(mode) for mode in ["standard", *AUGMENTED]}
    for run in runs.values():
        theta = run.theta
        # Held at the velocity bound, theta rises monotonically from -5 deg towards 0.
        assert (np.diff(theta[int(0.1 / PEND_DT) :]) > 0).all()
        assert theta.max() < 0.0
        assert theta[-1] > -1.5 * DEG  # measured -1.03 / -1.30 / -1.07 deg at 3 s
    # Fig. 3.6c: standard invariance control is fastest; larger k0 tracks it more closely.
    end = {mode: run.theta[-1] for mode, run in runs.items()}
    assert end["standard"] >= end["k0=5"] >= end["k0=1"]
    assert end["standard"] - end["k0=5"] < 0.5 * (end["standard"] - end["k0=1"])


def test_pendulum_augmented_input_is_continuous():
    standard = _pendulum_run("standard")
    # Standard invariance control switches between nominal and corrective input every few
    # steps (measured 8000+ switches, jumps of 0.10 N).
    standard_jump = np.abs(np.diff(standard.u)).max()
    assert standard_jump > 0.05
    assert switch_count(standard.active) > 1000
    for mode in AUGMENTED:
        run = _pendulum_run(mode)
        # u = chi moves by T u_a per step: measured max jump 4.4e-4 N, 1/230 of standard's.
        assert np.abs(np.diff(run.u)).max() < standard_jump / 10.0
        # Switching moves to u' and happens rarely (measured 14 / 10 switches vs 8230).
        assert switch_count(run.active) < switch_count(standard.active) / 10
