"""``safe-envs reproduce multiagent --quick`` (safe_envs.experiments.multiagent.main) end to end:
worker processes, the six tables, JSON and figure, and the thesis's qualitative results that
hold even in the short episodes."""

from __future__ import annotations

import json

import pytest

# one xdist worker runs this file (the session's quick runs computed once)
pytestmark = pytest.mark.xdist_group("quick_reproduction")

METRICS = (
    "safe_rate",
    "success_rate",
    "deadlock_rate",
    "makespan",
    "mean_correction",
    "trap_events",
    "reassignments",
    "filter_time_per_agent",
)


def test_quick_run_writes_tables_json_and_figure(quick_reproduction):
    run = quick_reproduction("multiagent")
    assert run.status == 0
    out = run.stdout
    for title in ("1. Swap", "2. Trap", "3. Corners", "4. Antipodal", "5. Corridor", "6. Random"):
        assert title in out
        assert title in (run.out / "table.md").read_text()
    assert "wall time:" in out and "argv[0]" not in out
    summary = json.loads((run.out / "table.json").read_text())
    assert summary["budget"]["circle_seeds"] == 1

    rows = [
        *summary["swap"].values(),
        *summary["trap"].values(),
        *summary["corners"].values(),
        *summary["circle"].values(),
        *summary["corridor"].values(),
        *summary["random"]["rows"].values(),
    ]
    for row in rows:
        assert set(METRICS) <= set(row)
        assert row["filter_time_per_agent"] > 0  # record_time=True

    # Fig. 5.7b/c: the agent in the lower community evades alone, the other keeps its line.
    low_first = summary["swap"]["c = (1, 2), separate communities"]["lateral_deviation"]
    low_second = summary["swap"]["c = (2, 1), separate communities"]["lateral_deviation"]
    assert low_first[0] > 0.1 and low_first[1] < 1e-9
    assert low_second[1] > 0.1 and low_second[0] < 1e-9
    shared = summary["swap"]["c = (2, 1), one community"]
    assert shared["split"]["steps"] > 0
    assert shared["split"]["correction"][0] < shared["split"]["correction"][1]
    assert all(r["safe_rate"] == 1.0 for r in summary["swap"].values())

    # Fig. 5.9: trapped and violated without trap handling, safe with it.
    without = summary["trap"]["without trap handling"]
    with_handling = summary["trap"]["with trap handling"]
    assert 1 in without["trapped_agents"] and without["violations"] > 0
    assert with_handling["violations"] == 0 and with_handling["infeasible"] == 0
    assert with_handling["reassignments"] > 0
    assert summary["corners"]["T_A = 1 ms"]["violations"] == 0

    assert summary["corridor"]["distributed, c = (2, 1)"]["success_rate"] == 1.0
    assert set(summary["random"]["gaps"]) == {
        "n = 12, independent - distributed",
        "n = 12, centralized - distributed",
    }
    assert (run.out / "figure.png").stat().st_size > 10_000
