"""The rows handed to a qpsolvers backend: repeats up to round-off and zero rows removed."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from safe_envs.control.qp import SAME_ROW, distinct_rows

# The projection at which quadprog never returned (long fuzz profile,
# --hypothesis-seed=5550123): rows 0 and 1 are one condition, their bounds one ulp apart.
_HEX = {
    "H": "0x1.6e26ae445fd13p-2 0x1.63a7fc292c6d8p-2 -0x1.3b87c28a5b798p-4 0x1.63a7fc292c6dap-2 "
    "0x1.86b9df66b1951p+0 0x1.23b8f6b9bb949p-1 -0x1.3b87c28a5b79ap-4 0x1.23b8f6b9bb948p-1 "
    "0x1.6619ebd964218p-1",
    "f": "0x1.0845e0052cb8ep+10 0x1.9570ef958a63cp+11 0x1.6d18defb5a250p+9",
    "A": "0x1.1b166e61df124p-5 -0x1.a8bc92eb91e75p-1 -0x1.1d5be81df4ceap-1 "
    "0x1.1b166e61df124p-5 -0x1.a8bc92eb91e75p-1 -0x1.1d5be81df4ceap-1 "
    "0x0.0p+0 -0x0.0p+0 -0x0.0p+0 0x0.0p+0 -0x0.0p+0 -0x0.0p+0 0x0.0p+0 -0x0.0p+0 -0x0.0p+0",
    "b": "-0x1.f95a941628a76p-2 -0x1.f95a941628a78p-2 0x1.8b26c9f5c6d79p+12 "
    "0x1.8b26c9f5c6d79p+12 0x1.3868b40aed45bp+3",
}


def seed_5550123_problem():
    H, f, A, b = (np.array([float.fromhex(x) for x in _HEX[k].split()]) for k in "HfAb")
    return H.reshape(3, 3), f, A.reshape(5, 3), b


def test_rows_equal_up_to_round_off_are_one_condition_and_the_tightest_stays():
    row = np.array([0.6, -0.8])
    A = np.array([row, row * (1 + 1e-15), -row, [0.0, 0.0]])
    b = np.array([1.0, np.nextafter(1.0, 0.0), 2.0, 5.0])
    kept_A, kept_b = distinct_rows(A, b)
    assert kept_A.shape == (2, 2)
    assert kept_b.min() == np.nextafter(1.0, 0.0)  # the tighter of the repeated pair
    assert np.array_equal(np.sort(kept_b), [np.nextafter(1.0, 0.0), 2.0])


def test_parallel_rows_at_different_distances_both_stay():
    row = np.array([1.0, 2.0])
    for gap in (1e-6, 1.0):
        kept_A, _ = distinct_rows(np.array([row, row]), np.array([1.0, 1.0 + gap]))
        assert kept_A.shape[0] == 2
    kept_A, _ = distinct_rows(np.array([row, row + 1e3 * SAME_ROW]), np.array([1.0, 1.0]))
    assert kept_A.shape[0] == 2


def test_a_zero_row_with_a_negative_bound_leaves_no_point():
    A, _ = distinct_rows(np.zeros((2, 3)), np.array([1.0, -1e-300]))
    assert A is None


def test_quadprog_returns_on_the_seed_5550123_projection():
    """quadprog cycled forever on it (before the rows were reduced); a subprocess keeps a
    regression from hanging the suite."""
    pytest.importorskip("quadprog")
    code = textwrap.dedent(
        """
        import numpy as np, sys
        sys.path.insert(0, "tests/control")
        from test_qp_rows import seed_5550123_problem
        from safe_envs.control.qp import solve_dense_qp
        H, f, A, b = seed_5550123_problem()
        x, status = solve_dense_qp(H, f, A, b, solver="quadprog")
        y, _ = solve_dense_qp(H, f, A, b, solver="daqp")
        print(status, np.abs(x - y).max())
        """
    )
    try:
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        pytest.fail("quadprog did not return within 60 s")
    assert done.returncode == 0, done.stderr
    status, gap = done.stdout.split()
    assert status == "found" and float(gap) < 1e-9
