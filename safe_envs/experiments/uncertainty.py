"""Uncertain constraints, thesis sec. 4.5 (Tables 4.1-4.4, Fig. 4.2).

Two moving discs with uncertain centres (the radial distribution (4.30)-(4.33), r_max = 0.5 m,
alpha in {1, 5}) and a double integrator with PD tracking, Table 4.1's parameters, under
robust (Theorem 4.2), probabilistic (Theorem 4.5, p = 0.9) and scenario (Theorem 4.8,
N_i = 87 for p = 0.9, beta = 0.1, m = 2) invariance control -- or the CBF variants with
``--method cbf`` (Theorems 4.3, 4.6, 4.9). A "nominal" row adds plain invariance control that
is told only the nominal centres (the uncertainty ignored), the baseline that violates.

Each controller is evaluated against the same random constraint trajectories (draws of the
constant centre error). A robust or probabilistic controller sees only the nominal centres,
so one closed loop serves all trajectories; a scenario controller is run once per scenario
set. Printed: Table 4.3's layout (share of trajectories with h_i > 0 and with Phi_i > 0 at
any time, positive meaning above 1e-9 (round-off); for scenario: minimum / maximum / average
over the scenario sets), Table 4.4's
(share of scenario sets whose violation share exceeds 1 - p), and per case type the worst
h, infeasible filter calls, median filter time per step and closed-loop wall time.

Choices the thesis leaves open: the filter is the sampled-time variant of sec. 3.2.2 at
T_A = 1 ms (``--continuous`` for the continuous-time law evaluated at the samples, as the
thesis's Simulink model; it chatters and may violate by < 1 mm, as the thesis reports); the
sphere bounds are the exact cone bounds of safe_envs.control.uncertainty_bounds (never looser than
(4.36)-(4.40)); CBF parameters mu = 10 1/s, zeta = 1 (Table 3.3).

Usage: ``safe-envs reproduce uncertainty`` or ``python scripts/reproduce_uncertainty.py``
(default: 1000 trajectories, 10 scenario sets per alpha, a few minutes on 2 cores) or ``--full``
(the thesis's 1000 trajectories and 200 scenario sets); ``--workers N`` spreads the independent
runs over N processes. Written to ``--out DIR`` (default ``results/uncertainty``): ``table.md``
(the printed tables), ``table.json`` (the numbers; ``--json PATH`` writes a copy there too) and
``figure.png`` (like Fig. 4.2; ``--figure PATH`` / ``--no-figure``).
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import cast

import numpy as np

from ..control import scenario_count
from .reporting import (
    FIGURE_FILE,
    add_out_argument,
    markdown_table,
    pyplot,
    save_figure,
    write_json,
    write_tables,
)
from .uncertain_spheres import (
    Case,
    CaseResult,
    Parameters,
    centres,
    run_case,
    spline,
    true_errors,
    uncertainty_model,
)

FIGURE_TIME = 12.5  # [s], Fig. 4.2
FIGURE_ALPHA = 5.0


def build_cases(args: argparse.Namespace) -> list[Case]:
    """The closed loops of one run of :func:`main` (its parsed options)."""
    params = Parameters(duration=args.duration)
    common = dict(
        method=args.method,
        trajectories=args.trajectories,
        sampled=not args.continuous,
        params=params,
    )
    cases = []
    for alpha in args.alpha:
        keep = alpha == FIGURE_ALPHA
        cases.append(Case("nominal", alpha, **common))
        cases.append(Case("robust", alpha, keep_path=keep, **common))
        cases.append(Case("probabilistic", alpha, keep_path=keep, **common))
        for seed in range(args.scenario_sets):
            cases.append(
                Case("scenario", alpha, scenario_seed=seed, keep_path=keep and seed == 0, **common)
            )
    if FIGURE_ALPHA in args.alpha and not args.no_figure:
        # The no-uncertainty reference knows the true centres of one trajectory, its own.
        cases.append(Case("exact", FIGURE_ALPHA, keep_path=True, **{**common, "trajectories": 1}))
    return cases


def run_all(cases: list[Case], workers: int) -> list[CaseResult]:
    """Map :func:`run_case` over the cases: the one place that knows about processes."""
    if workers <= 1:
        return [run_case(case) for case in cases]
    # Longest first (scenario runs), so the pool does not wait on one at the end.
    order = sorted(range(len(cases)), key=lambda i: cases[i].satisfaction != "scenario")
    with ProcessPoolExecutor(max_workers=workers) as pool:
        done = list(pool.map(run_case, [cases[i] for i in order]))
    results: list[CaseResult | None] = [None] * len(cases)
    for i, result in zip(order, done, strict=True):
        results[i] = result
    return results  # type: ignore[return-value]


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def _group(results: list[CaseResult], satisfaction: str, alpha: float) -> list[CaseResult]:
    return [r for r in results if r.case.satisfaction == satisfaction and r.case.alpha == alpha]


RATE_COLUMNS = ("h_1 > 0", "Phi_1 > 0", "h_2 > 0", "Phi_2 > 0")


def tables(results: list[CaseResult], p: float) -> tuple[dict, str]:
    """The summary (JSON-ready) and the markdown of Tables 4.3, 4.4 and the runs table."""
    alphas = sorted({r.case.alpha for r in results})
    summary: dict = {"table_4_3": {}, "table_4_4": {}, "runs": {}}
    rows_4_3 = []
    for satisfaction in ("nominal", "robust", "probabilistic", "scenario"):
        name = satisfaction + (" (uncertainty ignored)" if satisfaction == "nominal" else "")
        for alpha in alphas:
            group = _group(results, satisfaction, alpha)
            if not group:
                continue
            rates = np.array(
                [
                    [
                        r.h_violation_rate[0],
                        r.phi_violation_rate[0],
                        r.h_violation_rate[1],
                        r.phi_violation_rate[1],
                    ]
                    for r in group
                ]
            )
            key = f"{satisfaction}/alpha={alpha:g}"
            if satisfaction != "scenario":
                rows_4_3.append([name, f"{alpha:g}", "", *map(_pct, rates[0])])
                summary["table_4_3"][key] = rates[0].tolist()
                continue
            stats = {
                "minimum": rates.min(axis=0),
                "maximum": rates.max(axis=0),
                "average": rates.mean(axis=0),
            }
            for statistic, values in stats.items():
                rows_4_3.append([name, f"{alpha:g}", statistic, *map(_pct, values)])
            summary["table_4_3"][key] = {k: v.tolist() for k, v in stats.items()}
            exceed = (rates > 1.0 - p + 1e-12).mean(axis=0)
            summary["table_4_4"][f"alpha={alpha:g}"] = exceed.tolist()
            summary["scenario_sets"] = len(group)
    parts = [
        "Table 4.3: share of constraint trajectories with positive h_i / Phi_i",
        markdown_table(["satisfaction", "alpha", "over the sets", *RATE_COLUMNS], rows_4_3),
    ]
    if summary["table_4_4"]:
        rows_4_4 = [
            [f"{alpha:g}", *map(_pct, summary["table_4_4"][f"alpha={alpha:g}"])]
            for alpha in alphas
            if f"alpha={alpha:g}" in summary["table_4_4"]
        ]
        parts += [
            f"Table 4.4: share of the {summary['scenario_sets']} scenario sets with "
            "P(h_i > 0) > 1 - p or P(Phi_i > 0) > 1 - p",
            markdown_table(["alpha", "h_1", "Phi_1", "h_2", "Phi_2"], rows_4_4),
        ]

    run_rows = []
    for satisfaction in ("nominal", "exact", "robust", "probabilistic", "scenario"):
        for alpha in alphas:
            group = _group(results, satisfaction, alpha)
            if not group:
                continue
            worst = max(float(r.worst_h.max()) for r in group)
            infeasible = sum(r.infeasible_steps for r in group)
            corrective = int(np.median([r.intervened_steps for r in group]))
            median = float(np.median([r.filter_time_median for r in group]))
            wall = float(np.median([r.wall_time for r in group]))
            label = f"{satisfaction} alpha={alpha:g}" + (
                f" ({len(group)} sets)" if len(group) > 1 else ""
            )
            run_rows.append(
                [
                    label,
                    f"{worst:.2e}",
                    str(infeasible),
                    str(corrective),
                    f"{median * 1e6:.1f}",
                    f"{wall:.1f}",
                ]
            )
            summary["runs"][f"{satisfaction}/alpha={alpha:g}"] = {
                "worst_h": worst,
                "infeasible_steps": infeasible,
                "median_step_time_s": median,
                "median_wall_time_s": wall,
                "runs": len(group),
            }
    parts += [
        "Runs: worst h_i over all trajectories [m], infeasible filter calls, steps with "
        "corrective action, median time of one step's linearization + filter, closed-loop "
        "wall time",
        markdown_table(
            ["run", "worst h [m]", "infeas", "corr.", "median [us]", "wall [s]"], run_rows
        ),
    ]
    return summary, "\n\n".join(parts)


def write_figure(results: list[CaseResult], path: str | Path) -> bool:
    """Fig. 4.2-like: the configuration at t = 12.5 s for alpha = 5, one panel per controller."""
    plt = pyplot()
    if plt is None:
        return False
    from matplotlib.patches import Circle

    panels = [
        ("exact", "(a) no uncertainty"),
        ("robust", "(b) robust"),
        ("probabilistic", "(c) probabilistic"),
        ("scenario", "(d) scenario"),
    ]
    chosen = {
        r.case.satisfaction: r
        for r in results
        if r.path is not None and r.case.alpha == FIGURE_ALPHA and r.case.satisfaction != "nominal"
    }
    if not chosen:
        return False
    any_case = next(iter(chosen.values())).case
    params = any_case.params
    k = min(round(FIGURE_TIME / params.step), round(params.duration / params.step))
    times = np.linspace(0.0, params.duration, 500)
    c_path, _, _ = centres(params, times)
    c_now, _, _ = centres(params, np.array([FIGURE_TIME]))
    c_now = c_now[0]
    errors = true_errors(replace(any_case, trajectories=40))
    exact_error = true_errors(replace(any_case, trajectories=1))[0]
    r_p = uncertainty_model(params, FIGURE_ALPHA).radius(params.p)
    colours = ("tab:orange", "tab:green")
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.6))
    for ax, (name, title) in zip(axes, panels, strict=True):
        result = chosen.get(name)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlim(-2.5, 12.5)
        ax.set_ylim(-3.5, 12.5)
        ref, _, _ = spline(params.start, params.goal, times, params.motion_duration)
        ax.plot(ref[:, 0], ref[:, 1], ":", color="0.5", linewidth=0.8)
        for i, colour in enumerate(colours):
            ax.plot(c_path[:, i, 0], c_path[:, i, 1], ":", color=colour, linewidth=0.8)
            ax.plot(*c_now[i], "x", color=colour)
            r_i = params.radii[i]
            if name == "exact":
                centre = c_now[i] + exact_error[i]
                ax.add_patch(Circle(centre, r_i, fill=False, color=colour))
                continue
            for err in errors[:, i]:
                ax.add_patch(Circle(c_now[i] + err, r_i, fill=False, color=colour, alpha=0.15))
            ax.add_patch(Circle(c_now[i], r_i + params.r_max, fill=False, ls="--", color=colour))
            if name == "probabilistic":
                ax.add_patch(Circle(c_now[i], r_i + r_p, fill=False, ls="-.", color=colour))
            if name == "scenario" and result is not None and result.scenarios is not None:
                pts = c_now[i] + result.scenarios[:, i]
                ax.plot(pts[:, 0], pts[:, 1], ".", color=colour, markersize=2)
        if result is not None:
            trail = cast(np.ndarray, result.path)  # (the drawn results keep their path)
            ax.plot(trail[: k + 1, 0], trail[: k + 1, 1], color="tab:blue", linewidth=1.0)
            ax.add_patch(Circle(trail[k], params.robot_radius, fill=False, color="tab:blue"))
        ax.set_xlabel("p1 [m]")
    axes[0].set_ylabel("p2 [m]")
    fig.suptitle(
        f"t = {FIGURE_TIME} s, alpha = {FIGURE_ALPHA:g}: system (blue), constraints 1/2, nominal "
        "centres (x), robust bound (--), probabilistic bound (-.), scenarios (dots)",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, path)
    return True


def main(argv: list[str] | None = None) -> int:
    """Run the sec. 4.5 study; print and write Tables 4.3 / 4.4, the runs table and Fig. 4.2."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--full", action="store_true", help="1000 trajectories, 200 scenario sets")
    parser.add_argument(
        "--trajectories", type=int, default=None, help="constraint trajectories (1000)"
    )
    parser.add_argument(
        "--scenario-sets", type=int, default=None, help="scenario sets per alpha (10)"
    )
    parser.add_argument("--alpha", type=float, nargs="+", default=[1.0, 5.0])
    parser.add_argument("--method", choices=["invariance", "cbf"], default="invariance")
    parser.add_argument("--duration", type=float, default=50.0, help="t_end [s] (50)")
    parser.add_argument("--continuous", action="store_true", help="continuous-time switching law")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    add_out_argument(parser, "uncertainty")
    parser.add_argument("--figure", default=None, help="figure path (default: OUT/figure.png)")
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--json", default=None, help="a copy of OUT/table.json at this path")
    args = parser.parse_args(argv)
    args.trajectories = args.trajectories or 1000
    args.scenario_sets = args.scenario_sets or (200 if args.full else 10)

    params = Parameters(duration=args.duration)
    n_i = scenario_count(params.p, params.beta, 2)
    header = [
        f"Table 4.1: T_A = {params.step} s, t_end = {args.duration} s, K_P = {params.stiffness}, "
        f"K_D = {params.damping}, r_x = r_i = 1 m, r_max = {params.r_max} m, "
        f"gamma = {params.gamma}, "
        f"p = {params.p}, beta = {params.beta}; N_i = {n_i} scenarios per constraint",
        f"{args.method} control ({'continuous-time' if args.continuous else 'sampled-time'}), "
        f"{args.trajectories} constraint trajectories, "
        f"{args.scenario_sets} scenario sets per alpha, "
        f"{args.workers} worker(s)",
    ]
    print("\n".join(header))
    start = time.perf_counter()
    cases = build_cases(args)
    results = run_all(cases, args.workers)
    wall = time.perf_counter() - start
    summary, markdown = tables(results, params.p)
    print(f"\n{markdown}")
    summary.update(
        {"method": args.method, "trajectories": args.trajectories, "wall_time_s": wall, "N_i": n_i}
    )
    print(f"\nwall time: {wall:.1f} s for {len(cases)} closed loops on {args.workers} worker(s)")
    document = "\n\n".join(
        ["# Uncertain constraints (thesis sec. 4.5, Tables 4.3 and 4.4)", *header, markdown]
    )
    write_tables(args.out, document, summary)
    if args.json:
        write_json(args.json, summary)
        print(f"numbers written to {args.json}")
    if not args.no_figure:
        write_figure(results, args.figure or args.out / FIGURE_FILE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
