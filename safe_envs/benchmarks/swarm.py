"""Per-step filter time of the shared safety filter on swarm_v0, for growing swarms.

For every swarm size n and sharing mode the script runs a seeded ``"random"`` layout
(sampled-time invariance control, Table 5.1's gamma = -20 m/s^2, T = 10 ms; ``--method
cbf`` for CBF-based control with the env's defaults) under Table
5.1's PD law toward the goals, saturated to the policy's action range [-1, 1] (5 m/s^2), and
times what the wrapper does each step: building the culled constraint rows
(``safety_rows``) and the filter call. All configurations are stepped in turns, a block of
steps each per round, so that a slow phase of this noisy machine hits all of them alike; an
episode that ends is reset with the next seed. Printed: median and 90th percentile per
step, per agent, the mean number of conditions (rows that bind or may bind this step) and the
time per condition, and the growth of the median between consecutive sizes next to the
growth of n and of the conditions. The random layouts keep the density of agents fixed, but
their goals spread over an arena that grows with sqrt(n), so larger swarms travel farther,
meet more often and have more conditions per agent: the work per condition is the measure of
how the filter itself scales.

Usage::

    safe-envs benchmark swarm                 # n = 10, 50, 100, 1000; 300 steps each
    safe-envs benchmark swarm --quick         # smoke run
    safe-envs benchmark swarm --sizes 10 100 --steps 500 --modes distributed

``python scripts/benchmark_swarm.py`` takes the same options.
"""

from __future__ import annotations

import argparse
import platform
import sys
from typing import cast

import numpy as np

import safe_envs
from safe_envs.control.shared.control import SharedReport
from safe_envs.multiagent import swarm_v0
from safe_envs.wrappers import SharedSafetyFilter

MODES = ("distributed", "centralized", "independent")
#: issue 19's targets: the median step at n = 1000 (random layout) [ms], the growth exponent
#: of the median from n = 10 to 1000, and n = HOSTILE_N agents all driving at the centre
#: (median and largest step [ms])
LARGE_MS, GROWTH = 20.0, 1.1
HOSTILE_N, HOSTILE_MEDIAN_MS, HOSTILE_MAX_MS = 50, 5.0, 50.0


class Run:
    """One filtered swarm stepped under the saturated PD law."""

    def __init__(
        self, n: int, sharing: str, method: str = "invariance", hostile: bool = False
    ) -> None:
        self.n, self.sharing, self.hostile = n, sharing, hostile
        self.base = swarm_v0.parallel_env(scenario="random", n=n, max_cycles=2000)
        self.env = SharedSafetyFilter(self.base, method=method, sharing=sharing)
        self.seed = 0
        self.env.reset(seed=self.seed)
        self.times: list[float] = []
        self.conditions: list[int] = []

    def step(self, record: bool) -> None:
        base = self.base
        if self.hostile:  # every agent drives at the swarm's centre at full input
            toward = base.position.mean(axis=0) - base.position
            norm = np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-9)
            u = toward / norm
        else:
            u = np.clip(base.nominal_inputs() / base.max_acceleration, -1.0, 1.0)
        actions = {a: u[i] for i, a in enumerate(base.possible_agents)}
        self.env.step(actions)
        if record:
            # (set by the step just taken)
            self.times.append(cast(float, self.env.last_solve_time))
            self.conditions.append(int(cast(SharedReport, self.env.last_report).conditions.sum()))
        if not base.agents:
            self.seed += 1
            self.env.reset(seed=self.seed)

    def close(self) -> None:
        self.env.close()


def main(argv: list[str] | None = None) -> int:
    """Time the shared filter on swarms of each size and sharing mode; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 50, 100, 1000])
    parser.add_argument("--modes", nargs="+", choices=MODES, default=["distributed", "centralized"])
    parser.add_argument(
        "--method",
        choices=("invariance", "cbf"),
        default="invariance",
        help="the filter's method (CBF culls far fewer pairs: its condition acts at every "
        "distance)",
    )
    parser.add_argument("--steps", type=int, default=300, help="timed steps per configuration")
    parser.add_argument("--block", type=int, default=25, help="steps per configuration per round")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="n = 10, 50; 40 steps")
    parser.add_argument(
        "--hostile",
        type=int,
        default=HOSTILE_N,
        help=f"also time n agents all driving at the swarm's centre ({HOSTILE_N}; 0: none)",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.steps, args.warmup, args.block = [10, 50], 40, 5, 10
    print(
        f"safe_envs {safe_envs.__version__}, numpy {np.__version__}, Python "
        f"{sys.version.split()[0]}, {platform.machine()}"
    )
    runs = [Run(n, mode, args.method) for n in sorted(args.sizes) for mode in args.modes]
    if args.hostile:
        runs += [Run(args.hostile, mode, args.method, hostile=True) for mode in args.modes]
    try:
        for run in runs:
            for _ in range(args.warmup):
                run.step(record=False)
        done = 0
        while done < args.steps:
            block = min(args.block, args.steps - done)
            for run in runs:
                for _ in range(block):
                    run.step(record=True)
            done += block
    finally:
        for run in runs:
            run.close()
    print(
        f"\nper-step filter time (safety_rows + filter), {args.method}, {args.steps} steps per row"
    )
    header = (
        f"{'n':>6} {'sharing':<12} {'median ms':>10} {'p90 ms':>8} {'us/agent':>9} "
        f"{'conditions':>10} {'us/cond.':>9} {'growth':>7} {'n growth':>8} {'cond. growth':>12}"
    )
    print(header)
    print("-" * len(header))
    previous: dict[str, tuple[int, float, float]] = {}
    for run in runs:
        if run.hostile:
            continue
        t = np.asarray(run.times)
        median = float(np.median(t))
        conditions = float(np.mean(run.conditions))
        growth = n_growth = c_growth = ""
        if run.sharing in previous:
            n0, m0, c0 = previous[run.sharing]
            growth, n_growth = f"{median / m0:7.1f}", f"{run.n / n0:8.1f}"
            c_growth = f"{conditions / c0:12.1f}" if c0 > 0 else ""
        previous[run.sharing] = (run.n, median, conditions)
        per_condition = f"{1e6 * median / conditions:9.1f}" if conditions > 0 else ""
        print(
            f"{run.n:>6} {run.sharing:<12} {1e3 * median:>10.3f} "
            f"{1e3 * np.percentile(t, 90):>8.3f} {1e6 * median / run.n:>9.1f} "
            f"{conditions:>10.1f} {per_condition:>9} {growth:>7} {n_growth:>8} {c_growth:>12}"
        )
    for run in runs:
        if run.hostile:
            t = np.asarray(run.times)
            print(
                f"hostile: n = {run.n} {run.sharing}, every agent at the centre: median "
                f"{1e3 * np.median(t):.3f} ms, max {1e3 * t.max():.3f} ms"
            )
    print()
    for line in verdicts(runs):
        print(line)
    print(
        "\nFor reference, a widely used centralized barrier-certificate QP for robot swarms "
        "takes about 70 ms per step at n = 64 and 750 ms at n = 128 on this kind of machine."
    )
    return 0


def _verdict(measured: float, target: float) -> str:
    return "meets" if measured <= target else f"MISSES by {measured / target:.1f}x"


def verdicts(runs: list[Run]) -> list[str]:
    """Issue 19's targets beside the measured figures: the median step at n = 1000 (random
    layout), the growth exponent of the median from n = 10 to 1000, and the hostile swarm's
    median and largest step."""
    lines = []
    by = {(r.n, r.sharing, r.hostile): np.asarray(r.times) for r in runs}
    for (n, sharing, hostile), t in by.items():
        if hostile:
            median, top = 1e3 * float(np.median(t)), 1e3 * float(t.max())
            lines.append(
                f"- hostile n = {n}, {sharing}: median {median:.2f} ms vs target <= "
                f"{HOSTILE_MEDIAN_MS:g} ms: {_verdict(median, HOSTILE_MEDIAN_MS)}; max "
                f"{top:.1f} ms vs target <= {HOSTILE_MAX_MS:g} ms: {_verdict(top, HOSTILE_MAX_MS)}"
            )
        elif n == 1000:
            median = 1e3 * float(np.median(t))
            lines.append(
                f"- n = 1000, {sharing}: median {median:.1f} ms vs target <= {LARGE_MS:g} ms: "
                f"{_verdict(median, LARGE_MS)}"
            )
            small = by.get((10, sharing, False))
            if small is not None:
                exponent = float(np.log(np.median(t) / np.median(small)) / np.log(100.0))
                lines.append(
                    f"- growth exponent n = 10 -> 1000, {sharing}: {exponent:.2f} vs target "
                    f"<= {GROWTH:g}: {_verdict(exponent, GROWTH)}"
                )
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
