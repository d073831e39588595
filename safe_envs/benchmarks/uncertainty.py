"""Per-step cost of robust, probabilistic and scenario filters on the sec. 4.5 problem.

The problem is thesis sec. 4.5 (safe_envs.experiments.uncertain_spheres): a double
integrator tracking a spline among two moving discs whose centres are known only up to a
constant error (radial model, r_max = 0.5 m, alpha = 5 and 1). One filter step is
``ConstraintSet.linearize(kinematics, uncertain)`` followed by
``CorrectiveControl.filter(u_nominal, rows)``, exactly as ``simulate()`` builds it, for:

* ``exact``: the exactly-known filter (satisfaction "nominal": told c_bar, no uncertainty
  handling; 2 rows);
* ``robust`` (Theorem 4.2, the ball of radius r_max; 2 rows with bounds);
* ``probabilistic`` (Theorem 4.5, p = 0.9, radius r_p = p^alpha r_max; 2 rows with bounds);
* ``scenario`` (Theorem 4.8, p = 0.9, beta = 0.1: N_i = 87 scenarios per disc, 174 rows).

Part 1 (per call): the states are recorded along the closed loops of the exactly-known and
of the robust filter (``simulate(Case("nominal" / "robust", ...))``, the first ``--duration``
seconds; the discs reach the robot after about 10.7 s): ``--states`` evenly spaced steps of
each. Both loops are needed: on the exact loop the robust filter mostly projects analytically,
on its own loop (at the robust bound) mostly through its QP. Each state is classified by what
the four filters do there: ``none active`` (no filter intervenes or has an active row),
``all active`` (every filter intervenes) or ``some active``. For each state the inputs are
rebuilt (p, p', the centres c_bar, c_bar', c_bar'' at that time, u_nominal of the PD law),
each state getting its own ConstraintSet so that no ``set_state`` is timed. Timed per call,
with every column and state interleaved in rounds so that a slow phase of the (noisy, shared)
machine hits every column alike: ``linearize`` alone, ``filter`` alone (on the rows
linearized once) and ``lin+filter``. Per class: the median over all calls of its states;
"overall": the mean over all states of the per-state medians (the average step along the two
loops). Ratios to ``exact`` and scenario / robust are ratios of these numbers.

Part 2 (closed loop): the whole ``simulate()`` wall time per satisfaction type over
``--duration`` simulated seconds (``CaseResult.wall_time`` of the thesis's Table 4.2 kind),
the types run back to back in each of ``--loop-repeats`` rounds (gc disabled per run);
median and minimum walls, and ratios as the median over the rounds of the ratio within a round
(runs of one round are seconds apart, so a change of the machine's load hits them alike).

Filter: sampled-time invariance control, T_A = 1 ms, as simulate() (``--continuous``: the
continuous-time law instead). Timing: ``time.perf_counter_ns`` around each call, gc disabled
while timing, warm-up calls first, medians only.

Usage::

    safe-envs benchmark uncertainty            # default: a few minutes on 2 cores
    safe-envs benchmark uncertainty --quick    # smoke run (< 1 minute)
    safe-envs benchmark uncertainty --alpha 5 --calls 400 --loop-repeats 5

``python scripts/benchmark_uncertainty.py`` takes the same options.
"""

from __future__ import annotations

import argparse
import gc
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import scipy

import safe_envs
from safe_envs.control import ConstraintSet, CorrectiveControl, Kinematics, Spheres
from safe_envs.control.rows import ConstraintRows
from safe_envs.control.satisfaction import Bounded, Probabilistic, Robust, Scenario, Scenarios
from safe_envs.experiments.timing import time_rounds
from safe_envs.experiments.uncertain_spheres import (
    Case,
    Parameters,
    centres,
    simulate,
    spline,
    uncertainty_model,
)

TYPES = ("exact", "robust", "probabilistic", "scenario")
SIMULATE_NAME = {"exact": "nominal"}  # simulate()'s satisfaction name of each column
OPS = ("linearize", "filter", "both")
CLASSES = ("none active", "all active", "some active")
SOURCES = ("exact", "robust")  # closed loops the timed states are recorded along
SCENARIO_SEED = 0
TARGET_SCENARIO_OVER_ROBUST = 3.0
THESIS_SCENARIO_OVER_ROBUST = 8.0  # Table 4.2: < 40 s vs < 5 s


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def timer_overhead_ns(calls: int = 20000) -> float:
    def empty() -> None:
        return None

    return float(np.median(time_rounds({"empty": empty}, calls, 100, 1)["empty"]))


# --------------------------------------------------------------------------------------------
# The problem
# --------------------------------------------------------------------------------------------


#: the ``uncertain`` argument of ``linearize`` (None: exactly known)
RowSpecs = Mapping[str, Bounded | Scenarios] | None


def specs(params: Parameters, alpha: float) -> dict[str, RowSpecs]:
    """``uncertain`` argument of linearize per column (as uncertain_spheres._uncertain_spec)."""
    model = uncertainty_model(params, alpha)
    rng = np.random.default_rng([SCENARIO_SEED, round(alpha * 1000)])
    return {
        "exact": None,
        "robust": {"obstacles": Robust().rows(model, 2, 2, None)},
        "probabilistic": {"obstacles": Probabilistic(params.p).rows(model, 2, 2, None)},
        "scenario": {"obstacles": Scenario(params.p, params.beta).rows(model, 2, 2, rng)},
    }


def make_control(params: Parameters, sampled: bool) -> CorrectiveControl:
    return CorrectiveControl(
        2,
        method="invariance",
        gamma=params.gamma,
        mu=params.mu,
        zeta_a=params.zeta,
        zeta_b=params.zeta,
        sampling_time=params.step if sampled else None,
    )


@dataclass
class State:
    source: str
    step: int
    time: float
    constraints: ConstraintSet
    kinematics: Kinematics
    u_nominal: np.ndarray
    label: str = ""
    intervened: dict | None = None
    paths: dict | None = None


def record_states(
    params: Parameters, sampled: bool, count: int, source: str, alpha: float
) -> list[State]:
    """``count`` evenly spaced steps of the closed loop of ``source``'s filter, rebuilt."""
    case = Case(SIMULATE_NAME.get(source, source), alpha, sampled=sampled, params=params)
    sim = simulate(case)
    times = sim["times"]
    p_des, dp_des, ddp_des = spline(params.start, params.goal, times, params.motion_duration)
    c, dc, ddc = centres(params, times)
    radii = np.asarray(params.radii) + params.robot_radius
    steps = np.linspace(0, len(times) - 2, count).round().astype(int)
    states = []
    for k in steps:
        p, dp = sim["path"][k].copy(), sim["velocity"][k].copy()
        u_no = ddp_des[k] + params.stiffness * (p_des[k] - p) + params.damping * (dp_des[k] - dp)
        spheres = Spheres(c[k], radii, group="obstacles")
        spheres.set_state(c[k].copy(), dc[k].copy(), ddc[k].copy())
        kin = Kinematics.trusted(p, dp, np.eye(2), np.zeros(2))
        states.append(State(source, int(k), float(times[k]), ConstraintSet([spheres]), kin, u_no))
    return states


def classify(states: list[State], control: CorrectiveControl, all_specs: dict) -> list[str]:
    """Label every state; returns problems (infeasible filters, wrong scenario row counts)."""
    problems = []
    for st in states:
        st.intervened, st.paths = {}, {}
        active = {}
        for alpha, by_type in all_specs.items():
            for name, spec in by_type.items():
                rows = st.constraints.linearize(st.kinematics, spec)
                _, report = control.filter(st.u_nominal, rows)
                st.intervened[alpha, name] = report.intervened
                st.paths[alpha, name] = report.path
                active[alpha, name] = report.intervened or report.active_count > 0
                if not report.feasible:
                    problems.append(f"t = {st.time:.3f} s, alpha {alpha}, {name}: infeasible")
                expected = 174 if name == "scenario" else 2
                if rows.count != expected:
                    problems.append(f"{name}: {rows.count} rows, expected {expected}")
        if not any(active.values()):
            st.label = "none active"
        elif all(st.intervened.values()):
            st.label = "all active"
        else:
            st.label = "some active"
    return problems


def per_call(
    states: list[State],
    control: CorrectiveControl,
    all_specs: Mapping[float, Mapping[str, RowSpecs]],
    calls: int,
    warmup: int,
    rounds: int,
) -> dict[tuple[int, float, str, str], np.ndarray]:
    """Samples keyed (state index, alpha, type, op)."""
    columns: dict[tuple[int, float, str, str], Callable[[], object]] = {}
    for j, st in enumerate(states):
        cons, kin, u_no = st.constraints, st.kinematics, st.u_nominal
        for alpha, by_type in all_specs.items():
            for name, spec in by_type.items():
                rows = cons.linearize(kin, spec)

                def f_lin(
                    cons: ConstraintSet = cons, kin: Kinematics = kin, spec: RowSpecs = spec
                ) -> object:
                    return cons.linearize(kin, spec)

                def f_filter(u_no: np.ndarray = u_no, rows: ConstraintRows = rows) -> object:
                    return control.filter(u_no, rows)

                def f_both(
                    cons: ConstraintSet = cons,
                    kin: Kinematics = kin,
                    spec: RowSpecs = spec,
                    u_no: np.ndarray = u_no,
                ) -> object:
                    return control.filter(u_no, cons.linearize(kin, spec))

                columns[j, alpha, name, "linearize"] = f_lin
                columns[j, alpha, name, "filter"] = f_filter
                columns[j, alpha, name, "both"] = f_both
    return time_rounds(columns, calls, warmup, rounds)


def groups_of(states: list[State]) -> dict[str, list[int]]:
    groups = {label: [j for j, st in enumerate(states) if st.label == label] for label in CLASSES}
    groups["overall"] = list(range(len(states)))
    return {label: members for label, members in groups.items() if members}


def summarize(
    states: list[State],
    samples: Mapping[tuple[int, float, str, str], np.ndarray],
    alphas: Sequence[float],
) -> dict[tuple[float, str, str, str], float]:
    """Microseconds keyed (alpha, type, op, class): per class the median of every call of its
    states; "overall" the mean over all states of each state's median (the average step along
    the recorded loops, robust to the bimodal mix of free and active states)."""
    medians = {}
    for label, members in groups_of(states).items():
        for alpha in alphas:
            for name in TYPES:
                for op in OPS:
                    if label == "overall":
                        value = np.mean([np.median(samples[j, alpha, name, op]) for j in members])
                    else:
                        pooled = np.concatenate([samples[j, alpha, name, op] for j in members])
                        value = np.median(pooled)
                    medians[alpha, name, op, label] = float(value) / 1e3
    return medians


def closed_loop(
    params: Parameters, alphas: Sequence[float], sampled: bool, repeats: int
) -> dict[tuple[float, str], dict[str, Any]]:
    """simulate() wall time per (alpha, type): medians over ``repeats`` back-to-back rounds."""
    walls: dict[tuple, list] = {}
    info: dict[tuple, dict] = {}
    for _ in range(repeats):
        for alpha in alphas:
            for name in TYPES:
                case = Case(
                    SIMULATE_NAME.get(name, name),
                    alpha,
                    scenario_seed=SCENARIO_SEED,
                    sampled=sampled,
                    params=params,
                )
                gc.collect()
                gc.disable()
                try:
                    sim = simulate(case)
                finally:
                    gc.enable()
                walls.setdefault((alpha, name), []).append(sim["wall"])
                info[alpha, name] = sim
                print(".", end="", file=sys.stderr, flush=True)
    out = {}
    for key, values in walls.items():
        sim = info[key]
        out[key] = {
            "wall": float(np.median(values)),
            "walls": values,
            "step_median": sim["median"] * 1e6,
            "intervened": sim["intervened"],
            "infeasible": sim["infeasible"],
        }
    return out


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------


def rows_of(name: str) -> int:
    return 174 if name == "scenario" else 2


def path_counts(states: list[State], members: Sequence[int], alpha: float, name: str) -> str:
    """nominal/analytic/qp (other) paths of a filter over a class's states."""
    # (classify filled every state's paths)
    paths = [cast(dict[tuple[float, str], str], states[j].paths)[alpha, name] for j in members]
    text = "/".join(str(paths.count(p)) for p in ("nominal", "analytic", "qp"))
    other = len(paths) - sum(paths.count(p) for p in ("nominal", "analytic", "qp"))
    return text + (f" (+{other} other)" if other else "")


def print_per_call(
    medians: Mapping[tuple[float, str, str, str], float],
    alphas: Sequence[float],
    states: list[State],
) -> None:
    print(
        "| alpha | filter | state (states) | rows | paths n/a/q | linearize us | filter us "
        "| lin+filter us | linearize / exact | filter / exact | lin+filter / exact "
        "| lin+filter / robust |"
    )
    print("|" + "---|" * 12)
    groups = groups_of(states)
    for alpha in alphas:
        for label, members in groups.items():
            for name in TYPES:
                m = {op: medians[alpha, name, op, label] for op in OPS}
                e = {op: medians[alpha, "exact", op, label] for op in OPS}
                robust = medians[alpha, "robust", "both", label]
                print(
                    f"| {alpha:g} | {name} | {label} ({len(members)}) | {rows_of(name)} "
                    f"| {path_counts(states, members, alpha, name)} "
                    f"| {m['linearize']:.1f} | {m['filter']:.1f} | {m['both']:.1f} "
                    f"| {m['linearize'] / e['linearize']:.2f} | {m['filter'] / e['filter']:.2f} "
                    f"| {m['both'] / e['both']:.2f} | {m['both'] / robust:.2f} |"
                )


def paired_ratio(
    loops: Mapping[tuple[float, str], dict[str, Any]], alpha: float, name: str, reference: str
) -> float:
    """Median over the rounds of wall(name) / wall(reference), both from the same round."""
    walls = np.asarray(loops[alpha, name]["walls"])
    return float(np.median(walls / np.asarray(loops[alpha, reference]["walls"])))


def print_closed_loop(
    loops: Mapping[tuple[float, str], dict[str, Any]], alphas: Sequence[float], duration: float
) -> None:
    print(
        f"| alpha | filter | wall s ({duration:g} s simulated) | min wall s | wall / exact "
        "| wall / robust | median step us | intervened steps | infeasible steps |"
    )
    print("|" + "---|" * 9)
    for alpha in alphas:
        for name in TYPES:
            r = loops[alpha, name]
            print(
                f"| {alpha:g} | {name} | {r['wall']:.2f} | {min(r['walls']):.2f} "
                f"| {paired_ratio(loops, alpha, name, 'exact'):.2f} "
                f"| {paired_ratio(loops, alpha, name, 'robust'):.2f} | {r['step_median']:.1f} "
                f"| {r['intervened']} | {r['infeasible']} |"
            )


def print_targets(
    medians: Mapping[tuple[float, str, str, str], float],
    loops: Mapping[tuple[float, str], dict[str, Any]],
    alphas: Sequence[float],
) -> None:
    print()
    print(
        f"Targets: scenario / robust <= {TARGET_SCENARIO_OVER_ROBUST:g} "
        f"(thesis, Table 4.2: about {THESIS_SCENARIO_OVER_ROBUST:g})"
    )
    for alpha in alphas:
        parts = []
        for label in ("none active", "all active", "overall"):
            key = (alpha, "scenario", "both", label)
            if key in medians:
                ratio = medians[key] / medians[alpha, "robust", "both", label]
                parts.append(f"{label} {ratio:.2f}")
        line = f"- alpha {alpha:g}, per call lin+filter: " + ", ".join(parts)
        if loops:
            ratio = paired_ratio(loops, alpha, "scenario", "robust")
            line += f"; closed loop {ratio:.2f}"
        worst = max(
            medians[alpha, "scenario", "both", label] / medians[alpha, "robust", "both", label]
            for label in (*CLASSES, "overall")
            if (alpha, "scenario", "both", label) in medians
        )
        if loops:
            worst = max(worst, ratio)
        verdict = "meets" if worst <= TARGET_SCENARIO_OVER_ROBUST else "MISSES"
        print(f"{line}: {verdict}")


def header(args: argparse.Namespace) -> None:
    print(
        f"# benchmark_uncertainty: Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, safe-envs {getattr(safe_envs, '__version__', '?')} "
        f"(commit {_commit()}), "
        f"{platform.machine()}, {platform.system()} {platform.release()}, "
        f"{_cpu_count()} CPUs, load average {_load()}"
    )
    print(
        f"# filter: {'continuous-time' if args.continuous else 'sampled-time (T_A = 1 ms)'} "
        f"invariance control; alpha {', '.join(f'{a:g}' for a in args.alpha)}; states from the "
        f"first {args.duration:g} s of the exact and robust filters' closed loops"
    )
    print()


def _commit() -> str:
    """The library's git commit (with "+dirty" for uncommitted changes), or "?"."""
    import subprocess
    from pathlib import Path

    root = Path(safe_envs.__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "safe_envs"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return "?"
    return (head or "?") + ("+dirty" if dirty else "")


def _cpu_count() -> str:
    import os

    return str(os.cpu_count())


def _load() -> str:
    try:
        import os

        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except (OSError, AttributeError):
        return "?"


def main(argv: list[str] | None = None) -> int:
    """Time the sec. 4.5 filters per call and in closed loop; print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--alpha", type=float, nargs="+", default=[5.0, 1.0])
    parser.add_argument(
        "--duration", type=float, default=20.0, help="simulated seconds (states, closed loop)"
    )
    parser.add_argument(
        "--states", type=int, default=20, help="evenly spaced states timed per recorded loop"
    )
    parser.add_argument("--calls", type=int, default=300, help="timed calls per column+state")
    parser.add_argument("--warmup", type=int, default=20, help="warm-up calls per column+state")
    parser.add_argument("--rounds", type=int, default=6, help="interleaving rounds")
    parser.add_argument("--loop-repeats", type=int, default=3, help="closed-loop rounds")
    parser.add_argument("--no-loop", action="store_true", help="skip the closed-loop part")
    parser.add_argument("--continuous", action="store_true", help="continuous-time filter")
    parser.add_argument("--quick", action="store_true", help="smoke run (< 1 minute)")
    args = parser.parse_args(argv)
    if args.quick:
        args.alpha = [5.0]
        args.states, args.calls, args.warmup, args.rounds = 8, 40, 5, 2
        args.loop_repeats = 1
        args.duration = min(args.duration, 14.0)
    if args.calls < 1 or args.rounds < 1 or args.rounds > args.calls or args.states < 1:
        parser.error("need calls >= rounds >= 1 and states >= 1")

    start = time.perf_counter()
    header(args)
    params = Parameters(duration=args.duration)
    sampled = not args.continuous
    control = make_control(params, sampled)
    all_specs = {alpha: specs(params, alpha) for alpha in args.alpha}

    states = [
        st
        for source in SOURCES
        for st in record_states(params, sampled, args.states, source, args.alpha[0])
    ]
    problems = classify(states, control, all_specs)
    counts = {label: sum(st.label == label for st in states) for label in CLASSES}
    overhead = timer_overhead_ns()
    samples = per_call(states, control, all_specs, args.calls, args.warmup, args.rounds)
    medians = summarize(states, samples, args.alpha)
    print(file=sys.stderr)

    loops = {}
    if not args.no_loop:
        loops = closed_loop(params, args.alpha, sampled, args.loop_repeats)
        print(file=sys.stderr)

    print("Per call (medians over every call of the states of a class):")
    print()
    print_per_call(medians, args.alpha, states)
    if loops:
        print()
        print(
            f"Closed loop, simulate() wall time (median and minimum of {args.loop_repeats} "
            "rounds, the types back to back in each; ratios: median over the rounds of the "
            "ratio within a round):"
        )
        print()
        print_closed_loop(loops, args.alpha, args.duration)
    print_targets(medians, loops, args.alpha)
    print()
    if problems:
        print("Checks FAILED:")
        for p in problems[:20]:
            print(f"- {p}")
    else:
        print("Checks: every filter feasible at every timed state; scenario rows 174, others 2.")
    labelled = ", ".join(f"{label} {counts[label]}" for label in CLASSES if counts[label])
    print(
        f"States: {len(states)} = {args.states} evenly spaced steps of t in "
        f"[0, {args.duration:g}) s of each of the {' and '.join(SOURCES)} filters' closed loops "
        f"({labelled}); paths n/a/q: states where the filter took the nominal / analytic / QP "
        f"path; 'overall' is the mean of the per-state medians. {args.calls} timed calls per "
        f"column and state after {args.warmup} "
        f"warm-up calls, every column and state interleaved in {args.rounds} rounds; medians of "
        f"time.perf_counter_ns per call, gc disabled; timer + call overhead {overhead:.0f} ns "
        "(not subtracted)."
    )
    if loops:
        walls = "; ".join(
            f"alpha {a:g} {n} " + "/".join(f"{w:.2f}" for w in loops[a, n]["walls"])
            for a in args.alpha
            for n in TYPES
        )
        print(f"Closed-loop walls [s] per round: {walls}.")
    print(f"Wall time of this run: {time.perf_counter() - start:.0f} s.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
