"""Invariance functions (3.10)-(3.13), Lemma 3.1 and the corrective pseudo input (3.16)-(3.28)."""

import math

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.control.invariance import (
    corrective_pseudo_input,
    invariance_function,
    prediction_polynomial,
)

finite = st.floats(-5.0, 5.0, allow_nan=False)
negative = st.floats(-20.0, -0.05)


def brute_force_phi(chain, gamma):
    """max over a dense time grid of p(gamma, dt), (3.11): the definition (3.10) itself."""
    r = len(chain)
    # p falls for dt beyond the roots' bound; 1 + max|coef|/|gamma| * r! bounds all of them.
    horizon = 2.0 + 10.0 * max(abs(c) for c in chain) / abs(gamma) * math.factorial(r)
    grid = np.linspace(0.0, horizon, 400_001)
    values = prediction_polynomial(np.array(chain), gamma, grid)
    peak = int(values.argmax())
    # A grid of a long horizon is coarse near an early peak (chain (0, 1, -4), gamma -0.125:
    # peak at dt = 0.249, grid step 0.0048, 1.4e-6 below the maximum): refine between the
    # grid points next to it.
    lo, hi = grid[max(peak - 1, 0)], grid[min(peak + 1, grid.size - 1)]
    refined = scipy.optimize.minimize_scalar(
        lambda dt: -prediction_polynomial(np.array(chain), gamma, np.array([dt]))[0],
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-12 * (1.0 + hi)},
    )
    return max(values[peak], -refined.fun)


@pytest.mark.parametrize("r", [1, 2, 3])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_invariance_function_equals_brute_force_maximum(r, data):
    chain = [data.draw(finite) for _ in range(r)]
    gamma = data.draw(negative)
    phi = invariance_function(np.array([chain]), np.array([r]), np.array([gamma]))[0]
    expected = brute_force_phi(chain, gamma)
    # The refined grid maximum can only lie below the true one, by a second-order amount in
    # the optimizer's step (p' = 0 at the peak): the closed form must be a hair above it.
    assert phi >= expected - 1e-9
    assert phi <= expected + 1e-6 * (1 + abs(expected))


def test_closed_forms_match_thesis_examples():
    # (3.12): r = 1 gives Phi = h.
    assert invariance_function(np.array([[-0.3]]), np.array([1]), np.array([-2.0]))[0] == -0.3
    # (3.13): r = 2 with h' > 0 gives h - h'^2 / (2 gamma); with h' <= 0 it gives h.
    phi = invariance_function(
        np.array([[-1.0, 2.0], [-1.0, -2.0]]), np.array([2, 2]), np.array([-4.0, -4.0])
    )
    np.testing.assert_allclose(phi, [-1.0 + 4.0 / 8.0, -1.0])


@pytest.mark.parametrize("r", [2, 3])
def test_lemma_3_1_invariant_set_inside_admissible_set(r):
    rng = np.random.default_rng(r)
    chains = rng.uniform(-3, 3, size=(20_000, r))
    gamma = -rng.uniform(0.1, 10, size=20_000)
    phi = invariance_function(chains, np.full(20_000, r), gamma)
    inside = phi <= 0
    assert inside.sum() > 1000  # the sample covers the invariant set
    assert (chains[inside, 0] <= 0).all()  # G within H
    # ... and the invariant set is a proper subset for r >= 2 (Example 3.4).
    assert ((chains[:, 0] <= 0) & ~inside).any()


def test_corrective_pseudo_input_cases_for_relative_degree_two():
    gamma = np.full(6, -3.0)
    chains = np.array(
        [
            [-0.1, 2.0],  # N_2a: Phi > 0, h' >= 0 -> gamma
            [0.5, 0.0],  # N_2a with h' = 0 -> gamma
            [0.5, -2.0],  # N_2d below the re-entry curve (h'^2 >= 2 |gamma| h = 3) -> 0
            [0.5, -1.0],  # N_2d above it: falls too slowly to re-enter in bounded time -> gamma
            [0.0, 0.0],  # N_2c: on the bound at rest -> 0
            [-1.0, 0.1],  # inactive -> no bound
        ]
    )
    degree = np.full(6, 2)
    phi = invariance_function(chains, degree, gamma)
    z_c = corrective_pseudo_input(phi, chains, degree, gamma)
    np.testing.assert_array_equal(z_c, [-3.0, -3.0, 0.0, -3.0, 0.0, np.inf])


def test_corrective_pseudo_input_relative_degree_one():
    chains = np.array([[0.2], [0.0], [-0.2]])
    gamma = np.full(3, -1.0)
    degree = np.ones(3, dtype=int)
    z_c = corrective_pseudo_input(invariance_function(chains, degree, gamma), chains, degree, gamma)
    np.testing.assert_array_equal(z_c, [-1.0, 0.0, np.inf])  # (3.21)-(3.24)
