"""The shared output helpers of the reproductions, and a reproduction without matplotlib."""

from __future__ import annotations

import json
import sys

import numpy as np

from safe_envs.experiments import examples
from safe_envs.experiments.reporting import markdown_table, pyplot, switch_count, write_json


def test_markdown_table_aligns_columns():
    text = markdown_table(["name", "value"], [["a", "1.5"], ["longer", "10"]])
    assert text.splitlines() == [
        "| name   | value |",
        "|--------|-------|",
        "| a      |   1.5 |",
        "| longer |    10 |",
    ]


def test_switch_count():
    assert switch_count(np.array([False, True, True, False, True])) == 3
    assert switch_count(np.zeros(4, dtype=bool)) == 0


def test_write_json_converts_numpy(tmp_path):
    path = write_json(tmp_path / "a" / "b.json", {"x": np.float64(0.5), "v": np.arange(3)})
    assert json.loads(path.read_text()) == {"x": 0.5, "v": [0, 1, 2]}


def test_without_matplotlib_the_tables_are_written_and_the_figures_skipped(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert pyplot() is None
    status = examples.main(["--duration", "0.2", "--fig34-duration", "0.2", "--out", str(tmp_path)])
    assert status == 0
    assert "matplotlib is not installed" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.json", "table.md"]
