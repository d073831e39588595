"""Per-call time of the trap test (Farkas' lemma, Theorem 5.2) against a general LP solver.

Random conditions A u <= beta of one agent (k = 3..10 rows, m = 2 or 3 inputs), as the shared
filter meets them: ``trap_certificate`` (DAQP in its LP mode, with the shortcuts) and scipy's
HiGHS on the same normalized LP, interleaved in rounds. Medians per outcome.

Usage::

    safe-envs benchmark traps            # 2000 problems per outcome
    safe-envs benchmark traps --quick

``python scripts/benchmark_traps.py`` takes the same options.
"""

from __future__ import annotations

import argparse
from typing import cast

import numpy as np
from scipy.optimize import linprog

from safe_envs.control.shared.traps import trap_certificate
from safe_envs.experiments.timing import time_rounds

#: problems ``(A, beta)`` of one outcome
_Problems = list[tuple[np.ndarray, np.ndarray]]


def problems(count: int, rng: np.random.Generator) -> dict[str, _Problems]:
    """``count`` problems of each outcome: u = 0 admissible, LP free, LP trapped."""
    out: dict[str, _Problems] = {"beta >= 0 (no LP)": [], "LP, free": [], "LP, trapped": []}
    while min(len(v) for v in out.values()) < count:
        k, m = int(rng.integers(3, 11)), int(rng.integers(2, 4))
        A = rng.normal(size=(k, m))
        beta = rng.normal(size=k) - 0.3
        if rng.random() < 0.2:
            beta = np.abs(beta)
        if beta.min() >= 0:
            key = "beta >= 0 (no LP)"
        else:
            key = "LP, trapped" if trap_certificate(A, beta).trapped else "LP, free"
        if len(out[key]) < count:
            out[key].append((A, beta))
    return out


def highs(A: np.ndarray, beta: np.ndarray) -> float:
    """min beta_n^T z s.t. A_n^T z = 0, sum z <= 1, z >= 0 with rows normalized (HiGHS)."""
    norms = np.linalg.norm(A, axis=1)
    An, bn = A / norms[:, None], beta / norms
    result = linprog(
        bn, A_ub=np.ones((1, len(bn))), b_ub=[1.0], A_eq=An.T, b_eq=np.zeros(A.shape[1])
    )
    return float(cast(float, result.fun))  # (a number: the LP always has a minimum)


def main(argv: list[str] | None = None) -> int:
    """Time trap_certificate against HiGHS on random problems; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    count = 100 if args.quick else args.count
    cases = problems(count, np.random.default_rng(0))
    print(f"{'outcome':<20} {'trap_certificate us':>20} {'HiGHS us':>10} {'ratio':>7}")
    for name, items in cases.items():
        index = {"i": 0}

        def ours(items: _Problems = items, index: dict[str, int] = index) -> None:
            A, beta = items[index["i"] % len(items)]
            index["i"] += 1
            trap_certificate(A, beta)

        def general(items: _Problems = items, index: dict[str, int] = index) -> None:
            A, beta = items[index["i"] % len(items)]
            highs(A, beta)

        samples = time_rounds({"ours": ours, "highs": general}, len(items), 10, 5)
        a, b = np.median(samples["ours"]) / 1e3, np.median(samples["highs"]) / 1e3
        print(f"{name:<20} {a:>20.1f} {b:>10.1f} {b / a:>7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
