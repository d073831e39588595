"""Sampled-time pieces (sec. 3.2.2): exact one-step prediction, Phi^max and adapted gamma."""

import math

import numpy as np
import pytest

from safe_envs.control import CorrectiveControl, HalfSpaces, Kinematics
from safe_envs.control.invariance import invariance_function
from safe_envs.control.sampled import (
    adapted_gamma,
    max_invariance_over_interval,
    propagate_chain,
)

T = 1e-2


def exact_chain(chain, z, t):
    """States of the integrator chain after time t under constant z, by (3.8)-(3.9)."""
    r = len(chain)
    out = []
    for k in range(r):
        value = sum(chain[k + j] * t**j / math.factorial(j) for j in range(r - k))
        out.append(value + z * t ** (r - k) / math.factorial(r - k))
    return np.array(out)


@pytest.mark.parametrize("r", [1, 2, 3])
def test_propagation_is_exact_for_constant_pseudo_input(r):
    rng = np.random.default_rng(r)
    chains = rng.normal(size=(50, r))
    z = rng.normal(size=50)
    nxt = propagate_chain(chains, np.full(50, r), z, T)
    for i in range(50):
        np.testing.assert_allclose(nxt[i], exact_chain(chains[i], z[i], T), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_phi_max_bounds_phi_over_the_whole_interval(r):
    rng = np.random.default_rng(10 + r)
    n = 300
    chains = rng.normal(scale=[1e-3, 0.2, 5.0, 20.0][:r], size=(n, r))
    z = rng.normal(scale=30.0, size=n)
    gamma = -rng.uniform(1, 30, size=n)
    degree = np.full(n, r)
    phi_now = invariance_function(chains, degree, gamma)
    phi_max = max_invariance_over_interval(chains, degree, gamma, z, T, phi_now)
    samples = np.stack(
        [
            invariance_function(propagate_chain(chains, degree, z, t), degree, gamma)
            for t in np.linspace(0, T, 401)
        ]
    )
    dense_max = samples.max(axis=0)
    assert (phi_max >= dense_max - 1e-12).all()  # never an underestimate
    np.testing.assert_allclose(phi_max, dense_max, atol=1e-6 * np.abs(dense_max).max())


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_adapted_gamma_keeps_the_interval_admissible(r):
    """With z = gamma_hat the chain ends the step with Phi <= 0 and never exceeds h = 0."""
    rng = np.random.default_rng(20 + r)
    n = 200
    gamma = np.full(n, -5.0)
    degree = np.full(n, r)
    chains = rng.normal(scale=0.05, size=(n, r))
    phi = invariance_function(chains, degree, gamma)
    chains, gamma, degree = chains[phi < 0], gamma[phi < 0], degree[phi < 0]
    gamma_hat = adapted_gamma(chains, degree, gamma, T)
    assert np.isfinite(gamma_hat).all()
    for t in np.linspace(0, T, 101):
        h = propagate_chain(chains, degree, gamma_hat, t)[:, 0]
        assert (h <= 1e-12).all()


def double_integrator_run(sampling_time, steps=4000, dt=1e-3):
    """Fig. 3.4 setting: x'' = u, x <= 0, u_nominal = -(x - 1)."""
    control = CorrectiveControl(1, gamma=-1.0, sampling_time=sampling_time)
    wall = HalfSpaces([[1.0]], [0.0])
    x, v = -0.5, 0.0
    worst, switches, previous = -np.inf, 0, False
    for _ in range(steps):
        rows = wall.linearize(
            Kinematics.trusted(np.array([x]), np.array([v]), np.eye(1), np.zeros(1))
        )
        u, report = control.filter(np.array([1.0 - x]), rows)
        switches += report.intervened != previous
        previous = report.intervened
        x, v = x + dt * v + 0.5 * dt * dt * u[0], v + dt * u[0]
        worst = max(worst, x)
    return worst, switches


def test_sampled_method_removes_violation_and_chattering_of_continuous_law():
    sampled_worst, sampled_switches = double_integrator_run(1e-3)
    continuous_worst, continuous_switches = double_integrator_run(None)
    assert sampled_worst <= 1e-9
    assert continuous_worst > 1e-6
    assert sampled_switches <= 5 < 100 < continuous_switches
