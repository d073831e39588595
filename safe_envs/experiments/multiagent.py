"""``safe-envs reproduce multiagent``: the multi-agent evaluations of thesis ch. 5 (sec. 5.3.1,
5.3.2) and the extra scenarios, on ``swarm_v0`` under :class:`~safe_envs.wrappers.
SharedSafetyFilter`.

The episodes are :mod:`.multiagent_runs` (sections, runs, the runner), the tables
:mod:`.multiagent_tables`, the figure :mod:`.multiagent_figures`; this module is the command.

Usage: ``safe-envs reproduce multiagent`` or ``python scripts/reproduce_multiagent.py``
(default: 5 seeds for circle and random layouts, about 10 minutes on 2 cores), ``--full`` (20
seeds, corners at T_A = 0.1 ms), ``--quick`` (a smoke run of every section, about 10 s),
``--sections swap trap``, ``--seeds N``, ``--workers N``. Written to ``--out DIR`` (default
``results/multiagent``): ``table.md``, ``table.json`` (``--json PATH``: a copy there too) and
``figure.png`` (``--figure PATH`` / ``--no-figure``).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict, replace

from .multiagent_figures import write_figure
from .multiagent_runs import (
    PROGRESS_TIME,
    SECTIONS,
    Budget,
    Run,
    RunResult,
    build_runs,
    run_all,
    run_one,
)
from .multiagent_tables import format_tables, summarize_results
from .reporting import (
    FIGURE_FILE,
    add_out_argument,
    markdown_table,
    write_json,
    write_tables,
)


def main(argv: list[str] | None = None) -> int:
    """Run the selected sections over ``--workers`` processes; print and write the six
    tables (``OUT/table.md``, ``OUT/table.json``) and the figure (``OUT/figure.png``)."""
    parser = argparse.ArgumentParser(
        description="Shared constraint satisfaction on swarm_v0, thesis ch. 5 (sec. 5.3, "
        "Tables 5.1, 5.2, Figs. 5.7-5.10) and the extra multi-agent scenarios."
    )
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="smoke run: short episodes, 1 seed")
    mode.add_argument("--full", action="store_true", help="20 seeds, corners at T_A = 0.1 ms")
    parser.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--seeds", type=int, default=None, help="seeds for circle and random")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    add_out_argument(parser, "multiagent")
    parser.add_argument("--figure", default=None, help="figure path (default: OUT/figure.png)")
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--json", default=None, help="a copy of OUT/table.json at this path")
    args = parser.parse_args(argv)
    budget = Budget.quick() if args.quick else Budget.full() if args.full else Budget()
    budget = replace(budget, sections=tuple(args.sections))
    if args.seeds is not None:
        if args.seeds < 1:
            parser.error("--seeds must be at least 1")
        budget = replace(budget, circle_seeds=args.seeds, random_seeds=args.seeds)

    runs = build_runs(budget)
    header = (
        f"{'quick' if args.quick else 'full' if args.full else 'default'} mode: "
        f"{len(runs)} episodes, {budget.circle_seeds} circle / {budget.random_seeds} random "
        f"seed(s), corners T_A = {budget.corners_period * 1e3:g} ms, "
        f"{args.workers} worker(s); sampled-time shared invariance control (sec. 3.2.2, ch. 5)"
    )
    print(header)
    start = time.perf_counter()
    results = run_all(runs, args.workers)
    wall = time.perf_counter() - start
    summary = summarize_results(results)
    markdown = format_tables(summary)
    print(markdown)
    summary["budget"] = asdict(budget)
    summary["wall_time_s"] = wall
    busy = sum(r.wall_time for r in results)
    print(
        f"\nwall time: {wall:.1f} s for {len(runs)} episodes ({busy:.1f} s of episode time) "
        f"on {args.workers} worker(s)"
    )
    title = "# Shared constraint satisfaction on swarm_v0 (thesis ch. 5, Tables 5.1, 5.2)"
    write_tables(args.out, f"{title}\n\n{header}\n{markdown}", summary)
    if args.json:
        write_json(args.json, summary)
        print(f"numbers written to {args.json}")
    if not args.no_figure:
        write_figure(results, args.figure or args.out / FIGURE_FILE)
    return 0


__all__ = [
    "PROGRESS_TIME",
    "SECTIONS",
    "Budget",
    "Run",
    "RunResult",
    "build_runs",
    "format_tables",
    "main",
    "markdown_table",
    "run_all",
    "run_one",
    "summarize_results",
    "write_figure",
]


if __name__ == "__main__":
    raise SystemExit(main())
