"""``safe-envs reproduce uncertainty`` (safe_envs.experiments.uncertainty.main) end to end on
the catalog's tiny budget: worker processes, tables, JSON and figure."""

from __future__ import annotations

import json

import pytest

# one xdist worker runs this file (the session's quick runs computed once)
pytestmark = pytest.mark.xdist_group("quick_reproduction")


def test_tiny_run_writes_tables_json_and_figure(quick_reproduction):
    run = quick_reproduction("uncertainty")
    assert run.status == 0
    out = run.stdout
    assert "Table 4.3" in out and "Table 4.4" in out and "N_i = 87" in out
    table = (run.out / "table.md").read_text()
    assert "Table 4.3" in table and "Table 4.4" in table
    summary = json.loads((run.out / "table.json").read_text())
    assert summary["N_i"] == 87
    for key in ("robust/alpha=1", "probabilistic/alpha=5", "nominal/alpha=1"):
        assert len(summary["table_4_3"][key]) == 4
    assert set(summary["table_4_3"]["scenario/alpha=5"]) == {"minimum", "maximum", "average"}
    assert summary["runs"]["robust/alpha=5"]["infeasible_steps"] == 0
    assert (run.out / "figure.png").stat().st_size > 10_000


def test_json_option_writes_a_copy(tmp_path, capsys):
    """--json PATH (kept from the script) writes the numbers there as well; --no-figure."""
    from safe_envs.experiments.uncertainty import main

    out, copy = tmp_path / "out", tmp_path / "copy" / "numbers.json"
    argv = ["--duration", "1", "--trajectories", "5", "--scenario-sets", "1", "--alpha", "5"]
    status = main([*argv, "--workers", "1", "--no-figure", "--out", str(out), "--json", str(copy)])
    assert status == 0
    assert json.loads(copy.read_text()) == json.loads((out / "table.json").read_text())
    assert (out / "table.md").read_text().startswith("# Uncertain constraints")
    assert not (out / "figure.png").exists()
    assert "Table 4.3" in capsys.readouterr().out
