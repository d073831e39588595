"""scripts/reproduce_multiagent.py --quick end to end: worker processes, the six tables, JSON
and figure, and the thesis's qualitative results that hold even in the short episodes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "reproduce_multiagent.py"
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


def _load():
    spec = importlib.util.spec_from_file_location("reproduce_multiagent", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quick_run_writes_tables_json_and_figure(tmp_path, capsys):
    script = _load()
    figure, table = tmp_path / "fig.png", tmp_path / "out.json"
    summary = script.main(
        ["--quick", "--workers", "2", "--figure", str(figure), "--json", str(table)]
    )
    out = capsys.readouterr().out
    for title in ("1. Swap", "2. Trap", "3. Corners", "4. Antipodal", "5. Corridor", "6. Random"):
        assert title in out
    assert "wall time:" in out and "argv[0]" not in out
    assert json.loads(table.read_text())["budget"]["circle_seeds"] == 1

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
    assert figure.stat().st_size > 10_000
