"""Properties of CorrectiveControl over random constraint rows (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safe_envs.control import ConstraintRows, CorrectiveControl

value = st.floats(-2.0, 2.0, allow_nan=False)


@st.composite
def filter_problems(draw):
    m = draw(st.integers(1, 4))
    count = draw(st.integers(1, 6))
    degree = np.array(draw(st.lists(st.integers(1, 2), min_size=count, max_size=count)))
    chains = draw(arrays(float, (count, 2), elements=value))
    a = draw(arrays(float, (count, m), elements=st.floats(-3, 3)))
    a[np.abs(a).sum(axis=1) < 1e-2, 0] = 1.0
    b = draw(arrays(float, count, elements=value))
    u_no = draw(arrays(float, m, elements=st.floats(-20, 20)))
    gamma = -draw(st.floats(0.5, 10.0))
    return ConstraintRows(chains, a, b, degree), u_no, gamma


def thesis_pseudo_input(h, dh, r, gamma):
    """z_c from (3.21)-(3.28) written out case by case; None where inactive."""
    if r == 1:
        return None if h < 0 else (gamma if h > 0 else 0.0)
    phi = h if dh <= 0 else h - dh**2 / (2 * gamma)
    if phi < 0:
        return None
    if phi > 0 and dh >= 0:
        return gamma  # N_2a
    if phi == 0 and dh > 0:
        return gamma  # N_2b
    return 0.0  # N_2c, N_2d


@settings(max_examples=300, deadline=None)
@given(filter_problems())
def test_invariance_output_satisfies_thesis_conditions_when_feasible(problem):
    rows, u_no, gamma = problem
    u, report = CorrectiveControl(rows.input_dim, gamma=gamma).filter(u_no, rows)
    assert np.isfinite(u).all()
    for i in range(rows.count):
        z_c = thesis_pseudo_input(rows.h[i], rows.derivatives[i, 1], rows.relative_degree[i], gamma)
        assert report.active[i] == (z_c is not None)
        if z_c is not None and report.feasible:
            z = rows.a[i] @ u + rows.b[i]
            assert z <= z_c + 1e-9 * (1 + abs(z_c) + np.abs(rows.a[i]) @ np.abs(u) + abs(rows.b[i]))
    if not report.feasible:
        assert report.fallback in ("slack", "least_squares")


@settings(max_examples=300, deadline=None)
@given(filter_problems(), st.sampled_from(["invariance", "cbf"]), st.booleans())
def test_admissible_nominal_passes_unchanged_and_filtering_is_idempotent(problem, method, sampled):
    rows, u_no, gamma = problem
    control = CorrectiveControl(
        rows.input_dim, method=method, gamma=gamma, sampling_time=1e-2 if sampled else None
    )
    u, report = control.filter(u_no, rows)
    assert np.isfinite(u).all()
    if not report.intervened:
        assert np.array_equal(u, u_no)
    if report.feasible:
        # The safe input is admissible for the same conditions: filtering it again keeps it.
        again, second = control.filter(u, rows)
        np.testing.assert_allclose(again, u, atol=1e-7 * (1 + np.abs(u).max()))
        assert second.feasible


def test_cbf_output_is_lipschitz_in_the_state():
    """CBF control is Lipschitz (Theorem 3.7): small state changes give small input changes,
    where the switching law of invariance control jumps."""
    a = np.array([[1.0]])
    jumps = {}
    for method in ("cbf", "invariance"):
        control = CorrectiveControl(1, method=method, gamma=-2.0, mu=1.0)
        outputs = []
        for h in np.linspace(-0.3, -0.05, 2501):  # the invariance law switches at h = -0.09
            rows = ConstraintRows([[h, 0.6]], a, [0.0], [2])
            outputs.append(control.filter([5.0], rows)[0][0])
        jumps[method] = np.abs(np.diff(outputs)).max()
    step = 0.25 / 2500
    # Measured slope of the CBF law here: ~371 per unit of h; the switching law jumps by
    # 7 = 5 - (-2) (nominal to gamma) within one grid step.
    assert jumps["cbf"] < 500 * step
    assert jumps["invariance"] == 7.0
