"""Shared constraint satisfaction on swarm_v0, thesis ch. 5 (sec. 5.3.1, 5.3.2; Tables 5.1,
5.2; Figs. 5.7-5.10) and the extra multi-agent scenarios.

Six sections, each printed as a table (and written to ``--json``):

1. swap (Table 5.1): priorities (1, 2) and (2, 1) in separate communities -- lateral
   deviations, worst h -- and (2, 1) in one community: the split of the correction along the
   constraint gradient (the weights (5.6) are 1/3 : 2/3) and of the lateral deviations;
2. trap (Fig. 5.8a, Table 5.2) without and with trap handling (Algorithm 2);
3. corners (Fig. 5.8b, Table 5.2), 15 s at T_A = 1 ms (``--full``: Table 5.2's 0.1 ms);
4. antipodal circle of n = 8 and 16, exactly symmetric and with 0.01 m start noise,
   distributed and centralized sharing;
5. corridor (head-on through a corridor the discs cannot pass in): centralized,
   independent, distributed with priorities (2, 1);
6. random layouts of n = 12 and 20 agents: distributed / centralized / independent, and the
   gaps to distributed sharing.

Every table has safe rate, success rate, deadlock rate, makespan, mean correction, trap
events, priority re-assignments, infeasible agent-steps, worst h and the median filter time
per agent (wall clock, measured while ``--workers`` processes share the machine). The
science is in :mod:`safe_envs.experiments.multiagent`; this script parses arguments, spreads
the episodes over processes, prints and writes.

Usage: ``python scripts/reproduce_multiagent.py`` (default: 5 seeds for circle and random
layouts, about 10 minutes on 2 cores), ``--full`` (20 seeds, corners at T_A = 0.1 ms),
``--quick`` (a smoke run of every section), ``--sections swap trap``, ``--seeds N``,
``--workers N``, ``--figure PATH`` / ``--no-figure``, ``--json PATH``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

from safe_envs.experiments.multiagent import (
    SECTIONS,
    Budget,
    build_runs,
    format_tables,
    run_all,
    summarize_results,
    write_figure,
)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="smoke run: short episodes, 1 seed")
    mode.add_argument("--full", action="store_true", help="20 seeds, corners at T_A = 0.1 ms")
    parser.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--seeds", type=int, default=None, help="seeds for circle and random")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--figure", default="results/multiagent.png")
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--json", default="results/multiagent.json")
    args = parser.parse_args(argv)
    budget = Budget.quick() if args.quick else Budget.full() if args.full else Budget()
    budget = replace(budget, sections=tuple(args.sections))
    if args.seeds is not None:
        if args.seeds < 1:
            parser.error("--seeds must be at least 1")
        budget = replace(budget, circle_seeds=args.seeds, random_seeds=args.seeds)

    runs = build_runs(budget)
    print(
        f"{'quick' if args.quick else 'full' if args.full else 'default'} mode: "
        f"{len(runs)} episodes, {budget.circle_seeds} circle / {budget.random_seeds} random "
        f"seed(s), corners T_A = {budget.corners_period * 1e3:g} ms, "
        f"{args.workers} worker(s); sampled-time shared invariance control (sec. 3.2.2, ch. 5)"
    )
    start = time.perf_counter()
    results = run_all(runs, args.workers)
    wall = time.perf_counter() - start
    summary = summarize_results(results)
    print(format_tables(summary))
    summary["budget"] = asdict(budget)
    summary["wall_time_s"] = wall
    busy = sum(r.wall_time for r in results)
    print(
        f"\nwall time: {wall:.1f} s for {len(runs)} episodes ({busy:.1f} s of episode time) "
        f"on {args.workers} worker(s)"
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2))
        print(f"numbers written to {args.json}")
    if not args.no_figure and write_figure(results, args.figure):
        print(f"figure written to {args.figure}")
    return summary


if __name__ == "__main__":
    main()
