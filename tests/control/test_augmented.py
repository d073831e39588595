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


@pytest.mark.xfail(
    strict=True,
    reason="known limit: the relative-degree-3 rows of opposite box faces do not compose "
    "(each face brakes the jerk and ends accelerating toward the other face); see "
    "docs/envs.md, 'Known limits'",
)
def test_opposite_faces_of_a_box_under_augmented_control():
    """A 1-D mass between two walls 0.26 m apart, nominal force switching every 1.2 s,
    plant following the integrator ramp exactly: the sampled-time augmented filter should
    keep |p| <= 0.13 and stay feasible; today both faces become active and it is not."""
    T = 0.02
    constraints = ConstraintSet([Box([-0.13], [0.13])])
    control = AugmentedInvarianceControl(1, k0=10.0, sampling_time=T, gamma=-500.0)
    p, v, previous = np.zeros(1), np.zeros(1), np.zeros(1)
    worst, infeasible = -np.inf, 0
    for k in range(3000):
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
