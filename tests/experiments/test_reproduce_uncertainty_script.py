"""scripts/reproduce_uncertainty.py end to end on a tiny budget: worker processes, tables,
JSON and figure."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "reproduce_uncertainty.py"


def _load():
    spec = importlib.util.spec_from_file_location("reproduce_uncertainty", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tiny_run_writes_tables_json_and_figure(tmp_path, capsys):
    script = _load()
    figure, table = tmp_path / "fig.png", tmp_path / "out.json"
    summary = script.main(
        [
            "--duration", "3", "--trajectories", "40", "--scenario-sets", "2",
            "--workers", "2", "--figure", str(figure), "--json", str(table),
        ]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "Table 4.3" in out and "Table 4.4" in out and "N_i = 87" in out
    assert json.loads(table.read_text())["N_i"] == 87
    for key in ("robust/alpha=1", "probabilistic/alpha=5", "nominal/alpha=1"):
        assert len(summary["table_4_3"][key]) == 4
    assert set(summary["table_4_3"]["scenario/alpha=5"]) == {"minimum", "maximum", "average"}
    assert summary["runs"]["robust/alpha=5"]["infeasible_steps"] == 0
    assert figure.stat().st_size > 10_000
