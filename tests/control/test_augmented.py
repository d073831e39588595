"""Augmented invariance control (sec. 3.2.1) driving a plant with a zero-order hold."""

import numpy as np
import pytest

from safe_envs.control import (
    AugmentedInvarianceControl,
    Box,
    ConstraintSet,
    CorrectiveControl,
    HalfSpaces,
    Kinematics,
    VelocityLimits,
)
from safe_envs.control.augmented import augment_rows
from safe_envs.models import CartesianMass

DT = 1e-3


def run(control, augmented: bool, steps=2000):
    """A unit mass pushed by u_nominal = 2 N against the velocity limit v <= 1 m/s."""
    plant = CartesianMass(1.0, dim=1)
    limit = VelocityLimits(upper=[1.0], lower=[-np.inf])
    x = np.zeros(2)
    worst, inputs = -np.inf, []
    for _ in range(steps):
        rows = limit.linearize(plant.kinematics(x))
        if augmented:
            # Constant mass: a' = 0, and b = 0 so b' = 0 (3.45).
            u, _ = control.step([2.0], [0.0], augment_rows(rows, control.input, [[0.0]], [0.0]))
        else:
            u, _ = control.filter([2.0], rows)
        x = plant.step(x, u, DT)  # the input is held over the step
        worst = max(worst, x[1] - 1.0)
        inputs.append(u[0])
    return worst, np.abs(np.diff(inputs)).max(), x


def test_held_output_keeps_the_velocity_limit_and_is_continuous():
    control = AugmentedInvarianceControl(1, k0=1.0, sampling_time=DT, gamma=-10.0)
    worst, jump, x = run(control, augmented=True)
    assert worst <= 1e-12  # exact for relative degree 1 under a zero-order hold
    assert x[1] > 1.0 - 1e-6  # it does reach the limit
    # Continuous input: per-step change T |u_a| with |u_a| <= |gamma| / a = 10 near the limit,
    # against the jump of standard (switching) invariance control from 2 N to the bound.
    assert jump <= 10.0 * DT * (1 + 1e-9)
    _, standard_jump, _ = run(CorrectiveControl(1, gamma=-10.0, sampling_time=DT), False)
    assert standard_jump > 100 * jump


def test_reset_restores_the_integrator_state():
    control = AugmentedInvarianceControl(1, k0=1.0, sampling_time=DT, initial_input=[0.5])
    run(control, augmented=True, steps=50)
    assert control.input[0] != 0.5
    control.reset([0.5])
    np.testing.assert_array_equal(control.input, [0.5])
    np.testing.assert_array_equal(control.rate, [0.0])


def test_bad_augmentation_parameters():
    with pytest.raises(ValueError, match="k0"):
        AugmentedInvarianceControl(1, k0=0.0, sampling_time=DT)
    with pytest.raises(ValueError, match="sampling_time"):
        AugmentedInvarianceControl(1, k0=1.0, sampling_time=-1.0)


def test_position_constraint_with_the_integrator_ramp_followed_exactly():
    """Augmented rows of relative degree 3 (a wall on a mass, r = 2, plus the integrator):
    a plant that follows chi's ramp within the step never crosses the wall."""
    mass, wall = 2.0, 0.0
    plant = CartesianMass(mass, dim=1)
    box = HalfSpaces([[1.0]], [wall])
    control = AugmentedInvarianceControl(1, k0=5.0, sampling_time=DT, gamma=-50.0)
    p, v = -0.3, 0.0
    worst = -np.inf
    for _ in range(3000):
        rows = box.linearize(plant.kinematics(np.array([p, v])))
        u_no = 40.0 * (0.2 - p) - 10.0 * v  # PD towards a target behind the wall
        u_no_rate = -40.0 * v - 10.0 * control.input[0] / mass
        chi = control.input[0]
        control.step([u_no], [u_no_rate], augment_rows(rows, [chi], [[0.0]], [0.0]))
        rate = control.rate[0]
        # Exact motion under u(t) = chi + t * rate over the step.
        p = p + DT * v + DT**2 / 2 * chi / mass + DT**3 / 6 * rate / mass
        v = v + DT * chi / mass + DT**2 / 2 * rate / mass
        worst = max(worst, p)
    assert worst <= 1e-9
    assert worst > -1e-3  # it presses against the wall


def _box_run(gamma, T, held, rest=True, seconds=8.0, width=0.2, force=100.0, seed=0):
    """A unit mass in the box |p| <= width, nominal force switching at random between
    +-force (hostile: drives into both faces), for ``seconds``. ``rest=False`` is the old
    construction: the augmented rows filtered with (3.10)'s braking (z = gamma for ever).
    Returns the largest constraint value, the infeasible steps and the largest |u|."""
    rng = np.random.default_rng(seed)
    constraints = ConstraintSet([Box([-width], [width])])
    if rest:
        control = AugmentedInvarianceControl(1, k0=10.0, sampling_time=T, gamma=gamma, held=held)
    else:
        inner = CorrectiveControl(1, gamma=gamma, sampling_time=T)
    chi, p, v, previous, u_nominal = np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), 0.0
    worst, infeasible, largest = -np.inf, 0, 0.0
    for _ in range(round(seconds / T)):
        if rng.random() < 0.05:
            u_nominal = float(rng.choice([-force, force]) * rng.random())
        u_no = np.array([u_nominal])
        rate, previous = (u_no - previous) / T, u_no
        rows = constraints.linearize(Kinematics(p, v, np.eye(1), np.zeros(1)))
        if rest:
            chi = control.input
            augmented = augment_rows(rows, chi, np.zeros((2, 1)), np.zeros(2))
            held_input, report = control.step(u_no, rate, augmented)
            u_a = control.rate
        else:
            augmented = augment_rows(rows, chi, np.zeros((2, 1)), np.zeros(2))
            u_a, report = inner.filter(rate - 10.0 * (chi - u_no), augmented)
            held_input = chi + 0.5 * T * u_a
        infeasible += not report.feasible
        if held:
            p, v = p + T * v + T * T / 2 * held_input, v + T * held_input
        else:  # the plant follows chi's ramp
            p, v = p + T * v + T * T / 2 * chi + T**3 / 6 * u_a, v + T * chi + T * T / 2 * u_a
        if not rest:
            chi = chi + T * u_a
        worst = max(worst, float(constraints.values((p, v)).max()))
        largest = max(largest, float(np.abs(held_input).max()))
    return worst, infeasible, largest


@pytest.mark.parametrize("held", [True, False], ids=["zero-order hold", "ramp"])
@pytest.mark.parametrize("gamma", [-30.0, -300.0, -3000.0])
def test_opposite_faces_of_a_box_brake_to_rest(gamma, held):
    """A box of +-0.2 m on a unit mass (augmented relative degree 3), T = 20 ms, a hostile
    nominal force of up to 100 N: both faces' rest braking z_M agree, so every step is
    feasible and the box holds to round-off (exact prediction: ramp followed, or the
    zero-order hold predicted with held=True); the input stays bounded by the force the box
    allows (measured: at most 160 N at gamma = -3000, 40 N at -300)."""
    worst, infeasible, largest = _box_run(gamma, 0.02, held)
    assert infeasible == 0
    assert worst <= 1e-9
    assert largest <= 200.0


@pytest.mark.parametrize("gamma", [-300.0, -3000.0])
def test_the_constant_gamma_braking_of_opposite_faces_runs_away(gamma):
    """The same box under the old construction, (3.10)'s braking z = gamma for ever on the
    augmented rows: each face's braking ends accelerating toward the other face, both become
    active, the problem is infeasible and the mass leaves the box."""
    worst, infeasible, _ = _box_run(gamma, 0.02, held=False, rest=False)
    assert infeasible > 0
    assert worst > 1e-3


def test_opposite_faces_of_a_box_under_augmented_control():
    """A 1-D mass between two walls 0.26 m apart, nominal force switching every 1.2 s,
    plant following the integrator ramp exactly: the sampled-time augmented filter keeps
    |p| <= 0.13 and stays feasible (it did not with (3.10)'s braking)."""
    T = 0.02
    constraints = ConstraintSet([Box([-0.13], [0.13])])
    control = AugmentedInvarianceControl(1, k0=10.0, sampling_time=T, gamma=-500.0)
    p, v, previous = np.zeros(1), np.zeros(1), np.zeros(1)
    worst, infeasible = -np.inf, 0
    for k in range(1000):
        u_nominal = np.array([30.0 if (k // 60) % 2 == 0 else -30.0])
        rate, previous = (u_nominal - previous) / T, u_nominal
        rows = constraints.linearize(Kinematics(p, v, np.eye(1), np.zeros(1)))
        chi = control.input
        _, report = control.step(
            u_nominal, rate, augment_rows(rows, chi, np.zeros((2, 1)), np.zeros(2))
        )
        infeasible += not report.feasible
        u_a = control.rate
        p, v = p + T * v + T * T / 2 * chi + T**3 / 6 * u_a, v + T * chi + T * T / 2 * u_a
        worst = max(worst, float(constraints.values((p, v)).max()))
    assert infeasible == 0
    assert worst <= 1e-9
    assert worst > -1e-2  # it does reach the faces


def test_rest_invariance_function_is_the_peak_of_the_stop():
    """Phi_rest against a fine simulation of the bang-bang stop; from h'' = 0 the braking
    distance is h'^(3/2) / sqrt(|gamma|)."""
    from safe_envs.control.augmented import rest_braking, rest_invariance_function

    jerk = 300.0
    phi = rest_invariance_function(np.array([[-0.1, 1.0, 0.0]]), np.array([jerk]))
    np.testing.assert_allclose(phi, -0.1 + 1.0 / np.sqrt(jerk), rtol=1e-12)
    rng = np.random.default_rng(3)
    for y, v, c in rng.normal(size=(20, 3)) * [0.1, 1.0, 20.0]:
        z1, t1, t2 = (float(x[0]) for x in rest_braking(np.array([v]), np.array([c]), jerk))
        s = np.linspace(0.0, t1, 20001)
        ys = y + v * s + c * s**2 / 2 + z1 * s**3 / 6
        y1, v1, c1 = ys[-1], v + c * t1 + z1 * t1**2 / 2, c + z1 * t1
        s = np.linspace(0.0, t2, 20001)
        ys = np.concatenate((ys, y1 + v1 * s + c1 * s**2 / 2 - z1 * s**3 / 6))
        assert abs(v1 + c1 * t2 - z1 * t2**2 / 2) < 1e-9 and abs(c1 - z1 * t2) < 1e-9  # rest
        value = rest_invariance_function(np.array([[y, v, c]]), np.array([jerk]))[0]
        assert ys.max() <= value + 1e-12 and value - ys.max() < 1e-6
