"""The compiled kernel (safe_envs/control/kernel.py) against the general path of the filter.

``CorrectiveControl.filter`` hands the calls the kernel covers to it and the rest (and every
call the kernel declines: QP needed, bounds binding, non-finite data) to the general path,
``CorrectiveControl._general``. For random problems both are run on the same call; they must
agree:

* the same input up to the rounding of the matrix products (1e-12 relative to the terms);
* the same report: path, feasibility, active and outside masks, iterations, and the values
  and h of every row to the same rounding;
* the same error (type and message) where the general path raises.

The fuzz problems come from fuzz_strategies (the same as test_filter_fuzz.py's), restricted
to what the kernel can take or decline: exact rows, no boundedness condition.
"""

from __future__ import annotations

import numpy as np
import pytest
from fuzz_profiles import budget
from fuzz_strategies import FilterProblem, filter_problems, raw_row_problems
from hypothesis import event, given

from safe_envs.benchmarks.filter import METHODS, _cartesian, case_box_sphere
from safe_envs.control import ConstraintRows, CorrectiveControl, RowBatch, kernel

ROUNDING = 1e-12


def _compare(problem: FilterProblem) -> None:
    control = problem.control()
    try:
        expected = control._general(
            np.asarray(problem.u_nominal, float),
            problem.rows,
            control._params(problem.rows.count),
            problem.lyapunov,
        )
    except ValueError as err:
        with pytest.raises(ValueError) as raised:
            problem.run(control)
        assert str(raised.value) == str(err)
        event("both raise")
        return
    used = _kernel_solves(control, problem)
    event(f"kernel {'solved' if used else 'declined or not applicable'}")
    u, report = problem.run(control)
    u_ref, ref = expected
    scale = 1.0 + np.abs(problem.u_nominal).max() + np.abs(u_ref).max()
    assert np.abs(u - u_ref).max() <= ROUNDING * scale, (u, u_ref)
    assert report.path == ref.path
    assert report.feasible == ref.feasible
    assert report.iterations == ref.iterations
    assert report.fallback == ref.fallback
    assert report.solver_status == ref.solver_status
    np.testing.assert_array_equal(report.active, ref.active)
    np.testing.assert_array_equal(report.outside, ref.outside)
    np.testing.assert_array_equal(report.violated, ref.violated)
    assert (report.limits is None) == (ref.limits is None)
    if ref.limits is not None:
        _close(report.limits, ref.limits)
    _close(report.values, ref.values)
    _close(report.h, ref.h)
    assert report.intervened == ref.intervened or abs(report.correction) <= ROUNDING * scale
    assert abs(report.correction - ref.correction) <= ROUNDING * scale


def _close(x: np.ndarray, y: np.ndarray) -> None:
    assert x.shape == y.shape
    same = (x == y) | (np.isnan(x) & np.isnan(y))
    finite = np.isfinite(x) & np.isfinite(y)
    with np.errstate(invalid="ignore", over="ignore"):
        near = finite & (np.abs(x - y) <= ROUNDING * (1.0 + np.abs(y)))
    assert (same | near).all(), (x, y)


def _kernel_solves(control: CorrectiveControl, problem: FilterProblem) -> bool:
    """Whether the kernel takes this call itself (instead of declining it)."""
    params = control._params(problem.rows.count)
    if (
        params.kernel_mode is None
        or problem.rows.uncertainty is not None
        or problem.rows.derivatives.shape[1] > 2
    ):
        return False
    try:
        u_no = np.asarray(problem.u_nominal, float)
        return control._kernel_call(u_no, problem.rows, params, params.kernel_mode) is not None
    except ValueError:
        return False


@budget(default=200, long=20_000)
@given(filter_problems(uncertain=False, boundedness=False))
def test_kernel_agrees_with_the_general_path(problem):
    _compare(problem)


@budget(default=150, long=15_000)
@given(raw_row_problems())
def test_kernel_agrees_with_the_general_path_on_raw_rows(problem):
    rows = problem.rows
    if rows.relative_degree.max() <= 2:  # the kernel's rows: chains of width 1 or 2
        width = int(rows.relative_degree.max())
        problem.rows = ConstraintRows(
            rows.derivatives[:, :width], rows.a, rows.b, rows.relative_degree
        )
    _compare(problem)


@pytest.mark.parametrize("method", ["invariance", "sampled", "cbf"])
@pytest.mark.parametrize("state", ["none active", "some active"])
def test_the_benchmark_cases_run_in_the_kernel(method, state):
    """The common case is the kernel's: README's box + sphere rows, idle and active."""
    case = case_box_sphere()
    kin = case.states[state]
    rows = case.constraints.linearize(kin.kinematics)
    control = CorrectiveControl(3, **METHODS[method])
    params = control._params(rows.count)
    assert params.kernel_mode in (
        kernel.CONTINUOUS_INVARIANCE,
        kernel.SAMPLED_INVARIANCE,
        kernel.CONTINUOUS_BARRIER,
        kernel.SAMPLED_BARRIER,
    )
    solved = control._kernel_call(kin.u_nominal, rows, params, params.kernel_mode)
    assert solved is not None
    u, report = solved
    u_ref, ref = control._general(kin.u_nominal, rows, params, None)
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-12 * (1 + np.abs(u_ref).max()))
    assert report.path == ref.path and report.intervened == (state == "some active")


def _variants(problem: FilterProblem, count: int, seed: int) -> tuple[np.ndarray, list]:
    """``count`` calls on the problem's constraint set: its rows and nominal input, and
    copies with the chain states, offsets and nominal input moved at random."""
    rng = np.random.default_rng(seed)
    rows = problem.rows
    calls, nominal = [rows], [np.asarray(problem.u_nominal, float)]
    for _ in range(count - 1):
        scale = rng.choice([0.0, 1e-6, 1e-2, 1.0])
        calls.append(
            ConstraintRows(
                rows.derivatives * (1 + scale * rng.normal(size=rows.derivatives.shape)),
                rows.a,
                rows.b + scale * rng.normal(size=rows.b.shape),
                rows.relative_degree,
                rows.groups,
                rows.uncertainty,
                rows.rate_a,
                rows.rate_b,
            )
        )
        nominal.append(nominal[0] + scale * rng.normal(size=nominal[0].shape))
    return np.array(nominal), calls


@budget(default=60, long=3_000)  # ten filter calls per example
@given(filter_problems(boundedness=False))
def test_a_batch_is_its_calls_one_by_one(problem):
    """filter_batch over N calls returns what N filter calls return, bit for bit."""
    control = problem.control()
    u_nominal, calls = _variants(problem, 5, seed=problem.rows.count)
    one_by_one = []
    for u, rows in zip(u_nominal, calls, strict=True):
        try:
            one_by_one.append(control.filter(u, rows))
        except ValueError as err:
            with pytest.raises(ValueError):
                control.filter_batch(u_nominal, RowBatch.stack(calls))
            event(f"raises: {str(err)[:30]}")
            return
    u_batch, report = control.filter_batch(u_nominal, RowBatch.stack(calls))
    event(f"{len(report.general)} of 5 calls in the general path")
    for e, (u, single) in enumerate(one_by_one):
        np.testing.assert_array_equal(u_batch[e], u)
        batched = report.report(e)
        for name in ("active", "values", "h", "outside", "violated"):
            np.testing.assert_array_equal(getattr(batched, name), getattr(single, name))
        for name in ("intervened", "correction", "feasible", "path", "iterations"):
            assert getattr(batched, name) == getattr(single, name), name
        assert report.as_dicts()[e] == {**single.as_dict(), "solver": single.solver}


def test_a_batch_needs_one_constraint_set_and_names_the_bad_call():
    case = case_box_sphere()
    kin = case.states["some active"]
    rows = case.constraints.linearize(kin.kinematics)
    control = CorrectiveControl(3, **METHODS["sampled"])
    batch = RowBatch.stack([rows, rows])
    with pytest.raises(ValueError, match=r"u_nominal\[1\] must be finite"):
        control.filter_batch(np.array([kin.u_nominal, [np.nan, 0.0, 0.0]]), batch)
    with pytest.raises(ValueError, match=r"u_nominal must have shape \(2, 3\)"):
        control.filter_batch(kin.u_nominal, batch)
    with pytest.raises(ValueError, match="a batch is one constraint set"):
        RowBatch.stack([rows, rows.subset(np.arange(rows.count) > 0)])
    with pytest.raises(ValueError, match="must be a RowBatch"):
        control.filter_batch(np.zeros((1, 3)), [rows])


def test_sampled_cbf_runs_in_the_kernel_unless_a_row_needs_a_limit():
    """Sampled-time CBF (3.74 held at t_k + T): the kernel solves the calls whose projected
    input is admissible over the interval, as the general path does (one projection, no
    limit), and hands the others to it."""
    case = case_box_sphere()
    control = CorrectiveControl(3, **METHODS["cbf"], sampling_time=0.02)
    rng = np.random.default_rng(4)
    solved = declined_for_limits = 0
    for trial in range(600):
        state = case.states["some active" if trial % 2 else "none active"]
        kin = state.kinematics
        moved = _cartesian(
            kin.position + 0.05 * rng.normal(size=3),
            kin.velocity + 0.5 * rng.normal(size=3),  # type: ignore[operator]
        )
        rows = case.constraints.linearize(moved)
        u_no = state.u_nominal + 5.0 * rng.normal(size=3)
        params = control._params(rows.count)
        assert params.kernel_mode == kernel.SAMPLED_BARRIER
        fast = control._kernel_call(u_no, rows, params, params.kernel_mode)
        u_ref, ref = control._general(u_no, rows, params, None)
        if fast is None:
            declined_for_limits += bool(np.isfinite(ref.limits).any())
            continue
        solved += 1
        u, report = fast
        assert np.abs(u - u_ref).max() <= ROUNDING * (1 + np.abs(u_ref).max())
        assert report.path == ref.path and report.iterations == ref.iterations == 1
        np.testing.assert_array_equal(report.active, ref.active)
        np.testing.assert_array_equal(report.limits, ref.limits)
    assert solved > 100 and declined_for_limits > 50
