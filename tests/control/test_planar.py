"""The batched planar projection equals the general projection, and finds empty polygons."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.control import Projector
from safe_envs.control.shared.planar import project_polygons
from safe_envs.control.shared.traps import trap_certificate


@given(seed=st.integers(0, 10_000), k=st.integers(1, 8), agents=st.integers(1, 6))
@settings(max_examples=150, deadline=None)
def test_planar_projection_matches_the_qp_and_the_trap_test(seed, k, agents):
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(agents, k, 2))
    if seed % 3 == 0:
        G[:, -1] = G[:, 0] * rng.uniform(0.5, 2.0)  # parallel rows occur in swarms
    h = rng.normal(size=(agents, k))
    u0 = rng.normal(scale=3.0, size=(agents, 2))
    counts = rng.integers(1, k + 1, agents)
    valid = np.arange(k)[None, :] < counts[:, None]
    u, found = project_polygons(u0, G, h, valid)
    projector = Projector(2)
    for a in range(agents):
        Ga, ha = G[a, : counts[a]], h[a, : counts[a]]
        trapped = trap_certificate(Ga, ha).trapped
        assert found[a] == (not trapped)
        if found[a]:
            expected = projector.project(u0[a], Ga, ha)
            assert expected.feasible
            np.testing.assert_allclose(u[a], expected.u, atol=1e-7 * (1 + np.abs(u0[a]).max()))
        else:
            np.testing.assert_array_equal(u[a], u0[a])


def test_an_admissible_nominal_input_passes_unchanged_and_zero_rows_count():
    u0 = np.array([[0.5, 0.5], [0.0, 0.0]])
    G = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 0.0], [1.0, 0.0]]])
    h = np.array([[1.0, 1.0], [-1.0, 5.0]])  # agent 1: 0 <= -1 cannot hold
    u, found = project_polygons(u0, G, h, np.ones((2, 2), dtype=bool))
    np.testing.assert_array_equal(u[0], u0[0])
    assert found[0] and not found[1]
