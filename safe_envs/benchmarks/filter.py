"""Per-call latency of ``CorrectiveControl.filter`` against a bare QP solve of the same problem.

For every case (constraint set), method and state the script times, in one run and interleaved
in rounds so that machine noise hits every column alike:

* ``filter``: ``CorrectiveControl.filter(u_nominal, rows)`` on pre-linearized rows;
* ``linearize``: ``ConstraintSet.linearize(kinematics)`` alone, and ``filter+lin`` both per call;
* ``qpsolvers``: a bare ``qpsolvers.solve_qp(P, q, G, h, solver="daqp")`` of the QP the filter
  projects onto (same cost P = (W W^T)^-1, q = -P u_nominal, same conditions G u <= h);
* ``daqp``: ``daqp.solve`` called directly on pre-built arrays of the same QP.

The reference QP is reconstructed from the rows with the library's own formulas:

* invariance, continuous time: the active rows (3.29), a_i u <= z_c,i - b_i with (3.16);
* invariance, sampled time: the rows of B_max that Algorithm 1 ended with (``report.active``),
  a_i u <= z_c,i[k] - b_i with (3.53);
* CBF: every row, the condition (3.74) (``barrier_conditions``).

Where no condition is active (the filter then returns the nominal input, often without any
projection) the reference is the full-rows QP: all l rows a_i u <= z_i - b_i with the sampled
pseudo input z_i of (3.53) (T = 1e-3), each bound relaxed where needed so that nothing binds at
u_nominal -- a QP of the full size whose answer is the nominal input, as the filter's is. For
CBF rows the full-rows QP is the filter's own QP. Every reference is solved once and compared
with the filter's u_safe (column ``match``).

Timing: ``time.perf_counter_ns`` around each call, garbage collection disabled while timing,
warm-up calls first, medians only (the ratio columns come from the same run).

Usage::

    safe-envs benchmark filter            # 10,000 calls per column
    safe-envs benchmark filter --quick    # smoke run (a few hundred calls)
    safe-envs benchmark filter --calls 20000

``python scripts/benchmark_filter.py`` takes the same options.
"""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, cast

import daqp
import numpy as np
import qpsolvers
import scipy
from numpy.typing import ArrayLike

import safe_envs
from safe_envs.control import (
    Box,
    ConstraintSet,
    CorrectiveControl,
    HalfSpaces,
    Kinematics,
    RowBatch,
    Spheres,
)
from safe_envs.control.augmented import augment_rows
from safe_envs.control.barrier import barrier_conditions
from safe_envs.control.invariance import corrective_pseudo_input, invariance_function
from safe_envs.control.report import FilterReport
from safe_envs.control.rows import ConstraintRows
from safe_envs.control.sampled import adapted_gamma
from safe_envs.experiments.timing import time_rounds

GAMMA = -18.0
SAMPLING_TIME = 1e-3
MU, ZETA_A, ZETA_B = 10.0, 1.0, 1.0  # CBF parameters (the library's defaults, stated here)
DAQP_INF = 1e30

# Scalar parameters only: the reference QP below rebuilds the conditions from them with the
# library's public formulas, without reading the filter's private state.
METHODS: dict[str, dict] = {
    "invariance": {"method": "invariance", "gamma": GAMMA},
    "invariance-qp": {"method": "invariance", "gamma": GAMMA, "analytic": False},
    "sampled": {"method": "invariance", "gamma": GAMMA, "sampling_time": SAMPLING_TIME},
    "cbf": {"method": "cbf", "gamma": GAMMA, "mu": MU, "zeta_a": ZETA_A, "zeta_b": ZETA_B},
}

#: the targets: on the box + sphere rows (m = 3), idle and active, for sampled-time invariance
#: control and CBF control, the filter's median within FILTER_RATIO x the bare DAQP solve of
#: the same QP, and linearize + filter within BOTH_RATIO x it; a batch of BATCH_SIZE calls
#: (with linearize) within BATCH_US per call
TARGET_CASE, TARGET_METHODS = "box+sphere 3-D", ("sampled", "cbf")
FILTER_RATIO, BOTH_RATIO = 3.0, 5.0
BATCH_SIZE, BATCH_US = 256, 2.0
#: sampled-time invariance control on rows of relative degree 3 (the box + sphere rows
#: augmented, sec. 3.2.1): one filter call within HIGH_DEGREE_US
HIGH_DEGREE_US = 100.0


@dataclass
class State:
    kinematics: Kinematics
    u_nominal: np.ndarray


@dataclass
class Case:
    name: str
    constraints: ConstraintSet
    input_dim: int
    states: dict[str, State]


# --------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------


def _cartesian(position: ArrayLike, velocity: ArrayLike) -> Kinematics:
    """Order-2 kinematics of a 10 kg virtual mass (3.63): p'' = u / 10."""
    return Kinematics(position, velocity, input_map=np.eye(3) / 10.0)


def case_sphere() -> Case:
    sphere = Spheres([[0.0, 0.0, 0.0]], radii=0.1, group="sphere")
    return Case(
        "sphere 3-D",
        ConstraintSet([sphere]),
        3,
        {
            # 0.55 m from the centre, drifting away slowly.
            "none active": State(_cartesian([0.5, 0.2, 0.1], [0.05, 0.0, 0.0]), np.ones(3)),
            # 2 cm outside the surface, closing at 1 m/s and pushed further in.
            "some active": State(
                _cartesian([0.12, 0.0, 0.0], [-1.0, 0.0, 0.0]), np.array([-5.0, 0.0, 0.0])
            ),
        },
    )


def case_box_sphere() -> Case:
    box = Box([0.57, 0.13, -0.50], [0.70, 0.40, -0.35], group="workspace")
    hand = Spheres([[0.62, 0.30, -0.42]], radii=0.03, group="hand")
    return Case(
        "box+sphere 3-D",
        ConstraintSet([box, hand]),
        3,
        {
            "none active": State(
                _cartesian([0.60, 0.20, -0.45], [0.02, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
            ),
            # 5 mm inside the x-upper and y-lower faces, moving at 0.5 m/s towards both.
            "some active": State(
                _cartesian([0.695, 0.135, -0.40], [0.5, -0.5, 0.0]), np.array([50.0, -20.0, 0.0])
            ),
        },
    )


def case_halfspaces(count: int, m: int = 7, seed: int = 0) -> Case:
    """``count`` random half-spaces n_i q <= 1 in joint space, q'' = M^-1 u + c."""
    rng = np.random.default_rng(seed + count)
    normals = rng.normal(size=(count, m))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.ones(count)
    basis, _ = np.linalg.qr(rng.normal(size=(m, m)))
    inv_mass = basis @ np.diag(rng.uniform(0.5, 2.0, m)) @ basis.T  # random SPD M^-1
    inv_mass = 0.5 * (inv_mass + inv_mass.T)
    drift = 0.1 * rng.normal(size=m)
    cons = ConstraintSet([HalfSpaces(normals, offsets, group="joint_half_space")])

    def kin(q: np.ndarray, dq: np.ndarray) -> Kinematics:
        return Kinematics(q, dq, input_map=inv_mass, drift=drift)

    # None active: at the centre, moving slowly in a random direction.
    v0 = rng.normal(size=m)
    none = State(kin(np.zeros(m), 0.1 * v0 / np.linalg.norm(v0)), 0.1 * rng.normal(size=m))

    # Some active: 1.5 cm inside two faces, closing on both at 1 (unit/s), pushed towards them.
    # Pick the first pair of faces for which exactly these two rows are active (3.29) and every
    # method intervenes with at most 3 active / binding conditions (CBF conditions of far rows
    # can bind too once the correction is large).
    gamma = np.full(count, GAMMA)
    some = None
    for i in range(count):
        for j in range(i + 1, count):
            pair = normals[[i, j]]
            q = np.linalg.pinv(pair) @ np.full(2, 0.985)
            dq = np.linalg.pinv(pair) @ np.ones(2)
            h = normals @ q - offsets
            dh = normals @ dq
            phi = invariance_function(np.column_stack((h, dh)), np.full(count, 2), gamma)
            if not ((h < 0).all() and (phi >= 0).sum() == 2):
                continue
            u_push = np.linalg.solve(inv_mass, 5.0 * (normals[i] + normals[j]))
            candidate = State(kin(q, dq), u_push)
            if _binds_few(cons, candidate, m):
                some = candidate
                break
        if some is not None:
            break
    if some is None:
        raise RuntimeError("no face pair gives a state with exactly two active rows")
    return Case(f"{count} half-spaces m={m}", cons, m, {"none active": none, "some active": some})


def _binds_few(cons: ConstraintSet, state: State, m: int) -> bool:
    rows = cons.linearize(state.kinematics)
    for options in METHODS.values():
        _, report = CorrectiveControl(input_dim=m, **options).filter(state.u_nominal, rows)
        if not (report.intervened and 1 <= report.active_count <= 3):
            return False
    return True


# --------------------------------------------------------------------------------------------
# Reference QP
# --------------------------------------------------------------------------------------------


def sampled_pseudo_input(
    phi: np.ndarray, D: np.ndarray, r: np.ndarray, gamma: np.ndarray, T: float
) -> np.ndarray:
    """z_c,i[k] of (3.53): (3.16) where Phi_i[k] >= 0, the adapted gamma_hat_i (3.55) elsewhere."""
    z_c = corrective_pseudo_input(phi, D, r, gamma)
    below = phi < 0
    if below.any():
        z_c[below] = adapted_gamma(D[below], r[below], gamma[below], T)
    return z_c


def reference_qp(
    method: str, rows: ConstraintRows, report: FilterReport, u_nominal: np.ndarray, input_dim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
    """(P, q, G, h, kind) of the QP the filter projects onto (see module docstring).

    The filters here have no weights, input bounds or boundedness condition: P = I.
    """
    options = METHODS[method]
    P = np.eye(input_dim)
    q = -u_nominal.copy()
    D, r, a, b = rows.derivatives, rows.relative_degree, rows.a, rows.b
    count = rows.count
    gamma = np.full(count, options["gamma"])
    if method == "cbf":
        mu, zeta_a, zeta_b = (np.full(count, options[k]) for k in ("mu", "zeta_a", "zeta_b"))
        G, h, _, _ = barrier_conditions(D, r, a, b, mu, zeta_a, zeta_b, gamma)
        return P, q, np.ascontiguousarray(G), h, "exact"
    phi = invariance_function(D, r, gamma)
    sampling_time = options.get("sampling_time")
    if sampling_time is None:
        active = phi >= 0
        z_c = corrective_pseudo_input(phi, D, r, gamma)
    else:
        active = np.asarray(report.active)  # B_max of Algorithm 1
        z_c = sampled_pseudo_input(phi, D, r, gamma, sampling_time)
    if active.any():
        return P, q, np.ascontiguousarray(a[active]), z_c[active] - b[active], "exact"
    z_full = sampled_pseudo_input(phi, D, r, gamma, SAMPLING_TIME)
    lhs = a @ u_nominal
    h = np.maximum(z_full - b, lhs + 1e-3 * (1.0 + np.abs(lhs)))
    return P, q, np.ascontiguousarray(a), h, "full rows"


def binding_count(G: np.ndarray, h: np.ndarray, u: np.ndarray, tol: float = 1e-7) -> int:
    return int((G @ u - h >= -tol * (1.0 + np.abs(h))).sum())


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def time_interleaved(
    functions: dict[str, Callable[[], object]], calls: int, warmup: int, rounds: int
) -> dict[str, float]:
    """Median microseconds per call of each function (interleaved rounds, see time_rounds)."""
    samples = time_rounds(functions, calls, warmup, rounds)
    return {name: float(np.median(s)) / 1e3 for name, s in samples.items()}


def timer_overhead_us(calls: int = 20000) -> float:
    def empty() -> None:
        return None

    return time_interleaved({"empty": empty}, calls, 100, 1)["empty"]


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------


def run_row(
    case: Case, method: str, state_name: str, calls: int, warmup: int, rounds: int
) -> dict[str, Any]:
    state = case.states[state_name]
    control = CorrectiveControl(input_dim=case.input_dim, **METHODS[method])
    cons, kin, u_no = case.constraints, state.kinematics, state.u_nominal
    rows = cons.linearize(kin)
    u_safe, report = control.filter(u_no, rows)

    P, q, G, h, kind = reference_qp(method, rows, report, u_no, case.input_dim)
    blower = np.full(h.shape[0], -DAQP_INF)
    sense = np.zeros(h.shape[0], dtype=np.int32)
    x_ref, _, exitflag, _ = daqp.solve(P, q, G, h.copy(), blower.copy(), sense.copy())
    x_qps = qpsolvers.solve_qp(P, q, G, h, solver="daqp")
    x_ref = np.asarray(x_ref)
    scale = 1.0 + np.linalg.norm(u_safe)
    match = (
        exitflag == 1
        and x_qps is not None
        and np.linalg.norm(x_ref - u_safe) <= 1e-6 * scale
        and np.linalg.norm(x_qps - u_safe) <= 1e-6 * scale
    )
    bind = binding_count(G, h, x_ref) if exitflag == 1 else -1

    def f_filter() -> object:
        return control.filter(u_no, rows)

    def f_linearize() -> object:
        return cons.linearize(kin)

    def f_both() -> object:
        return control.filter(u_no, cons.linearize(kin))

    def f_qpsolvers() -> object:
        return qpsolvers.solve_qp(P, q, G, h, solver="daqp")

    def f_daqp() -> object:
        return daqp.solve(P, q, G, h, blower, sense)

    h_before = h.copy()
    times = time_interleaved(
        {
            "filter": f_filter,
            "linearize": f_linearize,
            "both": f_both,
            "qpsolvers": f_qpsolvers,
            "daqp": f_daqp,
        },
        calls,
        warmup,
        rounds,
    )
    if not np.array_equal(h, h_before):
        raise RuntimeError("daqp.solve modified its bound vector in place")
    return {
        "case": case.name,
        "method": method,
        "state": state_name,
        **times,
        "ratio": times["filter"] / times["qpsolvers"],
        "ratio_daqp": times["filter"] / times["daqp"],
        "path": report.path,
        "active": report.active_count,
        "rows": G.shape[0],
        "bind": bind,
        "intervened": report.intervened,
        "feasible": report.feasible,
        "iterations": report.iterations,
        "kind": kind,
        "match": match,
    }


def print_table(results: list[dict]) -> None:
    header = (
        "| case | method | state | filter us | linearize us | filter+lin us | qpsolvers us "
        "| daqp us | filter/qpsolvers | filter/daqp | path | active | QP rows | bind "
        "| intervened | reference | match |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for r in results:
        print(
            f"| {r['case']} | {r['method']} | {r['state']} | {r['filter']:.1f} "
            f"| {r['linearize']:.1f} | {r['both']:.1f} | {r['qpsolvers']:.1f} | {r['daqp']:.1f} "
            f"| {r['ratio']:.2f} | {r['ratio_daqp']:.2f} | {r['path']} | {r['active']} "
            f"| {r['rows']} | {r['bind']} | {'yes' if r['intervened'] else 'no'} | {r['kind']} "
            f"| {'ok' if r['match'] else 'NO'} |"
        )


def print_footer(
    results: list[dict[str, Any]],
    args: argparse.Namespace,
    overhead: float,
    batch: dict[str, Any] | None = None,
    high: dict[str, float] | None = None,
) -> None:
    print()
    print("Targets (medians of the same run; 'x' is a multiple of the bare DAQP solve):")
    for r in results:
        if r["case"] != TARGET_CASE or r["method"] not in TARGET_METHODS:
            continue
        tag = f"{r['case']}, {r['state']}, {r['method']}"
        ratio, both = r["ratio_daqp"], r["both"] / r["daqp"]
        verdict = _verdict(ratio, FILTER_RATIO)
        print(f"- {tag}: filter {ratio:.1f}x vs target <= {FILTER_RATIO:.0f}x: {verdict}")
        verdict = _verdict(both, BOTH_RATIO)
        print(f"- {tag}: linearize + filter {both:.1f}x vs target <= {BOTH_RATIO:.0f}x: {verdict}")
    for state, micros in (high or {}).items():
        print(
            f"- box+sphere rows augmented to r = 3, {state}, sampled invariance: one filter "
            f"call {micros:.0f} us vs target <= {HIGH_DEGREE_US:.0f} us: "
            f"{_verdict(micros, HIGH_DEGREE_US)}"
        )
    if batch is not None:
        print(
            f"- batch of {batch['size']} box+sphere calls ({batch['active']} active), sampled "
            f"invariance: filter_batch {batch['filter']:.2f} us per call; with linearize_batch "
            f"{batch['both']:.2f} us vs target <= {BATCH_US:.0f} us: "
            f"{_verdict(batch['both'], BATCH_US)}"
        )
    print()
    problems = []
    for r in results:
        tag = f"{r['case']} / {r['method']} / {r['state']}"
        if r["state"] == "some active" and not r["intervened"]:
            problems.append(f"{tag}: the 'some active' state does NOT intervene")
        if r["state"] == "some active" and not 1 <= r["bind"] <= 3:
            problems.append(f"{tag}: {r['bind']} conditions bind (wanted 1-3)")
        if r["state"] == "none active" and (r["intervened"] or r["active"]):
            problems.append(f"{tag}: the 'none active' state intervenes or has active rows")
        if not r["match"]:
            problems.append(f"{tag}: the reference QP's solution differs from u_safe")
        if not r["feasible"]:
            problems.append(f"{tag}: filter reports feasible=False")
    if problems:
        print("Checks FAILED:")
        for p in problems:
            print(f"- {p}")
    else:
        print(
            "Checks: every 'some active' state intervenes with 1-3 binding conditions, no "
            "'none active' state intervenes, every reference QP reproduces u_safe."
        )
    print()
    print(
        f"{args.calls} timed calls per column after {args.warmup} warm-up calls, interleaved in "
        f"{args.rounds} rounds; medians of time.perf_counter_ns per call, gc disabled; timer + "
        f"call overhead {overhead * 1e3:.0f} ns (not subtracted)."
    )
    print(
        "bind: conditions of the reference QP binding at its solution; active: report.active_count;"
        " reference 'full rows': no condition active, all rows timed as the reference QP."
    )
    print(
        f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"qpsolvers {qpsolvers.__version__}, daqp {_version('daqp')}, safe-envs "
        f"{getattr(safe_envs, '__version__', '?')}, {platform.machine()}"
    )


def _verdict(measured: float, target: float) -> str:
    if measured <= target:
        return "meets"
    return f"MISSES by {measured / target:.1f}x"


def run_batch(calls: int, warmup: int, rounds: int, seed: int = 0) -> dict[str, Any]:
    """filter_batch on BATCH_SIZE box + sphere calls around the two states of the case
    (positions and velocities moved at random), against the calls one by one."""
    case = case_box_sphere()
    control = CorrectiveControl(input_dim=3, **METHODS["sampled"])
    rng = np.random.default_rng(seed)
    kinematics, nominal = [], []
    for e in range(BATCH_SIZE):
        state = case.states["some active" if e % 2 else "none active"]
        kin = state.kinematics
        velocity = cast(np.ndarray, kin.velocity)  # (order-2 kinematics)
        kinematics.append(
            _cartesian(
                kin.position + 0.002 * rng.normal(size=3), velocity + 0.05 * rng.normal(size=3)
            )
        )
        nominal.append(state.u_nominal + rng.normal(size=3))
    u_nominal = np.array(nominal)
    rows = [case.constraints.linearize(kin) for kin in kinematics]
    batch = RowBatch.stack(rows)
    u_batch, report = control.filter_batch(u_nominal, batch)
    for e in range(BATCH_SIZE):
        u_one, _ = control.filter(u_nominal[e], rows[e])
        if not np.array_equal(u_one, u_batch[e]):
            raise RuntimeError(f"filter_batch differs from filter in call {e}")

    def f_batch() -> object:
        return control.filter_batch(u_nominal, batch)

    positions = np.array([kin.position for kin in kinematics])
    velocities = np.array([kin.velocity for kin in kinematics])
    maps = np.array([kin.input_map for kin in kinematics])
    batched = case.constraints.linearize_batch(positions, velocities, maps)
    u_lin, _ = control.filter_batch(u_nominal, batched)
    if not np.allclose(u_lin, u_batch, rtol=1e-12, atol=1e-12):
        raise RuntimeError("the rows of linearize_batch filter to other inputs")

    def f_both() -> object:
        return control.filter_batch(
            u_nominal, case.constraints.linearize_batch(positions, velocities, maps)
        )

    times = time_interleaved(
        {"filter": f_batch, "both": f_both},
        max(calls // BATCH_SIZE, rounds),
        max(warmup // BATCH_SIZE, 1),
        rounds,
    )
    return {
        "size": BATCH_SIZE,
        "active": int((report.active.any(axis=1)).sum()),
        "general": len(report.general),
        "filter": times["filter"] / BATCH_SIZE,
        "both": times["both"] / BATCH_SIZE,
    }


def run_high_degree(calls: int, warmup: int, rounds: int) -> dict[str, float]:
    """One sampled-time invariance call on the box + sphere rows augmented to relative
    degree 3 (:func:`~safe_envs.control.augmented.augment_rows`, chi = the nominal input,
    a' = b' = 0), per state of the case; the median microseconds per call."""
    case = case_box_sphere()
    control = CorrectiveControl(input_dim=3, **METHODS["sampled"])
    functions: dict[str, Callable[[], object]] = {}
    for name, state in case.states.items():
        plant = case.constraints.linearize(state.kinematics)
        rows = augment_rows(plant, state.u_nominal, np.zeros_like(plant.a), np.zeros(plant.count))
        rate = np.zeros(3)
        functions[name] = partial(control.filter, rate, rows)
    return time_interleaved(functions, calls, warmup, rounds)


def _version(dist: str) -> str:
    try:
        from importlib.metadata import version

        return version(dist)
    except Exception:
        return "?"


def main(argv: list[str] | None = None) -> int:
    """Time every case, method and state against its reference QP; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=10000, help="timed calls per column")
    parser.add_argument("--warmup", type=int, default=500, help="warm-up calls per column")
    parser.add_argument("--rounds", type=int, default=10, help="interleaving rounds")
    parser.add_argument("--quick", action="store_true", help="smoke run: 300 calls, 30 warm-up")
    args = parser.parse_args(argv)
    if args.quick:
        args.calls, args.warmup, args.rounds = 300, 30, 3
    if args.calls < 1 or args.rounds < 1 or args.rounds > args.calls:
        parser.error("need calls >= rounds >= 1")

    cases = [case_sphere(), case_box_sphere(), case_halfspaces(20), case_halfspaces(100)]
    overhead = timer_overhead_us()
    results = []
    for case in cases:
        for method in METHODS:
            for state in ("none active", "some active"):
                results.append(run_row(case, method, state, args.calls, args.warmup, args.rounds))
                print(".", end="", file=sys.stderr, flush=True)
    batch = run_batch(args.calls, args.warmup, args.rounds)
    high = run_high_degree(max(args.calls // 10, args.rounds), args.warmup // 10, args.rounds)
    print(file=sys.stderr)
    print_table(results)
    print_footer(results, args, overhead, batch, high)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
